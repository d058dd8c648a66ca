"""Training checkpoints: rsl-rl's file layout plus ``infos["warploco"]``.

A checkpoint is the dict ``OnPolicyRunner.save`` writes (``actor_state_dict``,
``critic_state_dict``, ``optimizer_state_dict``, ``iter``, ``infos``) with ``infos["warploco"]``::

    format          "warploco-checkpoint"
    format_version  FORMAT_VERSION
    robot           robot name ("h1"); joint_names: the action order (19,)
    obs             {"policy_dim", "critic_dim", "policy_slices", "critic_slices"}: the observation
                    layout of kernels/observations.py ({name: [start, stop]})
    preset, num_envs, motions
    env_cfg         warploco.config.to_dict(EnvCfg): scales, action scale, control rate ...
    runner_cfg      to_dict(RunnerCfg): network sizes, activation, normalisation, PPO settings
    state           the training state for an exact resume (train.WarplocoRunner.training_state)

:func:`load_checkpoint` validates all of it and names the file and the field on a mismatch;
:func:`check_compatible` refuses a checkpoint of another observation layout or robot;
:func:`build_actor` gives the trained actor (an rsl-rl ``MLPModel`` with its normaliser).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import torch

from warploco import robot as robot_mod
from warploco.actor import make_actor  # noqa: F401  (the actor's definition lives below both stages)
from warploco.atomic import atomic_path
from warploco.config import from_dict, to_dict
from warploco.kernels import observations as k_obs
from warploco.rl.config import RunnerCfg

FORMAT = "warploco-checkpoint"
FORMAT_VERSION = 1


def obs_layout() -> dict:
    """The observation layout this code builds (kernels/observations.py)."""
    sl = lambda d: {k: [v.start, v.stop] for k, v in d.items()}  # noqa: E731
    return {
        "policy_dim": k_obs.POLICY_OBS_DIM,
        "critic_dim": k_obs.CRITIC_OBS_DIM,
        "policy_slices": sl(k_obs.POLICY_SLICES),
        "critic_slices": sl(k_obs.CRITIC_SLICES),
    }


def make_meta(
    cfg, *, motions: Path | None = None, init: Path | None = None, robot: robot_mod.RobotDescription = robot_mod.H1
) -> dict:
    """``infos["warploco"]`` (without the training state) for a run of ``cfg`` (a ``TrainCfg``)."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "robot": robot.name,
        "joint_names": list(robot.joint_names),
        "obs": obs_layout(),
        "preset": cfg.preset,
        "num_envs": cfg.num_envs,
        "motions": str(motions) if motions else None,
        "init": str(init) if init else None,
        "env_cfg": to_dict(cfg.env),
        "runner_cfg": to_dict(cfg.runner),
        "train_goals": train_goals(cfg.env, motions),
    }


def train_goals(env_cfg, motions: Path | None) -> dict:
    """The training goal distribution: command ranges and the hand-goal statistics (per-axis min / max /
    mean of the set the hand goals are drawn from), so an evaluation can mark goals outside them."""
    from warploco.export.policy import training_hand_goals  # lazy: export builds on this module

    c = env_cfg.commands
    return {
        "lin_vel_x": list(c.lin_vel_x),
        "lin_vel_y": list(c.lin_vel_y),
        "yaw_rate": list(c.yaw_rate),
        "standing_prob": float(c.standing_prob),
        "hand_goals": training_hand_goals(env_cfg, motions),
    }


@dataclass
class Checkpoint:
    """A loaded, validated checkpoint."""

    path: Path
    data: dict
    """The raw rsl-rl dict."""
    meta: dict
    """``infos["warploco"]`` without ``state``."""
    state: dict | None
    """Training state for an exact resume (None in checkpoints written without it)."""

    @property
    def runner_cfg(self) -> RunnerCfg:
        return from_dict(RunnerCfg, self.meta["runner_cfg"])

    @property
    def env_cfg(self):
        from warploco.config import EnvCfg

        return from_dict(EnvCfg, self.meta["env_cfg"])

    @property
    def env_steps(self) -> int:
        if not self.state:
            return 0
        rc = self.meta["runner_cfg"]
        return int(self.state["updates"]) * int(self.meta["num_envs"]) * int(rc["num_steps_per_env"])


