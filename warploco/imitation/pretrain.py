"""Demonstration pretraining (eq. 1 through the dynamics): an actor that maps the env's observation of a
state to the PD target whose policy step brings the robot to the reference's next state.

Pairs (observation, reference) come from the motion library. The observation is the env's own
observation kernel (:func:`warploco.kernels.observations.compute_observations`) applied to a state at
frame ``t`` of a clip: the reference state (reference pairs) or a state the actor visited at that
reference time (DAgger pairs, :mod:`warploco.imitation.dagger`):

* state: ``qpos, qvel`` (:meth:`MotionLibrary.qpos_qvel` for reference states);
* last action: the action that commanded this state. For reference pairs, the dynamics label of frame
  ``t - 1`` (the action that would have produced frame ``t``; frame 0 of a clip: its own label);
* goal g (``kernels.commands`` layout), as the RL goals would be set: root linear velocity (mean over
  frames ``t+1 .. t+k``, world) in the heading frame of frame ``t``, yaw rate (mean world-z angular
  velocity over the same frames) and the hand positions relative to the pelvis in its heading frame at
  frame ``t+k`` (``k = goal_lookahead``, clamped to the clip's last frame).

The reference is frame ``t+1``: ``q_ref`` (19 joint angles), ``e_ref`` (hands and feet relative to the
pelvis in its heading frame) and ``r_ref`` (root orientation). The action ``a`` commands the PD target
``q* = q_default + action_scale * a`` (DESIGN.md, Action); the loss is eq. 1 on the **state the policy
step reaches** (PD torques clipped to the motor limits, 4 physics steps of 5 ms, ground contact)::

    L = w_q |q_next - q_ref|^2 + w_e sum_e |FK(tilt(r_next), q_next)_e - e_ref_e|^2 + w_r d(r_next, r_ref)^2

with the step differentiated by :mod:`warploco.imitation.diffsim` (C MuJoCo on the env's model,
linearised around the dynamics label with its finite-difference Jacobian: exact in value and slope
there). ``d^2`` is the squared chordal tilt angle (heading removed), so the root term has a gradient
through the contacts. Each pair carries its expansion (label target, MuJoCo's next state there, the
22 x 19 Jacobian), so a training step is torch only (actor, a batched matrix-vector product, the FK
kernel), on any device and in a CUDA graph.

Training (:func:`fit`): the actor starts as the parameter-free ``extrapolate`` predictor, exactly
(:func:`init_extrapolate`: weights of the same rsl-rl ``MLPModel``, no extra layer, so ``warploco train --init``
loads it), and Adam (1e-4, cosine) on eq. 1 learns the correction on top of it; then, twice, the step is expanded
again around the actor's own targets (:func:`relinearise`) and training goes on, so the linearised loss is the
exact one where the actor is. What this buys on held-out clips, and what did not help (a random start, 1e-3,
perturbed-state copies whose corrective labels the observation cannot explain, a larger normaliser floor, smaller
batches, anchor decay): ``experiments/issue17_heldout.py`` and ``experiments/results/issue17_heldout_cpu.json``.

Evaluation (:func:`loss_table`) runs the real MuJoCo step (not the linearisation) for every predictor:
the actor and the parameter-free rows ``zero_action`` (q* = q_default), ``copy`` (q* = q_t),
``extrapolate`` (q* = q_t + dt qd_t), ``replay`` (q* = q_ref), and the ``expert`` label itself (the floor).
"""

from __future__ import annotations

import dataclasses
import functools
import logging
import os
import time
from dataclasses import dataclass, field

import numpy as np
import torch

from warploco import robot
from warploco import rotations as rot
from warploco.actor import (  # noqa: F401  (re-exported: the actor's definition and file format)
    CHECKPOINT_FORMAT,
    CHECKPOINT_VERSION,
    act,
    actor_from_checkpoint,
    build_actor,
    load_actor_checkpoint,
    save_actor,
    set_normalizer,
)
from warploco.config import EnvCfg, ObservationCfg
from warploco.imitation import diffsim as DS
from warploco.imitation.fk_torch import torch_device
from warploco.imitation.motion_lib import MotionLibrary, heading
from warploco.kernels import commands as k_cmd
from warploco.kernels import observations as k_obs
from warploco.warp_setup import init_warp

