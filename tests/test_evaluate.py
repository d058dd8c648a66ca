"""rl/evaluate.py: the schedule; no one-step command lag; held-out eval seeds; the tiny chain
train -> checkpoint -> eval (warp engine) -> record through the CLI, strict JSON out."""

from __future__ import annotations

import json

import numpy as np
import pytest

from warploco.rl import evaluate as ev
from warploco.rl import gate as g


def test_schedule_segments_last_one_to_two_seconds():
    scen, target, seg = ev.goal_schedule(num_envs=20, horizon=500, dt=0.02, seed=4, num_targets=7)
    again = ev.goal_schedule(num_envs=20, horizon=500, dt=0.02, seed=4, num_targets=7)
    np.testing.assert_array_equal(scen, again[0])
    assert set(scen[0]) == set(range(len(ev.SCENARIOS)))  # every scenario is someone's first
    for e in range(20):
        change = np.flatnonzero(np.diff(seg[:, e]) != 0) + 1
        assert np.array_equal(change, np.flatnonzero(np.diff(scen[:, e]) != 0) + 1)
        lengths = np.diff(np.concatenate([[0], change]))
        assert lengths.min() >= 50 and lengths.max() <= 100  # 1-2 s at 50 Hz
        seg_t = np.split(target[:, e], change)
        assert all(len(set(s)) == 1 for s in seg_t) and target.max() < 7


def test_build_schedule_commands():
    targets = ev.reach_targets(8, seed=1)
    s = ev.build_schedule(30, 300, 0.02, seed=1, targets=targets)
    names = list(g.SCENARIOS)
    from warploco.kernels.commands import default_hand_positions

    rest = default_hand_positions().reshape(6)
    for k, n in enumerate(names):
        m = s.scenario == k
        np.testing.assert_allclose(s.command[m][:, :3], np.tile(g.SCENARIOS[n][:3], (m.sum(), 1)), atol=1e-7)
        hands = s.command[m][:, 3:]
        if g.SCENARIOS[n][3]:
            d = np.min(np.linalg.norm(hands[:, None] - targets.reshape(1, -1, 6), axis=-1), axis=1)
            assert d.max() < 1e-6  # every reach goal is a row of the held-out set
        else:
            np.testing.assert_allclose(hands, np.tile(rest, (len(hands), 1)), atol=1e-6)


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    from warploco.cli import main

    run = tmp_path_factory.mktemp("evalrun") / "run"
    main(["train", "--preset", "tiny", "--out", str(run), "--device", "cpu"])
    ckpts = sorted(run.glob("model_*.pt"), key=lambda p: int(p.stem.split("_")[1]))
    return ckpts[-1]


def test_no_command_lag(tiny_run):
    """The goal of step t is in the observation the policy acts on at step t (also the first step)."""
    import torch

    from warploco.kernels import observations as k_obs
    from warploco.rl.checkpoint import load_checkpoint

    seen = []

    def spy(td):
        seen.append(td["policy"][:, k_obs.POLICY_SLICES["command"]].clone())
        return torch.zeros(td.batch_size[0], 19)

    horizon_s = 0.6
    r = ev.evaluate(tiny_run, num_envs=10, horizon_s=horizon_s, device="cpu", policy=spy)
    cfg = load_checkpoint(tiny_run).env_cfg
    T = int(round(horizon_s / cfg.policy_dt))
    s = ev.build_schedule(10, T, cfg.policy_dt, r.seed, ev.reach_targets(64, r.seed))
    sc = cfg.observations.command_scale
    scale = np.array([sc[0], sc[1], sc[2]] + [sc[3]] * 6, np.float32)
    got = torch.stack(seen).numpy()
    np.testing.assert_allclose(got, s.command * scale, atol=1e-5)


def test_eval_seed_equal_to_training_seed_is_refused(tiny_run, tmp_path):
    from warploco.cli import main

    out = tmp_path / "e.csv"
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--checkpoint", str(tiny_run), "--seed", "0", "--device", "cpu", "--out", str(out)])
    assert exc.value.code == 2
    assert not out.exists() and not out.with_suffix(".json").exists()


