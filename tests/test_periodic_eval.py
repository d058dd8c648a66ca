"""rl/periodic_eval.py: when it evaluates, that a re-seeded evaluation repeats exactly, that an
untrained actor fails the gate, and steps-to-gate (confirmed by the next evaluation, else censored)."""

from __future__ import annotations

import csv
from types import SimpleNamespace

import pytest

from warploco.rl import periodic_eval as pe


def test_steps_to_gate_needs_a_confirmed_pass():
    rows = [{"updates": u, "env_steps": 100 * u, "wall_s": u, "passed": p} for u, p in enumerate([0, 1, 0, 1, 1, 1], 1)]
    got = pe.steps_to_gate(rows)
    assert got == {"env_steps": 400, "wall_s": 4.0, "updates": 4, "confirmed_at_env_steps": 500, "censored": False}
    lone = pe.steps_to_gate(rows[:4])  # the pass at 400 is not confirmed yet
    assert lone["censored"] and lone["env_steps"] is None and lone["single_pass_unconfirmed"]
    assert lone["last_env_steps"] == 400
    assert pe.steps_to_gate([])["censored"]


@pytest.fixture(scope="module")
def tiny():
    from warploco.rl import presets
    from warploco.rl.checkpoint import make_actor

    cfg = presets.get_preset("tiny")
    return cfg, make_actor(cfg.runner).eval()


def test_periodic_eval_schedule_and_repeatability(tiny, tmp_path):
    cfg, actor = tiny
    out = tmp_path / "eval_periodic.csv"
    p = pe.PeriodicEval(
        every=1000, env_cfg=cfg.env, runner_cfg=cfg.runner, train_seed=3, out_csv=out, num_envs=6, horizon_s=0.4
    )
    runner = SimpleNamespace(updates=0, _learn_end=10, alg=SimpleNamespace(get_policy=lambda: actor))
    for u, steps in ((1, 400), (2, 800), (3, 1200), (4, 1600), (5, 2100)):
        runner.updates = u
        p(runner, {"env_steps": steps, "wall_s": 0.1 * u})
    assert [r["env_steps"] for r in p.rows] == [1200, 2100]  # the first update at or past each 1000
    a, b = p.rows
    for k in ("passed", "fall_rate", "vel_error", "yaw_error", "episode_length_s", "failures"):
        assert a[k] == b[k]  # same actor, re-seeded env: the same numbers
    assert a["passed"] == 0 and "fall_ub95" in a["failures"]  # 6 envs can never bound falls below 1 %
    assert p.seed != 3
    runner.updates = 10  # the last update of the call: evaluated even off the grid
    p(runner, {"env_steps": 2300, "wall_s": 1.0})
    assert len(p.rows) == 3
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert [int(r["env_steps"]) for r in rows] == [1200, 2100, 2300] and list(rows[0]) == list(pe.COLUMNS)
    again = pe.PeriodicEval(
        every=1000, env_cfg=cfg.env, runner_cfg=cfg.runner, train_seed=3, out_csv=out, num_envs=6, horizon_s=0.4
    )
    assert len(again.rows) == 3 and again._next == 3000  # a resumed run continues the grid


def test_bad_arguments():
    with pytest.raises(ValueError, match="eval-every"):
        pe.PeriodicEval(every=0, env_cfg=None, runner_cfg=None, train_seed=0, out_csv=None)
