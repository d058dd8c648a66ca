"""rl/evaluate.py: the metrics table equals hand-computed values on a scripted rollout; the schedule; the
tiny chain train -> checkpoint -> eval -> record through the CLI."""

from __future__ import annotations

import math

import numpy as np
import pytest

from warploco.rl import evaluate as ev


def _scripted():
    """2 envs x 6 steps, scenarios 0 (walk_0.5) then 5 (turn_left); env 1 falls at step 3."""
    T, E = 6, 2
    z = lambda v=0.0: np.full((T, E), v, dtype=np.float64)  # noqa: E731
    scen = np.array([[0, 0], [0, 0], [0, 0], [5, 5], [5, 5], [5, 5]])
    vel = z()
    vel[:, 0] = [0.1, 0.2, 0.3, 0.4, 0.5, 0.6]
    vel[:, 1] = [1.0, 1.0, 1.0, 2.0, 9.0, 9.0]  # steps 4, 5 of env 1 come after its fall: ignored
    yaw = z(0.5)
    hand = z(0.02)
    slip = z(0.1)
    slip[2, 0] = np.nan  # no foot down at that step: left out of the mean
    rate = z(1.0)
    prior = z(0.8)
    fell = np.zeros((T, E), bool)
    fell[3, 1] = True
    fell[5, 1] = True  # a second episode's fall: not counted
    return ev.Trace(
        dt=0.5,
        scenario=scen,
        vel_error=vel,
        yaw_error=yaw,
        hand_error=hand,
        foot_slip=slip,
        action_rate=rate,
        prior=prior,
        fell=fell,
    )


def test_metrics_equal_hand_computed_values():
    table = {r["scenario"]: r for r in ev.compute_metrics(_scripted())}
    assert list(table) == ["walk_0.5", "turn_left", "all"]
    walk, turn, all_ = table["walk_0.5"], table["turn_left"], table["all"]
    # walk_0.5: steps 0-2 of both envs
    assert walk["vel_error"] == pytest.approx((0.1 + 0.2 + 0.3 + 1.0 * 3) / 6)
    assert walk["foot_slip"] == pytest.approx(0.1) and walk["steps"] == 6
    assert walk["fall_rate"] == 0.0  # 2 segments started, no fall
    # turn_left: env 0 steps 3-5, env 1 step 3 (its falling step)
    assert turn["vel_error"] == pytest.approx((0.4 + 0.5 + 0.6 + 2.0) / 4) and turn["steps"] == 4
    assert turn["fall_rate"] == pytest.approx(1 / 2)
    assert math.isnan(turn["episode_length_s"])
    # all: 10 alive steps; env 0 lasts 6 steps, env 1 4 steps (the falling step included), dt 0.5 s
    assert all_["steps"] == 10 and all_["fall_rate"] == pytest.approx(0.5)
    assert all_["episode_length_s"] == pytest.approx((6 + 4) / 2 * 0.5)
    assert all_["vel_error"] == pytest.approx((2.1 + 3.0 + 2.0) / 10)
    assert all_["foot_slip"] == pytest.approx(0.1) and all_["prior"] == pytest.approx(0.8)
    assert all_["action_rate"] == pytest.approx(1.0) and all_["yaw_error"] == pytest.approx(0.5)
    assert not ev.walks_on_command(list(table.values()), horizon_s=3.0)


def test_walks_on_command_gate():
    row = {"scenario": "all", "vel_error": 0.2, "yaw_error": 0.2, "fall_rate": 0.01, "episode_length_s": 19.0}
    assert ev.walks_on_command([row], 20.0)
    assert not ev.walks_on_command([{**row, "episode_length_s": 17.9}], 20.0)
    assert not ev.walks_on_command([{**row, "vel_error": 0.26}], 20.0)


def test_schedule_segments_last_one_to_two_seconds():
    scen, target = ev.goal_schedule(num_envs=20, horizon=500, dt=0.02, seed=4, num_targets=7)
    again = ev.goal_schedule(num_envs=20, horizon=500, dt=0.02, seed=4, num_targets=7)
    np.testing.assert_array_equal(scen, again[0])
    assert set(scen[0]) == set(range(len(ev.SCENARIOS)))  # every scenario is someone's first
    for e in range(20):
        change = np.flatnonzero(np.diff(scen[:, e]) != 0) + 1
        lengths = np.diff(np.concatenate([[0], change]))
        assert lengths.min() >= 50 and lengths.max() <= 100  # 1-2 s at 50 Hz
        seg_t = np.split(target[:, e], change)
        assert all(len(set(s)) == 1 for s in seg_t) and target.max() < 7


def test_tiny_chain_train_checkpoint_eval_record(tmp_path, capsys):
    from warploco.cli import main
    from warploco.export.rollout import load_rollout

    run = tmp_path / "run"
    main(["train", "--preset", "tiny", "--out", str(run), "--device", "cpu"])
    ckpt = run / "model_3.pt"
    assert ckpt.is_file() and (run / "train.csv").is_file()
    rollout = tmp_path / "rollout.npz"
    main(
        [
            "eval",
            "--checkpoint",
            str(ckpt),
            "--num-envs",
            "9",
            "--horizon-s",
            "1.0",
            "--device",
            "cpu",
            "--record",
            str(rollout),
            "--record-envs",
            "2",
        ]
    )
    out = capsys.readouterr().out
    assert "walk_0.5" in out and "walks on command" in out
    assert (run / "eval.csv").read_text().splitlines()[0].startswith("scenario,vel_error")
    r = load_rollout(rollout)
    assert r.qpos.shape == (50, 2, 26) and r.action.shape == (50, 2, 19)
