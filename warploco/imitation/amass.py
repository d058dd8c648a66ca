"""Load AMASS clips (SMPL-H "G" ``*_poses.npz`` and SMPL-X "N" ``*_stageii.npz``), validate them,
resample them to a fixed frame rate, and select clips from an AMASS root folder.

File formats (shared/reference/README.md, "SMPL / SMPL-H skeleton facts"):

- **SMPL-H** ("G"): ``poses`` (T, 156) axis-angle of 52 joints (0:3 root, 3:66 body joints 1..21,
  66:111 left hand, 111:156 right hand), ``trans`` (T, 3) m, ``betas`` (16,), ``gender``,
  ``mocap_framerate`` [Hz], optional ``dmpls`` (T, 8).
- **SMPL-X** ("N"): ``root_orient`` (T, 3), ``pose_body`` (T, 63), ``pose_hand`` (T, 90),
  ``pose_jaw`` (T, 3), ``pose_eye`` (T, 6), ``trans`` (T, 3), ``betas``, ``gender``,
  ``mocap_frame_rate`` [Hz] (note the underscore), ``surface_model_type``.

Only the body (root + joints 1..21) is kept. Nothing is unpickled (``allow_pickle=False``); only
the fields above are read, so the pickled extras of stage-II files (``marker_meta``) are ignored.
World frame: z up, metres (AMASS's own).
"""

from __future__ import annotations

import glob
import logging
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warploco import rotations as rot

log = logging.getLogger(__name__)

FORMATS = ("smplh", "smplx")
"""Supported file formats."""

CLIP_SUFFIXES = (".npz", ".bvh")
"""Clip file extensions (AMASS archives, BVH); any other existing file given as a clip is a list file."""

_FPS_KEY = {"smplh": "mocap_framerate", "smplx": "mocap_frame_rate"}


class ClipError(ValueError):
    """A clip cannot be used. The message names the file, the field and what was expected.

    Attributes:
        path: the offending file.
        field: the offending field (``"<file>"`` for the archive itself).
    """

    def __init__(self, path: str | Path, field: str, problem: str) -> None:
        self.path = str(path)
        self.field = field
        super().__init__(f"{path}: field '{field}': {problem}")


@dataclass
class AmassClip:
    """One AMASS clip's body motion, resampled to ``fps``.

    Attributes:
        name: relative path of the file without extension (e.g. ``CMU/07/07_01_poses``); the
            file stem when no root folder is known.
        source: file path the clip was read from.
        format: ``"smplh"`` | ``"smplx"``.
        fps: frame rate [Hz] of the arrays below.
        root_orient: (T, 3) float64 axis-angle [rad], pelvis orientation (world z up from SMPL frame).
        body_pose: (T, 21, 3) float64 axis-angle [rad], local rotations of body joints 1..21.
        trans: (T, 3) float64 m, body-model translation (pelvis world position = trans + J0).
        betas: (B,) float64 shape coefficients.
        gender: ``"male"`` | ``"female"`` | ``"neutral"`` (as stored, lower case).
    """

    name: str
    source: str
    format: str
    fps: float
    root_orient: np.ndarray
    body_pose: np.ndarray
    trans: np.ndarray
    betas: np.ndarray
    gender: str

    @property
    def num_frames(self) -> int:
        """Number of frames T."""
        return int(self.trans.shape[0])

    @property
    def duration(self) -> float:
        """Clip duration (T - 1) / fps [s]."""
        return (self.num_frames - 1) / self.fps


def detect_format(keys) -> str | None:
    """``"smplx"`` if the keys hold SMPL-X body fields, ``"smplh"`` if they hold SMPL-H ``poses``
    (and no SMPL-X fields), else None. Stage-II SMPL-X files may also carry a (T, 165) ``poses``;
    their ``pose_body`` / ``root_orient`` / ``surface_model_type`` decide."""
    keys = set(keys)
    if keys & {"pose_body", "root_orient", "surface_model_type", "mocap_frame_rate"}:
        return "smplx"
    if "poses" in keys:
        return "smplh"
    return None


_EXPECTED = {
    "poses": "(T, 156) axis-angle",
    "trans": "(T, 3) translation [m]",
    "betas": "(B,) shape coefficients",
    "gender": "a string",
    "mocap_framerate": "the frame rate [Hz]",
    "mocap_frame_rate": "the frame rate [Hz]",
    "root_orient": "(T, 3) axis-angle",
    "pose_body": "(T, 63) axis-angle",
}


def _read(data, path: Path, key: str, *, required: bool = True) -> np.ndarray | None:
    if key not in data.files:
        if required:
            raise ClipError(path, key, f"missing; expected {_EXPECTED[key]} (keys present: {sorted(data.files)})")
        return None
    try:
        return np.asarray(data[key])
    except Exception as exc:  # truncated member, pickled object array, bad header
        raise ClipError(path, key, f"unreadable ({type(exc).__name__}: {exc}); expected a plain array") from exc


