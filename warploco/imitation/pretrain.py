"""Demonstration pretraining (eq. 1): an actor that maps the env's observation of a reference state to
the PD target that reaches the next reference frame.

Pairs (observation, reference) come from the motion library. The observation is the env's own
observation kernel (:func:`warploco.kernels.observations.compute_observations`) applied to the
reference state of frame ``t`` of a clip:

* state: ``qpos, qvel`` of frame ``t`` (:meth:`MotionLibrary.qpos_qvel`);
* last action: the action that would have commanded frame ``t``, ``(q_ref[t-1] - q_default) /
  action_scale`` (frame 0 of a clip uses ``q_ref[0]``);
* goal g (``kernels.commands`` layout), as the RL goals would be set: root linear velocity
  (mean over frames ``t+1 .. t+k``, world) in the heading frame of frame ``t``, yaw rate (mean world-z
  angular velocity over the same frames) and the hand positions relative to the pelvis in its
  heading frame at frame ``t+k`` (``k = goal_lookahead``, clamped to the clip's last frame);
* end effectors for the critic block: ``MotionLibrary.end_effectors_heading()`` of frame ``t``.

The reference is frame ``t+1``: ``q_ref`` (19 joint angles) and ``e_ref``, the hand and foot positions
relative to the pelvis in its heading frame. The actor's action ``a`` commands the PD target
``q* = q_default + action_scale * a`` (DESIGN.md, Action), and the loss is eq. 1::

    L = w_q |q* - q_ref|^2 + w_e sum_e |FK(r_fk, q*)_e - e_ref_e|^2 + w_r |r - r_ref|^2

``FK`` is the Warp kernel behind :class:`~warploco.imitation.fk_torch.TorchFk` with the root at the
origin and oriented by ``r_fk``, the root's tilt (its orientation with the heading removed), so the
key points land in the pelvis heading frame. For reference pairs ``r_fk`` is the reference root of
frame ``t+1`` and the ``w_r`` term is zero. For closed-loop pairs (:mod:`warploco.imitation.dagger`)
``r_fk`` is the *simulated* root tilt, so the ``w_e`` term asks the legs to put the feet where the
reference has them relative to a tilted pelvis (the corrective signal), and ``|r - r_ref|^2`` is the
squared angle between simulated and reference root tilts. The simulator is not differentiated, so
that term has no gradient with respect to the actor: it is reported, not optimised.

The actor is rsl-rl's ``MLPModel`` built from :class:`warploco.rl.config.PolicyCfg` exactly as
``OnPolicyRunner`` builds ``runner.alg.actor`` (same layers, activation, ``EmpiricalNormalization``,
Gaussian std parameter), so its state dict loads there (:mod:`warploco.rl.init`). The normaliser's
statistics are set once from the training observations (std floored at ``normalizer_min_std`` so that
dimensions constant in the demonstrations are not amplified ~100x in RL), then never updated.
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch
from tensordict import TensorDict

from warploco import robot
from warploco import rotations as rot
from warploco.config import EnvCfg, ObservationCfg
from warploco.imitation.fk_torch import torch_device
from warploco.imitation.motion_lib import MotionLibrary, heading
from warploco.kernels import commands as k_cmd
from warploco.kernels import observations as k_obs
from warploco.rl.config import PolicyCfg, RunnerCfg
from warploco.warp_setup import init_warp

log = logging.getLogger(__name__)

CHECKPOINT_FORMAT = "warploco.pretrained_actor"
"""``format`` tag of an ``actor.pt`` checkpoint."""
CHECKPOINT_VERSION = 1
"""``format_version`` of the checkpoint layout written by :func:`save_actor`."""
_CKPT_FIELDS = ("actor_state_dict", "obs_normalizer", "policy_cfg", "obs_layout", "num_actions", "joint_names",
                "action_scale", "observation_cfg")  # fmt: skip
LOSS_TERMS = ("q", "e", "r")
"""Names of the eq. 1 terms (joint angles, end effectors, root orientation), in order."""


@dataclass(kw_only=True)
class PretrainCfg:
    """Eq. 1 weights, the data split and the optimiser."""

    w_q: float = 1.0
    """Weight of the joint-angle term |q* - q_ref|^2 [1/rad^2]."""
    w_e: float = 1.0
    """Weight of the end-effector term sum_e |FK(q*)_e - e_ref_e|^2 (hands and feet) [1/m^2]."""
    w_r: float = 1.0
    """Weight of the root-orientation term (closed-loop pairs only; reported, not differentiable)."""
    epochs: int = 60
    """Passes over the reference pairs."""
    batch_size: int = 512
    learning_rate: float = 1.0e-3
    goal_lookahead: int = 5
    """Frames ahead (at the library's 50 Hz) from which the goal is taken."""
    holdout_clips: tuple[str, ...] = ()
    """Clips kept out of training (by name); empty: a seeded ``holdout_fraction`` of the clips."""
    holdout_fraction: float = 0.2
    """Fraction of clips held out when ``holdout_clips`` is empty (at least 1 if there are >= 2 clips)."""
    normalizer_min_std: float = 0.05
    """Floor on the observation normaliser's standard deviation (observation units)."""
    seed: int = 0


# --------------------------------------------------------------------------------------------
# The library and the reference pairs


def check_library(lib: MotionLibrary, source: str | os.PathLike, *, policy_dt: float) -> None:
    """Raise ``ValueError`` naming ``source`` and the field unless ``lib`` fits the H1 env: joint
    names and order of :data:`warploco.robot.JOINT_NAMES`, end effectors of
    :data:`~warploco.robot.END_EFFECTOR_SITES` and a frame rate equal to the policy rate."""
    want = robot.JOINT_NAMES
    if len(lib.joint_names) != len(want):
        raise ValueError(f"{source}: field 'joint_names': {len(lib.joint_names)} joints, the robot has {len(want)}")
    if tuple(lib.joint_names) != want:
        k = next(i for i, (a, b) in enumerate(zip(lib.joint_names, want, strict=True)) if a != b)
        raise ValueError(
            f"{source}: field 'joint_names': joint order differs from the robot's at column {k} "
            f"({lib.joint_names[k]!r}, expected {want[k]!r})"
        )
    if tuple(lib.body_names) != robot.END_EFFECTOR_SITES:
        raise ValueError(f"{source}: field 'body_names': {lib.body_names}, expected {robot.END_EFFECTOR_SITES}")
    if abs(lib.fps * policy_dt - 1.0) > 1e-6:
        raise ValueError(f"{source}: field 'fps': {lib.fps} Hz, expected the policy rate {1.0 / policy_dt:g} Hz")


def load_library(path: str | os.PathLike, *, policy_dt: float | None = None) -> MotionLibrary:
    """:meth:`MotionLibrary.load` (format version, shapes, NaN) plus :func:`check_library`."""
    lib = MotionLibrary.load(path)
    check_library(lib, path, policy_dt=EnvCfg().policy_dt if policy_dt is None else policy_dt)
    return lib


def split_clips(lib: MotionLibrary, cfg: PretrainCfg) -> tuple[list[int], list[int]]:
    """(training clips, held-out clips) as clip indices."""
    if cfg.holdout_clips:
        unknown = sorted(set(cfg.holdout_clips) - set(lib.clip_names))
        if unknown:
            raise ValueError(f"holdout_clips: unknown clips {unknown} (library: {', '.join(lib.clip_names)})")
        held = sorted(lib.clip_names.index(n) for n in cfg.holdout_clips)
    elif lib.num_clips >= 2:
        k = max(1, int(round(cfg.holdout_fraction * lib.num_clips)))
        held = sorted(np.random.default_rng(cfg.seed).permutation(lib.num_clips)[:k].tolist())
    else:
        held = []
    train = [c for c in range(lib.num_clips) if c not in held]
    if not train:
        raise ValueError("holdout_clips: every clip is held out; nothing left to train on")
    return train, held


def tilt_quat(quat: np.ndarray) -> np.ndarray:
    """The orientation with its heading removed: ``yaw(-heading(q)) * q``, (w, x, y, z). (..., 4) -> (..., 4)."""
    yaw = heading(quat)
    z = np.zeros_like(yaw)
    return rot.quat_mul(rot.axis_angle_to_quat(np.stack([z, z, -yaw], -1)), quat)


def clip_of(lib: MotionLibrary, frames: np.ndarray) -> np.ndarray:
    """Clip index of each global frame. (n,) -> (n,) int64."""
    return (np.searchsorted(lib.clip_start, np.asarray(frames), side="right") - 1).astype(np.int64)


def reference_goals(lib: MotionLibrary, frames: np.ndarray, lookahead: int) -> np.ndarray:
    """Goals g of global ``frames`` in the ``kernels.commands`` layout (see the module docstring).

    Shape: (n,) -> (n, 9) float64.
    """
    f = np.asarray(frames, dtype=np.int64)
    last = (lib.clip_start + lib.clip_length - 1)[clip_of(lib, f)]
    k = max(int(lookahead), 1)
    ahead = np.minimum(f[:, None] + np.arange(1, k + 1)[None], last[:, None])  # (n, k)
    v = lib.root_lin_vel[ahead].mean(axis=1)
    yaw_rate = lib.root_ang_vel[ahead, 2].mean(axis=1)
    psi = heading(lib.root_quat[f])
    c, s = np.cos(psi), np.sin(psi)
    hands = lib.hand_targets()[ahead[:, -1]]  # (n, 2, 3)
    out = np.zeros((len(f), k_cmd.COMMAND_DIM))
    out[:, 0] = c * v[:, 0] + s * v[:, 1]
    out[:, 1] = -s * v[:, 0] + c * v[:, 1]
    out[:, 2] = yaw_rate
    out[:, k_cmd.COMMAND_SLICES["left_hand"].start : k_cmd.COMMAND_SLICES["right_hand"].stop] = hands.reshape(-1, 6)
    return out


def reference_last_action(lib: MotionLibrary, frames: np.ndarray, action_scale: float) -> np.ndarray:
    """``(q_ref[t-1] - q_default) / action_scale`` (frame 0 of a clip: ``q_ref[t]``). (n,) -> (n, 19)."""
    f = np.asarray(frames, dtype=np.int64)
    prev = np.maximum(f - 1, lib.clip_start[clip_of(lib, f)])
    return (lib.q[prev] - robot.H1.default_joint_pos) / action_scale


def _joint_addresses() -> tuple[np.ndarray, np.ndarray]:
    m = robot.compile_model()
    jids = [m.joint(n).id for n in robot.JOINT_NAMES]
    return np.asarray(m.jnt_qposadr[jids], np.int32), np.asarray(m.jnt_dofadr[jids], np.int32)


def observe(
    qpos: np.ndarray,
    qvel: np.ndarray,
    last_action: np.ndarray,
    command: np.ndarray,
    ee_pos_h: np.ndarray,
    obs_cfg: ObservationCfg,
    *,
    device: str = "cpu",
) -> np.ndarray:
    """Policy observations of arbitrary states, by the env's observation kernel.

    Args:
        qpos: (n, 26); qvel: (n, 25) (MuJoCo layout, root angular velocity in the body frame).
        last_action: (n, 19); command: (n, 9); ee_pos_h: (n, 4, 3) [m] pelvis-relative, heading frame.

    Returns:
        Shape: (n, POLICY_OBS_DIM) float32.
    """
    wp = init_warp()
    n = len(qpos)
    qadr, dadr = _joint_addresses()
    with wp.ScopedDevice(device):
        f32 = lambda x, dt=wp.float32: wp.array(np.ascontiguousarray(x, np.float32), dtype=dt)  # noqa: E731
        policy = wp.zeros((n, k_obs.POLICY_OBS_DIM), dtype=wp.float32)
        critic = wp.zeros((n, k_obs.CRITIC_OBS_DIM), dtype=wp.float32)
        k_obs.compute_observations(
            k_obs.obs_params(obs_cfg), f32(qpos), f32(qvel), wp.array(qadr, dtype=wp.int32),
            wp.array(dadr, dtype=wp.int32), f32(robot.H1.default_joint_pos), f32(last_action), f32(command),
            f32(ee_pos_h, wp.vec3), policy, critic,
        )  # fmt: skip
        return policy.numpy()


@dataclass(kw_only=True)
class Samples:
    """(observation, reference) pairs, all on one torch device. N pairs."""

    obs: torch.Tensor
    """Policy observation. Shape: (N, 72) float32."""
    q_ref: torch.Tensor
    """Reference joint angles of the target frame [rad]. Shape: (N, 19)."""
    ee_ref: torch.Tensor
    """Reference hands and feet of the target frame, pelvis-relative, heading frame [m]. Shape: (N, 4, 3)."""
    fk_quat: torch.Tensor
    """Root tilt (w, x, y, z) the FK of q* is evaluated with. Shape: (N, 4)."""
    tilt_err_sq: torch.Tensor
    """Squared root-tilt error, simulated vs reference [rad^2] (0 for reference states). Shape: (N,)."""
    clip: torch.Tensor
    """Clip index of the pair. Shape: (N,) int64."""

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def subset(self, idx: torch.Tensor) -> Samples:
        return Samples(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)})

    def cat(self, other: Samples) -> Samples:
        return Samples(
            **{f.name: torch.cat([getattr(self, f.name), getattr(other, f.name)]) for f in dataclasses.fields(self)}
        )

    @classmethod
    def from_numpy(cls, device: torch.device, **arrays: np.ndarray) -> Samples:
        out = {}
        for k, v in arrays.items():
            dtype = torch.int64 if k == "clip" else torch.float32
            out[k] = torch.as_tensor(np.asarray(v), dtype=dtype, device=device)
        return cls(**out)


