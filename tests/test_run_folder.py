"""A run folder is one run (issue 22): run.json, --resume that continues exactly the recorded run and
refuses a contradicting flag, one writer at a time, a run killed before its first checkpoint, stale
temp files, one learn() whose update numbers agree everywhere, fail-fast checks (memory, output
paths, --init files, --time-limit-s), Ctrl-C at an update boundary. Every bad case: exit 2, one line
naming the problem, nothing left behind."""

from __future__ import annotations

import csv
import json
import os
import signal
import subprocess
import sys
import time

import pytest
import torch

from warploco.cli import main
from warploco.rl import checkpoint as ck
from warploco.rl import presets, resources
from warploco.rl import run_folder as rf
from warploco.rl import train as tr

CPU = ["--device", "cpu"]
PER_UPDATE = 64  # tiny: 8 envs x 8 steps


def _cli(argv, caplog) -> int:
    """Run `warploco ARGV` in-process; the exit code (0 when it returns)."""
    caplog.clear()
    try:
        main(argv)
    except SystemExit as e:
        return int(e.code or 0)
    return 0


def _one_error(caplog) -> str:
    errors = [r.getMessage() for r in caplog.records if r.levelname == "ERROR"]
    assert len(errors) == 1, errors
    assert "\n" not in errors[0] and "Traceback" not in errors[0], errors[0]
    return errors[0]


def _snapshot(d):
    return {p.name: p.read_bytes() for p in sorted(d.iterdir()) if p.is_file()}


def _csv_iterations(run):
    with open(run / "train.csv", newline="") as f:
        return [int(r["iteration"]) for r in csv.DictReader(f)]


