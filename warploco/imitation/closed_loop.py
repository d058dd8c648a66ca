"""Closed-loop tracking table (``warploco track``): from reference states of a library's clips, with goals
from those clips, how long does the H1 stay up and how closely does it track the reference?

Rows: ``zero_action`` (PD holding the default pose), ``replay`` (PD to the reference's next frame,
``q* = q_ref[t+1]``), ``extrapolate`` (``q* = q_t + dt qd_t`` of the simulated state, as an actor), and
one row per actor given (``actor``: the ``--actor`` file). Every row starts from the same frames.

Per clip kind (``cmu_bvh``: BVH clips; ``amass``: SMPL-H / SMPL-X clips; ``synthetic``: procedural clips;
``other``), envs start at seeded random frames of that kind's clips and are measured for
``min(horizon_s, what is left of the clip)``. Columns: survival time (mean and median, s; an env that does
not fall counts its whole horizon), ``finished_frac`` (envs that reach their horizon without a fall), and
``joint_err`` (RMS over joints [rad]), ``ee_err`` (mean hand/foot error, pelvis-relative heading frame
[m]) and ``root_err`` (root tilt angle [rad]) averaged over **all** measured steps of all envs, with the
state at a fall held until the end of the env's horizon (a fall is never hidden by averaging over the
living only).

Engines: ``warp`` (:class:`~warploco.imitation.dagger.ReferenceRollout`, the MuJoCo Warp env) or
``mujoco`` (:class:`MjReferenceRollout`: C MuJoCo on the same model, the PD as position actuators,
:class:`warploco.imitation.diffsim.PdDynamics`; observations by the env's observation kernel on the CPU).
"""

from __future__ import annotations

import copy
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from warploco import robot
from warploco.config import EnvCfg
from warploco.imitation import pretrain as P
from warploco.imitation.dagger import (
    Policy,
    ReferenceRollout,
    RolloutResult,
    actor_policy,
    hold_step_errors,
    offset_joints,
    tilt_angle_sq_torch,
)
from warploco.imitation.motion_lib import MotionLibrary

log = logging.getLogger(__name__)

ROW_NAMES = ("zero_action", "replay", "extrapolate")
"""The parameter-free rows, in table order (actors follow)."""
KINDS = ("cmu_bvh", "amass", "synthetic", "other")


@dataclass(kw_only=True)
class ClosedLoopCfg:
    num_envs: int = 64
    """Parallel envs per clip kind."""
    horizon_s: float = 10.0
    """Longest measured stretch per env [s] (shorter where the clip ends first)."""
    goal_lookahead: int = 5
    seed: int = 0
    start_noise: float = 0.02
    """Std [rad] of a Gaussian offset of each env's start joint angles (seeded, the same for every row), so
    that envs starting on the same frame are distinct trials: a clip shorter than the horizon has one start
    frame, its first, and a deterministic policy in a deterministic engine would otherwise repeat one
    trajectory ``num_envs`` times. 0: the exact reference states."""

    def validate(self) -> None:
        if self.num_envs < 1 or not self.horizon_s > 0:
            raise ValueError(f"ClosedLoopCfg: num_envs >= 1 and horizon_s > 0, got {self.num_envs}, {self.horizon_s}")
        if not (self.start_noise >= 0 and math.isfinite(self.start_noise)):
            raise ValueError(f"ClosedLoopCfg.start_noise: expected a finite std >= 0 [rad], got {self.start_noise}")


def clip_kind(lib: MotionLibrary, c: int) -> str:
    """``cmu_bvh`` / ``amass`` / ``synthetic`` / ``other`` from the clip's recorded format and source."""
    fmt = lib.clip_formats[c].lower() if lib.clip_formats else ""
    src = lib.clip_sources[c].lower()
    name = lib.clip_names[c].lower()
    if "synthetic" in src or "synthetic" in name:
        return "synthetic"
    if fmt == "bvh" or src.endswith(".bvh"):
        return "cmu_bvh"
    if fmt in ("smplh", "smplx") or src.endswith(".npz"):
        return "amass"
    return "other"


