"""`warploco` export subcommands (export-usd, video, export-policy). Typed functions; tyro builds the parsers."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated

import tyro

log = logging.getLogger("warploco")


def _size(path: Path) -> str:
    n = path.stat().st_size
    return f"{n / 1e6:.2f} MB" if n >= 1e5 else f"{n / 1e3:.1f} kB"


def export_usd(
    rollout: Annotated[Path, tyro.conf.Positional],
    out: Path,
    envs: tuple[int, ...] = (),
    spacing: float = 2.0,
    flatten: bool = False,
) -> None:
    """Write a rollout file (from `warploco eval --record`) as an animated USD stage (50 Hz time samples).

    Args:
        rollout: Rollout file (.npz).
        out: Stage to write (.usda text, .usdc or .usd binary).
        envs: Positions along the rollout's env axis to show (default: all), side by side along +y.
        spacing: Distance between neighbouring envs [m].
        flatten: Copy the robot asset into the stage instead of referencing assets/h1_usd/h1.usda.
    """
    from warploco.export import usd
    from warploco.rl.resources import check_output_file

    check_output_file(out)  # not a folder, not the committed robot asset the stage references, writable
    path = usd.export_usd(rollout, out, envs=list(envs) or None, cfg=usd.UsdExportCfg(spacing=spacing, flatten=flatten))
    log.info("wrote %s (%s); open it with `usdview %s`", path, _size(path), path)


def video(
    rollout: Annotated[Path, tyro.conf.Positional],
    out: Path,
    env: int = 0,
    width: int = 640,
    height: int = 480,
    stride: int = 1,
    shadows: bool = False,
) -> None:
    """Render one env of a rollout file to a video (.mp4 or .gif) with offscreen MuJoCo (EGL, else OSMesa).

    Args:
        rollout: Rollout file (.npz).
        out: Video to write (.mp4: H.264 through imageio-ffmpeg; .gif).
        env: Position along the rollout's env axis of the env to film.
        width: Frame width [px] (even).
        height: Frame height [px] (even).
        stride: Keep every n-th frame (played at fps / n: still real time).
        shadows: Draw shadows (about 3x slower with software OpenGL).
    """
    from warploco.export import video as _video
    from warploco.rl.resources import check_output_file

    check_output_file(out)  # before the GL backend is looked for: a bad path is not an EGL problem
    cfg = _video.VideoCfg(env=env, width=width, height=height, stride=stride, shadows=shadows)
    try:
        path = _video.render_video(rollout, out, cfg=cfg)
    except _video.NoGLBackendError as exc:
        log.error("%s", exc)
        sys.exit(1)
    log.info("wrote %s (%s); play it with any video player (e.g. `ffplay %s`) or a browser", path, _size(path), path)


def export_policy(
    checkpoint: Path,
    out: Path,
    torchscript: Path | None = None,
    sidecar: Path | None = None,
) -> None:
    """Export a training checkpoint's actor to ONNX and TorchScript (observation normalisation inside) with a
    JSON sidecar (observation/action layout and scales, joint order, PD gains, default pose, control rate).

    Args:
        checkpoint: Training checkpoint (`warploco train`'s model_<it>.pt).
        out: ONNX file to write (.onnx).
        torchscript: TorchScript file (default: OUT with suffix .pt).
        sidecar: JSON sidecar (default: OUT with suffix .json).
    """
    from warploco.export import policy
    from warploco.rl.resources import check_output_file

    check_output_file(out)
    for flag, p in (("--torchscript", torchscript), ("--sidecar", sidecar)):
        if p is not None:
            check_output_file(p, what=flag)
    written = policy.export_policy(checkpoint, out, torchscript=torchscript, sidecar=sidecar)
    for path, how in zip(
        written.paths(),
        ("onnxruntime.InferenceSession(path)", "torch.jit.load(path)", "any JSON reader"),
        strict=True,
    ):
        log.info("wrote %s (%s); load it with %s", path, _size(path), how)


COMMANDS: dict = {"export-usd": export_usd, "video": video, "export-policy": export_policy}
"""Subcommand name -> function, merged into ``warploco.cli``."""