def _numeric(path: Path, key: str, arr: np.ndarray, shape: tuple, expected: str) -> np.ndarray:
    """Check dtype, shape (None = any size) and finiteness; return float64. ``expected`` is the
    shape as written in the error message, e.g. ``"(T=240, 156)"``."""
    if arr.dtype.kind not in "fiu":
        raise ClipError(path, key, f"expected a numeric array of shape {expected}, got dtype {arr.dtype}")
    if arr.ndim != len(shape) or any(s is not None and s != a for s, a in zip(shape, arr.shape, strict=True)):
        raise ClipError(path, key, f"expected shape {expected}, got {arr.shape}")
    arr = arr.astype(np.float64)
    if not np.all(np.isfinite(arr)):
        bad = np.argwhere(~np.isfinite(arr))[0]
        raise ClipError(
            path, key, f"contains NaN or Inf (first at index {tuple(int(i) for i in bad)}); expected finite"
        )
    return arr


def _scalar(path: Path, key: str, arr: np.ndarray) -> float:
    if arr.dtype.kind not in "fiu" or arr.size != 1:
        raise ClipError(path, key, f"expected one positive number [Hz], got dtype {arr.dtype} shape {arr.shape}")
    val = float(arr.reshape(()))
    if not np.isfinite(val) or val <= 0.0:
        raise ClipError(path, key, f"expected a positive finite frame rate [Hz], got {val}")
    return val


def _gender(path: Path, arr: np.ndarray) -> str:
    val = arr.reshape(-1)[0] if arr.size == 1 else None
    if isinstance(val, bytes | np.bytes_):
        val = val.decode("utf-8", errors="replace")
    if not isinstance(val, str | np.str_):
        raise ClipError(
            path, "gender", f"expected a string ('male' | 'female' | 'neutral'), got {arr.dtype} {arr.shape}"
        )
    return str(val).strip().lower()


def clip_name(path: str | Path, root: str | Path | None = None) -> str:
    """``path`` relative to ``root`` without the extension, as a POSIX string (the stem if
    ``root`` is None or does not contain ``path``)."""
    path = Path(path)
    if root is not None:
        try:
            return path.resolve().relative_to(Path(root).resolve()).with_suffix("").as_posix()
        except ValueError:
            pass
    return path.with_suffix("").name


