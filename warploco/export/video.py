"""A rollout file as a video (``.mp4`` or ``.gif``): offscreen MuJoCo rendering of one recorded env.

The camera tracks the pelvis (smoothed); the goals are drawn into the scene: the hand targets as
spheres (green left, orange right), the commanded planar velocity as a yellow arrow on the ground
from under the pelvis (length: speed x 1 s), and the measured planar velocity as a blue arrow.
MP4s are written by imageio with the ffmpeg binary that imageio-ffmpeg ships (H.264, yuv420p); GIFs
by imageio's Pillow plugin.

OpenGL: MuJoCo picks its GL backend from ``MUJOCO_GL`` when it is first imported, and PyOpenGL its
platform once per process, so the frames are rendered in a child process (``python -m
warploco.export.video``) started with ``MUJOCO_GL=egl`` and, if EGL cannot make a context, again with
``MUJOCO_GL=osmesa`` (a ``MUJOCO_GL`` set by the user is the only one tried). When none works,
:class:`NoGLBackendError` says which failed and why, and what to install: on Debian,
``libegl1 libegl-mesa0 libgl1-mesa-dri`` (EGL, software rendering through Mesa's llvmpipe when
there is no GPU) or ``libosmesa6``.
"""

from __future__ import annotations

import importlib.util
import json
import logging
import os
import subprocess
import sys
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
from tqdm import tqdm

from warploco.atomic import atomic_path
from warploco.export.rollout import Rollout, load_rollout
from warploco.imitation.motion_lib import heading  # numpy only: the render child stays warp/torch-free

log = logging.getLogger(__name__)

BACKENDS = ("egl", "osmesa")
"""GL backends tried in this order (``MUJOCO_GL`` values)."""
_EXIT_NO_GL = 3
"""Exit status of the child when its GL backend cannot render."""
_SUFFIXES = (".mp4", ".gif")
_CUT_DISTANCE = 0.25
"""A pelvis jump larger than this between frames [m] (12.5 m/s at 50 Hz: an episode reset) cuts the camera."""


class NoGLBackendError(RuntimeError):
    """No OpenGL backend could render offscreen (the message lists each backend's failure)."""


@dataclass(kw_only=True)
class VideoCfg:
    """What the video shows and how it is encoded."""

    env: int = 0
    """Position along the rollout's env axis of the env to film."""
    width: int = 640
    """Frame width [px] (even, >= 16)."""
    height: int = 480
    """Frame height [px] (even, >= 16)."""
    stride: int = 1
    """Keep every ``stride``-th frame (the video plays at ``fps / stride`` so it stays real time)."""
    distance: float = 3.5
    """Camera distance from the tracked point [m]."""
    azimuth: float = 135.0
    """Camera azimuth [deg] (MuJoCo convention, world frame)."""
    elevation: float = -15.0
    """Camera elevation [deg]."""
    smoothing: float = 0.1
    """Time constant of the camera's pelvis tracking [s] (0: rigidly attached)."""
    target_radius: float = 0.04
    """Radius of the hand-target spheres [m]."""
    shadows: bool = False
    """Draw shadows (about 3x slower with software GL: ~0.16 s instead of ~0.06 s per 640 x 480 frame
    on one core of the 2-core CPU machine)."""

    def validate(self, num_envs: int, where: str) -> None:
        """``ValueError`` naming the first bad option."""
        if not 0 <= self.env < num_envs:
            raise ValueError(f"{where}: --env {self.env}: expected a position in [0, {num_envs})")
        for name in ("width", "height"):
            v = getattr(self, name)
            if v < 16 or v % 2 or v > 4096:
                raise ValueError(f"video {name} {v}: expected an even number of pixels in [16, 4096]")
        if self.stride < 1:
            raise ValueError(f"video stride {self.stride}: expected >= 1")
        if not self.distance > 0 or self.smoothing < 0 or not self.target_radius > 0:
            raise ValueError("video options: need distance > 0, smoothing >= 0, target_radius > 0")


def render_video(rollout: Rollout | str | os.PathLike, out: str | os.PathLike, *, cfg: VideoCfg | None = None) -> Path:
    """Render env ``cfg.env`` of a rollout file to ``out`` (``.mp4`` or ``.gif``), atomically.

    Args:
        rollout: The rollout file, or a :class:`Rollout` loaded from one (its ``path`` is read).
        out: Video file to write (its folder is created).
        cfg: Options (default :class:`VideoCfg`).

    Returns: ``out``. Raises ``ValueError`` (``RolloutError`` for the rollout) for bad input,
    :class:`NoGLBackendError` when no GL backend can render; no output file is left then.
    """
    cfg = cfg or VideoCfg()
    out = Path(out)
    if out.suffix.lower() not in _SUFFIXES:
        raise ValueError(f"--out {out}: expected a .mp4 or .gif file")
    if isinstance(rollout, Rollout):
        if rollout.path is None:
            raise ValueError("render_video needs a rollout read from a file (Rollout.path is None)")
        r = rollout
    else:
        r = load_rollout(rollout)
    cfg.validate(r.num_envs, str(r.path))
    if out.suffix.lower() == ".mp4" and importlib.util.find_spec("imageio_ffmpeg") is None:
        raise RuntimeError("MP4 output needs imageio-ffmpeg (pip install imageio-ffmpeg), or write a .gif")
    with atomic_path(out) as tmp:
        _render_in_child(Path(r.path), tmp, cfg)
    return out


