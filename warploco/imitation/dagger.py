"""Closed loop (DAgger with a corrective expert): roll the actor out in the batched env from reference
states, label every visited state with the action that brings the *next* state closest to the
reference's next state (through the dynamics, from the visited state), aggregate, retrain; N rounds.

:class:`ReferenceRollout` owns an :class:`~warploco.envs.h1_goal.H1GoalEnv` whose envs start at
chosen library frames (reference-state initialisation at a *known* frame, so that the reference
at the same time is known) and whose goals follow the reference: before the first step and after
every step, each env's command is set to :func:`~warploco.imitation.pretrain.reference_goals` of
its current frame and the observation is rebuilt by the env's observation kernel (the env's own
goal timers are parked). An env is *alive* until its first termination (a fall), and *in clip*
while its frame is inside its clip; only alive, in-clip steps give pairs.

Corrective labels (:meth:`RolloutResult.samples` + :func:`warploco.imitation.pretrain.label_states`):
the observation the actor acted on at step ``k`` (its state is the simulated one at reference time
``f0 + k``) is paired with the PD target that, applied *from that simulated state*, makes MuJoCo's
policy step land closest (eq. 1) to reference frame ``f0 + k + 1``: a robot that has drifted is asked
to come back, not to replay the reference's next frame.

The env is driven through a few of its buffers (``data.qpos/qvel``, ``command``, ``command_timer``,
``last_action``, ``action``, ``episode_length``) and its observation launcher; nothing in the env is
modified.

:func:`pretrain` is the one pretraining driver (reference pairs, then DAgger rounds); :func:`run`
wraps it with the library file, the actor files and the report (``warploco pretrain``, the demo and
``experiments/gpu_pretrain.py`` call it).
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from warploco import robot
from warploco.config import EnvCfg
from warploco.imitation import diffsim as DS
from warploco.imitation import pretrain as P
from warploco.imitation.motion_lib import MotionLibrary
from warploco.kernels import observations as k_obs
from warploco.rl.config import PolicyCfg

log = logging.getLogger(__name__)

Policy = Callable[[torch.Tensor], torch.Tensor]
"""Raw policy observations (N, 72) -> actions (N, 19)."""


@dataclass(kw_only=True)
class DaggerCfg:
    """DAgger rounds (closed-loop data collection + retraining)."""

    rounds: int = 0
    """Number of rounds (0: reference pairs only)."""
    num_envs: int = 64
    """Parallel envs per round (one rollout each, from a random training-clip frame)."""
    horizon_s: float = 2.0
    """Rollout length [s]."""
    epochs: int = 20
    """Retraining epochs over the aggregated pairs after each round."""
    batch_size: int | None = None
    """Pairs per optimiser step when retraining (None: the reference stage's ``batch_size``)."""
    max_pairs: int = 8192
    """Visited states labelled per round (a seeded subsample when the rollout gives more)."""
    max_joint_err: float | None = 0.05
    """Keep only visited states whose joint angles are within this RMS error [rad] of the reference frame they
    were visited at (None: all): far from the reference the corrective label is a pull towards a pose the
    observation does not show. On the 18-clip library one round (16 envs, 1 s) took the held-out eq. 1 loss
    from 0.00068 to 0.0120 with every state, 0.0010 at 0.1 rad and 0.0009 at 0.05 rad."""
    seed: int = 0


# --------------------------------------------------------------------------------------------
# Tilt error (torch, (w, x, y, z); the quaternion helpers are diffsim's)


def tilt_angle_sq_torch(qa: torch.Tensor, qb: torch.Tensor) -> torch.Tensor:
    """Squared angle [rad^2] between the tilts of two orientations. (..., 4) -> (...)."""
    rel = DS.qmul(DS.qconj(DS.tilt(qa)), DS.tilt(qb))
    angle = 2.0 * torch.atan2(rel[..., 1:].norm(dim=-1), rel[..., 0].abs())
    return angle.square()


def hold_step_errors(
    err: torch.Tensor,
    k: int,
    horizon: torch.Tensor,
    alive: torch.Tensor,
    fell_now: torch.Tensor,
    held: torch.Tensor,
    ep: torch.Tensor,
    out: tuple[torch.Tensor, torch.Tensor, torch.Tensor],
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Record step ``k``'s errors ``err`` (3, N) into ``out`` (joint, ee, root; each (K, N)) the way
    :class:`RolloutResult` says: an env alive before this step takes this step's state, a fallen one keeps
    its held errors, nothing past its horizon. Returns the new ``held``, ``ep`` (episode steps) and ``alive``."""
    err = torch.nan_to_num(err, nan=float("inf"))
    held = torch.where(alive[None], err, held)
    in_h = k < horizon
    for o, h in zip(out, held, strict=True):
        o[k] = torch.where(in_h, h, o[k])
    ep = torch.where(fell_now, torch.full_like(ep, k + 1), ep)
    return held, ep, alive & ~fell_now


# --------------------------------------------------------------------------------------------
# Rollouts from reference states


@dataclass
class RolloutResult:
    """What a :meth:`ReferenceRollout.run` saw. K steps, N envs.

    Env i is measured for ``horizon_steps[i]`` steps (up to K, and no further than its clip's last frame).
    After a fall its errors stay at the values of the fall step (the fallen state held until the end of its
    horizon), so means over all steps count the falls; NaN past the env's horizon only."""

    start: np.ndarray
    """Global start frame of each env. Shape: (N,)."""
    horizon_steps: torch.Tensor
    """Steps measured per env (min(K, frames left in its clip)). Shape: (N,) int64."""
    episode_steps: torch.Tensor
    """Steps until the first fall, or ``horizon_steps``. Shape: (N,) int64."""
    fell: torch.Tensor
    """The env fell within its horizon. Shape: (N,) bool."""
    joint_err: torch.Tensor
    """RMS over joints of q_sim - q_ref [rad] after step k. Shape: (K, N)."""
    ee_err: torch.Tensor
    """Mean over hands and feet of |e_sim - e_ref| [m], pelvis-relative heading frame. Shape: (K, N)."""
    root_err: torch.Tensor
    """Root tilt error (angle between the heading-free orientations) [rad] after step k. Shape: (K, N)."""
    visited: dict | None = None
    """States the actor acted in at alive, in-clip steps (``record=True``): ``obs`` (M, 72), ``qpos`` (M, 26),
    ``qvel`` (M, 25), ``frame`` (M,) global reference frame of the state."""

    def samples(self) -> dict:
        if self.visited is None:
            raise ValueError("RolloutResult.samples: the rollout ran with record=False")
        return self.visited


def offset_joints(q: np.ndarray, joint_offset: np.ndarray) -> np.ndarray:
    """``q + joint_offset`` clamped to the H1's joint ranges; ``ValueError`` on a shape mismatch."""
    joint_offset = np.asarray(joint_offset, dtype=np.float64)
    if joint_offset.shape != q.shape:
        raise ValueError(f"start: joint_offset of shape {joint_offset.shape}, expected {q.shape}")
    rng = robot.H1.joint_array("range")
    return np.clip(q + joint_offset, rng[:, 0], rng[:, 1])


class ReferenceRollout:
    """A batched env whose envs start at given library frames and follow the reference's goals.

    The env is built with its fall terminations disabled (so that it does not reset a fallen robot);
    falls are detected here with ``env_cfg.terminations``' thresholds (pelvis height, tilt, non-finite).

    Args:
        lib: Motion library (checked with :func:`~warploco.imitation.pretrain.check_library`).
        num_envs: Parallel envs.
        device: Warp device (``cpu``, ``cuda:0``).
        env_cfg: Env config (default ``EnvCfg()``).
        goal_lookahead: Frames ahead the goals are taken from (as in pretraining).
    """

    def __init__(
        self,
        lib: MotionLibrary,
        num_envs: int,
        device: str,
        *,
        env_cfg: EnvCfg | None = None,
        goal_lookahead: int = 5,
    ) -> None:
        from warploco.envs.h1_goal import H1GoalEnv

        self.env_cfg = env_cfg or EnvCfg()
        P.check_library(lib, "<motion library>", policy_dt=self.env_cfg.policy_dt)
        self.lib = lib
        run_cfg = copy.deepcopy(self.env_cfg)
        run_cfg.terminations.min_base_height = -1.0e3
        run_cfg.terminations.max_tilt = math.pi
        self.env = H1GoalEnv(run_cfg, num_envs, device, motion_lib=lib)
        self.num_envs = num_envs
        dev = self.env.torch_device
        t = lambda x, dt=torch.float32: torch.as_tensor(np.asarray(x), dtype=dt, device=dev)  # noqa: E731
        frames = np.arange(lib.num_frames)
        self.q_ref = t(lib.q)
        self.ee_ref = t(lib.end_effectors_heading())
        self.root_quat_ref = t(lib.root_quat)
        self.goals = t(P.reference_goals(lib, frames, goal_lookahead))
        self.last_frame = t((lib.clip_start + lib.clip_length - 1)[P.clip_of(lib, frames)], torch.int64)
        self.clip_index = t(P.clip_of(lib, frames), torch.int64)
        self.action_scale = self.env_cfg.control.action_scale
        self._frame = torch.zeros(num_envs, dtype=torch.int64, device=dev)
        self._start = np.zeros(num_envs, dtype=np.int64)

    def sample_starts(self, clips: list[int], rng: np.random.Generator, *, min_remaining: int) -> np.ndarray:
        """``num_envs`` global frames drawn uniformly over the frames of ``clips`` that leave at least
        ``min_remaining`` frames in their clip (a clip shorter than that contributes its first frame)."""
        pool = []
        for c in clips:
            s, n = int(self.lib.clip_start[c]), int(self.lib.clip_length[c])
            pool.append(np.arange(s, s + max(1, n - min_remaining)))
        pool = np.concatenate(pool)
        return pool[rng.integers(0, len(pool), size=self.num_envs)]

    def start(self, frames: np.ndarray, joint_offset: np.ndarray | None = None, envs: np.ndarray | None = None) -> None:
        """Put env i in the reference state of global frame ``frames[i]`` (goal, last action included);
        ``joint_offset`` (one row per started env, 19) [rad] is added to its joint angles (clamped to the joint
        ranges). With ``envs``, only those envs start (``frames`` has one entry per listed env); the others carry on
        from their state."""
        from warploco.warp_setup import init_warp

        wp = init_warp()
        env, lib = self.env, self.lib
        frames = np.asarray(frames, dtype=np.int64)
        count = self.num_envs if envs is None else len(envs)
        if frames.shape != (count,) or (count and (frames.min() < 0 or frames.max() >= lib.num_frames)):
            raise ValueError(f"start: expected {count} frames in [0, {lib.num_frames}), got {frames.shape}")
        if envs is not None:
            envs = np.asarray(envs, dtype=np.int64)
            in_range = count == 0 or (envs.min() >= 0 and envs.max() < self.num_envs)
            if envs.ndim != 1 or len(np.unique(envs)) != count or not in_range:
                raise ValueError(f"start: envs must be distinct indices in [0, {self.num_envs}), got {envs}")
            if count == 0:
                return
        qpos, qvel = lib.qpos_qvel(frames)
        if joint_offset is not None:
            qpos[:, 7:] = offset_joints(qpos[:, 7:], joint_offset)
        dev = env.torch_device
        tt = lambda x: torch.as_tensor(x, dtype=torch.float32, device=dev)  # noqa: E731
        a = tt(P.reference_last_action(lib, frames, self.action_scale))
        with torch.no_grad():
            if envs is None:
                env.qpos.copy_(tt(qpos))
                env.qvel.copy_(tt(qvel))
                wp.to_torch(env.data.qacc_warmstart).zero_()
                wp.to_torch(env.last_action).copy_(a)
                wp.to_torch(env.action).copy_(a)
                env.episode_length_t.zero_()
                self._start = frames.copy()  # own copies: a later start(envs=...) writes into them
                self._frame = torch.tensor(frames, device=dev)
            else:
                idx = torch.as_tensor(envs, device=dev)
                env.qpos[idx] = tt(qpos)
                env.qvel[idx] = tt(qvel)
                wp.to_torch(env.data.qacc_warmstart)[idx] = 0.0
                wp.to_torch(env.last_action)[idx] = a
                wp.to_torch(env.action)[idx] = a
                env.episode_length_t[idx] = 0
                self._start[envs] = frames
                self._frame[idx] = torch.as_tensor(frames, device=dev)
        with wp.ScopedDevice(env.device):
            import mujoco_warp as mjw

            mjw.kinematics(env.model, env.data)
            env._end_effectors(env._ee_vel_scratch)
        self._set_goals()

    def _set_goals(self) -> None:
        """Command = reference goals of each env's current frame; observations rebuilt; timers parked."""
        from warploco.warp_setup import init_warp

        wp = init_warp()
        env = self.env
        wp.to_torch(env.command).copy_(self.goals[self._frame])
        wp.to_torch(env.command_timer).fill_(1.0e9)
        with wp.ScopedDevice(env.device):
            d = env.data
            k_obs.compute_observations(
                env.obs_params, d.qpos, d.qvel, env.qpos_adr, env.dof_adr, env.default_q, env.last_action,
                env.command, env.ee_pos_h, env.obs_policy, env.obs_critic,
            )  # fmt: skip

    def state(self) -> tuple[torch.Tensor, torch.Tensor]:
        """The envs' current ``(qpos (N, 26), qvel (N, 25))`` (torch views of the env's state)."""
        return self.env.qpos, self.env.qvel

    def fallen(self) -> torch.Tensor:
        """Envs whose current state is a fall by ``env_cfg.terminations`` (height, tilt, non-finite). (N,) bool."""
        tc = self.env_cfg.terminations
        qpos = self.env.qpos
        x, y = qpos[:, 4], qpos[:, 5]
        cos_tilt = 1.0 - 2.0 * (x * x + y * y)  # body z axis . world z (unit quaternion)
        cos_tilt = cos_tilt / qpos[:, 3:7].square().sum(1).clamp_min(1e-12)
        bad = ~torch.isfinite(qpos).all(1) | ~torch.isfinite(self.env.qvel).all(1)
        return bad | (qpos[:, 2] < tc.min_base_height) | (cos_tilt < math.cos(tc.max_tilt))

    @torch.no_grad()
    def run(self, policy: Policy, steps: int, *, record: bool = False) -> RolloutResult:
        """Step every env up to ``steps`` times from the states set by :meth:`start`."""
        from warploco.warp_setup import init_warp

        wp = init_warp()
        env, n = self.env, self.num_envs
        dev = env.torch_device
        horizon = torch.clamp(self.last_frame[self._frame] - self._frame, min=0, max=steps)
        alive = torch.ones(n, dtype=torch.bool, device=dev)
        ep = horizon.clone()
        nan = torch.full((steps, n), float("nan"), device=dev)
        jerr, eerr, rerr = nan.clone(), nan.clone(), nan.clone()
        held = torch.zeros(3, n, device=dev)
        rec: dict[str, list] = {k: [] for k in ("obs", "qpos", "qvel", "frame")}
        for k in range(steps):
            obs = env.obs["policy"].clone()
            frame = self._frame
            nxt = torch.minimum(frame + 1, self.last_frame[frame])
            valid = alive & (k < horizon)
            if record and bool(valid.any()):
                rec["obs"].append(obs[valid])
                rec["qpos"].append(env.qpos[valid].clone())
                rec["qvel"].append(env.qvel[valid].clone())
                rec["frame"].append(frame[valid])
            action = policy(obs)
            env.step(action.contiguous())
            fell_now = alive & (k < horizon) & self.fallen()
            self._frame = nxt
            err = torch.stack([
                (env.qpos[:, 7:] - self.q_ref[nxt]).square().mean(dim=1).sqrt(),
                (wp.to_torch(env.ee_pos_h) - self.ee_ref[nxt]).norm(dim=-1).mean(dim=1),
                tilt_angle_sq_torch(env.qpos[:, 3:7], self.root_quat_ref[nxt]).sqrt(),
            ])  # fmt: skip
            held, ep, alive = hold_step_errors(err, k, horizon, alive, fell_now, held, ep, (jerr, eerr, rerr))
            self._set_goals()
        visited = None
        if record:
            cat = lambda v, shape: torch.cat(v) if v else torch.zeros(shape, device=dev)  # noqa: E731
            visited = {
                "obs": cat(rec["obs"], (0, k_obs.POLICY_OBS_DIM)),
                "qpos": cat(rec["qpos"], (0, env.qpos.shape[1])),
                "qvel": cat(rec["qvel"], (0, env.qvel.shape[1])),
                "frame": cat(rec["frame"], (0,)).long(),
            }
        return RolloutResult(self._start.copy(), horizon, ep, ep < horizon, jerr, eerr, rerr, visited)


def actor_policy(actor) -> Policy:
    """The actor's deterministic action as a :data:`Policy`."""
    actor.eval()

    def policy(obs: torch.Tensor) -> torch.Tensor:
        return P.act(actor, obs)

    return policy


def label_visited(lib: MotionLibrary, visited: dict, lab: P.Labeller, cfg: P.PretrainCfg, *, device: str,
                  max_pairs: int, rng: np.random.Generator,
                  max_joint_err: float | None = None) -> P.Samples:  # fmt: skip
    """Corrective-expert pairs of visited states (those within ``max_joint_err`` RMS of their reference frame
    when given; a seeded subsample of at most ``max_pairs``)."""
    keep = np.arange(int(visited["obs"].shape[0]))
    if max_joint_err is not None and len(keep):
        q = visited["qpos"][:, 7:].cpu().double().numpy()
        err = np.sqrt(np.mean((q - lib.q[visited["frame"].cpu().numpy()]) ** 2, axis=1))
        keep = keep[err <= max_joint_err]
    m = len(keep)
    idx = keep if m <= max_pairs else keep[np.sort(rng.choice(m, size=max_pairs, replace=False))]
    if len(idx) == 0:
        return P.Samples.empty(P.torch_device(device))
    c = lambda x: x[torch.as_tensor(idx, device=x.device)].cpu().double().numpy()  # noqa: E731
    frames = c(visited["frame"]).astype(np.int64)
    qpos, qvel = c(visited["qpos"]), c(visited["qvel"])
    labels = P.label_states(lib, lab, frames, qpos, qvel, cfg)
    return P.make_samples(lib, frames, qpos, qvel, c(visited["obs"]), labels, device)


# --------------------------------------------------------------------------------------------
# Pretraining + DAgger


@dataclass
class PretrainResult:
    """What :func:`pretrain` produced."""

    actor: object
    """The final actor (after DAgger if any)."""
    actor_reference: object
    """The actor after reference-pair training only (before DAgger)."""
    train_clips: list[str]
    heldout_clips: list[str]
    log: P.TrainLog
    rounds: list[dict] = field(default_factory=list)
    """Per DAgger round: closed-loop statistics of the collecting actor and pairs added."""
    num_reference_pairs: int = 0
    loss_table: list[dict] = field(default_factory=list)
    """Exact (MuJoCo) eq. 1 on the next state: baselines, the expert, the actors; train and held-out pairs."""
    labels: dict = field(default_factory=dict)
    """Label statistics: exact loss of the inverse-dynamics guess and of the final label, root residual."""
    label_pairs_per_s: float = 0.0
    wall_s: float = 0.0


@dataclass
class Labelled:
    """The labelled pairs of :func:`label_library`."""

    data: P.Samples
    """Training pairs: the reference pairs first, then ``noise_copies`` perturbed copies."""
    heldout: P.Samples
    labels: object
    """:class:`~warploco.imitation.diffsim.ExpertResult` of the unperturbed training pairs."""
    train_clips: list[int]
    heldout_clips: list[int]
    pairs_per_s: float


def label_library(
    lib: MotionLibrary, cfg: P.PretrainCfg, *, env_cfg: EnvCfg, labeller: P.Labeller | None = None, device: str = "cpu"
) -> Labelled:
    """Dynamics-labelled reference pairs of the training clips (with ``cfg.noise_copies``) and of the
    held-out clips (:func:`~warploco.imitation.pretrain.reference_samples`, split by ``cfg``)."""
    train_clips, held = P.split_clips(lib, cfg)
    lab = labeller or P.Labeller.make(env_cfg)
    tl = time.perf_counter()
    data, lab_train = P.reference_samples(
        lib, train_clips, env_cfg=env_cfg, cfg=cfg, labeller=lab, device=device, noise_copies=cfg.noise_copies
    )
    heldout, _ = P.reference_samples(lib, held, env_cfg=env_cfg, cfg=cfg, labeller=lab, device=device)
    rate = (len(data) + len(heldout)) / max(time.perf_counter() - tl, 1e-9)
    return Labelled(data, heldout, lab_train, train_clips, held, rate)


def pretrain(
    lib: MotionLibrary,
    cfg: P.PretrainCfg | None = None,
    dagger: DaggerCfg | None = None,
    *,
    env_cfg: EnvCfg | None = None,
    policy_cfg: PolicyCfg | None = None,
    device: str = "cpu",
    progress: bool = True,
    labelled: Labelled | None = None,
) -> PretrainResult:
    """Eq. 1 through the dynamics on the library's reference pairs (training clips), then
    ``dagger.rounds`` DAgger rounds with the corrective expert. ``labelled``: the pairs of
    :func:`label_library` for the same library, split and ``cfg`` labelling fields, to train several
    configurations on one set of labels (the labels are the slow part on a CPU)."""
    cfg = cfg or P.PretrainCfg()
    dagger = dagger or DaggerCfg()
    env_cfg = env_cfg or EnvCfg()
    policy_cfg = policy_cfg or PolicyCfg()
    P.check_library(lib, "<motion library>", policy_dt=env_cfg.policy_dt)
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    train_clips, held = P.split_clips(lib, cfg)
    lab = P.Labeller.make(env_cfg)
    if labelled is None:
        labelled = label_library(lib, cfg, env_cfg=env_cfg, labeller=lab, device=device)
    elif labelled.train_clips != train_clips or labelled.heldout_clips != held:
        raise ValueError("pretrain: the labelled pairs were made for another train / held-out split")
    data, heldout, lab_train, label_rate = labelled.data, labelled.heldout, labelled.labels, labelled.pairs_per_s
    log.info("%d reference pairs from %d training clips, %d held-out pairs from %s (labels: %.0f pairs/s)",
             len(data), len(train_clips), len(heldout), [lib.clip_names[c] for c in held] or "no clip",
             label_rate)  # fmt: skip
    tdev = P.torch_device(device)
    actor = P.build_actor(policy_cfg, device=tdev)
    P.set_normalizer(actor, data.obs, cfg.normalizer_min_std)
    P.initialise(actor, cfg, env_cfg)  # default: start as the extrapolate predictor, exactly
    from warploco.imitation.fk_torch import TorchFk

    fk = TorchFk(device=device)
    scale = env_cfg.control.action_scale
    ref_data = data.subset(torch.arange(len(lab_train.loss), device=data.obs.device))  # unperturbed, labelled
    tlog, data = P.fit(actor, data, heldout, fk, cfg, lab, action_scale=scale, epochs=cfg.epochs, progress=progress)
    res_ = lab_train.root_residual
    result = PretrainResult(
        actor=actor,
        actor_reference=copy.deepcopy(actor),
        train_clips=[lib.clip_names[c] for c in train_clips],
        heldout_clips=[lib.clip_names[c] for c in held],
        log=tlog,
        num_reference_pairs=len(data),
        labels={
            "loss_inverse_dynamics_mean": float(lab_train.loss_initial.mean()),
            "loss_label_mean": float(lab_train.loss.mean()),
            "loss_label_median": float(np.median(lab_train.loss)),
            "root_residual_force_mean_N": float(np.linalg.norm(res_[:, :3], axis=1).mean()),
            "root_residual_torque_mean_Nm": float(np.linalg.norm(res_[:, 3:], axis=1).mean()),
        },
        label_pairs_per_s=label_rate,
    )
    if dagger.rounds > 0:
        roll = ReferenceRollout(lib, dagger.num_envs, device, env_cfg=env_cfg, goal_lookahead=cfg.goal_lookahead)
        rng = np.random.default_rng(dagger.seed)
        steps = max(1, int(round(dagger.horizon_s / env_cfg.policy_dt)))
        rcfg = dataclasses.replace(cfg, batch_size=dagger.batch_size or cfg.batch_size)
        for r in range(dagger.rounds):
            roll.start(roll.sample_starts(train_clips, rng, min_remaining=steps))
            res = roll.run(actor_policy(actor), steps, record=True)
            new = label_visited(lib, res.samples(), lab, cfg, device=device, max_pairs=dagger.max_pairs, rng=rng,
                                max_joint_err=dagger.max_joint_err)  # fmt: skip
            data = data.cat(new)
            stats = {
                "round": r + 1,
                "pairs_added": len(new),
                "pairs_total": len(data),
                "mean_episode_s": float(res.episode_steps.float().mean()) * env_cfg.policy_dt,
                "fall_fraction": float(res.fell.float().mean()),
                "joint_err_rad": float(res.joint_err.nanmean()),
                "ee_err_m": float(res.ee_err.nanmean()),
                "root_err_rad": float(res.root_err.nanmean()),
            }
            result.rounds.append(stats)
            log.info("DAgger round %d: %s", r + 1, ", ".join(f"{k} {v:.4g}" for k, v in stats.items()))
            _, data = P.fit(actor, data, heldout, fk, rcfg, lab, action_scale=scale, epochs=dagger.epochs,
                            stage=f"dagger{r + 1}", log_out=tlog, progress=progress)  # fmt: skip
    actors = {"actor (reference pairs)": result.actor_reference}
    if dagger.rounds > 0:
        actors["actor (+ corrective DAgger)"] = actor
    result.loss_table = P.loss_table(actors, {"train": ref_data, "heldout": heldout}, lab, cfg, env_cfg)
    result.wall_s = time.perf_counter() - t0
    return result


def run(
    motions,
    out,
    cfg: P.PretrainCfg,
    dagger: DaggerCfg,
    *,
    preset: str = "paper",
    device: str = "cpu",
    closed_loop_cfg=None,
    progress: bool = True,
) -> tuple[PretrainResult, dict]:
    """The pretraining driver of ``warploco pretrain``, the demo and ``experiments/gpu_pretrain.py``: load and
    check the library, :func:`pretrain` for ``preset``'s env and actor network, optionally the closed-loop
    table on the held-out clips (:func:`warploco.imitation.closed_loop.measure`), then write ``out``
    (actor.pt; with DAgger also ``out``'s ``_reference.pt``, the actor before DAgger) and ``out``'s
    ``.report.json``, each atomically, only after everything succeeded. Returns (result, report)."""
    import json
    from pathlib import Path

    from warploco.actor import save_actor
    from warploco.atomic import write_text_atomic
    from warploco.config import to_dict
    from warploco.rl.presets import get_preset

    out = Path(out)
    if out.suffix != ".pt":
        raise ValueError(f"--out {out}: the actor checkpoint must be a .pt file")
    train_cfg = get_preset(preset)
    env_cfg, policy_cfg = train_cfg.env, train_cfg.runner.policy
    lib = P.load_library(motions, policy_dt=env_cfg.policy_dt)
    t0 = time.perf_counter()
    res = pretrain(lib, cfg, dagger, env_cfg=env_cfg, policy_cfg=policy_cfg, device=device, progress=progress)
    meta = {
        "motions": str(motions),
        "preset": preset,
        "device": device,
        "pretrain_cfg": to_dict(cfg),
        "dagger_cfg": to_dict(dagger),
        "train_clips": res.train_clips,
        "heldout_clips": res.heldout_clips,
        "num_reference_pairs": res.num_reference_pairs,
        "history": res.log.history,
        "dagger_rounds": res.rounds,
        "loss_table": res.loss_table,
        "labels": res.labels,
        "label_pairs_per_s": res.label_pairs_per_s,
        "train_samples_per_s": res.log.samples_per_s,
        "wall_s": res.wall_s,
    }
    report: dict = {"checkpoint": str(out), **meta}
    if closed_loop_cfg is not None:
        from warploco.imitation import closed_loop

        if not res.heldout_clips:
            raise ValueError(f"{motions}: the closed-loop table needs a held-out clip (the library has one clip)")
        actors = {"actor (reference pairs)": res.actor_reference}
        if dagger.rounds > 0:
            actors["actor (+ corrective DAgger)"] = res.actor
        report["closed_loop"] = closed_loop.measure(
            lib, actors, closed_loop_cfg, clips=res.heldout_clips, env_cfg=env_cfg, device=device
        )
    if dagger.rounds > 0:
        ref_path = out.with_name(out.stem + "_reference.pt")
        save_actor(ref_path, res.actor_reference, policy_cfg=policy_cfg, env_cfg=env_cfg,
                   meta={**meta, "stage": "reference pairs only (before DAgger)"})  # fmt: skip
        report["checkpoint_reference"] = str(ref_path)
    save_actor(out, res.actor, policy_cfg=policy_cfg, env_cfg=env_cfg, meta=meta)
    report["total_wall_s"] = time.perf_counter() - t0
    write_text_atomic(out.with_suffix(".report.json"), json.dumps(report, indent=2, default=_json_default) + "\n")
    log.info("wrote %s and %s", out, out.with_suffix(".report.json"))
    return res, report


def _json_default(x):
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)
