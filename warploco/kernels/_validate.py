"""Argument checks shared by the kernel launchers (host-side metadata only: safe under graph capture)."""

from __future__ import annotations

from collections.abc import Sequence

import warp as wp


def check_array(
    name: str,
    a: object,
    dtype: type,
    shape: Sequence[int | None],
    device: wp.Device | None = None,
) -> None:
    """Raise ``ValueError`` unless ``a`` is a Warp array of ``dtype`` and ``shape`` on ``device``.

    ``None`` in ``shape`` accepts any size along that axis. Reads only host-side metadata (no
    device synchronisation), so it is safe in code that is captured in a graph.
    """
    if not isinstance(a, wp.array):
        raise ValueError(f"{name}: expected a warp array, got {type(a).__name__}")
    if a.dtype != dtype:
        raise ValueError(f"{name}: dtype {wp.types.type_repr(a.dtype)}, expected {wp.types.type_repr(dtype)}")
    want = tuple(shape)
    if len(a.shape) != len(want) or any(w is not None and w != s for w, s in zip(want, a.shape, strict=True)):
        shown = tuple("*" if w is None else w for w in want)
        raise ValueError(f"{name}: shape {tuple(a.shape)}, expected {shown}")
    if device is not None and a.device != device:
        raise ValueError(f"{name}: on device {a.device}, expected {device}")
