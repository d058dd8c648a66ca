"""Warp initialisation shared by every entry point (CLI, tests, experiments).

Warp's kernel cache goes to a fixed folder so that repeated runs skip compilation:
``$WARPLOCO_WARP_CACHE`` if set, else ``~/.cache/warploco/warp``.
"""

from __future__ import annotations

import logging
import os
from pathlib import Path

log = logging.getLogger(__name__)


def warp_cache_dir() -> Path:
    """The folder Warp compiles kernels into."""
    return Path(os.environ.get("WARPLOCO_WARP_CACHE", Path.home() / ".cache" / "warploco" / "warp")).expanduser()


def init_warp(*, quiet: bool = True):
    """Point Warp's kernel cache at :func:`warp_cache_dir` and initialise Warp (idempotent).

    Returns the ``warp`` module.
    """
    import warp as wp
    from warp._src import context as _wp_context

    if not getattr(init_warp, "_done", False):
        cache = warp_cache_dir()
        cache.mkdir(parents=True, exist_ok=True)
        if _wp_context.runtime is None:
            wp.config.kernel_cache_dir = str(cache)
        elif Path(wp.config.kernel_cache_dir or "") != cache:
            log.warning("Warp was initialised before warploco; kernel cache stays at %s", wp.config.kernel_cache_dir)
        # Warp logs every module load at INFO; keep warnings and errors only.
        wp.config.log_level = wp.LOG_WARNING if quiet else wp.LOG_INFO
        wp.init()
        init_warp._done = True
    return wp


def resolve_device(device: str | None = None) -> str:
    """``device`` if given (``cpu``, ``cuda``, ``cuda:N``), else ``cuda:0`` when a GPU is present, else ``cpu``.

    Raises ``ValueError`` for a device Warp does not know.
    """
    wp = init_warp()
    if device is None or device == "":
        return "cuda:0" if wp.is_cuda_available() else "cpu"
    if device == "cuda":
        device = "cuda:0"
    try:
        wp.get_device(device)
    except Exception as e:  # warp raises RuntimeError/ValueError depending on the case
        known = ", ".join(str(d) for d in wp.get_devices())
        raise ValueError(f"device {device!r} is not available (Warp knows: {known})") from e
    return device