# --------------------------------------------------------------------------------------------
# Parameter-free policies (they read the rollout's current frame and state)


def zero_policy(obs: torch.Tensor) -> torch.Tensor:
    """Zero action: the PD targets hold the default pose."""
    return torch.zeros(obs.shape[0], robot.NUM_JOINTS, device=obs.device)


def _q_default(dev) -> torch.Tensor:
    return torch.as_tensor(robot.H1.default_joint_pos, dtype=torch.float32, device=dev)


def replay_policy(roll) -> Policy:
    """PD to the reference's next frame."""

    def policy(obs: torch.Tensor) -> torch.Tensor:
        nxt = torch.minimum(roll._frame + 1, roll.last_frame[roll._frame])
        return (roll.q_ref[nxt] - _q_default(obs.device)) / roll.action_scale

    return policy


def extrapolate_policy(roll) -> Policy:
    """``q* = q_t + dt qd_t`` of the simulated state."""
    dt = roll.env_cfg.policy_dt

    def policy(obs: torch.Tensor) -> torch.Tensor:
        qpos, qvel = roll.state()
        return (qpos[:, 7:] + dt * qvel[:, 6:] - _q_default(obs.device)) / roll.action_scale

    return policy


# --------------------------------------------------------------------------------------------
# The C MuJoCo engine