log = logging.getLogger(__name__)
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
    """Weight of the root-orientation term d(r_next, r_ref)^2 (squared chordal tilt angle) [1/rad^2]."""
    epochs: int = 60
    """Passes over the reference pairs."""
    batch_size: int = 512
    learning_rate: float = 1.0e-4
    """Peak Adam learning rate. The actor starts as the extrapolate predictor (``init``): a larger rate
    (1e-3) wrecks that start in the first steps and ends worse on held-out clips (experiments/issue17_heldout.py)."""
    goal_lookahead: int = 5
    """Frames ahead (at the library's 50 Hz) from which the goal is taken."""
    holdout_clips: tuple[str, ...] = ()
    """Clips kept out of training (by name); empty: a seeded ``holdout_fraction`` of the clips."""
    holdout_fraction: float = 0.2
    """Fraction of clips held out when ``holdout_clips`` is empty (at least 1 if there are >= 2 clips)."""
    max_pairs_per_clip: int | None = None
    """Use only the first this many (frame t, t + 1) pairs of every clip (None: all). For smoke runs: the
    dynamics labels (C MuJoCo rollouts per pair) are most of pretraining's time on a CPU."""
    normalizer_min_std: float = 0.05
    """Floor on the observation normaliser's standard deviation (observation units)."""
    expert_iterations: int = 1
    """Levenberg-Marquardt iterations of the dynamics labels (:func:`warploco.imitation.diffsim.expert_targets`)."""
    noise_copies: int = 0
    """Perturbed copies of every training reference state (joint angles + N(0, noise_q), joint velocities +
    N(0, noise_qd)), each labelled by the corrective expert from the perturbed state: the actor has to read
    the state it is in (not the clip it is on) and learns to correct a drift before closed loop shows one.
    Default 0: the observation holds no reference pose, so the drift a copy's label corrects is invisible to
    the actor; on the 18-clip library 4 copies at 0.01 rad / 0.2 rad/s raised the held-out eq. 1 loss 2-3x
    (0.00127 and 0.00196 against 0.00069 and 0.00068 in two runs; experiments/results/issue17_heldout_cpu.json)."""
    noise_q: float = 0.05
    """[rad]"""
    noise_qd: float = 0.5
    """[rad/s]"""
    init: str = "extrapolate"
    """Starting point of the actor: ``"random"`` (rsl-rl's initialisation) or ``"extrapolate"``: the MLP's
    weights are set (:func:`init_extrapolate`) so that it is exactly the parameter-free predictor
    ``q* = q_t + dt qd_t`` on any state, and eq. 1 training only has to learn the correction."""
    lr_schedule: str = "cosine"
    """``"cosine"`` (``learning_rate`` down to ``min_learning_rate`` over each training stage) or ``"constant"``."""
    min_learning_rate: float = 1.0e-5
    relinearise_rounds: int = 2
    """After the first ``epochs``: this many times, expand the step again around the actor's own PD targets
    (:func:`relinearise`, MuJoCo's next state and Jacobian there) and train ``relinearise_epochs`` more, so that
    the linearised eq. 1 is exact where the actor is, not only at the dynamics label (Gauss-Newton on the
    exact loss)."""
    relinearise_epochs: int | None = None
    """Epochs after each relinearisation (None: a third of the stage's epochs, at least 1; 20 for ``epochs``)."""
    anchor_decay: float = 0.0
    """Decoupled weight decay towards the actor's weights at the start of each training stage (L2-SP): after
    each Adam step every parameter moves ``lr * anchor_decay`` of the way back, so the correction learned on
    top of the ``init`` predictor stays small where the training clips say little (0: off). Off by default:
    30 moved the 18-clip held-out loss by +1 % and -3 % in two runs, within their spread (issue17_heldout_cpu.json)."""
    log_every: int = 1
    """Evaluate and log the train / held-out losses every this many epochs (and after the last)."""
    seed: int = 0

    @property
    def weights(self) -> DS.Weights:
        return DS.Weights(w_q=self.w_q, w_e=self.w_e, w_r=self.w_r)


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
    """(observation, reference, step expansion) pairs, all on one torch device. N pairs."""

    obs: torch.Tensor
    """Policy observation. Shape: (N, 72) float32."""
    qpos: torch.Tensor
    """State the observation was made in (MuJoCo layout). Shape: (N, 26)."""
    qvel: torch.Tensor
    """Shape: (N, 25)."""
    q_ref: torch.Tensor
    """Reference joint angles of the target frame [rad]. Shape: (N, 19)."""
    ee_ref: torch.Tensor
    """Reference hands and feet of the target frame, pelvis-relative, heading frame [m]. Shape: (N, 4, 3)."""
    root_ref: torch.Tensor
    """Reference root orientation of the target frame (w, x, y, z). Shape: (N, 4)."""
    target0: torch.Tensor
    """PD target the step is expanded around [rad]: the dynamics label (:func:`label_states`), or the actor's
    target after :func:`relinearise`. Shape: (N, 19)."""
    q_bar: torch.Tensor
    """MuJoCo's next joint angles at ``target0``. Shape: (N, 19)."""
    root_bar: torch.Tensor
    """MuJoCo's next root orientation at ``target0``. Shape: (N, 4)."""
    jac: torch.Tensor
    """d(q_next, root rotation) / d q* at ``target0``. Shape: (N, 22, 19)."""
    clip: torch.Tensor
    """Clip index of the pair. Shape: (N,) int64."""
    frame: torch.Tensor
    """Global library frame ``t`` of the pair. Shape: (N,) int64."""

    def __len__(self) -> int:
        return int(self.obs.shape[0])

    def subset(self, idx: torch.Tensor) -> Samples:
        return Samples(**{f.name: getattr(self, f.name)[idx] for f in dataclasses.fields(self)})

    def cat(self, other: Samples) -> Samples:
        return Samples(
            **{f.name: torch.cat([getattr(self, f.name), getattr(other, f.name)]) for f in dataclasses.fields(self)}
        )

    def step(self) -> DS.StepTensors:
        return DS.StepTensors(target0=self.target0, q_bar=self.q_bar, root_bar=self.root_bar, jac=self.jac)

    @classmethod
    def from_numpy(cls, device: torch.device, **arrays: np.ndarray) -> Samples:
        out = {}
        for k, v in arrays.items():
            dtype = torch.int64 if k in ("clip", "frame") else torch.float32
            out[k] = torch.as_tensor(np.asarray(v), dtype=dtype, device=device)
        return cls(**out)

    @classmethod
    def empty(cls, device: torch.device) -> Samples:
        z = lambda *s: np.zeros(s)  # noqa: E731
        na = robot.NUM_JOINTS
        return cls.from_numpy(device, obs=z(0, k_obs.POLICY_OBS_DIM), qpos=z(0, na + 7), qvel=z(0, na + 6),
                              q_ref=z(0, na), ee_ref=z(0, 4, 3), root_ref=z(0, 4), target0=z(0, na), q_bar=z(0, na),
                              root_bar=z(0, 4), jac=z(0, DS.JAC_ROWS, na), clip=z(0), frame=z(0))  # fmt: skip


