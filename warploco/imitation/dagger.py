"""Closed loop (DAgger): roll the actor out in the batched env from reference states, relabel the
visited states with the reference at the same time, aggregate, retrain; N rounds.

:class:`ReferenceRollout` owns an :class:`~warploco.envs.h1_goal.H1GoalEnv` whose envs start at
chosen library frames (reference-state initialisation at a *known* frame, so that the reference
at the same time is known) and whose goals follow the reference: before the first step and after
every step, each env's command is set to :func:`~warploco.imitation.pretrain.reference_goals` of
its current frame and the observation is rebuilt by the env's observation kernel (the env's own
goal timers are parked). An env is *alive* until its first termination (a fall), and *in clip*
while its frame is inside its clip; only alive, in-clip steps give pairs and tracking errors.

Relabelling (:meth:`RolloutResult.samples`): the observation the actor acted on at step ``k`` (its
state is the simulated one at reference time ``f0 + k``) is paired with reference frame
``f0 + k + 1``, the FK root tilt is the simulated one, and the squared tilt error against the
reference of frame ``f0 + k`` fills the ``w_r`` term (see :mod:`warploco.imitation.pretrain`).

The env is driven through a few of its buffers (``data.qpos/qvel``, ``command``, ``command_timer``,
``last_action``, ``action``, ``episode_length``) and its observation launcher; nothing in the env is
modified.
"""

from __future__ import annotations

import copy
import dataclasses
import logging
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch

from warploco.config import EnvCfg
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
    seed: int = 0


# --------------------------------------------------------------------------------------------
# Quaternion helpers (torch, (w, x, y, z))


def _qmul(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    aw, ax, ay, az = a.unbind(-1)
    bw, bx, by, bz = b.unbind(-1)
    return torch.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        -1,
    )


def tilt_quat_torch(q: torch.Tensor) -> torch.Tensor:
    """:func:`warploco.imitation.pretrain.tilt_quat` in torch. (..., 4) -> (..., 4)."""
    w, x, y, z = q.unbind(-1)
    yaw = torch.atan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
    zero = torch.zeros_like(yaw)
    unyaw = torch.stack([torch.cos(-0.5 * yaw), zero, zero, torch.sin(-0.5 * yaw)], -1)
    return _qmul(unyaw, q)


def tilt_angle_sq_torch(qa: torch.Tensor, qb: torch.Tensor) -> torch.Tensor:
    """Squared angle [rad^2] between the tilts of two orientations. (..., 4) -> (...)."""
    ta = tilt_quat_torch(qa)
    ta = ta * torch.tensor([1.0, -1.0, -1.0, -1.0], device=ta.device)
    rel = _qmul(ta, tilt_quat_torch(qb))
    angle = 2.0 * torch.atan2(rel[..., 1:].norm(dim=-1), rel[..., 0].abs())
    return angle.square()


# --------------------------------------------------------------------------------------------
# Rollouts from reference states


@dataclass
class RolloutResult:
    """What a :meth:`ReferenceRollout.run` saw. K steps, N envs."""

    start: np.ndarray
    """Global start frame of each env. Shape: (N,)."""
    episode_steps: torch.Tensor
    """Steps until the first fall, or K. Shape: (N,) int64."""
    fell: torch.Tensor
    """The env fell within the K steps. Shape: (N,) bool."""
    joint_err: torch.Tensor
    """RMS over joints of q_sim - q_ref [rad] after step k (NaN where not alive or past the clip). Shape: (K, N)."""
    ee_err: torch.Tensor
    """Mean over hands and feet of |e_sim - e_ref| [m], pelvis-relative heading frame (NaN likewise). Shape: (K, N)."""
    tilt_err_sq: torch.Tensor
    """Squared root-tilt error [rad^2] after step k (NaN likewise). Shape: (K, N)."""
    pairs: P.Samples | None = None
    """Relabelled (observation, reference) pairs of alive, in-clip steps (``record=True``)."""

    def samples(self) -> P.Samples:
        if self.pairs is None:
            raise ValueError("RolloutResult.samples: the rollout ran with record=False")
        return self.pairs


