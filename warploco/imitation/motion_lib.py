"""The motion library: retargeted H1 reference motions, one ``.npz`` file (DESIGN.md, "Motion library file").

All clips share one frame rate; their frames are concatenated (clip ``c`` owns the global frames
``clip_start[c] : clip_start[c] + clip_length[c]``). Fields (T = total frames, C = clips):

============================  ===============  =====================================================
``format_version``            ()               :data:`FORMAT_VERSION`
``fps``                       ()               frame rate [Hz]
``joint_names``               (19,)            :data:`warploco.robot.JOINT_NAMES` (column order of q)
``body_names``                (4,)             :data:`warploco.robot.END_EFFECTOR_SITES`
``clip_names``                (C,)             clip names (e.g. ``CMU/07/07_01_poses``)
``clip_sources``              (C,)             source files
``clip_formats``/``clip_rigs``  (C,)             optional: each clip's source format (``smplh``, ``smplx``,
                                               ``bvh``) and skeleton rig (``smpl``, ``cmu_cgspeed``, ...)
``clip_start``/``clip_length`` (C,) int64      first global frame / number of frames (>= 2)
``q``                         (T, 19)          joint angles [rad]
``qd``                        (T, 19)          joint velocities [rad/s] (finite differences)
``root_pos``                  (T, 3)           pelvis position [m], world, z up
``root_quat``                 (T, 4)           pelvis orientation (w, x, y, z), world, unit
``root_lin_vel``              (T, 3)           pelvis linear velocity [m/s], **world** frame
``root_ang_vel``              (T, 3)           pelvis angular velocity [rad/s], **world** frame
                                               (MuJoCo's free-joint qvel[3:6] is in the body frame:
                                               see :meth:`MotionLibrary.qpos_qvel`)
``body_pos``                  (T, 4, 3)        world positions [m] of ``body_names`` (hands, feet)
``metric_<name>``             (C,)             per-clip retargeting quality (the report numbers)
============================  ===============  =====================================================

Velocities are central finite differences inside a clip, one-sided at its ends.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from warploco import rotations as rot
from warploco.atomic import atomic_path

FORMAT_VERSION = 1
"""Version of the file layout written by :meth:`MotionLibrary.save`."""

_ANON = "<MotionLibrary>"
_FRAME_FIELDS = {
    "q": (None,),  # (T, njoint)
    "qd": (None,),
    "root_pos": (3,),
    "root_quat": (4,),
    "root_lin_vel": (3,),
    "root_ang_vel": (3,),
    "body_pos": (None, 3),  # (T, nbody, 3)
}


@dataclass(kw_only=True)
class MotionLibrary:
    """Concatenated reference clips (see the module docstring for every field's shape and unit)."""

    fps: float
    joint_names: tuple[str, ...]
    body_names: tuple[str, ...]
    clip_names: tuple[str, ...]
    clip_sources: tuple[str, ...]
    clip_start: np.ndarray
    clip_length: np.ndarray
    q: np.ndarray
    qd: np.ndarray
    root_pos: np.ndarray
    root_quat: np.ndarray
    root_lin_vel: np.ndarray
    root_ang_vel: np.ndarray
    body_pos: np.ndarray
    metrics: dict[str, np.ndarray] = field(default_factory=dict)
    """Per-clip quality numbers, each (C,) float64 (e.g. ``kp_err_mean`` [m])."""
    clip_formats: tuple[str, ...] = ()
    """Per clip, the source format (``smplh`` / ``smplx`` / ``bvh``); empty when not recorded."""
    clip_rigs: tuple[str, ...] = ()
    """Per clip, the source skeleton rig (``smpl`` or a BVH rig name); empty when not recorded."""

    def __post_init__(self) -> None:
        _validate(self, _ANON)

    # ---- sizes and indexing --------------------------------------------------------------
    @property
    def num_clips(self) -> int:
        return len(self.clip_names)

    @property
    def num_frames(self) -> int:
        """Total frames T over all clips."""
        return int(self.q.shape[0])

    @property
    def dt(self) -> float:
        return 1.0 / self.fps

    def clip_slice(self, clip: int) -> slice:
        s = int(self.clip_start[clip])
        return slice(s, s + int(self.clip_length[clip]))

    def global_index(self, clip: np.ndarray, frame: np.ndarray) -> np.ndarray:
        """Global frame indices of (clip, frame-in-clip) pairs. Shapes: (n,) -> (n,)."""
        clip, frame = np.asarray(clip), np.asarray(frame)
        if np.any(frame < 0) or np.any(frame >= self.clip_length[clip]):
            raise IndexError("global_index: frame outside its clip")
        return self.clip_start[clip] + frame

    def sample(self, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
        """``n`` (clip, frame-in-clip) pairs drawn uniformly over all frames (so clips are weighted by
        their duration). Returns two int64 arrays of shape (n,)."""
        g = rng.integers(0, self.num_frames, size=n)
        clip = np.searchsorted(self.clip_start, g, side="right") - 1
        return clip.astype(np.int64), (g - self.clip_start[clip]).astype(np.int64)

    # ---- derived quantities --------------------------------------------------------------
    def qpos_qvel(self, frames: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """MuJoCo state of global frames: ``qpos`` (n, 7 + njoint) = root pos, root quat (w, x, y, z),
        joint angles (as :func:`warploco.robot.standing_qpos`); ``qvel`` (n, 6 + njoint) = root linear
        velocity (world), root angular velocity (**body** frame, MuJoCo's free joint), joint velocities."""
        f = np.asarray(frames, dtype=np.int64)
        qpos = np.concatenate([self.root_pos[f], self.root_quat[f], self.q[f]], axis=-1)
        ang_b = rot.quat_rotate(rot.quat_conj(self.root_quat[f]), self.root_ang_vel[f])
        qvel = np.concatenate([self.root_lin_vel[f], ang_b, self.qd[f]], axis=-1)
        return qpos, qvel

    def end_effectors_heading(self) -> np.ndarray:
        """``body_pos`` relative to the pelvis, in the pelvis heading frame [m] (the frame of the env's
        ``ee_pos_h`` and of the goal's hand targets). Shape: (T, len(body_names), 3)."""
        rel = self.body_pos - self.root_pos[:, None]
        yaw = heading(self.root_quat)
        c, s = np.cos(yaw)[:, None], np.sin(yaw)[:, None]
        return np.stack([c * rel[..., 0] + s * rel[..., 1], -s * rel[..., 0] + c * rel[..., 1], rel[..., 2]], -1)

    def hand_targets(self) -> np.ndarray:
        """Left/right hand positions relative to the pelvis in its heading frame [m]: the goal's
        ``p_L*, p_R*`` (DESIGN.md, eq. 2). Shape: (T, 2, 3)."""
        try:
            idx = [self.body_names.index(n) for n in ("left_hand", "right_hand")]
        except ValueError:
            raise ValueError(f"hand_targets: body_names {self.body_names} lack left_hand/right_hand") from None
        return self.end_effectors_heading()[:, idx]

    # ---- construction --------------------------------------------------------------------
    @classmethod
    def from_trajectories(
        cls,
        *,
        fps: float,
        clip_names: Sequence[str],
        clip_sources: Sequence[str],
        clip_length: Sequence[int],
        q: np.ndarray,
        root_pos: np.ndarray,
        root_quat: np.ndarray,
        metrics: dict[str, np.ndarray] | None = None,
        fk_model=None,
        clip_formats: Sequence[str] = (),
        clip_rigs: Sequence[str] = (),
    ) -> MotionLibrary:
        """Build a library from positions only: velocities by finite differences per clip and
        ``body_pos`` by forward kinematics (:mod:`warploco.kernels.fk`, end-effector sites).

        Args:
            fps: frame rate [Hz].
            clip_length: frames per clip, in order; they sum to T.
            q: (T, njoint) joint angles [rad]; root_pos (T, 3) [m]; root_quat (T, 4) (w, x, y, z).
            fk_model: :class:`~warploco.kernels.fk.FkModel` whose points are the bodies to store
                (default: the H1's END_EFFECTOR_SITES on the CPU).
        """
        import warp as wp

        from warploco.kernels import fk

        if fk_model is None:
            fk_model = fk.fk_model(device="cpu")
        lengths = np.asarray(clip_length, dtype=np.int64)
        start = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
        q = np.asarray(q, dtype=np.float64)
        root_pos = np.asarray(root_pos, dtype=np.float64)
        root_quat = rot.quat_normalize(root_quat)
        if q.shape[0] != lengths.sum():
            raise ValueError(f"from_trajectories: q has {q.shape[0]} frames, clip_length sums to {lengths.sum()}")
        if lengths.size and lengths.min() < 2:
            raise ValueError(f"from_trajectories: every clip needs >= 2 frames, got lengths {lengths.tolist()}")
        ip, im = clip_neighbours(start, lengths)  # all clips at once
        qd, lin = _fd(q, ip, im, fps), _fd(root_pos, ip, im, fps)
        ang = angular_velocity_world(root_quat, fps, ip, im)
        qpos = np.concatenate([root_pos, root_quat, q], axis=1).astype(np.float32)
        data = fk.fk_data(fk_model, qpos.shape[0])
        fk.forward_kinematics_qpos(fk_model, wp.array(qpos, dtype=wp.float32, device=fk_model.device), data)
        body_pos = data.points.numpy().astype(np.float64)  # fk_numpy's points, without its body poses
        return cls(
            fps=float(fps),
            joint_names=tuple(fk_model.joint_names),
            body_names=tuple(fk_model.point_names),
            clip_names=tuple(clip_names),
            clip_sources=tuple(clip_sources),
            clip_start=start,
            clip_length=lengths,
            q=q,
            qd=qd,
            root_pos=root_pos,
            root_quat=root_quat,
            root_lin_vel=lin,
            root_ang_vel=ang,
            body_pos=body_pos,
            metrics={k: np.asarray(v, dtype=np.float64) for k, v in (metrics or {}).items()},
            clip_formats=tuple(clip_formats),
            clip_rigs=tuple(clip_rigs),
        )

    # ---- file I/O ------------------------------------------------------------------------
    def save(self, path: str | os.PathLike) -> Path:
        """Write the library to ``path`` (``.npz``) atomically (temporary file + rename)."""
        path = Path(path)
        arrays = {
            "format_version": np.int64(FORMAT_VERSION),
            "fps": np.float64(self.fps),
            "joint_names": np.array(self.joint_names, dtype=str),
            "body_names": np.array(self.body_names, dtype=str),
            "clip_names": np.array(self.clip_names, dtype=str),
            "clip_sources": np.array(self.clip_sources, dtype=str),
            **{k: np.array(getattr(self, k), dtype=str) for k in ("clip_formats", "clip_rigs") if getattr(self, k)},
            "clip_start": self.clip_start,
            "clip_length": self.clip_length,
            **{k: getattr(self, k) for k in _FRAME_FIELDS},
            **{f"metric_{k}": v for k, v in self.metrics.items()},
        }
        with atomic_path(path) as tmp, open(tmp, "wb") as f:
            np.savez(f, **arrays)
        return path

    @classmethod
    def load(cls, path: str | os.PathLike) -> MotionLibrary:
        """Read and validate a library file.

        Raises:
            ValueError: naming the file and the field: unreadable file, missing field, unknown
                ``format_version``, wrong shape or dtype, NaN/Inf, non-unit quaternions,
                inconsistent clip starts/lengths.
        """
        path = Path(path)
        try:
            data = np.load(path, allow_pickle=False)
        except Exception as exc:
            raise ValueError(f"{path}: field '<file>': cannot read as a motion library ({exc})") from exc
        if not isinstance(data, np.lib.npyio.NpzFile):
            raise ValueError(f"{path}: field '<file>': expected an .npz archive")
        with data:
            try:
                fields = {k: np.asarray(data[k]) for k in data.files}
            except Exception as exc:
                raise ValueError(f"{path}: field '<file>': truncated or unreadable member ({exc})") from exc

        def need(key):
            if key not in fields:
                raise ValueError(f"{path}: field '{key}': missing (present: {sorted(fields)})")
            return fields[key]

        version = need("format_version")
        if version.shape != () or version.dtype.kind not in "iu" or int(version) != FORMAT_VERSION:
            raise ValueError(f"{path}: field 'format_version': expected {FORMAT_VERSION}, got {version!r}")
        strings = {}
        for key in ("joint_names", "body_names", "clip_names", "clip_sources"):
            arr = need(key)
            if arr.ndim != 1 or arr.dtype.kind != "U":
                raise ValueError(f"{path}: field '{key}': expected a 1-D string array, got {arr.dtype} {arr.shape}")
            strings[key] = tuple(str(s) for s in arr)
        for key in ("clip_formats", "clip_rigs"):  # optional (files written before they existed)
            if key in fields:
                arr = fields[key]
                if arr.ndim != 1 or arr.dtype.kind != "U":
                    raise ValueError(f"{path}: field '{key}': expected a 1-D string array, got {arr.dtype} {arr.shape}")
                strings[key] = tuple(str(s) for s in arr)
        fps = need("fps")
        if fps.shape != () or fps.dtype.kind not in "fiu":
            raise ValueError(f"{path}: field 'fps': expected a scalar, got {fps.dtype} {fps.shape}")
        kwargs = {k: need(k) for k in ("clip_start", "clip_length", *_FRAME_FIELDS)}
        metrics = {k[len("metric_") :]: v for k, v in fields.items() if k.startswith("metric_")}
        try:
            return cls(fps=float(fps), **strings, **kwargs, metrics=metrics)
        except ValueError as exc:  # name the file instead of the anonymous library
            raise ValueError(str(exc).replace(_ANON, str(path), 1)) from None


def _validate(lib: MotionLibrary, where: str) -> None:
    def fail(key: str, msg: str):
        raise ValueError(f"{where}: field '{key}': {msg}")

    if not (np.isfinite(lib.fps) and lib.fps > 0):
        fail("fps", f"expected a positive frame rate [Hz], got {lib.fps}")
    c = len(lib.clip_names)
    if c == 0:
        fail("clip_names", "the library has no clips")
    if len(lib.clip_sources) != c:
        fail("clip_sources", f"expected {c} entries (one per clip), got {len(lib.clip_sources)}")
    for key in ("clip_formats", "clip_rigs"):
        if len(getattr(lib, key)) not in (0, c):
            fail(key, f"expected {c} entries (one per clip) or none, got {len(getattr(lib, key))}")
    for key in ("clip_start", "clip_length"):
        arr = np.asarray(getattr(lib, key))
        if arr.shape != (c,) or arr.dtype.kind not in "iu":
            fail(key, f"expected an integer array of shape ({c},), got {arr.dtype} {arr.shape}")
        setattr(lib, key, arr.astype(np.int64))
    if np.any(lib.clip_length < 2):
        fail("clip_length", f"every clip needs at least 2 frames, got {lib.clip_length.min()}")
    start = np.concatenate([[0], np.cumsum(lib.clip_length)[:-1]])
    if not np.array_equal(start, lib.clip_start):
        fail("clip_start", "clips must be stored back to back in order (clip_start = cumsum of clip_length)")
    t = int(lib.clip_length.sum())
    nj, nb = len(lib.joint_names), len(lib.body_names)
    shapes = {
        "q": (t, nj),
        "qd": (t, nj),
        "root_pos": (t, 3),
        "root_quat": (t, 4),
        "root_lin_vel": (t, 3),
        "root_ang_vel": (t, 3),
        "body_pos": (t, nb, 3),
    }
    for key, shape in shapes.items():
        arr = np.asarray(getattr(lib, key))
        if arr.dtype.kind not in "fiu" or arr.shape != shape:
            fail(key, f"expected a float array of shape {shape} (T = sum of clip_length), got {arr.dtype} {arr.shape}")
        arr = arr.astype(np.float64)
        if not np.all(np.isfinite(arr)):
            fail(key, f"contains NaN or Inf (first at {tuple(int(i) for i in np.argwhere(~np.isfinite(arr))[0])})")
        setattr(lib, key, arr)
    norm = np.linalg.norm(lib.root_quat, axis=1)
    if np.any(np.abs(norm - 1.0) > 1e-3):
        fail("root_quat", f"quaternions must be unit (w, x, y, z); norms range {norm.min():.4f}..{norm.max():.4f}")
    for key, arr in list(lib.metrics.items()):
        arr = np.asarray(arr)
        if arr.shape != (c,) or arr.dtype.kind not in "fiu":
            fail(f"metric_{key}", f"expected a float array of shape ({c},), got {arr.dtype} {arr.shape}")
        lib.metrics[key] = arr.astype(np.float64)


# --------------------------------------------------------------------------------------------
# Finite differences and frames


def clip_neighbours(start: np.ndarray, lengths: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The next and previous frame of every frame of concatenated clips, within its clip (the frame itself at
    a clip's first / last frame): the stencil of :func:`_fd` and :func:`angular_velocity_world`. (T,), (T,)."""
    start, lengths = np.asarray(start, np.int64), np.asarray(lengths, np.int64)
    frame = np.arange(int(lengths.sum()))
    ip = np.minimum(frame + 1, np.repeat(start + lengths - 1, lengths))
    im = np.maximum(frame - 1, np.repeat(start, lengths))
    return ip, im


def _fd(x: np.ndarray, ip: np.ndarray, im: np.ndarray, fps: float) -> np.ndarray:
    """d/dt along axis 0 [unit/s] on the stencil ``ip``, ``im`` (:func:`clip_neighbours`): central differences
    inside a clip, one-sided at its ends (``np.gradient(x, dt, edge_order=1)`` clip by clip, bit for bit)."""
    return (x[ip] - x[im]) / ((ip - im) * (1.0 / fps))[:, None]


def angular_velocity_world(quat: np.ndarray, fps: float, ip: np.ndarray | None = None,
                           im: np.ndarray | None = None) -> np.ndarray:  # fmt: skip
    """World-frame angular velocity [rad/s] of (T, 4) (w, x, y, z) orientations: ``log(q[ip] q[im]^-1) /
    ((ip - im) dt)`` on the stencil of :func:`clip_neighbours` (default: one clip of T >= 2 frames). The sign
    of each quaternion does not matter (``quat_to_axis_angle`` takes the w >= 0 half). Shape: (T, 3)."""
    if ip is None or im is None:
        ip, im = clip_neighbours(np.zeros(1, np.int64), np.array([len(quat)]))
    q = rot.quat_normalize(quat)
    ang = rot.quat_to_axis_angle(rot.quat_mul(q[ip], rot.quat_conj(q[im])))
    ang *= (fps / (ip - im))[:, None]
    return ang


def body_angular_velocity(quat: np.ndarray, ang_vel_world: np.ndarray) -> np.ndarray:
    """World angular velocity (..., 3) -> body frame of ``quat`` (..., 4): MuJoCo's free-joint qvel[3:6]."""
    return rot.quat_rotate(rot.quat_conj(quat), ang_vel_world)


def heading(quat: np.ndarray) -> np.ndarray:
    """Yaw [rad] of the body x axis projected on the ground plane (``kernels.math.yaw_of``). (..., 4) -> (...)."""
    q = np.asarray(quat, dtype=np.float64)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.arctan2(2.0 * (x * y + w * z), 1.0 - 2.0 * (y * y + z * z))