@dataclass
class Labeller:
    """The dynamics (C MuJoCo) and the CPU FK the labels are computed with."""

    dyn: DS.PdDynamics
    fk: object

    @classmethod
    def make(cls, env_cfg: EnvCfg) -> Labeller:
        from warploco.imitation.fk_torch import TorchFk

        return cls(dyn=DS.PdDynamics(env_cfg), fk=TorchFk(device="cpu"))


def label_states(
    lib: MotionLibrary, lab: Labeller, frames: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, cfg: PretrainCfg
) -> DS.ExpertResult:
    """Dynamics labels of states ``(qpos, qvel)`` observed at global ``frames``: the PD target that
    brings MuJoCo's next state closest (eq. 1) to reference frame ``t + 1`` (the corrective expert for a
    visited state). ``NonFiniteStep`` names the clip and frame of an unstable one."""
    f = np.asarray(frames, dtype=np.int64)
    nxt = f + 1
    last = (lib.clip_start + lib.clip_length - 1)[clip_of(lib, f)]
    if np.any(nxt > last):
        raise ValueError("label_states: a frame has no next frame in its clip")
    _, qvel_next = lib.qpos_qvel(nxt)
    where = dict(clip=clip_of(lib, f), frame=f - lib.clip_start[clip_of(lib, f)], clip_names=lib.clip_names)
    for name, x in (("qpos", qpos), ("qvel", qvel)):
        DS.check_finite(f"state {name}", x, **where)
    return DS.expert_targets(
        lab.dyn, qpos, qvel, lib.q[nxt], lib.end_effectors_heading()[nxt], lib.root_quat[nxt], qvel_next, lab.fk,
        weights=cfg.weights, iterations=cfg.expert_iterations, **where,
    )  # fmt: skip


