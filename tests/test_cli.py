"""Smoke tests of the public commands that the other test files do not run (assets, bench, demo)."""

from __future__ import annotations

import json

import pytest

from warploco.cli import main


def test_help_lists_every_subcommand(capsys):
    with pytest.raises(SystemExit) as e:
        main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for cmd in ("assets", "synth", "retarget", "bench", "demo"):
        assert cmd in text


def test_bench_writes_a_table_and_json(tmp_path, capsys):
    out = tmp_path / "bench.json"
    main(["bench", "--device", "cpu", "--num-envs", "4", "--reps", "2", "--blocks", "1", "--out", str(out)])
    assert "overhead %" in capsys.readouterr().out
    rows = json.loads(out.read_text())["rows"]
    assert rows[0]["num_envs"] == 4 and rows[0]["env_steps_per_s"] > 0 and rows[0]["physics_steps_per_s"] > 0


def test_bench_rejects_bad_sizes(tmp_path, caplog):
    with pytest.raises(SystemExit) as e:
        main(["bench", "--device", "cpu", "--num-envs", "0"])
    assert e.value.code == 2
    assert "num_envs" in caplog.text


def test_demo_runs_the_pipeline(tmp_path, capsys):
    main(
        [
            "demo",
            "--device",
            "cpu",
            "--out",
            str(tmp_path),
            "--num-envs",
            "4",
            "--train-iterations",
            "2",
            "--eval-horizon-s",
            "1.0",
        ]
    )
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert summary["assets_up_to_date"] is True
    assert summary["retarget"]["limit_violations"] == 0
    assert list(summary["stages"]) == [
        "assets",
        "motions",
        "pretrain",
        "train",
        "eval",
        "plot",
        "usd",
        "video",
        "policy",
    ]
    for name in (
        "motion_lib.npz",
        "actor.pt",
        "eval_init.csv",
        "eval_scratch.csv",
        "rollout.npz",
        "curves.png",
        "rollout.usda",
        "policy.onnx",
        "policy.json",
    ):
        assert (tmp_path / name).is_file(), name
    assert summary["pretrain"]["loss_last"] < summary["pretrain"]["loss_first"]
    text = capsys.readouterr().out
    assert "[9/9] policy" in text and "open with" in text