def probe_backends() -> tuple[str | None, dict[str, str]]:
    """The first GL backend that renders a tiny frame, and the failure reason of each one tried."""
    reasons: dict[str, str] = {}
    for backend in _backends():
        proc = _run_child(backend, {"probe": True}, show_stderr=False)
        if proc.returncode == 0:
            return backend, reasons
        reasons[backend] = _reason(proc)
    return None, reasons


def _backends() -> tuple[str, ...]:
    user = os.environ.get("MUJOCO_GL", "").strip().lower()
    return (user,) if user else BACKENDS


def _run_child(backend: str, job: dict, *, show_stderr: bool) -> subprocess.CompletedProcess:
    """Run the renderer child with ``MUJOCO_GL=backend``; its stdout (one JSON line) is captured, its
    stderr (progress bar, crash messages) goes to ours when ``show_stderr``."""
    env = dict(os.environ, MUJOCO_GL=backend)
    if backend in ("egl", "osmesa"):
        env["PYOPENGL_PLATFORM"] = backend
    return subprocess.run(
        [sys.executable, "-m", "warploco.export.video", json.dumps(job)],
        env=env,
        stdout=subprocess.PIPE,
        stderr=None if show_stderr else subprocess.PIPE,
        text=True,
        check=False,
    )


def _result(proc: subprocess.CompletedProcess) -> dict:
    """The child's JSON result line ({} if it printed none)."""
    for line in reversed(proc.stdout.strip().splitlines()):
        try:
            out = json.loads(line)
        except json.JSONDecodeError:
            continue
        if isinstance(out, dict):
            return out
    return {}


def _reason(proc: subprocess.CompletedProcess) -> str:
    """Why the child's GL backend failed."""
    if "no_gl" in (res := _result(proc)):
        return res["no_gl"]
    tail = (proc.stderr or "").strip().splitlines()
    return tail[-1] if tail else f"exit status {proc.returncode}"


def _render_in_child(rollout_path: Path, tmp: Path, cfg: VideoCfg) -> None:
    reasons = {}
    for backend in _backends():
        job = {"rollout": str(rollout_path), "out": str(tmp), "cfg": asdict(cfg)}
        proc = _run_child(backend, job, show_stderr=True)
        if proc.returncode == 0:
            log.info("rendered %s frames with MUJOCO_GL=%s", _result(proc).get("frames"), backend)
            return
        if proc.returncode != _EXIT_NO_GL:
            raise RuntimeError(
                f"video rendering failed with MUJOCO_GL={backend} (exit status {proc.returncode}; see above)"
            )
        reasons[backend] = _reason(proc)
    detail = "; ".join(f"{b}: {why}" for b, why in reasons.items())
    raise NoGLBackendError(
        f"no OpenGL backend can render offscreen ({detail}). Install Mesa's EGL "
        "(apt-get install libegl1 libegl-mesa0 libgl1-mesa-dri) or OSMesa (apt-get install libosmesa6), "
        "or set MUJOCO_GL to a working backend"
    )


# --------------------------------------------------------------------------------------------
# Child process: MUJOCO_GL is set before mujoco is imported.