def make_samples(
    lib: MotionLibrary, frames: np.ndarray, qpos: np.ndarray, qvel: np.ndarray, obs: np.ndarray | torch.Tensor,
    labels: DS.ExpertResult, device: str,
) -> Samples:  # fmt: skip
    f = np.asarray(frames, dtype=np.int64)
    lin = labels.lin
    obs = obs.detach().cpu().numpy() if isinstance(obs, torch.Tensor) else obs
    return Samples.from_numpy(
        torch_device(device), obs=obs, qpos=qpos, qvel=qvel, q_ref=lib.q[f + 1],
        ee_ref=lib.end_effectors_heading()[f + 1],
        root_ref=lib.root_quat[f + 1], target0=lin.target, q_bar=lin.q_next, root_bar=lin.root_next, jac=lin.jac,
        clip=clip_of(lib, f), frame=f,
    )  # fmt: skip


def reference_samples(
    lib: MotionLibrary,
    clips: list[int],
    *,
    env_cfg: EnvCfg,
    cfg: PretrainCfg,
    labeller: Labeller,
    device: str = "cpu",
    noise_copies: int = 0,
) -> tuple[Samples, DS.ExpertResult | None]:
    """Every (frame t, frame t+1) pair inside ``clips``, labelled through the dynamics (see the module
    docstring), plus ``noise_copies`` perturbed copies of each state (:attr:`PretrainCfg.noise_copies`);
    returns the samples and the labels of the unperturbed pairs (with the inverse-dynamics root residual)."""
    if not clips:
        return Samples.empty(torch_device(device)), None
    cap = cfg.max_pairs_per_clip
    if cap is not None and (isinstance(cap, bool) or not isinstance(cap, int) or cap < 1):
        raise ValueError(f"max_pairs_per_clip must be None or an integer >= 1, got {cap!r}")
    pairs = [lib.clip_length[c] - 1 if cap is None else min(cap, lib.clip_length[c] - 1) for c in clips]
    frames = np.concatenate(
        [np.arange(lib.clip_start[c], lib.clip_start[c] + n) for c, n in zip(clips, pairs, strict=True)]
    )
    qpos, qvel = lib.qpos_qvel(frames)
    labels = label_states(lib, labeller, frames, qpos, qvel, cfg)
    # Last action: the label of frame t - 1 (the action that produced frame t); a clip's first frame: its own.
    scale = env_cfg.control.action_scale
    first = frames == lib.clip_start[clip_of(lib, frames)]
    prev = np.where(first, np.arange(len(frames)), np.arange(len(frames)) - 1)
    last_action = (labels.lin.target[prev] - robot.H1.default_joint_pos) / scale
    ee_h = lib.end_effectors_heading()
    goals = reference_goals(lib, frames, cfg.goal_lookahead)
    obs = observe(qpos, qvel, last_action, goals, ee_h[frames], env_cfg.observations, device=device)
    out = make_samples(lib, frames, qpos, qvel, obs, labels, device)
    rng = np.random.default_rng(cfg.seed + 1)
    lo, hi = robot.H1.joint_array("range").T
    for _ in range(noise_copies):
        qp, qv = qpos.copy(), qvel.copy()
        qp[:, 7:] = np.clip(qp[:, 7:] + rng.normal(0.0, cfg.noise_q, qp[:, 7:].shape), lo, hi)
        qv[:, 6:] += rng.normal(0.0, cfg.noise_qd, qv[:, 6:].shape)
        lab = label_states(lib, labeller, frames, qp, qv, cfg)
        ee = _ee_heading(labeller, qp)
        o = observe(qp, qv, last_action, goals, ee, env_cfg.observations, device=device)
        out = out.cat(make_samples(lib, frames, qp, qv, o, lab, device))
    return out, labels