class MjReferenceRollout:
    """:class:`~warploco.imitation.dagger.ReferenceRollout`'s interface in C MuJoCo (CPU, float64 physics)."""

    def __init__(self, lib: MotionLibrary, num_envs: int, *, env_cfg: EnvCfg | None = None, goal_lookahead: int = 5):
        from warploco.imitation import diffsim as DS
        from warploco.imitation.fk_torch import TorchFk

        self.env_cfg = env_cfg or EnvCfg()
        P.check_library(lib, "<motion library>", policy_dt=self.env_cfg.policy_dt)
        self.lib, self.num_envs = lib, num_envs
        self.dyn = DS.PdDynamics(self.env_cfg)
        self.fk = TorchFk(device="cpu")
        t = lambda x, dt=torch.float32: torch.as_tensor(np.asarray(x), dtype=dt)  # noqa: E731
        frames = np.arange(lib.num_frames)
        self.q_ref = t(lib.q)
        self.ee_ref = t(lib.end_effectors_heading())
        self.root_quat_ref = t(lib.root_quat)
        self.goals = P.reference_goals(lib, frames, goal_lookahead)
        self.last_frame = t((lib.clip_start + lib.clip_length - 1)[P.clip_of(lib, frames)], torch.int64)
        self.action_scale = self.env_cfg.control.action_scale
        self._frame = torch.zeros(num_envs, dtype=torch.int64)
        self._start = np.zeros(num_envs, dtype=np.int64)
        sample_starts = ReferenceRollout.sample_starts
        self.sample_starts = lambda clips, rng, *, min_remaining: sample_starts(
            self, clips, rng, min_remaining=min_remaining
        )

    def state(self) -> tuple[torch.Tensor, torch.Tensor]:
        return torch.as_tensor(self.qpos, dtype=torch.float32), torch.as_tensor(self.qvel, dtype=torch.float32)

    def start(self, frames: np.ndarray, envs: np.ndarray | None = None, joint_offset: np.ndarray | None = None) -> None:
        """Put env i in the reference state of global frame ``frames[i]``; with ``envs``, only those envs
        (``frames`` then has one entry per listed env), the others carry on; ``joint_offset`` (one row per
        started env) [rad] is added to the joint angles, clamped to the joint ranges."""
        frames = np.asarray(frames, dtype=np.int64)
        qpos, qvel = self.lib.qpos_qvel(frames)
        if joint_offset is not None:
            qpos[:, 7:] = offset_joints(qpos[:, 7:], joint_offset)
        last_action = P.reference_last_action(self.lib, frames, self.action_scale)
        if envs is None:
            self.qpos, self.qvel, self.last_action, self._start = qpos, qvel, last_action, frames.copy()
            self._frame = torch.tensor(frames)  # own copies: a later start(envs=...) writes into them
            return
        self.qpos[envs], self.qvel[envs], self.last_action[envs], self._start[envs] = qpos, qvel, last_action, frames
        self._frame[torch.as_tensor(np.asarray(envs))] = torch.as_tensor(frames)

    def _ee(self) -> torch.Tensor:
        from warploco.imitation import diffsim as DS

        q = torch.as_tensor(self.qpos, dtype=torch.float32)
        tq = DS.tilt(q[:, 3:7] / q[:, 3:7].norm(dim=1, keepdim=True))
        with torch.no_grad():
            return self.fk(torch.zeros(len(q), 3), tq / tq.norm(dim=1, keepdim=True), q[:, 7:])

    def _obs(self, ee: torch.Tensor | None = None) -> torch.Tensor:
        """The policy observation of every env; ``ee``: :meth:`_ee` of the current state when already computed."""
        ee = self._ee() if ee is None else ee
        obs = P.observe(self.qpos, self.qvel, self.last_action, self.goals[self._frame.numpy()], ee.numpy(),
                        self.env_cfg.observations)  # fmt: skip
        return torch.as_tensor(obs)

    def fallen(self) -> torch.Tensor:
        tc = self.env_cfg.terminations
        q = self.qpos[:, 3:7] / np.linalg.norm(self.qpos[:, 3:7], axis=1, keepdims=True)
        cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
        bad = ~np.isfinite(self.qpos).all(1) | ~np.isfinite(self.qvel).all(1)
        return torch.as_tensor(bad | (self.qpos[:, 2] < tc.min_base_height) | (cos_tilt < math.cos(tc.max_tilt)))

    @torch.no_grad()
    def run(self, policy: Policy, steps: int, *, record: bool = False) -> RolloutResult:
        if record:
            raise ValueError("MjReferenceRollout.run: record is not supported (DAgger collects in the Warp env)")
        n = self.num_envs
        clip = self.env_cfg.control.action_clip
        horizon = torch.clamp(self.last_frame[self._frame] - self._frame, min=0, max=steps)
        alive = torch.ones(n, dtype=torch.bool)
        ep = horizon.clone()
        jerr, eerr, rerr = (torch.full((steps, n), float("nan")) for _ in range(3))
        held = torch.zeros(3, n)
        q0 = robot.H1.default_joint_pos
        ee = None  # the end effectors of the current state, once computed for the errors (one FK per step)
        for k in range(steps):
            action = policy(self._obs(ee)).double().numpy()
            action = np.clip(np.nan_to_num(action, nan=0.0), -clip, clip)
            self.qpos, self.qvel = self.dyn.step(self.qpos, self.qvel, q0 + self.action_scale * action)
            self.last_action = action
            fell_now = alive & (k < horizon) & self.fallen()
            nxt = torch.minimum(self._frame + 1, self.last_frame[self._frame])
            self._frame = nxt
            qp = torch.as_tensor(self.qpos, dtype=torch.float32)
            ee = self._ee()
            err = torch.stack([
                (qp[:, 7:] - self.q_ref[nxt]).square().mean(1).sqrt(),
                (ee - self.ee_ref[nxt]).norm(dim=-1).mean(1),
                tilt_angle_sq_torch(qp[:, 3:7], self.root_quat_ref[nxt]).sqrt(),
            ])  # fmt: skip
            held, ep, alive = hold_step_errors(err, k, horizon, alive, fell_now, held, ep, (jerr, eerr, rerr))
            bad = ~np.isfinite(self.qpos).all(1) | ~np.isfinite(self.qvel).all(1)
            if bad.any():  # a blown-up env (fallen, counted) restarts at its start frame so the batch goes on
                qp0, qv0 = self.lib.qpos_qvel(self._start[bad])
                self.qpos[bad], self.qvel[bad] = qp0, qv0
                ee = None
        return RolloutResult(self._start.copy(), horizon, ep, ep < horizon, jerr, eerr, rerr, None)


