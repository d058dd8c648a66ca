"""The actor: its definition (rsl-rl's ``MLPModel`` as PPO builds it) and its file format (``actor.pt``).

Both stages import it downward: :mod:`warploco.imitation` writes ``actor.pt`` (pretraining), :mod:`warploco.rl`
reads it (``warploco train --init``, :mod:`warploco.rl.init`) and builds PPO's actor with the same
:func:`make_actor`. This module depends only on the leaf config modules (:mod:`warploco.config`,
:mod:`warploco.rl.config`: dataclasses, no imports from either stage), the robot and the observation layout.

The actor is rsl-rl's ``MLPModel`` built from :class:`warploco.rl.config.PolicyCfg` exactly as
``OnPolicyRunner`` builds ``runner.alg.actor`` (same layers, activation, ``EmpiricalNormalization``,
Gaussian std parameter), so its state dict loads there.
"""

from __future__ import annotations

import dataclasses
import os
from pathlib import Path

import torch
from tensordict import TensorDict

from warploco import robot
from warploco.config import EnvCfg
from warploco.kernels import observations as k_obs
from warploco.rl.config import PolicyCfg, RunnerCfg, to_rsl_rl

CHECKPOINT_FORMAT = "warploco.pretrained_actor"
"""``format`` tag of an ``actor.pt`` checkpoint."""
CHECKPOINT_VERSION = 1
"""``format_version`` of the checkpoint layout written by :func:`save_actor`."""
CKPT_FIELDS = ("actor_state_dict", "obs_normalizer", "policy_cfg", "obs_layout", "num_actions", "joint_names",
               "action_scale", "observation_cfg")  # fmt: skip


def _dummy_obs(device: str) -> TensorDict:
    return TensorDict(
        {"policy": torch.zeros(1, k_obs.POLICY_OBS_DIM), "critic": torch.zeros(1, k_obs.CRITIC_OBS_DIM)},
        batch_size=[1],
        device=device,
    )


def make_actor(runner_cfg: RunnerCfg, *, device: str = "cpu"):
    """An untrained actor exactly as rsl-rl's PPO builds it from ``runner_cfg`` (an ``MLPModel``)."""
    from rsl_rl.models import MLPModel

    a = to_rsl_rl(runner_cfg)
    actor_cfg = dict(a["actor"])
    if actor_cfg.pop("class_name") != "MLPModel":
        raise ValueError("make_actor: only rsl-rl's MLPModel actor is supported")
    return MLPModel(_dummy_obs(device), a["obs_groups"], "actor", robot.NUM_JOINTS, **actor_cfg).to(device)


def build_actor(policy_cfg: PolicyCfg | None = None, *, device: str | torch.device = "cpu"):
    """:func:`make_actor` for ``RunnerCfg(policy=policy_cfg)``: the env's 72-entry observation, 19 actions."""
    return make_actor(RunnerCfg(policy=policy_cfg or PolicyCfg()), device=str(device))


def act(actor, obs: torch.Tensor) -> torch.Tensor:
    """Deterministic action (the Gaussian's mean) for raw policy observations. (N, 72) -> (N, 19)."""
    return actor(TensorDict({"policy": obs}, batch_size=[obs.shape[0]]))


def set_normalizer(actor, obs: torch.Tensor, min_std: float) -> None:
    """Set the actor's ``EmpiricalNormalization`` to the mean / std of ``obs`` (N, 72), std floored at
    ``min_std``; ``count`` = N. No-op when the actor has no normaliser."""
    norm = actor.obs_normalizer
    if not hasattr(norm, "_mean"):
        return
    with torch.no_grad():
        mean = obs.mean(dim=0, keepdim=True)
        std = obs.std(dim=0, unbiased=False, keepdim=True).clamp_min(min_std)
        norm._mean.copy_(mean)
        norm._std.copy_(std)
        norm._var.copy_(std**2)
        norm.count.fill_(obs.shape[0])


def save_actor(path: str | os.PathLike, actor, *, policy_cfg: PolicyCfg, env_cfg: EnvCfg, meta: dict) -> Path:
    """Write ``actor.pt`` atomically: format tag and version, the actor state dict, the observation
    normaliser statistics, the policy config, the observation layout, joint names, action scale and
    default pose, the observation config, and ``meta`` (training config, losses, clips)."""
    from warploco.atomic import atomic_path
    from warploco.config import to_dict

    path = Path(path)
    norm = actor.obs_normalizer
    stats = None
    if hasattr(norm, "_mean"):
        stats = {k: getattr(norm, k).detach().cpu().clone() for k in ("_mean", "_var", "_std", "count")}
        stats["eps"] = float(norm.eps)
    ckpt = {
        "format": CHECKPOINT_FORMAT,
        "format_version": CHECKPOINT_VERSION,
        "actor_state_dict": {k: v.detach().cpu().clone() for k, v in actor.state_dict().items()},
        "obs_normalizer": stats,
        "policy_cfg": dataclasses.asdict(policy_cfg),
        "obs_layout": {
            "policy_obs_dim": k_obs.POLICY_OBS_DIM,
            "policy_slices": {k: [s.start, s.stop] for k, s in k_obs.POLICY_SLICES.items()},
        },
        "num_actions": robot.NUM_JOINTS,
        "joint_names": list(robot.JOINT_NAMES),
        "action_scale": float(env_cfg.control.action_scale),
        "default_joint_pos": [float(x) for x in robot.H1.default_joint_pos],
        "observation_cfg": to_dict(env_cfg.observations),
        "meta": meta,
    }
    with atomic_path(path) as tmp:
        torch.save(ckpt, tmp)
    return path


def load_actor_checkpoint(path: str | os.PathLike) -> dict:
    """Read ``actor.pt``; ``ValueError`` naming the file and the field for another format or version
    or a missing field."""
    path = Path(path)
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise
    except Exception as exc:
        raise ValueError(f"{path}: field '<file>': cannot read as a pretrained actor ({exc})") from exc
    if not isinstance(ckpt, dict) or ckpt.get("format") != CHECKPOINT_FORMAT:
        got = ckpt.get("format") if isinstance(ckpt, dict) else type(ckpt).__name__
        raise ValueError(f"{path}: field 'format': expected {CHECKPOINT_FORMAT!r}, got {got!r}")
    if ckpt.get("format_version") != CHECKPOINT_VERSION:
        raise ValueError(
            f"{path}: field 'format_version': expected {CHECKPOINT_VERSION}, got {ckpt.get('format_version')!r}"
        )
    missing = [k for k in CKPT_FIELDS if k not in ckpt]
    if missing:
        raise ValueError(f"{path}: field '{missing[0]}': missing")
    return ckpt


def policy_cfg_of(ckpt: dict) -> PolicyCfg:
    """The :class:`PolicyCfg` a checkpoint (:func:`load_actor_checkpoint`) was written with."""
    return PolicyCfg(**{k: tuple(v) if isinstance(v, list) else v for k, v in ckpt["policy_cfg"].items()})


def actor_from_checkpoint(ckpt: dict, *, device: str | torch.device = "cpu"):
    """The network of a checkpoint (:func:`load_actor_checkpoint`), weights loaded, eval mode."""
    actor = build_actor(policy_cfg_of(ckpt))
    actor.load_state_dict(ckpt["actor_state_dict"])
    return actor.to(device).eval()


def load_actor(path: str | os.PathLike, *, device: str | torch.device = "cpu"):
    """``(actor, checkpoint)`` of an ``actor.pt`` (any file ``warploco train --init`` accepts)."""
    ckpt = load_actor_checkpoint(path)
    return actor_from_checkpoint(ckpt, device=device), ckpt