def _ee_heading(lab: Labeller, qpos: np.ndarray) -> np.ndarray:
    """Hands and feet relative to the pelvis in its heading frame (FK with the tilt). (n, 26) -> (n, 4, 3)."""
    q = torch.as_tensor(qpos, dtype=torch.float32)
    tq = DS.tilt(q[:, 3:7] / q[:, 3:7].norm(dim=1, keepdim=True))
    with torch.no_grad():
        return lab.fk(torch.zeros(len(q), 3), tq / tq.norm(dim=1, keepdim=True), q[:, 7:]).numpy()


# --------------------------------------------------------------------------------------------
# The loss


@functools.lru_cache(maxsize=8)
def _default_joint_pos(device: torch.device) -> torch.Tensor:
    """``robot.H1.default_joint_pos`` as a float32 tensor on ``device``, built once per device (not per batch)."""
    return torch.as_tensor(robot.H1.default_joint_pos, dtype=torch.float32, device=device)


def action_to_target(action: torch.Tensor, action_scale: float) -> torch.Tensor:
    return _default_joint_pos(action.device) + action_scale * action


def imitation_loss(actor, batch: Samples, fk, cfg: PretrainCfg, action_scale: float) -> tuple[torch.Tensor, dict]:
    """Eq. 1 on the next state through the linearised step: ``(total, {"q", "e", "r"})``, batch means."""
    target = action_to_target(act(actor, batch.obs), action_scale)
    q_next, root_next = DS.linear_next_state(target, batch.step())
    terms = DS.next_state_terms(q_next, root_next, batch.q_ref, batch.ee_ref, batch.root_ref, fk)
    terms = {k: v.mean() for k, v in terms.items()}
    total = cfg.w_q * terms["q"] + cfg.w_e * terms["e"] + cfg.w_r * terms["r"]
    capturing = total.is_cuda and torch.cuda.is_current_stream_capturing()  # no host sync inside a CUDA graph
    if not capturing and not bool(torch.isfinite(total)):
        bad = [k for k, v in terms.items() if not bool(torch.isfinite(v))]
        raise DS.NonFiniteStep(f"imitation_loss: non-finite eq. 1 terms {bad} (frames {batch.frame[:4].tolist()} ...)")
    return total, terms


@torch.no_grad()
def evaluate(actor, samples: Samples, fk, cfg: PretrainCfg, action_scale: float, batch: int = 8192) -> dict:
    """Mean eq. 1 terms and total over ``samples`` through the linearised step (floats; {} for no samples)."""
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


BASELINES = ("zero_action", "copy", "extrapolate", "replay")
"""Parameter-free PD-target predictors of the loss table (see the module docstring)."""


def baseline_targets(name: str, samples: Samples, policy_dt: float) -> np.ndarray:
    """PD targets [rad] of a parameter-free predictor for ``samples``. (N, 19)."""
    qpos, qvel = samples.qpos.cpu().double().numpy(), samples.qvel.cpu().double().numpy()
    if name == "zero_action":
        return np.tile(robot.H1.default_joint_pos, (len(samples), 1))
    if name == "copy":
        return qpos[:, 7:]
    if name == "extrapolate":
        return qpos[:, 7:] + policy_dt * qvel[:, 6:]
    if name == "replay":
        return samples.q_ref.cpu().double().numpy()
    raise ValueError(f"unknown baseline {name!r} (known: {BASELINES})")


@torch.no_grad()
def exact_loss(samples: Samples, targets: np.ndarray, lab: Labeller, cfg: PretrainCfg) -> dict:
    """Mean eq. 1 terms of the **real** MuJoCo next state under PD targets ``targets`` (not linearised)."""
    if len(samples) == 0:
        return {}
    c = lambda x: x.cpu().double().numpy()  # noqa: E731
    terms = DS.exact_terms(lab.dyn, c(samples.qpos), c(samples.qvel), targets, c(samples.q_ref), c(samples.ee_ref),
                           c(samples.root_ref), lab.fk, clip=c(samples.clip), frame=c(samples.frame))  # fmt: skip
    out = {k: float(v.mean()) for k, v in terms.items()}
    out["total"] = cfg.w_q * out["q"] + cfg.w_e * out["e"] + cfg.w_r * out["r"]
    return out