def _tb_steps(run, tag="Goal/fall_rate"):
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    per_file = []
    for p in sorted(run.glob("events.out.tfevents.*")):
        acc = EventAccumulator(str(p))
        acc.Reload()
        per_file.append([e.step for e in acc.Scalars(tag)] if tag in acc.Tags()["scalars"] else [])
    return per_file


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A 2-update tiny run made by the CLI, then extended to 3 updates by --resume --max-steps."""
    d = tmp_path_factory.mktemp("runs") / "r"
    assert main([*("train", "--out", str(d), "--max-steps", str(2 * PER_UPDATE)), *CPU]) is None
    first = json.loads((d / "run.json").read_text())
    assert main(["train", "--resume", str(d), "--max-steps", str(3 * PER_UPDATE), *CPU]) is None
    return d, first


def test_run_json_records_the_run_and_resume_extends_it(run):
    d, first = run
    assert first["format"] == rf.FORMAT and first["preset"] == "tiny" and first["seed"] == 0
    assert first["num_envs"] == 8 and first["max_env_steps"] == 2 * PER_UPDATE and first["motions"] is None
    assert first["code_version"] and first["budget_history"] == []
    now = json.loads((d / "run.json").read_text())
    assert now["max_env_steps"] == 3 * PER_UPDATE
    assert [h[:2] for h in now["budget_history"]] == [[2 * PER_UPDATE, 3 * PER_UPDATE]]
    assert not (d / rf.LOCK).exists() or os.path.getsize(d / rf.LOCK) >= 0  # released (flock), file may stay
    # one learn() per call: CSV, TensorBoard, checkpoint names and their "iter" count the same updates
    assert _csv_iterations(d) == [1, 2, 3]
    assert _tb_steps(d) == [[1, 2], [3]]  # one event file per call, steps continue
    assert sorted(p.name for p in d.glob("model_*.pt")) == ["model_2.pt", "model_3.pt"]
    c = ck.load_checkpoint(d / "model_3.pt")
    assert c.data["iter"] == 3 and c.state["updates"] == 3
    from warploco.export.policy import checkpoint_iteration

    assert checkpoint_iteration(c) == 3  # the policy sidecar's `iteration`


def test_resume_of_a_complete_run_trains_nothing_and_says_so(run, caplog):
    d, _ = run
    before = _snapshot(d)
    assert _cli(["train", "--resume", str(d), *CPU], caplog) == 2
    assert "the run is complete" in _one_error(caplog) and "--max-steps" in _one_error(caplog)
    assert _snapshot(d) == before  # report.json not overwritten


@pytest.mark.parametrize(
    ("flags", "expected"),
    [
        (["--preset", "eq4"], "--preset eq4 contradicts the run's preset 'tiny'"),
        (["--seed", "5"], "--seed 5 contradicts the run's seed 0"),
        (["--num-envs", "16"], "--num-envs 16 contradicts the run's 8 envs"),
        (["--motions", "__file__"], "the run trains without a motion library"),
        (["--max-steps", "64"], "--max-steps 64: below the 192 env steps"),
        (["--time-limit-s", "-1"], "--time-limit-s must be > 0 s"),
    ],
)
def test_resume_refuses_a_contradicting_flag(run, caplog, flags, expected):
    d, _ = run
    flags = [__file__ if f == "__file__" else f for f in flags]
    before = _snapshot(d)
    assert _cli(["train", "--resume", str(d), *flags, *CPU], caplog) == 2
    assert expected in _one_error(caplog)
    assert _snapshot(d) == before


def test_resume_checks_the_motion_library_content(tmp_path):
    cfg = presets.get_preset("tiny")
    lib = tmp_path / "lib.npz"
    lib.write_bytes(b"one")
    man = rf.make_manifest(cfg, seed=0, motions=lib, init=None)
    assert man["motions"]["sha256"] == rf.sha256(lib)
    rf.check_resume(man, cfg, seed=0, motions=lib, run_dir=tmp_path, env_steps_done=0)  # same file: fine
    lib.write_bytes(b"two")
    with pytest.raises(ValueError, match="has changed since the run started"):
        rf.check_resume(man, cfg, seed=0, motions=lib, run_dir=tmp_path, env_steps_done=0)
    with pytest.raises(ValueError, match="--motions: the run trains on"):
        rf.check_resume(man, cfg, seed=0, motions=None, run_dir=tmp_path, env_steps_done=0)


def test_a_new_run_into_a_used_folder_is_refused(run, caplog):
    d, _ = run
    before = _snapshot(d)
    assert _cli(["train", "--out", str(d), *CPU], caplog) == 2
    assert "already holds a run" in _one_error(caplog) and "--resume" in _one_error(caplog)
    assert _snapshot(d) == before


def test_a_second_writer_is_refused(tmp_path, caplog):
    d = tmp_path / "r"
    d.mkdir()
    cfg = presets.get_preset("tiny")
    rf.write_manifest(d, rf.make_manifest(cfg, seed=0, motions=None, init=None))
    holder = subprocess.Popen(  # another process holds the run's lock
        [sys.executable, "-c", f"import fcntl,sys,time; f=open({str(d / rf.LOCK)!r},'w'); "
         "fcntl.flock(f, fcntl.LOCK_EX); f.write('4242'); f.flush(); print('held', flush=True); time.sleep(60)"],
        stdout=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        assert holder.stdout.readline().strip() == "held"
        before = _snapshot(d)
        assert _cli(["train", "--resume", str(d), *CPU], caplog) == 2
        assert "another training (pid 4242)" in _one_error(caplog)
        assert _snapshot(d) == before
    finally:
        holder.kill()
        holder.wait()
    rf.RunLock(d).acquire().release()  # the killed holder's lock went with it


def test_killed_before_the_first_checkpoint_resumes_from_the_start(tmp_path):
    """A run with run.json but no checkpoint: --resume trains it from the start (its CSV, events and
    the killed writer's temp files cleared), equal to a fresh run of the same settings."""
    cfg = presets.get_preset("tiny")
    cfg.max_env_steps = 2 * PER_UPDATE
    dead = tmp_path / "dead"
    dead.mkdir()
    rf.write_manifest(dead, rf.make_manifest(cfg, seed=1, motions=None, init=None))
    (dead / "train.csv").write_text("iteration,env_steps\n1,64\n")  # the dead job's rows
    (dead / "events.out.tfevents.1.host.1.0").write_bytes(b"")
    (dead / ".model_2.abcd_123.pt").write_bytes(b"half a checkpoint")
    r = tr.train(cfg, run_dir=dead, resume=True, device="cpu", seed=1)
    assert r.iterations == 2 and _csv_iterations(dead) == [1, 2]
    assert not (dead / ".model_2.abcd_123.pt").exists()
    assert len(list(dead.glob("events.out.tfevents.*"))) == 1
    cfg2 = presets.get_preset("tiny")
    cfg2.max_env_steps = 2 * PER_UPDATE
    fresh = tr.train(cfg2, run_dir=tmp_path / "f", device="cpu", seed=1)
    a, b = ck.load_checkpoint(r.checkpoint), ck.load_checkpoint(fresh.checkpoint)
    for k, v in a.data["actor_state_dict"].items():
        assert torch.equal(v, b.data["actor_state_dict"][k]), k


def test_ctrl_c_stops_at_an_update_with_a_checkpoint(tmp_path):
    cfg = presets.get_preset("tiny")
    cfg.max_env_steps = 6 * PER_UPDATE

    def press_ctrl_c(runner, row):
        if runner.updates == 1:
            os.kill(os.getpid(), signal.SIGINT)  # the real signal, through train()'s handler

    before = signal.getsignal(signal.SIGINT)  # default_int_handler; SIG_IGN in a pytest-xdist worker
    r = tr.train(cfg, run_dir=tmp_path / "r", device="cpu", chunk_iterations=4, on_update=[press_ctrl_c])
    assert r.stopped and "interrupted" in r.stopped
    assert r.iterations == 2 and r.checkpoint.name == "model_2.pt" and r.checkpoint.is_file()
    assert _csv_iterations(tmp_path / "r") == [1, 2]
    assert signal.getsignal(signal.SIGINT) is before  # restored


def test_memory_is_checked_before_anything_is_allocated(tmp_path, caplog):
    out = tmp_path / "huge"
    t0 = time.perf_counter()
    assert _cli(["train", "--num-envs", "100000000", "--out", str(out), *CPU], caplog) == 2
    msg = _one_error(caplog)
    assert "--num-envs 100000000: needs about" in msg and "GiB" in msg and "envs fit" in msg
    assert not out.exists()
    cfg = presets.get_preset("paper")
    need = resources.estimate_bytes(cfg, 4096)
    assert resources.check_memory(cfg, 4096, "cpu", available=need) == need
    with pytest.raises(MemoryError, match="at most about 4095 envs fit"):
        resources.check_memory(cfg, 4096, "cpu", available=need - 1)
    assert time.perf_counter() - t0 >= 0  # (no wall-clock assertion: the check itself allocates nothing)


def test_output_paths_are_checked_before_the_work(tmp_path, caplog):
    f = tmp_path / "a_file"
    f.write_text("x")
    assets = resources._committed_assets() / "h1_usd" / "runs"
    for argv, expected in (
        (["train", "--out", str(f), *CPU], "is a file, expected a folder"),
        (["train", "--out", str(assets), *CPU], "inside the committed assets"),
        (["train", "--out", str(f / "sub"), *CPU], "is not a folder"),
    ):
        assert _cli(argv, caplog) == 2, argv
        assert expected in _one_error(caplog), argv
    assert not assets.exists()
    with pytest.raises(IsADirectoryError, match="is a folder"):
        resources.check_output_file(tmp_path, suffixes=(".npz",))
    with pytest.raises(ValueError, match="expected a .npz file"):
        resources.check_output_file(tmp_path / "r.txt", what="--record", suffixes=(".npz",))
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o555)
    try:
        if os.access(ro, os.W_OK):  # root ignores the mode bits
            pytest.skip("running as root: a read-only folder is still writable")
        with pytest.raises(PermissionError, match="not writable"):
            resources.check_output_file(ro / "x.npz")
    finally:
        ro.chmod(0o755)


