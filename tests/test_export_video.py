"""Video: a 1 s rollout renders to a file with the right frame count and size, frames not blank and changing;
a clear error (no crash, no file) without a GL backend or with bad options."""

from __future__ import annotations

import imageio.v3 as iio
import numpy as np
import pytest
from test_export_rollout import stepped_rollout

from warploco.export import rollout as ro
from warploco.export import video


@pytest.fixture(scope="module")
def rollout_file(tmp_path_factory):
    return ro.write_rollout(tmp_path_factory.mktemp("video") / "r.npz", **stepped_rollout(50, 2, seed=2))  # 1 s


@pytest.fixture(scope="module")
def gl(rollout_file):
    backend, reasons = video.probe_backends()
    if backend is None:
        pytest.skip(f"no OpenGL backend for offscreen rendering ({reasons}); install libegl1 libegl-mesa0")
    return backend


def _check_frames(frames: np.ndarray, n: int, height: int, width: int) -> None:
    assert frames.shape[:3] == (n, height, width)
    per_frame_std = frames.reshape(n, -1).astype(np.float64).std(axis=1)
    assert per_frame_std.min() > 10.0  # not blank: a uniform frame has std 0
    change = np.abs(frames[-1].astype(np.float64) - frames[0]).mean()
    assert change > 2.0  # the robot and goals move


def test_mp4_one_second(tmp_path, rollout_file, gl):
    out = video.render_video(rollout_file, tmp_path / "clip.mp4", cfg=video.VideoCfg(width=160, height=120, env=1))
    frames = np.stack(list(iio.imiter(out)))
    _check_frames(frames, 50, 120, 160)
    meta = iio.immeta(out)
    assert meta["fps"] == pytest.approx(50.0)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["clip.mp4"]


def test_gif_stride(tmp_path, rollout_file, gl):
    out = video.render_video(rollout_file, tmp_path / "clip.gif", cfg=video.VideoCfg(width=96, height=64, stride=2))
    frames = iio.imread(out, index=None)
    _check_frames(frames[..., :3], 25, 64, 96)


def test_no_gl_backend_is_a_clear_error(tmp_path, rollout_file, monkeypatch):
    monkeypatch.setenv("MUJOCO_GL", "disable")
    out = tmp_path / "clip.mp4"
    with pytest.raises(video.NoGLBackendError, match="no OpenGL backend can render offscreen.*disable.*libegl1"):
        video.render_video(rollout_file, out)
    assert list(tmp_path.iterdir()) == []


def test_bad_options(tmp_path, rollout_file):
    with pytest.raises(ValueError, match="expected a .mp4 or .gif"):
        video.render_video(rollout_file, tmp_path / "clip.avi")
    with pytest.raises(ValueError, match=r"--env 2: expected a position in \[0, 2\)"):
        video.render_video(rollout_file, tmp_path / "clip.mp4", cfg=video.VideoCfg(env=2))
    with pytest.raises(ValueError, match="width 161"):
        video.render_video(rollout_file, tmp_path / "clip.mp4", cfg=video.VideoCfg(width=161))
    with pytest.raises(FileNotFoundError, match="missing.npz"):
        video.render_video(tmp_path / "missing.npz", tmp_path / "clip.mp4")
    assert list(tmp_path.iterdir()) == []