@torch.no_grad()
def actor_targets(actor, samples: Samples, action_scale: float) -> np.ndarray:
    return action_to_target(act(actor, samples.obs), action_scale).cpu().double().numpy()


def loss_table(
    actors: dict, splits: dict[str, Samples], lab: Labeller, cfg: PretrainCfg, env_cfg: EnvCfg
) -> list[dict]:
    """Rows (parameter-free baselines, the dynamics label, then ``actors``) x splits of the exact eq. 1."""
    rows = []
    preds = {b: (lambda s, b=b: baseline_targets(b, s, env_cfg.policy_dt)) for b in BASELINES}
    preds["expert"] = lambda s: s.target0.cpu().double().numpy()
    for name, actor in actors.items():
        preds[name] = lambda s, a=actor: actor_targets(a, s, env_cfg.control.action_scale)
    for name, fn in preds.items():
        row = {"predictor": name}
        for split, s in splits.items():
            row[split] = exact_loss(s, fn(s), lab, cfg) if len(s) else {}
        rows.append(row)
    return rows


def format_loss_table(rows: list[dict]) -> str:
    splits = [k for k in rows[0] if k != "predictor"] if rows else []
    head = f"{'eq. 1 on the next state':<24}" + "".join(
        f"{s + ' ' + t:>16}" for s in splits for t in ("total", "q", "e", "r")
    )
    lines = [head, "-" * len(head)]
    for r in rows:
        vals = "".join(f"{r[s].get(t, float('nan')):>16.6f}" for s in splits for t in ("total", "q", "e", "r"))
        lines.append(f"{r['predictor']:<24}" + vals)
    lines.append("(MuJoCo policy step from each pair's state; expert = the dynamics label, a floor, not a policy)")
    return "\n".join(lines)


@dataclass
class TrainLog:
    """Per-epoch losses (epoch 0: before training) and throughput."""

    history: list[dict] = field(default_factory=list)
    samples_per_s: float = 0.0
    """Training pairs per second (forward + linearised step + FK + backward + optimiser step), wall clock."""


def _cosine_lr(cfg: PretrainCfg, step: int, total: int) -> float:
    if cfg.lr_schedule == "constant" or total <= 1:
        return cfg.learning_rate
    if cfg.lr_schedule != "cosine":
        raise ValueError(f"lr_schedule: expected 'cosine' or 'constant', got {cfg.lr_schedule!r}")
    c = 0.5 * (1.0 + np.cos(np.pi * min(step, total) / total))
    return cfg.min_learning_rate + (cfg.learning_rate - cfg.min_learning_rate) * c


INITS = ("random", "extrapolate")
"""Starting points of the actor (:attr:`PretrainCfg.init`)."""


def initialise(actor, cfg: PretrainCfg, env_cfg: EnvCfg) -> None:
    """Apply :attr:`PretrainCfg.init` to an actor whose normaliser is set (:func:`set_normalizer`)."""
    if cfg.init not in INITS:
        raise ValueError(f"init: expected one of {INITS}, got {cfg.init!r}")
    if cfg.init == "extrapolate":
        init_extrapolate(actor, env_cfg.observations, policy_dt=env_cfg.policy_dt,
                         action_scale=env_cfg.control.action_scale)  # fmt: skip


def _linear_activation_above_zero(act_module) -> bool:
    return isinstance(act_module, (torch.nn.ELU, torch.nn.ReLU, torch.nn.LeakyReLU, torch.nn.CELU, torch.nn.SELU))