def load_clip(
    path: str | Path, *, fps: float = 50.0, expect: str | None = None, root: str | Path | None = None
) -> AmassClip:
    """Read, validate and resample one AMASS clip.

    Args:
        path: an AMASS ``.npz`` (SMPL-H or SMPL-X, detected by its keys, see `detect_format`).
        fps: target frame rate [Hz]; frames at t = k / fps within the clip's duration (T-1)/fps_src.
            A clip already at ``fps`` is returned unchanged.
        expect: ``"smplh"`` or ``"smplx"`` to force a format: a file of the other format, or of
            no detectable format, is an error. None accepts either.
        root: AMASS root folder, used only to name the clip (`clip_name`).

    Returns: the clip (body only) at ``fps``.

    Raises:
        ClipError: unreadable / truncated archive, missing key, wrong shape or dtype, NaN/Inf,
            frame rate missing or <= 0, wrong or undetectable format, fewer than 2 frames.
        ValueError: ``fps`` <= 0 or an unknown ``expect``.
    """
    if not fps > 0.0:
        raise ValueError(f"load_clip: fps must be > 0, got {fps}")
    if expect is not None and expect not in FORMATS:
        raise ValueError(f"load_clip: expect must be one of {FORMATS} or None, got {expect!r}")
    path = Path(path)
    try:
        data = np.load(path, allow_pickle=False)
    except Exception as exc:  # FileNotFoundError, BadZipFile, EOFError, pickle refusal, ...
        raise ClipError(path, "<file>", f"cannot read as an AMASS .npz ({type(exc).__name__}: {exc})") from exc
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise ClipError(path, "<file>", f"expected an .npz archive, got a single array of shape {data.shape}")
    with data:
        fmt = detect_format(data.files)
        if fmt is None:
            raise ClipError(
                path,
                "poses" if expect != "smplx" else "pose_body",
                f"format not detectable: neither SMPL-H 'poses' nor SMPL-X 'pose_body'/'root_orient' "
                f"(keys present: {sorted(data.files)})",
            )
        if expect is not None and fmt != expect:
            if fmt == "smplx":
                key = next(
                    k for k in ("pose_body", "root_orient", "surface_model_type", "mocap_frame_rate") if k in data.files
                )
                seen = f"SMPL-X key '{key}'"
            else:
                key, seen = "poses", "SMPL-H 'poses' and no SMPL-X keys"
            raise ClipError(path, key, f"expected a {expect} file, found {seen}")
        trans = _read(data, path, "trans")
        if trans.ndim != 2 or trans.shape[1:] != (3,):
            raise ClipError(path, "trans", f"expected shape (T, 3), got {trans.shape}")
        t = trans.shape[0]
        if t < 2:
            raise ClipError(path, "trans", f"clip has {t} frame(s); expected at least 2")
        trans = _numeric(path, "trans", trans, (t, 3), f"(T={t}, 3)")
        if fmt == "smplh":
            poses = _numeric(path, "poses", _read(data, path, "poses"), (t, 156), f"(T={t}, 156)")
            root_orient, body = poses[:, 0:3], poses[:, 3:66]
            dmpls = _read(data, path, "dmpls", required=False)
            if dmpls is not None:
                _numeric(path, "dmpls", dmpls, (t, 8), f"(T={t}, 8)")
        else:
            root_orient = _numeric(path, "root_orient", _read(data, path, "root_orient"), (t, 3), f"(T={t}, 3)")
            body = _numeric(path, "pose_body", _read(data, path, "pose_body"), (t, 63), f"(T={t}, 63)")
            for key, width in (("pose_hand", 90), ("pose_jaw", 3), ("pose_eye", 6)):
                extra = _read(data, path, key, required=False)
                if extra is not None:
                    _numeric(path, key, extra, (t, width), f"(T={t}, {width})")
        betas = _numeric(path, "betas", _read(data, path, "betas"), (None,), "(B,)")
        gender = _gender(path, _read(data, path, "gender"))
        src_fps = _scalar(path, _FPS_KEY[fmt], _read(data, path, _FPS_KEY[fmt]))
    clip = AmassClip(
        name=clip_name(path, root),
        source=str(path),
        format=fmt,
        fps=src_fps,
        root_orient=root_orient.copy(),
        body_pose=body.reshape(t, 21, 3).copy(),
        trans=trans,
        betas=betas,
        gender=gender,
    )
    return resample_clip(clip, fps)


def resample_times(num_frames: int, src_fps: float, fps: float) -> np.ndarray:
    """Fractional source-frame indices of the output frames t = k / fps, k = 0.. while
    t <= (num_frames - 1) / src_fps. Computed as k * src_fps / fps, so shared times are exact.

    Returns: (T_out,) float64.
    """
    n_out = int(np.floor((num_frames - 1) * fps / src_fps + 1e-9)) + 1
    return np.minimum(np.arange(n_out) * (src_fps / fps), num_frames - 1)


def resample_axis_angle(aa: np.ndarray, src_idx: np.ndarray) -> np.ndarray:
    """Slerp-resample axis-angle rotations (T, ..., 3) at fractional frame indices ``src_idx``
    (T_out,). Consecutive frames are joined the short way round. Returns (T_out, ..., 3).

    Computed by a Warp CPU kernel (:func:`warploco.kernels.smpl_fk.resample_axis_angle`, which releases
    the GIL); the same numbers as the NumPy reference :func:`_resample_axis_angle_numpy` to float64
    round-off. Only the source frames next to an output time are converted (slerp's short-way choice
    makes the result independent of each quaternion's sign, so no continuity pass is needed)."""
    from warploco.kernels import smpl_fk

    aa = np.asarray(aa, dtype=np.float64)
    src_idx = np.asarray(src_idx, dtype=np.float64)
    i0, i1, frac = _brackets(src_idx, aa.shape[0])
    out = smpl_fk.resample_axis_angle(aa.reshape(aa.shape[0], -1, 3), i0, i1, frac)
    return out.reshape((src_idx.shape[0],) + aa.shape[1:])