def reference_samples(
    lib: MotionLibrary,
    clips: list[int],
    *,
    env_cfg: EnvCfg,
    goal_lookahead: int,
    device: str = "cpu",
) -> Samples:
    """Every (frame t, frame t+1) pair inside ``clips`` (see the module docstring)."""
    frames = np.concatenate([np.arange(lib.clip_start[c], lib.clip_start[c] + lib.clip_length[c] - 1) for c in clips])
    qpos, qvel = lib.qpos_qvel(frames)
    ee_h = lib.end_effectors_heading()
    obs = observe(
        qpos,
        qvel,
        reference_last_action(lib, frames, env_cfg.control.action_scale),
        reference_goals(lib, frames, goal_lookahead),
        ee_h[frames],
        env_cfg.observations,
        device=device,
    )
    return Samples.from_numpy(
        torch_device(device),
        obs=obs,
        q_ref=lib.q[frames + 1],
        ee_ref=ee_h[frames + 1],
        fk_quat=tilt_quat(lib.root_quat[frames + 1]),
        tilt_err_sq=np.zeros(len(frames)),
        clip=clip_of(lib, frames),
    )


# --------------------------------------------------------------------------------------------
# The actor and the loss


def build_actor(policy_cfg: PolicyCfg | None = None, *, device: str | torch.device = "cpu"):
    """rsl-rl ``MLPModel`` exactly as ``OnPolicyRunner`` builds ``runner.alg.actor`` from
    ``to_rsl_rl(RunnerCfg(policy=policy_cfg))`` for the env's 72-entry policy observation and 19 actions."""
    from warploco.rl.checkpoint import make_actor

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


