"""Smoke tests of the public commands that the other test files do not run (assets, bench, demo)."""

from __future__ import annotations

import json
from pathlib import Path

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
            # the pretraining driver's DAgger rounds and relinearisation are covered by test_pretrain; here the stages
            "--pretrain-epochs",
            "12",
            "--pretrain-relinearise-rounds",
            "0",
            "--dagger-rounds",
            "0",
            "--pretrain-pairs-per-clip",  # the labels are most of the stage's time; test_pretrain covers whole clips
            "40",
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
    # stage lines and one line per training run, not rsl-rl's 45-line banner per iteration (issue 22)
    assert "Learning iteration" not in text and "Actor Model" not in text
    assert text.count("      train train_scratch: update 2/2") == 1
    # every listed file opens the way the list says
    import torch

    from warploco.export.rollout import load_rollout
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.rl.checkpoint import load_checkpoint

    how = {Path(a["path"]).name: a["open_with"] for a in summary["artefacts"]}
    assert how["actor.pt"].startswith("torch.load(path, weights_only=True)")
    torch.load(tmp_path / "actor.pt", weights_only=True)
    assert how["policy.pt"].startswith("torch.jit.load")
    torch.jit.load(str(tmp_path / "policy.pt"))
    assert how["motion_lib.npz"].startswith("warploco.imitation.motion_lib.MotionLibrary.load")
    MotionLibrary.load(tmp_path / "motion_lib.npz")
    assert how["rollout.npz"].startswith("warploco.export.rollout.load_rollout")
    load_rollout(tmp_path / "rollout.npz")
    ckpts = [a["path"] for a in summary["artefacts"] if Path(a["path"]).name.startswith("model_")]
    assert ckpts and all(how[Path(c).name].startswith("warploco.rl.checkpoint.load_checkpoint") for c in ckpts)
    for c in ckpts:
        load_checkpoint(c)


def test_demo_says_when_it_compiles_kernels(tmp_path, monkeypatch, capsys):
    from warploco import demo

    monkeypatch.setenv("WARPLOCO_WARP_CACHE", str(tmp_path / "cache"))
    k = demo._KernelCache()
    k.announce("motions")
    assert "is empty: compiling kernels first" in capsys.readouterr().out
    (tmp_path / "cache" / "1.19.0" / "wp_a").mkdir(parents=True)
    (tmp_path / "cache" / "1.19.0" / "wp_b").mkdir()
    assert k.note() == f"  [compiled 2 Warp kernel modules into {tmp_path / 'cache'}]"
    assert k.note() == ""
    k.announce("train")  # a warm cache: nothing said
    assert capsys.readouterr().out == ""