def _brackets(src_idx: np.ndarray, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Source frames (i0, i1 = i0 + 1, clipped) around each fractional index, and the fraction."""
    i0 = np.clip(np.floor(src_idx).astype(np.int64), 0, max(n - 2, 0))
    i1 = np.minimum(i0 + 1, n - 1)
    return i0, i1, src_idx - i0


def _resample_axis_angle_numpy(aa: np.ndarray, src_idx: np.ndarray) -> np.ndarray:
    """NumPy reference of :func:`resample_axis_angle` (the loader's code before the Warp kernel)."""
    q = rot.quat_continuous(rot.axis_angle_to_quat(aa), axis=0)
    i0 = np.clip(np.floor(src_idx).astype(np.int64), 0, max(q.shape[0] - 2, 0))
    i1 = np.minimum(i0 + 1, q.shape[0] - 1)
    frac = (src_idx - i0).reshape((-1,) + (1,) * (q.ndim - 2))
    out = rot.quat_to_axis_angle(rot.slerp(q[i0], q[i1], np.broadcast_to(frac, q[i0].shape[:-1])))
    # On a source frame: keep the input bit for bit.
    on0, on1 = frac.reshape(-1) == 0.0, frac.reshape(-1) == 1.0
    out[on0] = aa[i0[on0]]
    out[on1] = aa[i1[on1]]
    return out


def resample_linear(x: np.ndarray, src_idx: np.ndarray) -> np.ndarray:
    """Linear interpolation of (T, ...) samples at fractional frame indices (T_out,)."""
    i0 = np.clip(np.floor(src_idx).astype(np.int64), 0, max(x.shape[0] - 2, 0))
    i1 = np.minimum(i0 + 1, x.shape[0] - 1)
    frac = (src_idx - i0).reshape((-1,) + (1,) * (x.ndim - 1))
    return (1.0 - frac) * x[i0] + frac * x[i1]


def resample_clip(clip: AmassClip, fps: float) -> AmassClip:
    """The clip at ``fps`` [Hz]: linear for ``trans``, slerp for every rotation; unchanged (same
    object) if ``clip.fps == fps``."""
    if clip.fps == fps:
        return clip
    idx = resample_times(clip.num_frames, clip.fps, fps)
    if idx.size < 2:
        raise ClipError(clip.source, "trans", f"clip of {clip.duration:.4f} s gives {idx.size} frame(s) at {fps} Hz")
    rots = resample_axis_angle(np.concatenate([clip.root_orient[:, None], clip.body_pose], axis=1), idx)  # one launch
    return AmassClip(
        name=clip.name,
        source=clip.source,
        format=clip.format,
        fps=float(fps),
        root_orient=rots[:, 0].copy(),
        body_pose=rots[:, 1:].copy(),
        trans=resample_linear(clip.trans, idx),
        betas=clip.betas,
        gender=clip.gender,
    )


def _patterns(clips: list[str] | str | Path) -> list[str]:
    items = [clips] if isinstance(clips, str | Path) else list(clips)
    out: list[str] = []
    for item in items:
        p = Path(item)
        if p.suffix.lower() not in CLIP_SUFFIXES and p.is_file():  # a list file: one path or glob per line
            for line in p.read_text().splitlines():
                line = line.split("#", 1)[0].strip()
                if line:
                    out.append(line)
        else:
            out.append(str(item))
    return out


def select_clips(amass_root: str | Path, clips: list[str] | str | Path) -> list[Path]:
    """Clip files (AMASS ``.npz``, ``.bvh``) under ``amass_root`` selected by globs or list files.

    Args:
        amass_root: the AMASS root folder (e.g. the one holding ``CMU/``).
        clips: a glob relative to the root (``CMU/07/07_01_poses.npz``, ``CMU/**/*_poses.npz``,
            ``cmu/*.bvh``; ``**`` spans folders; absolute globs are kept), a list of such globs, or
            the path of a list file (any existing file not ending in :data:`CLIP_SUFFIXES`) with one
            relative path or glob per line, ``#`` comments.

    Returns: matching files, in pattern order, sorted within a pattern, without duplicates.

    Raises:
        ValueError: the root is not a folder, or nothing matched (a pattern matching nothing is
            logged as a warning).
    """
    root = Path(amass_root)
    if not root.is_dir():
        raise ValueError(f"select_clips: AMASS root {root} is not a folder")
    found: dict[Path, None] = {}
    patterns = _patterns(clips)
    for pattern in patterns:
        full = pattern if os.path.isabs(pattern) else os.path.join(root, pattern)
        hits = sorted(Path(h) for h in glob.glob(full, recursive=True) if os.path.isfile(h))
        if not hits:
            log.warning("select_clips: no file matches %s under %s", pattern, root)
        found.update(dict.fromkeys(hits))
    if not found:
        raise ValueError(f"select_clips: no clip under {root} matches {patterns}")
    return list(found)


def load_clips(
    paths: list[Path],
    *,
    fps: float = 50.0,
    expect: str | None = None,
    root: str | Path | None = None,
    strict: bool = False,
) -> tuple[list[AmassClip], list[tuple[str, str]]]:
    """Load many clips; a bad clip is skipped and reported (or raised if ``strict``).

    Returns: (clips, skipped) with ``skipped`` a list of (file, error message).
    """
    clips, skipped = [], []
    for p in paths:
        try:
            clips.append(load_clip(p, fps=fps, expect=expect, root=root))
        except ClipError as exc:
            if strict:
                raise
            log.warning("skipping %s", exc)
            skipped.append((str(p), str(exc)))
    return clips, skipped