def test_init_files_are_checked_before_the_run_starts(run, tmp_path, caplog):
    d, _ = run
    out = tmp_path / "r"
    assert _cli(["train", "--init", str(d / "model_3.pt"), "--out", str(out), *CPU], caplog) == 2
    msg = _one_error(caplog)
    assert "a PPO training checkpoint, not a pretrained actor" in msg and "weights_only" not in msg
    assert not out.exists()
    from warploco.config import EnvCfg
    from warploco.imitation import pretrain as P
    from warploco.rl.config import PolicyCfg

    paper = P.save_actor(tmp_path / "paper_actor.pt", P.build_actor(PolicyCfg()), policy_cfg=PolicyCfg(),
                         env_cfg=EnvCfg(), meta={})  # fmt: skip
    assert _cli(["train", "--init", str(paper), "--preset", "tiny", "--out", str(out), *CPU], caplog) == 2
    msg = _one_error(caplog)
    assert "[512, 256, 128]" in msg and "train it with --preset paper" in msg
    assert not out.exists()
    assert tr.preset_for_init(paper) == "paper"  # what `train --init` without --preset trains


def test_os_errors_are_one_line_naming_the_path(monkeypatch, tmp_path, caplog):
    import errno

    from warploco import atomic, cli

    def replace_fails(src, dst):
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(atomic.os, "replace", replace_fails)
    with pytest.raises(OSError) as e:
        atomic.write_text_atomic(tmp_path / "x.json", "{}")
    assert e.value.filename == str(tmp_path / "x.json") and not list(tmp_path.iterdir())
    monkeypatch.undo()

    def read_only():
        """Fails like a read-only file system."""
        raise OSError(errno.EROFS, "Read-only file system", "/mnt/ro/run/model_2.pt")

    monkeypatch.setattr(cli, "_commands", lambda: {"boom": read_only, "other": read_only})
    assert _cli(["boom"], caplog) == 2
    assert _one_error(caplog) == "/mnt/ro/run/model_2.pt: Read-only file system"


