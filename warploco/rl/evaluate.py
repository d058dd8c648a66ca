"""Evaluation of a policy on a fixed, seeded goal schedule: one metrics table (DESIGN.md: Evaluation).

Every env runs one episode of ``horizon`` policy steps (default: the config's episode length) from
the env's own initial states, deterministic actions (the Gaussian's mean). Its goals follow a
schedule of segments, each 1-2 s long (a whole number of policy steps, seeded), cycling through
:data:`SCENARIOS`::

    walk_0.5 / walk_1.0   forward walking at 0.5 / 1.0 m/s
    backward              -0.4 m/s
    side_left / side_right  +-0.3 m/s lateral
    turn_left / turn_right  +-0.6 rad/s in place
    walk_reach            0.5 m/s forward with hand targets from the env's reachable set
    stand_reach           standing, hand targets from the reachable set

Outside the reaching scenarios the hand targets are the default pose's hand positions. The
episode of an env ends at its first fall (or non-finite state) or at the horizon; only that first
episode is measured.

Metrics (:func:`compute_metrics`, from a per-step :class:`Trace`), per scenario and overall, over
the alive steps of each env's first episode:

    vel_error        mean |v_xy - v*_xy|, heading frame [m/s]
    yaw_error        mean |yaw_rate - yaw*| [rad/s]
    hand_error       mean over hands |p - p*|, pelvis-relative heading frame [m]
    fall_rate        falls / env-segments of the scenario that were started (overall: falls / envs)
    episode_length_s mean first-episode length [s] (overall row only)
    foot_slip        mean horizontal speed of the feet in contact, over steps with a foot down [m/s]
    action_rate      mean |a_t - a_{t-1}| (L2 over the 19 joints) per policy step [-]
    prior            mean motion-prior score phi in [0, 1]
"""

from __future__ import annotations

import csv
import dataclasses
import logging
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger(__name__)

SCENARIOS: dict[str, tuple[float, float, float, bool]] = {
    "walk_0.5": (0.5, 0.0, 0.0, False),
    "walk_1.0": (1.0, 0.0, 0.0, False),
    "backward": (-0.4, 0.0, 0.0, False),
    "side_left": (0.0, 0.3, 0.0, False),
    "side_right": (0.0, -0.3, 0.0, False),
    "turn_left": (0.0, 0.0, 0.6, False),
    "turn_right": (0.0, 0.0, -0.6, False),
    "walk_reach": (0.5, 0.0, 0.0, True),
    "stand_reach": (0.0, 0.0, 0.0, True),
}
"""Scenario -> (vx* [m/s], vy* [m/s], yaw* [rad/s], hand targets from the reachable set)."""
METRICS = ("vel_error", "yaw_error", "hand_error", "fall_rate", "episode_length_s", "foot_slip", "action_rate", "prior")
"""Columns of the metrics table (see the module docstring)."""
WALKS_ON_COMMAND = {"vel_error": 0.25, "yaw_error": 0.3, "fall_rate": 0.05, "episode_fraction": 0.9}
"""The RL issue's gate: velocity error < 0.25 m/s, yaw-rate error < 0.3 rad/s, falls < 5 %,
mean episode length >= 90 % of the horizon (overall row)."""


@dataclass
class Trace:
    """Per-step arrays of an evaluation (T steps, E envs); the input of :func:`compute_metrics`."""

    dt: float
    """Policy step [s]."""
    scenario: np.ndarray
    """(T, E) int: index into :data:`SCENARIOS` of each env's goal at each step."""
    vel_error: np.ndarray
    """(T, E) [m/s]."""
    yaw_error: np.ndarray
    """(T, E) [rad/s]."""
    hand_error: np.ndarray
    """(T, E) [m]."""
    foot_slip: np.ndarray
    """(T, E) mean horizontal speed of the feet in contact [m/s]; NaN when no foot is down."""
    action_rate: np.ndarray
    """(T, E) |a_t - a_{t-1}| [-] (the first step against a zero action)."""
    prior: np.ndarray
    """(T, E) phi."""
    fell: np.ndarray
    """(T, E) bool: the episode ended at this step by a fall or a non-finite state."""