# --------------------------------------------------------------------------------------------
# The table


def _row(name: str, kind: str, res: RolloutResult, dt: float, clips: list[str]) -> dict:
    surv = res.episode_steps.float().cpu() * dt
    mask = torch.isfinite(res.joint_err)
    mean = lambda x: float(x[torch.isfinite(x)].mean()) if bool(torch.isfinite(x).any()) else math.nan  # noqa: E731
    return {
        "policy": name,
        "kind": kind,
        "clips": clips,
        "num_envs": int(len(surv)),
        "horizon_mean_s": float(res.horizon_steps.float().mean()) * dt,
        "survival_mean_s": float(surv.mean()),
        "survival_median_s": float(surv.median()),
        "finished_frac": float((~res.fell).float().mean()),
        "joint_err": mean(res.joint_err),
        "ee_err": mean(res.ee_err),
        "root_err": mean(res.root_err),
        "measured_steps": int(mask.sum()),
    }


def clips_by_kind(lib: MotionLibrary, names: list[str]) -> dict[str, list[int]]:
    """The library indices of ``names`` grouped by :func:`clip_kind`, in the order of ``names``."""
    by_kind: dict[str, list[int]] = {}
    for n in names:
        c = lib.clip_names.index(n)
        by_kind.setdefault(clip_kind(lib, c), []).append(c)
    return by_kind


def policy_row(roll, name: str, kind: str, policy: Policy, starts: np.ndarray, offset: np.ndarray, steps: int,
               dt: float, clips: list[str]) -> dict:  # fmt: skip
    """One row of the table: ``policy`` rolled out ``steps`` steps from ``starts`` (global library frames, with
    the joint-angle ``offset``), survival and the errors over all steps with the state at a fall held."""
    roll.start(starts, joint_offset=offset)
    return _row(name, kind, roll.run(policy, steps), dt, clips)


def measure(
    lib: MotionLibrary,
    actors: dict[str, object],
    cfg: ClosedLoopCfg | None = None,
    *,
    clips: list[str] | None = None,
    engine: str = "warp",
    env_cfg: EnvCfg | None = None,
    device: str = "cpu",
    experts: dict[str, Callable[[object], Policy]] | None = None,
    lib_name: str = "closed-loop table",
) -> list[dict]:
    """Rows (zero_action, replay, extrapolate, then ``actors`` by name, then ``experts`` by name) per clip kind
    of ``clips`` (default: every clip of the library). An expert is built from the rollout object (it reads the
    simulated state and the reference frame, as ``replay`` does), afresh for each clip kind. ``lib_name`` names
    the library in errors (its file)."""
    cfg = cfg or ClosedLoopCfg()
    cfg.validate()
    env_cfg = env_cfg or EnvCfg()
    names = list(lib.clip_names) if clips is None else list(clips)
    unknown = sorted(set(names) - set(lib.clip_names))
    if unknown or not names:
        raise ValueError(f"{lib_name}: field 'clip_names': unknown or no clips {unknown or names} (the library has "
                         f"{len(lib.clip_names)}: {', '.join(lib.clip_names[:4])}, ...)")  # fmt: skip
    if engine not in ("warp", "mujoco"):
        raise ValueError(f"--engine {engine!r}: expected 'warp' or 'mujoco'")
    dt = env_cfg.policy_dt
    steps = max(1, int(round(cfg.horizon_s / dt)))
    by_kind = clips_by_kind(lib, names)
    if engine == "warp":
        roll = ReferenceRollout(lib, cfg.num_envs, device, env_cfg=env_cfg, goal_lookahead=cfg.goal_lookahead)
    else:
        roll = MjReferenceRollout(lib, cfg.num_envs, env_cfg=env_cfg, goal_lookahead=cfg.goal_lookahead)
    policies = {"zero_action": zero_policy, "replay": replay_policy(roll), "extrapolate": extrapolate_policy(roll)}
    for name, actor in actors.items():
        policies[name] = actor_policy(copy.deepcopy(actor).to(P.torch_device(device) if engine == "warp" else "cpu"))
    rows = []
    for kind in KINDS:
        if kind not in by_kind:
            continue
        cl = by_kind[kind]
        rng = np.random.default_rng(cfg.seed)
        starts = roll.sample_starts(cl, rng, min_remaining=steps)
        offset = cfg.start_noise * rng.standard_normal((cfg.num_envs, robot.NUM_JOINTS))
        kind_policies = {**policies, **{name: make(roll) for name, make in (experts or {}).items()}}
        for name, policy in kind_policies.items():
            row = policy_row(roll, name, kind, policy, starts, offset, steps, dt, [lib.clip_names[c] for c in cl])
            row.update(engine=engine, distinct_start_frames=int(len(np.unique(starts))), start_noise=cfg.start_noise)
            rows.append(row)
            log.info("closed loop %-10s %-28s survival %.2f s, finished %.2f, joint err %.3f rad", kind, name,
                     row["survival_mean_s"], row["finished_frac"], row["joint_err"])  # fmt: skip
    return rows