@torch.no_grad()
def init_extrapolate(
    actor, obs_cfg: ObservationCfg, *, policy_dt: float, action_scale: float, gain: float = 0.1, bias: float = 2.0
) -> None:
    """Set the actor's weights so that it **is** the parameter-free ``extrapolate`` predictor
    (``q* = q_t + dt qd_t``, read from the observation's joint angles and velocities), exactly and for any
    state, with the rest of the network left free to learn a correction.

    The actor keeps rsl-rl's ``MLPModel`` layout (``warploco train --init`` loads it unchanged). The first
    ``19`` units of every hidden layer carry ``gain * a_extrap(obs) + bias``: the first layer computes that
    affine function of the normalised observation; the next hidden layers pass those units on with an identity
    block; ``bias`` keeps them positive, where ELU / ReLU are the identity (for ``|a| < bias / gain``, 20 action
    units = 5 rad at the defaults); the output layer reads them back with ``1 / gain`` and its weights from the
    other units are zero, so the network's output is the predictor at the start and eq. 1 training moves it
    from there. The normaliser must be set first (:func:`set_normalizer`)."""
    layers = [m for m in actor.mlp if isinstance(m, torch.nn.Linear)]
    acts = [m for m in actor.mlp if not isinstance(m, torch.nn.Linear)]
    na = robot.NUM_JOINTS
    if any(l.out_features < na for l in layers[:-1]) or not all(_linear_activation_above_zero(m) for m in acts):
        raise ValueError(
            f"init_extrapolate: needs hidden layers of >= {na} units with ELU/ReLU-like activations, got {actor.mlp}"
        )
    norm = actor.obs_normalizer
    first = layers[0]
    dev, nin = first.weight.device, first.in_features
    # The normaliser is affine: z = (obs - mean) / (std + eps), i.e. obs = z * (std + eps) + mean.
    if hasattr(norm, "_mean"):
        sd = (norm._std + norm.eps).reshape(-1).to(dev)
        mu = norm._mean.reshape(-1).to(dev)
    else:
        sd, mu = torch.ones(nin, device=dev), torch.zeros(nin, device=dev)
    # a = (obs_q / jps + dt obs_qd / jvs) / scale: G (19 x 72) on the raw observation.
    g = torch.zeros(na, nin, device=dev)
    jp, jv = k_obs.POLICY_SLICES["joint_pos"], k_obs.POLICY_SLICES["joint_vel"]
    eye = torch.eye(na, device=dev)
    g[:, jp] = eye / (obs_cfg.joint_pos_scale * action_scale)
    g[:, jv] = eye * policy_dt / (obs_cfg.joint_vel_scale * action_scale)
    first.weight[:na] = gain * g * sd[None]
    first.bias[:na] = gain * (g @ mu) + bias
    for lin in layers[1:-1]:
        lin.weight[:na] = 0.0
        lin.weight[:na, :na] = eye
        lin.bias[:na] = 0.0
        lin.weight[na:, :na] = 0.0  # the other units do not see the carried predictor (it is ~ bias, not data)
    out = layers[-1]
    out.weight.zero_()
    out.weight[:, :na] = eye / gain
    out.bias[:] = -bias / gain


@torch.no_grad()
def relinearise(actor, samples: Samples, lab: Labeller, action_scale: float, chunk: int = 4096) -> Samples:
    """``samples`` with the step expanded around the actor's PD targets instead of their expansion point:
    MuJoCo's next state there and its finite-difference Jacobian (:func:`~warploco.imitation.diffsim.linearise`,
    the real step with contacts and the torque clamp). ``NonFiniteStep`` names the frame of an unstable one."""
    if len(samples) == 0:
        return samples
    c = lambda x: x.cpu().double().numpy()  # noqa: E731
    parts = []
    for s in range(0, len(samples), chunk):
        sub = samples.subset(torch.arange(s, min(s + chunk, len(samples)), device=samples.obs.device))
        lin = DS.linearise(lab.dyn, c(sub.qpos), c(sub.qvel), actor_targets(actor, sub, action_scale),
                           clip=c(sub.clip), frame=c(sub.frame))  # fmt: skip
        parts.append(lin)

    def t(f: str) -> torch.Tensor:
        return torch.as_tensor(np.concatenate([getattr(p, f) for p in parts]), dtype=torch.float32,
                               device=samples.obs.device)  # fmt: skip

    return dataclasses.replace(samples, target0=t("target"), q_bar=t("q_next"), root_bar=t("root_next"), jac=t("jac"))