def atomic_torch_save(obj, path: Path) -> Path:
    """``torch.save`` to a temp file in the same folder, then rename (no half-written checkpoint)."""
    import io

    path = Path(path)
    buf = io.BytesIO()
    torch.save(obj, buf)  # serialised first: a full disk is then an OSError of the write, not torch's
    with atomic_path(path) as tmp, open(tmp, "wb") as f:  # "unexpected pos" RuntimeError
        f.write(buf.getbuffer())
    return path


def strip_env_state(src: str | os.PathLike, dst: str | os.PathLike) -> Path:
    """Copy a checkpoint without the env part of its training state (~1.4 kB per env, every rank's in
    a distributed run): a smaller file that still resumes training (networks, optimizer, RNG,
    counters) on any number of ranks, with every env starting afresh."""
    data = torch.load(Path(src), map_location="cpu", weights_only=False)
    state = data.get("infos", {}).get("warploco", {}).get("state")
    if state is not None:
        state["env"] = None
        state.pop("rank_states", None)  # the other ranks' env states (a distributed run's)
    return atomic_torch_save(data, Path(dst))


def load_checkpoint(path: str | os.PathLike, *, device: str = "cpu") -> Checkpoint:
    """Load and validate a warploco checkpoint; ``ValueError`` naming the file and field otherwise."""
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such checkpoint file")
    try:
        data = torch.load(path, map_location=device, weights_only=False)
    except Exception as exc:  # pickle / zip errors of a file that is not a torch checkpoint
        raise ValueError(f"{path}: not a torch checkpoint ({type(exc).__name__}: {exc})") from None
    if not isinstance(data, dict) or "actor_state_dict" not in data:
        raise ValueError(f"{path}: not a warploco policy checkpoint (no 'actor_state_dict')")
    infos = data.get("infos") or {}
    meta = infos.get("warploco") if isinstance(infos, dict) else None
    if not isinstance(meta, dict) or meta.get("format") != FORMAT:
        raise ValueError(f"{path}: not a warploco policy checkpoint (infos['warploco']['format'] != {FORMAT!r})")
    if meta.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: infos['warploco']['format_version'] is {meta.get('format_version')!r}, expected {FORMAT_VERSION}"
        )
    for key in ("robot", "joint_names", "obs", "env_cfg", "runner_cfg", "num_envs"):
        if key not in meta:
            raise ValueError(f"{path}: infos['warploco'] has no field {key!r}")
    meta = dict(meta)
    state = meta.pop("state", None)
    return Checkpoint(path=path, data=data, meta=meta, state=state)


def check_compatible(ckpt: Checkpoint, cfg=None, *, robot: robot_mod.RobotDescription = robot_mod.H1) -> None:
    """Refuse a checkpoint made for another robot, action order or observation layout (``ValueError``).

    With a ``TrainCfg``, also refuse other network sizes or env counts (an exact resume needs them).
    """
    m, where = ckpt.meta, ckpt.path
    if m["robot"] != robot.name:
        raise ValueError(f"{where}: checkpoint is for robot {m['robot']!r}, this is {robot.name!r}")
    if list(m["joint_names"]) != list(robot.joint_names):
        raise ValueError(f"{where}: joint_names {m['joint_names']} differ from the robot's {list(robot.joint_names)}")
    here = obs_layout()
    for key in ("policy_dim", "critic_dim", "policy_slices", "critic_slices"):
        if m["obs"].get(key) != here[key]:
            raise ValueError(
                f"{where}: observation layout obs.{key} is {m['obs'].get(key)}, this code builds {here[key]}"
            )
    if cfg is not None:
        mine = to_dict(cfg.runner)["policy"]
        if m["runner_cfg"]["policy"] != mine:
            raise ValueError(f"{where}: runner_cfg.policy {m['runner_cfg']['policy']} differs from the run's {mine}")
        if int(m["num_envs"]) != int(cfg.num_envs):
            raise ValueError(f"{where}: num_envs {m['num_envs']} differs from the run's {cfg.num_envs} (exact resume)")


def build_actor(ckpt: Checkpoint, *, device: str = "cpu"):
    """The checkpoint's actor (``MLPModel``, weights and normaliser loaded, eval mode)."""
    check_compatible(ckpt)
    actor = make_actor(ckpt.runner_cfg, device=device)
    try:
        actor.load_state_dict(ckpt.data["actor_state_dict"])
    except RuntimeError as exc:
        raise ValueError(f"{ckpt.path}: actor_state_dict does not fit runner_cfg.policy: {exc}") from None
    return actor.eval()