def format_table(rows: list[dict], *, title: str = "") -> str:
    head = (f"{'kind':<10} {'policy':<28} {'envs':>5} {'surv mean [s]':>13} {'median':>7} {'finished':>8} "
            f"{'joint [rad]':>11} {'ee [m]':>7} {'root [rad]':>10}")  # fmt: skip
    lines = [title] if title else []
    lines += [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['kind']:<10} {r['policy']:<28} {r['num_envs']:>5d} {r['survival_mean_s']:>13.2f} "
            f"{r['survival_median_s']:>7.2f} {r['finished_frac']:>8.2f} {r['joint_err']:>11.4f} {r['ee_err']:>7.4f} "
            f"{r['root_err']:>10.4f}"
        )
    if rows:
        lines.append(
            f"(horizon: up to {max(r['horizon_mean_s'] for r in rows):.1f} s per env, shorter where the clip ends; "
            "errors over all steps, the state at a fall held)"
        )
    return "\n".join(lines)


def track(actor_path: Path, motions: Path, out: Path, cfg: ClosedLoopCfg, *, engine: str = "warp",
          device: str = "cpu", clips: list[str] | None = None) -> dict:  # fmt: skip
    """``warploco track``: load, measure (``clips``: those of the library only; default all), write ``out`` (JSON,
    atomically); returns the report."""
    import json

    from warploco.actor import load_actor
    from warploco.atomic import write_text_atomic

    out = Path(out)
    if out.suffix != ".json":
        raise ValueError(f"--out {out}: the table is written as a .json file")
    lib = P.load_library(motions)
    actor, ckpt = load_actor(actor_path, device=P.torch_device(device) if engine == "warp" else "cpu")
    if abs(float(ckpt["action_scale"]) - EnvCfg().control.action_scale) > 1e-9:
        raise ValueError(f"{actor_path}: field 'action_scale': {ckpt['action_scale']}, the env uses "
                         f"{EnvCfg().control.action_scale}")  # fmt: skip
    rows = measure(lib, {"actor": actor}, cfg, clips=clips, engine=engine, device=device, lib_name=str(motions))
    report = {"actor": str(actor_path), "motions": str(motions), "engine": engine, "device": device, "clips": clips,
              "num_envs": cfg.num_envs, "horizon_s": cfg.horizon_s, "seed": cfg.seed, "rows": rows}  # fmt: skip
    write_text_atomic(out, json.dumps(report, indent=2) + "\n")
    return report