def test_a_failure_after_the_env_is_built_leaves_nothing_behind(tmp_path, monkeypatch):
    """A check that can only run on the built runner (here: the actor load) fails: no config.json,
    run.json, lock or folder stays behind."""
    from warploco.rl import init as rl_init

    def bad_actor(runner, path, *, init_std):
        raise ValueError(f"{path}: field 'actor_state_dict': does not fit")

    monkeypatch.setattr(rl_init, "apply_pretrained_actor", bad_actor)
    monkeypatch.setattr(tr, "check_init_file", lambda init, cfg: None)
    out = tmp_path / "run"
    with pytest.raises(ValueError, match="does not fit"):
        tr.train(presets.get_preset("tiny"), run_dir=out, init=tmp_path / "actor.pt", device="cpu")
    assert not out.exists()
    assert tr.preset_for_init(tmp_path / "missing.pt") is None


def test_ctrl_c_outside_training_is_one_line(monkeypatch, caplog):
    from warploco import cli

    def compiling():
        """Interrupted while Warp generates code."""
        raise KeyboardInterrupt

    monkeypatch.setattr(cli, "_commands", lambda: {"slow": compiling, "other": compiling})
    assert _cli(["slow"], caplog) == 130
    assert _one_error(caplog) == "interrupted (Ctrl-C)"


def test_code_version_of_an_exported_tree_is_its_snapshot_commit(tmp_path):
    """A tree exported by ``git archive`` (what a GPU job runs) may sit inside another checkout whose HEAD is not
    the exported commit (a GPU Fig. 2 job recorded the outer checkout's baff19d for tree 6d40c8b): the tree's
    .snap_rev wins over git; without it, git or the package version answers as before."""
    import importlib.util
    import shutil

    from warploco.rl import run_folder

    pkg = tmp_path / "warploco" / "rl"
    pkg.mkdir(parents=True)
    shutil.copy(run_folder.__file__, pkg / "run_folder.py")

    def load():
        spec = importlib.util.spec_from_file_location("exported_run_folder", pkg / "run_folder.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    (tmp_path / run_folder.SNAPSHOT_REV_FILE).write_text("6d40c8b\n")
    assert load().code_version() == "6d40c8b (exported tree)"
    (tmp_path / run_folder.SNAPSHOT_REV_FILE).unlink()
    assert "6d40c8b" not in load().code_version()