def _make_renderer(model, width: int, height: int):
    """A ``mujoco.Renderer``; on any GL failure print the reason and exit with :data:`_EXIT_NO_GL`."""
    import mujoco

    model.vis.global_.offwidth = max(model.vis.global_.offwidth, width)
    model.vis.global_.offheight = max(model.vis.global_.offheight, height)
    try:
        renderer = mujoco.Renderer(model, height, width)
        renderer.update_scene(mujoco.MjData(model))
        renderer.render()
    except Exception as exc:  # noqa: BLE001 (any GL failure means: try the next backend)
        msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
        print(json.dumps({"no_gl": f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}: {msg}"}), flush=True)
        os._exit(_EXIT_NO_GL)  # skip GL destructors that fail after a broken context
    return renderer


def _add_sphere(scn, pos, radius: float, rgba) -> None:
    import mujoco

    if scn.ngeom >= scn.maxgeom:
        return
    mujoco.mjv_initGeom(
        scn.geoms[scn.ngeom],
        mujoco.mjtGeom.mjGEOM_SPHERE,
        np.array([radius, 0.0, 0.0]),
        np.asarray(pos, dtype=np.float64),
        np.eye(3).ravel(),
        np.asarray(rgba, dtype=np.float32),
    )
    scn.ngeom += 1


def _add_arrow(scn, start, end, width: float, rgba) -> None:
    import mujoco

    if scn.ngeom >= scn.maxgeom or np.linalg.norm(np.subtract(end, start)) < 1e-3:
        return
    g = scn.geoms[scn.ngeom]
    mujoco.mjv_initGeom(
        g, mujoco.mjtGeom.mjGEOM_ARROW, np.zeros(3), np.zeros(3), np.eye(3).ravel(), np.asarray(rgba, np.float32)
    )
    mujoco.mjv_connector(g, mujoco.mjtGeom.mjGEOM_ARROW, width, np.asarray(start, float), np.asarray(end, float))
    scn.ngeom += 1


def _frames(r: Rollout, cfg: VideoCfg, renderer, model):
    """Yield (H, W, 3) uint8 frames of env ``cfg.env``."""
    import mujoco

    d = mujoco.MjData(model)
    cam = mujoco.MjvCamera()
    cam.type = mujoco.mjtCamera.mjCAMERA_FREE
    cam.distance, cam.azimuth, cam.elevation = cfg.distance, cfg.azimuth, cfg.elevation
    dt = 1.0 / r.fps
    alpha = 1.0 if cfg.smoothing == 0 else 1.0 - np.exp(-dt / cfg.smoothing)
    e = cfg.env
    look = r.qpos[0, e, 0:3].copy()
    for t in tqdm(range(r.num_frames), desc="video", unit="frame", disable=None):
        root = r.qpos[t, e, 0:3]
        if t > 0 and np.linalg.norm(root - r.qpos[t - 1, e, 0:3]) > _CUT_DISTANCE:  # a reset: cut, do not pan
            look = root.copy()
        look += alpha * (root - look)
        if t % cfg.stride:
            continue
        d.qpos[:] = r.qpos[t, e]
        d.qvel[:] = r.qvel[t, e]
        mujoco.mj_kinematics(model, d)
        cam.lookat[:] = (look[0], look[1], 0.85)
        renderer.update_scene(d, camera=cam)
        scn = renderer.scene
        scn.flags[mujoco.mjtRndFlag.mjRND_SHADOW] = cfg.shadows
        for h, rgba in enumerate(((0.1, 0.85, 0.2, 0.9), (0.95, 0.4, 0.1, 0.9))):
            _add_sphere(scn, r.hand_target_w[t, e, h], cfg.target_radius, rgba)
        q = r.qpos[t, e, 3:7] / np.linalg.norm(r.qpos[t, e, 3:7])
        yaw = heading(q)
        c, s = np.cos(yaw), np.sin(yaw)
        vx, vy = r.command[t, e, 0:2]
        base = np.array([root[0], root[1], 0.03])
        _add_arrow(scn, base, base + [c * vx - s * vy, s * vx + c * vy, 0.0], 0.03, (0.95, 0.8, 0.1, 1.0))
        meas = base + [0.0, 0.0, 0.02]
        _add_arrow(scn, meas, meas + [r.qvel[t, e, 0], r.qvel[t, e, 1], 0.0], 0.02, (0.2, 0.4, 0.95, 1.0))
        yield renderer.render().copy()


def _write(frames, out: Path, fps: float) -> int:
    """Encode ``frames`` to ``out`` (format from its suffix); returns the frame count."""
    n = 0
    if out.suffix.lower() == ".gif":
        import imageio.v3 as iio

        imgs = list(frames)
        iio.imwrite(out, np.stack(imgs), extension=".gif", duration=1000.0 / fps, loop=0)
        return len(imgs)
    import imageio.v2 as iio2

    try:
        import imageio_ffmpeg  # noqa: F401 (the ffmpeg binary comes from it)
    except ImportError as exc:
        raise RuntimeError("MP4 output needs imageio-ffmpeg (pip install imageio-ffmpeg), or write a .gif") from exc
    writer = iio2.get_writer(
        out, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p", macro_block_size=1, quality=7
    )
    try:
        for f in frames:
            writer.append_data(f)
            n += 1
    finally:
        writer.close()
    return n


def _child(job: dict) -> None:
    try:
        import mujoco  # noqa: F401 (reads MUJOCO_GL; an invalid value raises here)
    except Exception as exc:  # noqa: BLE001
        msg = f"{type(exc).__name__}: {exc}".splitlines()[0]
        print(json.dumps({"no_gl": f"MUJOCO_GL={os.environ.get('MUJOCO_GL')}: {msg}"}), flush=True)
        sys.exit(_EXIT_NO_GL)
    from warploco.export.rollout import default_model

    model = default_model()
    if job.get("probe"):
        renderer = _make_renderer(model, 16, 16)
        renderer.close()
        return
    cfg = VideoCfg(**job["cfg"])
    r = load_rollout(job["rollout"])
    renderer = _make_renderer(model, cfg.width, cfg.height)
    try:
        n = _write(_frames(r, cfg, renderer, model), Path(job["out"]), r.fps / cfg.stride)
    finally:
        renderer.close()
    print(json.dumps({"frames": n}))


if __name__ == "__main__":
    _child(json.loads(sys.argv[1]))