class ReferenceRollout:
    """A batched env whose envs start at given library frames and follow the reference's goals.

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
        self.env = H1GoalEnv(self.env_cfg, num_envs, device, motion_lib=lib)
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

    def start(self, frames: np.ndarray) -> None:
        """Put env i in the reference state of global frame ``frames[i]`` (goal, last action included)."""
        from warploco.warp_setup import init_warp

        wp = init_warp()
        env, lib = self.env, self.lib
        frames = np.asarray(frames, dtype=np.int64)
        if frames.shape != (self.num_envs,) or frames.min() < 0 or frames.max() >= lib.num_frames:
            raise ValueError(f"start: expected {self.num_envs} frames in [0, {lib.num_frames}), got {frames.shape}")
        qpos, qvel = lib.qpos_qvel(frames)
        dev = env.torch_device
        tt = lambda x: torch.as_tensor(x, dtype=torch.float32, device=dev)  # noqa: E731
        with torch.no_grad():
            env.qpos.copy_(tt(qpos))
            env.qvel.copy_(tt(qvel))
            wp.to_torch(env.data.qacc_warmstart).zero_()
            a = tt(P.reference_last_action(lib, frames, self.action_scale))
            wp.to_torch(env.last_action).copy_(a)
            wp.to_torch(env.action).copy_(a)
            env.episode_length_t.zero_()
        self._start = frames
        self._frame = torch.as_tensor(frames, device=dev)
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

    @torch.no_grad()
    def run(self, policy: Policy, steps: int, *, record: bool = False):
        """Step every env ``steps`` times from the states set by :meth:`start`; returns a :class:`RolloutResult`."""
        from warploco.warp_setup import init_warp

        wp = init_warp()
        env, n = self.env, self.num_envs
        dev = env.torch_device
        alive = torch.ones(n, dtype=torch.bool, device=dev)
        ep = torch.full((n,), steps, dtype=torch.int64, device=dev)
        nan = torch.full((steps, n), float("nan"), device=dev)
        jerr, eerr, terr = nan.clone(), nan.clone(), nan.clone()
        rec: dict[str, list] = {k: [] for k in ("obs", "q_ref", "ee_ref", "fk_quat", "tilt_err_sq", "clip")}
        for k in range(steps):
            obs = env.obs["policy"].clone()
            frame = self._frame
            nxt = torch.minimum(frame + 1, self.last_frame[frame])
            valid = alive & (frame + 1 <= self.last_frame[frame])
            root_q = env.qpos[:, 3:7].clone()
            if record and bool(valid.any()):
                rec["obs"].append(obs[valid])
                rec["q_ref"].append(self.q_ref[nxt][valid])
                rec["ee_ref"].append(self.ee_ref[nxt][valid])
                rec["fk_quat"].append(tilt_quat_torch(root_q)[valid])
                rec["tilt_err_sq"].append(tilt_angle_sq_torch(root_q, self.root_quat_ref[frame])[valid])
                rec["clip"].append(self.clip_index[frame][valid])
            action = policy(obs)
            _, _, terminated, _ = env.step(action.contiguous())
            fell = alive & terminated
            ep = torch.where(fell, torch.full_like(ep, k + 1), ep)
            alive = alive & ~terminated
            self._frame = nxt
            ok = alive & valid
            jerr[k] = torch.where(ok, (env.qpos[:, 7:] - self.q_ref[nxt]).square().mean(dim=1).sqrt(), jerr[k])
            ee_h = wp.to_torch(env.ee_pos_h)
            eerr[k] = torch.where(ok, (ee_h - self.ee_ref[nxt]).norm(dim=-1).mean(dim=1), eerr[k])
            terr[k] = torch.where(ok, tilt_angle_sq_torch(env.qpos[:, 3:7], self.root_quat_ref[nxt]), terr[k])
            self._set_goals()
        pairs = None
        if record:
            if rec["obs"]:
                pairs = P.Samples(**{k: torch.cat(v) for k, v in rec.items()})
            else:
                pairs = P.Samples.from_numpy(
                    dev, obs=np.zeros((0, k_obs.POLICY_OBS_DIM)), q_ref=np.zeros((0, 19)), ee_ref=np.zeros((0, 4, 3)),
                    fk_quat=np.zeros((0, 4)), tilt_err_sq=np.zeros(0), clip=np.zeros(0),
                )  # fmt: skip
        return RolloutResult(self._start.copy(), ep, ep < steps, jerr, eerr, terr, pairs)


def actor_policy(actor) -> Policy:
    """The actor's deterministic action as a :data:`Policy`."""
    actor.eval()

    def policy(obs: torch.Tensor) -> torch.Tensor:
        return P.act(actor, obs)

    return policy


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
    wall_s: float = 0.0