def compute_metrics(trace: Trace, names: tuple[str, ...] = tuple(SCENARIOS)) -> list[dict]:
    """The metrics table: one row per scenario that occurs, then ``"all"`` (see the module docstring)."""
    T, E = trace.fell.shape
    # alive[t, e]: step t belongs to env e's first episode (the falling step included)
    fell_before = np.cumsum(trace.fell, axis=0) - trace.fell
    alive = fell_before == 0
    fell_any = trace.fell.any(axis=0)
    length_steps = alive.sum(axis=0)
    rows = []

    def mean(x, mask):
        m = mask & np.isfinite(x)
        return float(x[m].mean()) if m.any() else math.nan

    def row(name, mask, falls, starts, ep_len):
        r = {"scenario": name}
        for k in ("vel_error", "yaw_error", "hand_error", "foot_slip", "action_rate", "prior"):
            r[k] = mean(getattr(trace, k), mask)
        r["fall_rate"] = falls / starts if starts else math.nan
        r["episode_length_s"] = ep_len
        r["steps"] = int(mask.sum())
        return r

    seg_start = np.ones((T, E), bool)
    seg_start[1:] = trace.scenario[1:] != trace.scenario[:-1]
    for k, name in enumerate(names):
        in_k = trace.scenario == k
        if not in_k.any():
            continue
        starts = int((seg_start & in_k & alive).sum())
        falls = int((trace.fell & in_k & alive).sum())  # first-episode falls only
        rows.append(row(name, in_k & alive, falls, starts, math.nan))
    rows.append(row("all", alive, int(fell_any.sum()), E, float(length_steps.mean()) * trace.dt))
    return rows


def walks_on_command(table: list[dict], horizon_s: float) -> bool:
    """The RL issue's gate (:data:`WALKS_ON_COMMAND`) on the ``"all"`` row."""
    a = next(r for r in table if r["scenario"] == "all")
    g = WALKS_ON_COMMAND
    return bool(
        a["vel_error"] < g["vel_error"]
        and a["yaw_error"] < g["yaw_error"]
        and a["fall_rate"] < g["fall_rate"]
        and a["episode_length_s"] >= g["episode_fraction"] * horizon_s
    )


def format_table(table: list[dict]) -> str:
    """The table as aligned text."""
    head = ["scenario", *METRICS, "steps"]
    lines = ["  ".join(f"{h:>16}" if i else f"{h:<12}" for i, h in enumerate(head))]
    for r in table:
        cells = [f"{r['scenario']:<12}"] + [f"{r[m]:>16.4f}" for m in METRICS] + [f"{r['steps']:>16d}"]
        lines.append("  ".join(cells))
    return "\n".join(lines)


def write_table_csv(table: list[dict], path: Path) -> Path:
    """The table as CSV (atomic)."""
    from warploco.atomic import atomic_path

    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=["scenario", *METRICS, "steps"])
        w.writeheader()
        w.writerows(table)
    return path