def fit(
    actor, train_set: Samples, heldout: Samples, fk, cfg: PretrainCfg, lab: Labeller, *, action_scale: float,
    epochs: int, stage: str = "reference", log_out: TrainLog | None = None, progress: bool = True,
) -> tuple[TrainLog, Samples]:  # fmt: skip
    """:func:`train` for ``epochs``, then ``cfg.relinearise_rounds`` times :func:`relinearise` the training
    pairs at the actor and :func:`train` ``cfg.relinearise_epochs`` (default ``epochs // 3``) more. Returns the
    log and the training pairs as last expanded (held-out pairs keep their dynamics-label expansion: they are
    only evaluated)."""
    out = train(actor, train_set, heldout, fk, cfg, action_scale=action_scale, epochs=epochs, stage=stage,
                log_out=log_out, progress=progress)  # fmt: skip
    done = epochs
    more = cfg.relinearise_epochs if cfg.relinearise_epochs is not None else max(1, epochs // 3)
    for r in range(cfg.relinearise_rounds):
        train_set = relinearise(actor, train_set, lab, action_scale)
        train(actor, train_set, heldout, fk, cfg, action_scale=action_scale, epochs=more,
              stage=stage, log_out=out, progress=progress, first_epoch=done, expansion=r + 1)  # fmt: skip
        done += more
    return out, train_set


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
    first_epoch: int = 0,
    expansion: int = 0,
) -> TrainLog:
    """Adam on eq. 1 (through the linearised step) over ``train_set``, learning rate by ``cfg.lr_schedule``
    over the call; logs train and held-out terms (linearised) every ``cfg.log_every`` epochs and after the
    last, numbered from ``first_epoch``, with ``expansion`` (0: at the dynamics labels, k: after the k-th
    :func:`relinearise`); the state before the first epoch is logged only when ``first_epoch == 0``."""
    from tqdm import tqdm

    out = log_out or TrainLog()
    gen = torch.Generator(device="cpu").manual_seed(cfg.seed + len(out.history))
    opt = torch.optim.Adam([p for p in actor.parameters() if p.requires_grad], lr=cfg.learning_rate)
    actor.eval()  # no dropout / batch norm in the MLP; keeps the normaliser's statistics fixed

    def record(epoch: int) -> None:
        row = {"stage": stage, "epoch": first_epoch + epoch, "expansion": expansion,
               "train": evaluate(actor, train_set, fk, cfg, action_scale)}  # fmt: skip
        row["heldout"] = evaluate(actor, heldout, fk, cfg, action_scale)
        out.history.append(row)
        h = row["heldout"].get("total", float("nan"))
        t = row["train"]
        log.info(
            "%s epoch %3d  train %.5f (q %.5f e %.5f r %.5f)  held-out %.5f",
            stage, first_epoch + epoch, t["total"], t["q"], t["e"], t["r"], h,
        )  # fmt: skip

    if first_epoch == 0:
        record(0)
    params = [p for p in actor.parameters() if p.requires_grad]
    anchor = [p.detach().clone() for p in params] if cfg.anchor_decay > 0 else None
    n = len(train_set)
    per_epoch = -(-n // cfg.batch_size)
    total_steps, k = epochs * per_epoch, 0
    seen, wall = 0, 0.0
    bar = tqdm(range(1, epochs + 1), desc=f"pretrain ({stage})", disable=not progress, leave=False)
    for epoch in bar:
        perm = torch.randperm(n, generator=gen).to(train_set.obs.device)
        t0 = time.perf_counter()
        for s in range(0, n, cfg.batch_size):
            batch = train_set.subset(perm[s : s + cfg.batch_size])
            for g in opt.param_groups:
                g["lr"] = _cosine_lr(cfg, k, total_steps)
            k += 1
            loss, _ = imitation_loss(actor, batch, fk, cfg, action_scale)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            if anchor is not None:
                with torch.no_grad():
                    f = min(1.0, opt.param_groups[0]["lr"] * cfg.anchor_decay)
                    torch._foreach_lerp_(params, anchor, f)
        if train_set.obs.is_cuda:
            torch.cuda.synchronize(train_set.obs.device)
        wall += time.perf_counter() - t0
        seen += n
        if epoch % max(1, cfg.log_every) == 0 or epoch == epochs:
            record(epoch)
            bar.set_postfix(train=f"{out.history[-1]['train']['total']:.4f}")
    out.samples_per_s = seen / wall if wall > 0 else 0.0
    return out