def pretrain(
    lib: MotionLibrary,
    cfg: P.PretrainCfg | None = None,
    dagger: DaggerCfg | None = None,
    *,
    env_cfg: EnvCfg | None = None,
    policy_cfg: PolicyCfg | None = None,
    device: str = "cpu",
    progress: bool = True,
) -> PretrainResult:
    """Eq. 1 on the library's reference pairs (training clips), then ``dagger.rounds`` DAgger rounds."""
    cfg = cfg or P.PretrainCfg()
    dagger = dagger or DaggerCfg()
    env_cfg = env_cfg or EnvCfg()
    policy_cfg = policy_cfg or PolicyCfg()
    P.check_library(lib, "<motion library>", policy_dt=env_cfg.policy_dt)
    t0 = time.perf_counter()
    torch.manual_seed(cfg.seed)
    train_clips, held = P.split_clips(lib, cfg)
    data = P.reference_samples(lib, train_clips, env_cfg=env_cfg, goal_lookahead=cfg.goal_lookahead, device=device)
    heldout = P.reference_samples(lib, held, env_cfg=env_cfg, goal_lookahead=cfg.goal_lookahead, device=device)
    log.info("%d reference pairs from %d training clips, %d held-out pairs from %s",
             len(data), len(train_clips), len(heldout), [lib.clip_names[c] for c in held] or "no clip")  # fmt: skip
    tdev = P.torch_device(device)
    actor = P.build_actor(policy_cfg, device=tdev)
    P.set_normalizer(actor, data.obs, cfg.normalizer_min_std)
    from warploco.imitation.fk_torch import TorchFk

    fk = TorchFk(device=device)
    scale = env_cfg.control.action_scale
    tlog = P.train(actor, data, heldout, fk, cfg, action_scale=scale, epochs=cfg.epochs, progress=progress)
    result = PretrainResult(
        actor=actor,
        actor_reference=copy.deepcopy(actor),
        train_clips=[lib.clip_names[c] for c in train_clips],
        heldout_clips=[lib.clip_names[c] for c in held],
        log=tlog,
        num_reference_pairs=len(data),
    )
    if dagger.rounds > 0:
        roll = ReferenceRollout(lib, dagger.num_envs, device, env_cfg=env_cfg, goal_lookahead=cfg.goal_lookahead)
        rng = np.random.default_rng(dagger.seed)
        steps = max(1, int(round(dagger.horizon_s / env_cfg.policy_dt)))
        rcfg = dataclasses.replace(cfg, batch_size=dagger.batch_size or cfg.batch_size)
        for r in range(dagger.rounds):
            roll.start(roll.sample_starts(train_clips, rng, min_remaining=steps))
            res = roll.run(actor_policy(actor), steps, record=True)
            new = res.samples()
            data = data.cat(new)
            stats = {
                "round": r + 1,
                "pairs_added": len(new),
                "pairs_total": len(data),
                "mean_episode_s": float(res.episode_steps.float().mean()) * env_cfg.policy_dt,
                "fall_fraction": float(res.fell.float().mean()),
                "joint_err_rad": float(res.joint_err.nanmean()),
                "ee_err_m": float(res.ee_err.nanmean()),
                "tilt_err_sq": float(res.tilt_err_sq.nanmean()),
            }
            result.rounds.append(stats)
            log.info("DAgger round %d: %s", r + 1, ", ".join(f"{k} {v:.4g}" for k, v in stats.items()))
            P.train(actor, data, heldout, fk, rcfg, action_scale=scale, epochs=dagger.epochs, stage=f"dagger{r + 1}",
                    log_out=tlog, progress=progress)  # fmt: skip
    result.wall_s = time.perf_counter() - t0
    return result
