"""The strict evaluation gate: per-scenario steady-state tracking, standing drift, reach, falls with
their upper bound (DESIGN.md: Evaluation). Pure NumPy: both engines (``--engine warp``, the batched
MuJoCo Warp env, and ``--engine mujoco``, C MuJoCo on the CPU) produce a :class:`Trace` and share
every number below.

A **segment** is one goal held for 1-2 s (:func:`warploco.rl.evaluate.goal_schedule`). Its first
``settle_s`` (0.5 s) are the *transient*; the rest is the *steady state*. Per scenario (a row):

    ss_vx, ss_vy, ss_yaw   achieved mean over steady-state steps (heading-frame vx, vy [m/s]; yaw rate [rad/s])
    track_rel_err          max over the commanded (non-zero) components of |ss - cmd| / |cmd|    GATED <= 0.15
    drift_lin, drift_yaw   standing scenarios (every component 0): mean over segments of the norm of
                           the segment's steady-state mean (vx, vy) [m/s] / |mean yaw rate| [rad/s]
                                                                                            GATED <= 0.05 each
    hand_err_ss            reach scenarios: steady-state mean over both hands of |p - p*| [m]  GATED <= 0.05
    fall_rate, fall_ub95   falls / trials and its one-sided 95 % Clopper-Pearson upper bound;
                           trials = segments started alive (scenario rows), env episodes ("all")
                                                                                            GATED ub95 < 0.01
    response_s             median time from a segment's start until the 0.1 s trailing mean of the
                           main commanded component reaches 90 % of it (never reached: counted as
                           the segment's length); reach_frac: share of segments that reached it
    vel_error, yaw_error, hand_error transient-inclusive means over all alive steps (|v_xy - v*|, |yaw - yaw*|,
                           mean hand distance) -- reported, not gated
    foot_slip, action_rate, prior   as before (reported)

The gate passes only when every row passes (:func:`check_gate`); a failure names the scenario and
the metric. Non-commanded components of moving scenarios are reported (``cross_lin``, ``cross_yaw``:
|steady-state mean| of the components commanded 0), not gated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

SCENARIOS: dict[str, tuple[float, float, float, bool]] = {
    "stand": (0.0, 0.0, 0.0, False),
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
"""Scenario -> (vx* [m/s], vy* [m/s], yaw* [rad/s], hand targets from the held-out reach set)."""


@dataclass(frozen=True)
class GateCfg:
    """Thresholds of the strict gate (the evaluation issue's numbers)."""

    settle_s: float = 0.5
    """Transient after each goal change, excluded from the steady state [s]."""
    rel_tol: float = 0.15
    """Steady-state |achieved - commanded| / |commanded| per commanded component."""
    stand_lin: float = 0.05
    """Standing drift, linear [m/s]."""
    stand_yaw: float = 0.05
    """Standing drift, yaw rate [rad/s]."""
    hand: float = 0.05
    """Steady-state reach hand error [m]."""
    fall_ub: float = 0.01
    """The 95 % upper bound of the fall rate must be below this."""
    confidence: float = 0.95
    """One-sided confidence of the fall-rate upper bound."""
    response_frac: float = 0.9
    """Response time: the main component reaches this fraction of its command."""


GATE = GateCfg()


@dataclass
class Trace:
    """Per-step arrays of an evaluation (T steps, E envs), what both engines produce.

    Step ``t``: the goal ``command[t]`` is in the observation the policy acts on (no lag), the engine
    advances one policy step, and the ``base_vel`` / ``hand_pos`` / ... of the state reached are
    recorded. After an env's first fall its values are ignored (any value, NaN included).
    """

    dt: float
    """Policy step [s]."""
    scenario: np.ndarray
    """(T, E) int: index into ``names`` of each env's goal."""
    segment: np.ndarray
    """(T, E) int: segment counter of each env (increases by one at every goal change)."""
    command: np.ndarray
    """(T, E, 9) goal: vx*, vy* [m/s] heading frame, yaw* [rad/s], left / right hand xyz [m]
    (pelvis-relative, heading frame)."""
    base_vel: np.ndarray
    """(T, E, 3) achieved vx, vy [m/s] (pelvis, heading frame) and yaw rate [rad/s] (world z)."""
    hand_pos: np.ndarray
    """(T, E, 6) achieved left / right hand xyz [m], pelvis-relative heading frame."""
    foot_slip: np.ndarray
    """(T, E) mean horizontal speed of the feet in contact [m/s]; NaN when no foot is down."""
    action_rate: np.ndarray
    """(T, E) |a_t - a_{t-1}| (L2 over the joints; the first step against ``last_action`` = 0)."""
    prior: np.ndarray
    """(T, E) motion-prior score phi; NaN where the engine does not compute it."""
    fell: np.ndarray
    """(T, E) bool: the episode ended at this step by a fall or a non-finite state."""
    names: tuple[str, ...] = field(default_factory=lambda: tuple(SCENARIOS))
    """Scenario names of the ``scenario`` indices."""

    def check(self) -> None:
        """``ValueError`` naming the field whose shape does not fit (T, E)."""
        T, E = self.fell.shape
        want = {
            "scenario": (T, E),
            "segment": (T, E),
            "command": (T, E, 9),
            "base_vel": (T, E, 3),
            "hand_pos": (T, E, 6),
            "foot_slip": (T, E),
            "action_rate": (T, E),
            "prior": (T, E),
        }
        for k, shape in want.items():
            got = np.shape(getattr(self, k))
            if got != shape:
                raise ValueError(f"Trace.{k}: shape {got}, expected {shape}")
        if int(np.max(self.scenario, initial=0)) >= len(self.names):
            raise ValueError(f"Trace.scenario: index {int(self.scenario.max())} outside names ({len(self.names)})")


def fall_upper_bound(falls: int, trials: int, confidence: float = 0.95) -> float:
    """One-sided Clopper-Pearson upper bound of a binomial rate (1.0 with no trials).

    The p with ``P(X <= falls | trials, p) = 1 - confidence``, by bisection on the exact binomial CDF.
    """
    if trials <= 0:
        return 1.0
    if falls >= trials:
        return 1.0
    alpha = 1.0 - confidence
    k = np.arange(falls + 1)
    logc = np.array([math.lgamma(trials + 1) - math.lgamma(i + 1) - math.lgamma(trials - i + 1) for i in k])

    def cdf(p: float) -> float:
        if p <= 0.0:
            return 1.0
        if p >= 1.0:
            return 0.0
        return float(np.exp(logc + k * math.log(p) + (trials - k) * math.log1p(-p)).sum())

    lo, hi = falls / trials, 1.0
    for _ in range(80):
        mid = 0.5 * (lo + hi)
        if cdf(mid) > alpha:
            lo = mid
        else:
            hi = mid
    return hi


def _nanmean(x: np.ndarray, mask: np.ndarray) -> float:
    m = mask & np.isfinite(x)
    return float(x[m].mean()) if m.any() else math.nan


def compute_table(trace: Trace, gate: GateCfg = GATE) -> list[dict]:
    """The metrics table: one row per scenario that occurs, then ``"all"`` (see the module docstring).

    Every value is a finite float, an int, a bool, a string or ``None`` (strict JSON).
    """
    trace.check()
    T, E = trace.fell.shape
    dt = trace.dt
    fell = np.asarray(trace.fell, bool)
    alive = (np.cumsum(fell, axis=0) - fell) == 0  # the falling step included
    cmd, vel = np.asarray(trace.command, np.float64), np.asarray(trace.base_vel, np.float64)
    hand_err = 0.5 * (
        np.linalg.norm(trace.hand_pos[..., 0:3] - cmd[..., 3:6], axis=-1)
        + np.linalg.norm(trace.hand_pos[..., 3:6] - cmd[..., 6:9], axis=-1)
    )
    vel_err = np.linalg.norm(vel[..., :2] - cmd[..., :2], axis=-1)
    yaw_err = np.abs(vel[..., 2] - cmd[..., 2])
    # steps since the segment started
    seg = np.asarray(trace.segment)
    new_seg = np.ones((T, E), bool)
    new_seg[1:] = seg[1:] != seg[:-1]
    idx = np.where(new_seg, np.arange(T)[:, None], 0)
    since = np.arange(T)[:, None] - np.maximum.accumulate(idx, axis=0)
    settle = int(round(gate.settle_s / dt))
    steady = alive & (since >= settle)
    # a segment counts only if it ran its full length alive or ended by a fall (not cut by the horizon)
    rows = []
    for k, name in enumerate(trace.names):
        in_k = np.asarray(trace.scenario) == k
        if not in_k.any():
            continue
        c = np.array(SCENARIOS[name][:3]) if name in SCENARIOS else cmd[in_k][0, :3]
        reach = SCENARIOS.get(name, (0, 0, 0, False))[3]
        ss = steady & in_k
        r: dict = {"scenario": name, "cmd_vx": float(c[0]), "cmd_vy": float(c[1]), "cmd_yaw": float(c[2])}
        means = [_nanmean(vel[..., i], ss) for i in range(3)]
        r["ss_vx"], r["ss_vy"], r["ss_yaw"] = means
        r["ss_steps"] = int(ss.sum())
        commanded = [i for i in range(3) if c[i] != 0.0]
        rel = [abs(means[i] - c[i]) / abs(c[i]) for i in commanded]
        r["track_rel_err"] = max(rel) if commanded and all(np.isfinite(rel)) else (math.nan if commanded else None)
        zero = [i for i in range(3) if c[i] == 0.0]
        lin_zero = [i for i in zero if i < 2]
        r["cross_lin"] = float(np.linalg.norm([means[i] for i in lin_zero])) if commanded and lin_zero else None
        r["cross_yaw"] = abs(means[2]) if commanded and 2 in zero else None
        if not commanded:  # standing: per-segment drift
            dl, dy = _segment_drift(vel, seg, ss)
            r["drift_lin"], r["drift_yaw"] = dl, dy
        else:
            r["drift_lin"] = r["drift_yaw"] = None
        r["hand_err_ss"] = _nanmean(hand_err, ss) if reach else None
        starts = new_seg & in_k & alive
        trials = int(starts.sum())
        falls = int((fell & in_k & alive).sum())
        r["falls"], r["trials"], r["trial_unit"] = falls, trials, "segment"
        r["fall_rate"] = falls / trials if trials else math.nan
        r["fall_ub95"] = fall_upper_bound(falls, trials, gate.confidence)
        if commanded:
            main = max(commanded, key=lambda i: abs(c[i]) / (0.6 if i == 2 else 1.0))
            r["response_s"], r["reach_frac"] = _response(vel[..., main], c[main], seg, in_k, alive, since, dt, gate)
        else:
            r["response_s"] = r["reach_frac"] = None
        live = in_k & alive
        r["vel_error"], r["yaw_error"], r["hand_error"] = (_nanmean(x, live) for x in (vel_err, yaw_err, hand_err))
        r["foot_slip"] = _nanmean(np.asarray(trace.foot_slip, np.float64), live)
        r["action_rate"] = _nanmean(np.asarray(trace.action_rate, np.float64), live)
        r["prior"] = _nanmean(np.asarray(trace.prior, np.float64), live)
        r["episode_length_s"] = None
        rows.append(r)
    falls_env = int(fell.any(axis=0).sum())
    a: dict = {"scenario": "all", "cmd_vx": None, "cmd_vy": None, "cmd_yaw": None}
    for key in ("ss_vx", "ss_vy", "ss_yaw", "track_rel_err", "cross_lin", "cross_yaw", "drift_lin", "drift_yaw"):
        a[key] = None
    a["ss_steps"] = int(steady.sum())
    a["hand_err_ss"] = None
    a["falls"], a["trials"], a["trial_unit"] = falls_env, E, "episode"
    a["fall_rate"] = falls_env / E
    a["fall_ub95"] = fall_upper_bound(falls_env, E, gate.confidence)
    a["response_s"] = a["reach_frac"] = None
    a["vel_error"], a["yaw_error"], a["hand_error"] = (_nanmean(x, alive) for x in (vel_err, yaw_err, hand_err))
    a["foot_slip"] = _nanmean(np.asarray(trace.foot_slip, np.float64), alive)
    a["action_rate"] = _nanmean(np.asarray(trace.action_rate, np.float64), alive)
    a["prior"] = _nanmean(np.asarray(trace.prior, np.float64), alive)
    a["episode_length_s"] = float(alive.sum(axis=0).mean()) * dt
    rows.append(a)
    for r in rows:  # strict JSON: NaN -> None
        for key, v in r.items():
            if isinstance(v, float) and not math.isfinite(v):
                r[key] = None
    for r in rows:
        r["failed"] = failures_of_row(r, gate)
        r["pass"] = not r["failed"]
    return rows


def _segment_key(seg: np.ndarray, t_idx: np.ndarray, e_idx: np.ndarray) -> np.ndarray:
    """One integer per (env, segment) of the steps ``(t_idx, e_idx)``."""
    return e_idx.astype(np.int64) * (int(seg.max()) + 1) + seg[t_idx, e_idx]


def _segment_drift(vel: np.ndarray, seg: np.ndarray, ss: np.ndarray) -> tuple[float | None, float | None]:
    """Mean over segments of the norm of each segment's steady-state mean (vx, vy), and of |mean yaw|."""
    t_idx, e_idx = np.nonzero(ss)
    if len(t_idx) == 0:
        return None, None
    key = _segment_key(seg, t_idx, e_idx)
    uniq, inv = np.unique(key, return_inverse=True)
    n = np.bincount(inv).astype(np.float64)
    v = vel[t_idx, e_idx]
    mean = np.stack([np.bincount(inv, weights=v[:, i]) / n for i in range(3)], axis=1)
    return float(np.linalg.norm(mean[:, :2], axis=1).mean()), float(np.abs(mean[:, 2]).mean())


def _response(x, target, seg, in_k, alive, since, dt, gate: GateCfg) -> tuple[float | None, float | None]:
    """Median response time over the scenario's segments (censored at the segment's length) and the
    share of segments whose 0.1 s trailing mean of ``x`` reached ``response_frac`` of ``target``
    (segments cut by the horizon are left out)."""
    T, E = x.shape
    w = max(1, int(round(0.1 / dt)))
    xs = np.where(np.isfinite(x), x, 0.0)
    cs = np.cumsum(np.concatenate([np.zeros((1, E)), xs], axis=0), axis=0)
    lo = np.maximum(np.arange(T)[:, None] - np.minimum(since, w - 1), 0)
    trailing = (cs[np.arange(T)[:, None] + 1, np.arange(E)] - cs[lo, np.arange(E)]) / (np.arange(T)[:, None] + 1 - lo)
    full = since >= w - 1  # a whole 0.1 s window inside the segment (one lucky step is no response)
    ok = (np.sign(target) * trailing >= gate.response_frac * abs(target)) & in_k & alive & full
    t_idx, e_idx = np.nonzero(in_k)
    key = _segment_key(seg, t_idx, e_idx)
    uniq, inv = np.unique(key, return_inverse=True)
    n_seg = len(uniq)
    length = np.bincount(inv, minlength=n_seg)
    first_since = np.full(n_seg, np.iinfo(np.int64).max)
    np.minimum.at(first_since, inv, since[t_idx, e_idx])
    started_alive = np.zeros(n_seg, bool)
    is_start = since[t_idx, e_idx] == first_since[inv]
    started_alive[inv[is_start]] = alive[t_idx[is_start], e_idx[is_start]]
    hit_since = np.full(n_seg, np.iinfo(np.int64).max)
    h = ok[t_idx, e_idx]
    np.minimum.at(hit_since, inv[h], since[t_idx[h], e_idx[h]])
    reached = hit_since < np.iinfo(np.int64).max
    # segments cut by the horizon are left out (their length is not the goal's)
    last_key = _segment_key(seg, np.full(E, T - 1), np.arange(E))
    started_alive &= ~np.isin(uniq, last_key)
    times = np.where(reached, (hit_since - first_since + 1) * dt, length * dt)[started_alive]
    if times.size == 0:
        return None, None
    return float(np.median(times)), float(reached[started_alive].mean())


def failures_of_row(r: dict, gate: GateCfg = GATE) -> list[str]:
    """The gated metrics a row fails, by name (a metric that is missing where it is gated fails)."""
    out = []
    if r["scenario"] != "all":
        c = (r["cmd_vx"], r["cmd_vy"], r["cmd_yaw"])
        if any(v != 0.0 for v in c):
            if r["track_rel_err"] is None or not r["track_rel_err"] <= gate.rel_tol:
                out.append("track_rel_err")
        else:
            if r["drift_lin"] is None or not r["drift_lin"] <= gate.stand_lin:
                out.append("drift_lin")
            if r["drift_yaw"] is None or not r["drift_yaw"] <= gate.stand_yaw:
                out.append("drift_yaw")
        if SCENARIOS.get(r["scenario"], (0, 0, 0, False))[3]:
            if r["hand_err_ss"] is None or not r["hand_err_ss"] <= gate.hand:
                out.append("hand_err_ss")
    if not r["fall_ub95"] < gate.fall_ub:
        out.append("fall_ub95")
    return out


@dataclass
class GateResult:
    passed: bool
    failures: list[tuple[str, str]]
    """(scenario, metric) of every failing check."""
    missing: list[str]
    """Scenarios of :data:`SCENARIOS` absent from the table (a missing scenario fails the gate)."""

    def summary(self) -> str:
        if self.passed:
            return "strict gate: PASS (every scenario)"
        parts = [f"{s}:{m}" for s, m in self.failures] + [f"{s}:missing" for s in self.missing]
        return "strict gate: FAIL (" + ", ".join(parts) + ")"


def check_gate(table: list[dict], gate: GateCfg = GATE) -> GateResult:
    """Pass only when every scenario of :data:`SCENARIOS` is in the table and every row passes."""
    failures = [(r["scenario"], m) for r in table for m in failures_of_row(r, gate)]
    present = {r["scenario"] for r in table}
    missing = [s for s in SCENARIOS if s not in present]
    return GateResult(passed=not failures and not missing, failures=failures, missing=missing)


TABLE_COLUMNS = (
    ("scenario", "s"),
    ("cmd_vx", "+.2f"),
    ("cmd_vy", "+.2f"),
    ("cmd_yaw", "+.2f"),
    ("ss_vx", "+.3f"),
    ("ss_vy", "+.3f"),
    ("ss_yaw", "+.3f"),
    ("track_rel_err", ".3f"),
    ("drift_lin", ".3f"),
    ("drift_yaw", ".3f"),
    ("hand_err_ss", ".3f"),
    ("fall_rate", ".4f"),
    ("fall_ub95", ".4f"),
    ("trials", "d"),
    ("response_s", ".2f"),
    ("vel_error", ".3f"),
    ("yaw_error", ".3f"),
    ("hand_error", ".3f"),
    ("foot_slip", ".3f"),
    ("action_rate", ".3f"),
    ("prior", ".3f"),
    ("episode_length_s", ".2f"),
    ("pass", "s"),
)
"""Columns of the printed / CSV table and their formats."""


def format_table(table: list[dict]) -> str:
    """The table as aligned text; a gated metric that fails is marked ``*``; ``-`` = not applicable."""
    heads = [c for c, _ in TABLE_COLUMNS]
    width = {c: max(len(c), 7) for c in heads}
    width["scenario"] = 12
    lines = ["  ".join(f"{c:<{width[c]}}" if c == "scenario" else f"{c:>{width[c]}}" for c in heads)]
    for r in table:
        cells = []
        for c, fmt in TABLE_COLUMNS:
            v = r.get(c)
            if c == "pass":
                s = "PASS" if v else "FAIL"
            elif v is None:
                s = "-"
            elif fmt == "s":
                s = str(v)
            else:
                s = format(v, fmt) + ("*" if c in r.get("failed", ()) else "")
            cells.append(f"{s:<{width[c]}}" if c == "scenario" else f"{s:>{width[c]}}")
        lines.append("  ".join(cells))
    return "\n".join(lines)