def goal_schedule(
    num_envs: int, horizon: int, dt: float, seed: int, num_targets: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """The seeded schedule: ``(scenario, target)``, each (horizon, num_envs) int.

    Segments last 1-2 s (whole policy steps); env ``e`` starts with scenario ``e % len(SCENARIOS)``
    and cycles through all of them in its own seeded order. ``target`` is the row of the reachable
    set used by the segment (one draw per segment, among ``num_targets`` rows).
    """
    rng = np.random.default_rng(seed)
    k = len(SCENARIOS)
    from warploco.kernels.commands import interval_step_range  # the training goals' rule

    lo, hi = interval_step_range((1.0, 2.0), dt)
    scen = np.empty((horizon, num_envs), np.int64)
    target = np.empty((horizon, num_envs), np.int64)
    for e in range(num_envs):
        perm = rng.permutation(k)
        order = np.roll(perm, -int(np.flatnonzero(perm == e % k)[0]))
        t, j = 0, 0
        while t < horizon:
            n = int(rng.integers(lo, hi + 1))
            scen[t : t + n, e] = order[j % k]
            target[t : t + n, e] = rng.integers(0, num_targets)
            t, j = t + n, j + 1
    return scen, target


@dataclass
class EvalResult:
    table: list[dict]
    horizon_s: float
    walks_on_command: bool
    csv_path: Path | None = None
    rollout_path: Path | None = None


def evaluate(
    checkpoint: Path,
    *,
    num_envs: int = 256,
    horizon_s: float | None = None,
    seed: int = 0,
    device: str = "cpu",
    motions: Path | None = None,
    out_csv: Path | None = None,
    record: Path | None = None,
    record_envs: int = 4,
    policy=None,
) -> EvalResult:
    """Run the evaluation schedule with a checkpoint's actor; print nothing, return the table.

    Args:
        checkpoint: A training checkpoint (``warploco train``).
        num_envs: Envs (each runs the schedule from its own starting scenario).
        horizon_s: Episode horizon [s] (default: the checkpoint's episode length).
        seed: Seed of the schedule, the hand targets and the env's initial states.
        device: ``cpu`` / ``cuda:N``.
        motions: Motion library (needed when the checkpoint's prior reads one; gives the hand targets).
        out_csv: Write the table here.
        record: Write a rollout (``warploco.export.rollout``) of the first ``record_envs`` envs here.
        policy: Use this callable obs-TensorDict -> actions instead of the checkpoint's actor (tests).
    """
    from tensordict import TensorDict

    from warploco.envs.h1_goal import H1GoalEnv, wp
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.kernels.commands import default_hand_positions
    from warploco.rl.checkpoint import build_actor, load_checkpoint

    ckpt = load_checkpoint(checkpoint, device="cpu")
    cfg = ckpt.env_cfg
    if cfg.prior.reference == "library" and motions is None:
        raise ValueError(f"{checkpoint}: its prior reads a motion library; pass --motions lib.npz")
    lib = MotionLibrary.load(motions) if motions is not None else None
    cfg.seed = seed
    cfg.commands.resample_interval = (1.0e6, 1.0e6)  # the schedule sets the goals
    horizon_s = horizon_s or cfg.terminations.episode_length_s
    cfg.terminations.episode_length_s = horizon_s + 1.0  # no time-out inside the horizon
    env = H1GoalEnv(cfg, num_envs=num_envs, device=device, motion_lib=lib)
    dt = cfg.policy_dt
    horizon = int(round(horizon_s / dt))
    actor = policy or build_actor(ckpt, device=str(env.torch_device))
    targets = env.hand_targets.numpy()
    sched, target_idx = goal_schedule(num_envs, horizon, dt, seed, len(targets))
    names = list(SCENARIOS)
    goals = torch.tensor([SCENARIOS[n][:3] for n in names], dtype=torch.float32, device=env.torch_device)
    reach = torch.tensor([SCENARIOS[n][3] for n in names], device=env.torch_device)
    rest = default_hand_positions(env.mj_model).reshape(6).astype(np.float32)
    pick = torch.as_tensor(targets.reshape(-1, 6)[target_idx], device=env.torch_device)
    rest_t = torch.as_tensor(rest, device=env.torch_device)
    sched_t = torch.as_tensor(sched, device=env.torch_device)
    command = wp.to_torch(env.command)
    contact, ee_vel = wp.to_torch(env.foot_contact), wp.to_torch(env.ee_vel_w)
    prior, action = wp.to_torch(env.prior_phi), wp.to_torch(env.action)
    keys = ("vel_error", "yaw_error", "hand_error", "foot_slip", "action_rate", "prior", "fell")
    buf = {k: torch.zeros((horizon, num_envs), device=env.torch_device) for k in keys}
    rec = {k: [] for k in ("qpos", "qvel", "command", "action", "done")}
    prev = torch.zeros_like(action)
    obs = env.obs
    with torch.inference_mode():
        for t in range(horizon):
            k = sched_t[t]
            command[:, :3] = goals[k]
            command[:, 3:] = torch.where(reach[k][:, None], pick[t], rest_t)
            td = TensorDict({"policy": obs["policy"], "critic": obs["critic"]}, batch_size=[num_envs])
            a = actor(td)
            if record is not None:  # frame t: the state the action of step t acts on
                n = min(record_envs, num_envs)
                rec["qpos"].append(env.qpos[:n].cpu().numpy().copy())
                rec["qvel"].append(env.qvel[:n].cpu().numpy().copy())
                rec["command"].append(command[:n].cpu().numpy().copy())
            obs, _, terminated, _ = env.step(a)
            err = env.errors_t
            buf["vel_error"][t], buf["yaw_error"][t], buf["hand_error"][t] = err[:, 0], err[:, 1], err[:, 2]
            c = contact.float()
            speed = torch.linalg.norm(ee_vel[:, 2:4, :2], dim=-1)
            buf["foot_slip"][t] = (c * speed).sum(1) / c.sum(1)  # NaN with no foot down
            buf["action_rate"][t] = torch.linalg.norm(action - prev, dim=1)
            prev.copy_(action)
            buf["prior"][t] = prior
            buf["fell"][t] = terminated.float()
            if record is not None:  # the processed action of step t, and whether the episode ended there
                rec["action"].append(action[:n].cpu().numpy().copy())
                rec["done"].append(env.reset_t[:n].cpu().numpy().copy())
    host = {k: v.cpu().numpy() for k, v in buf.items()}
    trace = Trace(dt=dt, scenario=sched, fell=host.pop("fell") > 0.5, **host)
    table = compute_metrics(trace, tuple(names))
    result = EvalResult(table=table, horizon_s=horizon_s, walks_on_command=walks_on_command(table, horizon_s))
    if out_csv is not None:
        result.csv_path = write_table_csv(table, out_csv)
    if record is not None:
        from warploco.export.rollout import write_rollout

        arr = {k: np.stack(v) for k, v in rec.items()}
        result.rollout_path = write_rollout(
            record,
            qpos=arr["qpos"],
            qvel=arr["qvel"],
            command=arr["command"],
            action=arr["action"],
            done=arr["done"].astype(bool),
            env_ids=np.arange(arr["qpos"].shape[1]),
            fps=1.0 / dt,
        )
    return result


def result_dict(r: EvalResult) -> dict:
    d = dataclasses.asdict(r)
    return {k: str(v) if isinstance(v, Path) else v for k, v in d.items()}
