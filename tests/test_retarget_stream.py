"""imitation/retarget.py streaming driver and `warploco retarget` at scale: shards + manifest, bad clips
named with their reason (exit 2, good ones written), resume after an interruption, the merged library
equal to the in-memory one."""

import json

import numpy as np
import pytest

from warploco import cli
from warploco.imitation import retarget, synthetic
from warploco.imitation.motion_lib import MotionLibrary

SPECS = (
    synthetic.ClipSpec("walk", 1.2, speed=1.0),
    synthetic.ClipSpec("turn", 1.0, yaw_rate=0.8),
    synthetic.ClipSpec("stand", 0.8, stepping=False, step_width=0.2),
)


@pytest.fixture(scope="module")
def root(tmp_path_factory):
    root = tmp_path_factory.mktemp("stream") / "amass"
    synthetic.generate_clips(root, specs=SPECS)
    return root


def _good(root):
    return sorted((root / "Synthetic").glob("*_poses.npz"))


def test_bad_files_are_named_and_the_good_ones_written(root, tmp_path, capsys):
    folder = tmp_path / "mixed"
    (folder / "Synthetic").mkdir(parents=True)
    for p in _good(root):
        (folder / "Synthetic" / p.name).write_bytes(p.read_bytes())
    (folder / "Synthetic" / "empty_poses.npz").write_bytes(b"")
    (folder / "Synthetic" / "corrupt_poses.npz").write_bytes(_good(root)[0].read_bytes()[:300])
    (folder / "notes.c3d").write_text("not a clip\n")
    out = tmp_path / "out" / "lib.npz"
    args = ["retarget", "--amass-root", str(folder), "--clips", "**/*", "--out", str(out), "--device", "cpu"]
    with pytest.raises(SystemExit) as exc:
        cli.main([*args, "--no-progress"])
    assert exc.value.code == 2  # some failed
    lib = MotionLibrary.load(out)
    assert sorted(lib.clip_names) == sorted(f"Synthetic/{p.stem}" for p in _good(root))
    report = json.loads(out.with_suffix(".report.json").read_text())
    why = {s["source"].rsplit("/", 1)[-1]: s["error"] for s in report["skipped"]}
    assert set(why) == {"empty_poses.npz", "corrupt_poses.npz", "notes.c3d"}
    assert "empty file" in why["empty_poses.npz"]
    assert "cannot read" in why["corrupt_poses.npz"]
    assert "unsupported file type '.c3d'" in why["notes.c3d"]
    assert not retarget.parts_dir(out).exists()  # the shards are merged and removed
    printed = capsys.readouterr().out
    assert "skipped" in printed and "frames/s" in printed and "jerk 30Hz" in printed


def test_streamed_library_equals_the_in_memory_one(root, tmp_path, cpu):
    """One batch per clip (shards merged member by member) gives the same library as one batch in memory."""
    import dataclasses

    paths = _good(root)
    small = dataclasses.replace(retarget.RetargetConfig(), max_batch_frames=1)
    run = retarget.retarget_stream(paths, out=tmp_path / "lib.npz", amass_root=root, config=small, device=cpu,
                                   progress=False)  # fmt: skip
    ref = retarget.retarget_files(paths, amass_root=root, device=cpu).library
    lib = MotionLibrary.load(run.library)
    assert lib.clip_names == ref.clip_names and not run.failed
    np.testing.assert_array_equal(lib.clip_start, ref.clip_start)
    for key in ("q", "root_pos", "root_quat", "qd", "body_pos"):
        np.testing.assert_allclose(getattr(lib, key), getattr(ref, key), atol=1e-6, err_msg=key)
    np.testing.assert_allclose(lib.metrics["kp_err_mean"], ref.metrics["kp_err_mean"], rtol=1e-6)
    assert [c["name"] for c in run.report["clips"]] == list(lib.clip_names)
    assert run.report["summary"]["clips"] == len(paths)
    # loading and target building in a worker process and the per-clip post-processing in threads (the
    # GPU defaults) give the same library and report
    gpu_like = dataclasses.replace(retarget.RetargetConfig(), post_threads=2)
    pooled = retarget.retarget_stream(paths, out=tmp_path / "pooled.npz", amass_root=root, config=gpu_like,
                                      device=cpu, progress=False, workers=1)  # fmt: skip
    np.testing.assert_array_equal(MotionLibrary.load(pooled.library).q, lib.q)
    assert [c["kp_err_mean"] for c in pooled.report["clips"]] == [c["kp_err_mean"] for c in run.report["clips"]]
    # the CPU default loads in a thread beside the solver (the run above); loading between batches is the same
    serial = dataclasses.replace(small, loader_thread=False)
    between = retarget.retarget_stream(paths, out=tmp_path / "serial.npz", amass_root=root, config=serial,
                                       device=cpu, progress=False)  # fmt: skip
    np.testing.assert_array_equal(MotionLibrary.load(between.library).q, lib.q)


class _Interrupted(Exception):
    """Stands in for a kill (KeyboardInterrupt would stop pytest itself)."""


def test_an_interrupted_run_resumes(root, tmp_path, cpu, monkeypatch):
    """Interrupted after the first batch: the rerun retargets only the clips not in the manifest; a
    rerun with other settings is refused; --no-resume starts afresh."""
    import dataclasses

    paths = _good(root)
    cfg = dataclasses.replace(retarget.RetargetConfig(), max_batch_frames=1)  # one clip per batch
    out = tmp_path / "lib.npz"
    real = retarget._retarget_clips
    calls, armed = [], [True]

    def interrupted(prepared, *a, **kw):
        calls.append([c.motion.source for c in prepared])
        if len(calls) == 2 and armed and armed.pop():
            raise _Interrupted("killed")
        return real(prepared, *a, **kw)

    monkeypatch.setattr(retarget, "_retarget_clips", interrupted)
    with pytest.raises(_Interrupted):
        retarget.retarget_stream(paths, out=out, amass_root=root, config=cfg, device=cpu, progress=False)
    manifest = json.loads((retarget.parts_dir(out) / "manifest.json").read_text())
    assert manifest["done"] == [str(paths[0])] and not out.exists()

    other = dataclasses.replace(cfg, polish_reg=1.0)
    with pytest.raises(ValueError, match="other settings"):
        retarget.retarget_stream(paths, out=out, amass_root=root, config=other, device=cpu, progress=False)

    calls.clear()
    run = retarget.retarget_stream(paths, out=out, amass_root=root, config=cfg, device=cpu, progress=False)
    assert [c[0] for c in calls] == [str(p) for p in paths[1:]]  # the first clip is not redone
    lib = MotionLibrary.load(run.library)
    assert lib.num_clips == len(paths) and not retarget.parts_dir(out).exists()
    assert run.report["timing"]["frames"] == lib.num_frames

    calls.clear()
    retarget.retarget_stream(paths[:1], out=out, amass_root=root, config=other, device=cpu, progress=False,
                             resume=False)  # fmt: skip
    assert len(calls) == 1 and MotionLibrary.load(out).num_clips == 1