@functools.lru_cache(maxsize=8)
def _default_joint_pos(device: torch.device) -> torch.Tensor:
    """``robot.H1.default_joint_pos`` as a float32 tensor on ``device``, built once per device (not per batch)."""
    return torch.as_tensor(robot.H1.default_joint_pos, dtype=torch.float32, device=device)


def imitation_loss(actor, batch: Samples, fk, cfg: PretrainCfg, action_scale: float) -> tuple[torch.Tensor, dict]:
    """Eq. 1 on a batch: ``(total, {"q": ..., "e": ..., "r": ...})``, batch means (total differentiable)."""
    q_default = _default_joint_pos(batch.obs.device)
    q_star = q_default + action_scale * act(actor, batch.obs)
    l_q = (q_star - batch.q_ref).square().sum(dim=1).mean()
    zero = torch.zeros(len(batch), 3, device=q_star.device)
    e = fk(zero, batch.fk_quat, q_star)
    l_e = (e - batch.ee_ref).square().sum(dim=(1, 2)).mean()
    l_r = batch.tilt_err_sq.mean()
    total = cfg.w_q * l_q + cfg.w_e * l_e + cfg.w_r * l_r
    return total, {"q": l_q, "e": l_e, "r": l_r}


@torch.no_grad()
def evaluate(actor, samples: Samples, fk, cfg: PretrainCfg, action_scale: float, batch: int = 8192) -> dict:
    """Mean eq. 1 terms and total over ``samples`` (floats; empty dict for no samples)."""
    if len(samples) == 0:
        return {}
    sums = dict.fromkeys(("total", *LOSS_TERMS), 0.0)
    for s in range(0, len(samples), batch):
        idx = torch.arange(s, min(s + batch, len(samples)), device=samples.obs.device)
        total, terms = imitation_loss(actor, samples.subset(idx), fk, cfg, action_scale)
        w = len(idx) / len(samples)
        sums["total"] += float(total) * w
        for k in LOSS_TERMS:
            sums[k] += float(terms[k]) * w
    return sums