def test_tiny_chain_eval_record(tiny_run, tmp_path, capsys):
    from warploco.cli import main
    from warploco.export.rollout import load_rollout

    rollout = tmp_path / "rollout.npz"
    out = tmp_path / "eval.csv"
    args = ["eval", "--checkpoint", str(tiny_run), "--num-envs", "10", "--horizon-s", "1.0", "--device", "cpu"]
    main([*args, "--out", str(out), "--record", str(rollout), "--record-envs", "2"])
    text = capsys.readouterr().out
    assert "stand_reach" in text and "strict gate: FAIL" in text  # an untrained policy fails it
    assert out.read_text().splitlines()[0].startswith("scenario,cmd_vx")
    res = json.loads(out.with_suffix(".json").read_text())  # strict JSON (no NaN tokens)
    assert res["engine"] == "warp" and res["seed"] == ev.eval_seed_for(0) and res["walks_on_command"] is False
    assert any(m == "fall_ub95" for _, m in res["gate"]["failures"])
    r = load_rollout(rollout)
    assert r.qpos.shape == (50, 2, 26) and r.action.shape == (50, 2, 19)


@pytest.mark.parametrize(
    "extra, msg",
    [
        (["--record", "r.txt"], "npz"),
        (["--record", "r.npz", "--record-envs", "20"], "record-envs"),
        (["--engine", "bullet"], "engine"),
        (["--out", "."], "is a folder"),
        (["--out", "r.json"], ".csv"),
        (["--out", "assets/h1_usd/e.csv"], "committed assets"),
    ],
)
def test_eval_bad_arguments(tiny_run, tmp_path, caplog, extra, msg):
    from warploco.cli import main

    extra = [str(tmp_path / x) if x.startswith("r.") or x == "." else x for x in extra]
    if "assets/h1_usd/e.csv" in extra:
        from warploco import assets

        extra[extra.index("assets/h1_usd/e.csv")] = str(assets.ASSET_DIR / "e.csv")
    with pytest.raises(SystemExit) as exc:
        main(["eval", "--checkpoint", str(tiny_run), "--num-envs", "4", "--device", "cpu", *extra])
    assert exc.value.code == 2
    assert msg in caplog.text
    assert not list(tmp_path.iterdir())  # nothing written


def test_mujoco_engine_shards_equal_one_process(tiny_run):
    """The C MuJoCo engine split over 2 worker processes gives the same table as 1 process."""
    kw = dict(engine="mujoco", num_envs=4, horizon_s=0.4)
    one = ev.evaluate(tiny_run, **kw)
    two = ev.evaluate(tiny_run, workers=2, **kw)
    assert one.engine == "mujoco" and len(one.table) == len(two.table)
    for r1, r2 in zip(one.table, two.table, strict=True):  # the policy's batch differs: float rounding only
        assert r1.keys() == r2.keys()
        for k, v in r1.items():
            if isinstance(v, float):
                assert r2[k] == pytest.approx(v, rel=1e-4, abs=1e-6), (r1["scenario"], k)
            else:
                assert r2[k] == v, (r1["scenario"], k)


def test_reach_targets_outside_the_training_box_are_noted():
    t = ev.reach_targets(20, seed=4)
    flat = t.reshape(-1, 6)
    box = {"min": flat.min(0).tolist(), "max": flat.max(0).tolist(), "axes": list("abcdef"), "source": "s"}
    assert ev.reach_outside_training(t, box) == []
    narrow = {**box, "max": (flat.max(0) - np.r_[0.05, 0, 0, 0, 0, 0]).tolist()}
    (note,) = ev.reach_outside_training(t, narrow)
    assert "outside the training hand-goal box" in note and "axes a" in note
    assert "unknown" in ev.reach_outside_training(t, None)[0]
