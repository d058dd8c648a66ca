"""rl/gate.py: the strict gate fails every scripted bad policy, naming the scenario and metric, and passes
a perfect one; the fall-rate upper bound, the response time and the drift on hand-computed cases."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

from warploco.kernels.commands import default_hand_positions
from warploco.rl import evaluate as ev
from warploco.rl import gate as g

DT = 0.02
E, T = 320, 1000  # 20 s; ~13 segments per env, >= 300 segments per scenario (the fall bound < 1 %)


@pytest.fixture(scope="module")
def schedule():
    return ev.build_schedule(E, T, DT, seed=5, targets=ev.reach_targets(32, seed=5))


def _trace(s, *, speed=1.0, yaw=1.0, hands="target", yaw_drift=0.0, falls=None, noise=0.0, seed=0):
    """A scripted rollout of the schedule: velocities = ``speed`` x commanded (yaw x ``yaw``), hands
    at the targets (or the default pose), a standing yaw drift, falls at the (t, e) in ``falls``."""
    rng = np.random.default_rng(seed)
    T, E = s.scenario.shape
    cmd = s.command.astype(np.float64)
    vel = cmd[..., :3].copy()
    vel[..., :2] *= speed
    vel[..., 2] *= yaw
    standing = np.all(cmd[..., :3] == 0.0, axis=-1)
    vel[..., 2] += np.where(standing, yaw_drift, 0.0)
    vel += noise * rng.standard_normal(vel.shape)
    if hands == "target":
        hand = cmd[..., 3:9].copy()
    else:
        hand = np.broadcast_to(default_hand_positions().reshape(6), cmd[..., 3:9].shape).copy()
    fell = np.zeros((T, E), bool)
    if falls is not None:
        fell[falls] = True
    return g.Trace(
        dt=DT,
        scenario=s.scenario,
        segment=s.segment,
        command=s.command,
        base_vel=vel,
        hand_pos=hand,
        foot_slip=np.full((T, E), 0.01),
        action_rate=np.full((T, E), 0.2),
        prior=np.full((T, E), math.nan),
        fell=fell,
    )


def _fails(trace) -> set[tuple[str, str]]:
    table = g.compute_table(trace)
    res = g.check_gate(table)
    assert res.passed == (not res.failures and not res.missing)
    return set(res.failures)


MOVING = ("walk_0.5", "walk_1.0", "backward", "side_left", "side_right", "turn_left", "turn_right", "walk_reach")


def test_perfect_trace_passes(schedule):
    tr = _trace(schedule, noise=0.02)
    table = g.compute_table(tr)
    res = g.check_gate(table)
    assert res.passed, res.summary()
    assert {r["scenario"] for r in table} == set(g.SCENARIOS) | {"all"}
    for r in table[:-1]:
        assert r["trials"] >= 299 and r["fall_ub95"] < 0.01
    json.dumps(table, allow_nan=False)  # strict JSON


def test_standing_still_fails_every_moving_scenario(schedule):
    f = _fails(_trace(schedule, speed=0.0, yaw=0.0))
    assert {(s, "track_rel_err") for s in MOVING} <= f
    assert not any(s in ("stand", "stand_reach") for s, _ in f)


@pytest.mark.parametrize("speed", [0.3, 0.5])
def test_slow_policy_fails_the_walking_rows(schedule, speed):
    f = _fails(_trace(schedule, speed=speed))
    lin = {s for s in MOVING if not s.startswith("turn")}
    assert {(s, "track_rel_err") for s in lin} == f  # turning is still tracked


def test_86_percent_speed_passes_and_84_fails(schedule):
    assert not _fails(_trace(schedule, speed=0.86))
    assert ("walk_1.0", "track_rel_err") in _fails(_trace(schedule, speed=0.84))


def test_never_turning_fails_the_turn_rows(schedule):
    assert _fails(_trace(schedule, yaw=0.0)) == {("turn_left", "track_rel_err"), ("turn_right", "track_rel_err")}


def test_hands_left_at_default_fail_the_reach_rows(schedule):
    assert _fails(_trace(schedule, hands="default")) == {("walk_reach", "hand_err_ss"), ("stand_reach", "hand_err_ss")}


def test_standing_yaw_drift_fails(schedule):
    assert _fails(_trace(schedule, yaw_drift=0.1)) == {("stand", "drift_yaw"), ("stand_reach", "drift_yaw")}
    assert not _fails(_trace(schedule, yaw_drift=0.04))


def test_two_percent_falls_fail(schedule):
    rng = np.random.default_rng(1)
    # 2 % of the episodes fall, at random times: the episode row fails
    envs = rng.choice(E, size=int(0.02 * E), replace=False)
    f = _fails(_trace(schedule, falls=(rng.integers(0, T, size=len(envs)), envs)))
    assert ("all", "fall_ub95") in f
    # 2 % of the turn_left segments end in a fall: that scenario fails
    tl = list(g.SCENARIOS).index("turn_left")
    seg_end = np.ones((T, E), bool)
    seg_end[:-1] = schedule.segment[1:] != schedule.segment[:-1]
    t_idx, e_idx = np.nonzero(seg_end & (schedule.scenario == tl))
    keep = np.unique(e_idx, return_index=True)[1]  # one fall per env at most (first episodes)
    t_idx, e_idx = t_idx[keep], e_idx[keep]
    n = int(math.ceil(0.02 * (schedule.scenario[np.r_[np.ones((1, E), bool), seg_end[:-1]]] == tl).sum()))
    f = _fails(_trace(schedule, falls=(t_idx[:n], e_idx[:n])))
    assert ("turn_left", "fall_ub95") in f


def test_too_few_trials_fail_the_fall_bound():
    s = ev.build_schedule(16, 250, DT, seed=2, targets=ev.reach_targets(8, seed=2))
    f = _fails(_trace(s, noise=0.0))
    assert ("all", "fall_ub95") in f  # 16 episodes, no fall: the bound is 17 %, not < 1 %


def test_fall_upper_bound_clopper_pearson():
    assert g.fall_upper_bound(0, 299) < 0.01 < g.fall_upper_bound(0, 298)  # 1 - 0.05 ** (1 / n)
    assert g.fall_upper_bound(0, 299) == pytest.approx(1 - 0.05 ** (1 / 299), rel=1e-9)
    assert g.fall_upper_bound(2, 100) == pytest.approx(0.0616, abs=2e-4)  # tabulated exact bound
    assert g.fall_upper_bound(0, 0) == 1.0 and g.fall_upper_bound(3, 3) == 1.0


def test_response_time_of_a_delayed_step():
    # every segment: 0 for 10 steps (0.2 s), then the command. The 0.1 s (5-step) trailing mean
    # reaches 90 % on the 5th commanded step: 15 steps = 0.30 s.
    s = ev.build_schedule(40, 400, DT, seed=3, targets=ev.reach_targets(8, seed=3))
    tr = _trace(s)
    seg = s.segment
    start = np.ones(seg.shape, bool)
    start[1:] = seg[1:] != seg[:-1]
    idx = np.where(start, np.arange(seg.shape[0])[:, None], 0)
    since = np.arange(seg.shape[0])[:, None] - np.maximum.accumulate(idx, axis=0)
    tr.base_vel[since < 10] = 0.0
    table = {r["scenario"]: r for r in g.compute_table(tr)}
    assert table["walk_1.0"]["response_s"] == pytest.approx(0.30)
    assert table["turn_left"]["response_s"] == pytest.approx(0.30)
    assert table["walk_1.0"]["reach_frac"] == 1.0
    assert table["stand"]["response_s"] is None
    # one step at the command right after the change is no response: the window must be whole
    tr.base_vel[since == 0] = tr.command[since == 0][:, :3]
    table = {r["scenario"]: r for r in g.compute_table(tr)}
    assert table["walk_1.0"]["response_s"] == pytest.approx(0.30)


def test_drift_is_per_segment_not_pooled(schedule):
    # standing segments drifting +-0.1 m/s in alternating directions: the pooled mean cancels, the gate does not
    tr = _trace(schedule)
    standing = np.all(schedule.command[..., :3] == 0.0, axis=-1)
    sign = np.where(schedule.segment % 2 == 0, 1.0, -1.0)
    tr.base_vel[..., 0] += np.where(standing, 0.1 * sign, 0.0)
    table = {r["scenario"]: r for r in g.compute_table(tr)}
    assert abs(table["stand"]["ss_vx"]) < 0.03
    assert table["stand"]["drift_lin"] == pytest.approx(0.1, abs=1e-6)
    assert "drift_lin" in table["stand"]["failed"]


def test_settle_window_excludes_the_transient(schedule):
    tr = _trace(schedule)
    seg = schedule.segment
    start = np.ones(seg.shape, bool)
    start[1:] = seg[1:] != seg[:-1]
    idx = np.where(start, np.arange(T)[:, None], 0)
    since = np.arange(T)[:, None] - np.maximum.accumulate(idx, axis=0)
    tr.base_vel[since < 20] = 0.0  # still at rest for the first 0.4 s of every goal: steady state unaffected
    table = {r["scenario"]: r for r in g.compute_table(tr)}
    assert g.check_gate(list(table.values())).passed
    assert table["walk_1.0"]["vel_error"] > 0.2  # the transient metric sees it


def test_missing_scenario_fails_and_the_table_prints(schedule):
    table = [r for r in g.compute_table(_trace(schedule)) if r["scenario"] != "turn_right"]
    res = g.check_gate(table)
    assert not res.passed and res.missing == ["turn_right"] and "turn_right:missing" in res.summary()
    text = g.format_table(g.compute_table(_trace(schedule, yaw=0.0)))
    line = next(x for x in text.splitlines() if x.startswith("turn_left"))
    assert "*" in line and "FAIL" in line


def test_trace_shape_errors_name_the_field(schedule):
    tr = _trace(schedule)
    tr.hand_pos = tr.hand_pos[..., :3]
    with pytest.raises(ValueError, match="Trace.hand_pos"):
        g.compute_table(tr)


def test_eval_seed_is_held_out():
    assert ev.eval_seed_for(0) != 0 and ev.eval_seed_for(1) != 1
    with pytest.raises(ValueError, match="training seed"):
        ev.check_eval_seed(3, 3, "model.pt")
    ev.check_eval_seed(ev.eval_seed_for(3), 3, "model.pt")


def test_reach_targets_in_the_documented_band():
    t = ev.reach_targets(50, seed=11)
    assert t.shape == (50, 2, 3)
    d = np.linalg.norm(t - default_hand_positions()[None], axis=-1).mean(axis=1)
    assert d.min() >= ev.REACH_MIN_DISTANCE and d.max() <= ev.REACH_MAX_DISTANCE
    assert np.array_equal(t, ev.reach_targets(50, seed=11))
    assert not np.allclose(t, ev.reach_targets(50, seed=12))