@dataclass
class TrainLog:
    """Per-epoch losses (epoch 0: before training) and throughput."""

    history: list[dict] = field(default_factory=list)
    samples_per_s: float = 0.0
    """Training pairs per second (forward + FK + backward + optimiser step), wall clock."""


def train(
    actor,
    train_set: Samples,
    heldout: Samples,
    fk,
    cfg: PretrainCfg,
    *,
    action_scale: float,
    epochs: int,
    stage: str = "reference",
    log_out: TrainLog | None = None,
    progress: bool = True,
) -> TrainLog:
    """Adam on eq. 1 over ``train_set`` for ``epochs``; logs train and held-out terms every epoch."""
    from tqdm import tqdm

    out = log_out or TrainLog()
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed + len(out.history))
    opt = torch.optim.Adam([p for p in actor.parameters() if p.requires_grad], lr=cfg.learning_rate)
    actor.eval()  # no dropout / batch norm in the MLP; keeps the normaliser's statistics fixed

    def record(epoch: int) -> None:
        row = {"stage": stage, "epoch": epoch, "train": evaluate(actor, train_set, fk, cfg, action_scale)}
        row["heldout"] = evaluate(actor, heldout, fk, cfg, action_scale)
        out.history.append(row)
        h = row["heldout"].get("total", float("nan"))
        t = row["train"]
        log.info(
            "%s epoch %3d  train %.5f (q %.5f e %.5f r %.5f)  held-out %.5f",
            stage, epoch, t["total"], t["q"], t["e"], t["r"], h,
        )  # fmt: skip

    record(0)
    n = len(train_set)
    seen, wall = 0, 0.0
    bar = tqdm(range(1, epochs + 1), desc=f"pretrain ({stage})", disable=not progress, leave=False)
    for epoch in bar:
        perm = torch.randperm(n, generator=gen).to(train_set.obs.device)
        t0 = time.perf_counter()
        for s in range(0, n, cfg.batch_size):
            batch = train_set.subset(perm[s : s + cfg.batch_size])
            loss, _ = imitation_loss(actor, batch, fk, cfg, action_scale)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        if train_set.obs.is_cuda:
            torch.cuda.synchronize(train_set.obs.device)
        wall += time.perf_counter() - t0
        seen += n
        record(epoch)
        bar.set_postfix(train=f"{out.history[-1]['train']['total']:.4f}")
    out.samples_per_s = seen / wall if wall > 0 else 0.0
    return out


# --------------------------------------------------------------------------------------------
# Checkpoint


def save_actor(path: str | os.PathLike, actor, *, policy_cfg: PolicyCfg, env_cfg: EnvCfg, meta: dict) -> Path:
    """Write ``actor.pt`` atomically: format tag and version, the actor state dict, the observation
    normaliser statistics, the policy config, the observation layout, joint names, action scale and
    default pose, the observation config, and ``meta`` (training config, losses, clips)."""
    from warploco.config import to_dict
    from warploco.rl.checkpoint import atomic_torch_save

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
    return atomic_torch_save(ckpt, path)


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
    missing = [k for k in _CKPT_FIELDS if k not in ckpt]
    if missing:
        raise ValueError(f"{path}: field '{missing[0]}': missing")
    return ckpt


def actor_from_checkpoint(ckpt: dict, *, device: str | torch.device = "cpu"):
    """The pretraining network of a checkpoint (:func:`load_actor_checkpoint`), weights loaded."""
    actor = build_actor(PolicyCfg(**{k: tuple(v) if isinstance(v, list) else v for k, v in ckpt["policy_cfg"].items()}))
    actor.load_state_dict(ckpt["actor_state_dict"])
    return actor.to(device).eval()
