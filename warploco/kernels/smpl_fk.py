"""Clip loading on the CPU in Warp kernels (float64): slerp resampling of axis-angle rotations and the
SMPL skeleton's forward kinematics, one thread per output frame (and joint, for the resampling).

These are the per-frame hot loops of :func:`warploco.imitation.amass.load_clip` and
:func:`warploco.imitation.smpl.forward_kinematics`. They compute what the NumPy reference code of
:mod:`warploco.rotations` computes (the same formulas and small-angle branches, float64), so the results
agree with it to float64 round-off (tested: ``tests/test_smpl_fk_kernels.py``), and being Warp
launches they release the GIL: a loader thread running them overlaps the retargeter's solver.

Quaternions are (w, x, y, z) in ``wp.vec4d`` (not ``wp.quatd``, whose built-ins assume x, y, z, w).
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warploco.kernels.math import quat_mul, quat_normalize, rotate

wp.set_module_options({"enable_backward": False})

_EPS = 1.0e-12


@wp.func
def _aa_to_quat(aa: wp.vec3d) -> wp.vec4d:
    """Axis-angle -> unit (w, x, y, z), as ``rotations.axis_angle_to_quat`` (Taylor branch below 1e-4 rad)."""
    angle = wp.sqrt(aa[0] * aa[0] + aa[1] * aa[1] + aa[2] * aa[2])
    half = wp.float64(0.5) * angle
    k = wp.float64(0.0)
    if angle < wp.float64(1.0e-4):
        k = wp.float64(0.5) - angle * angle / wp.float64(48.0)
    else:
        k = wp.sin(half) / angle
    return wp.vec4d(wp.cos(half), aa[0] * k, aa[1] * k, aa[2] * k)


@wp.func
def _quat_to_aa(q_in: wp.vec4d) -> wp.vec3d:
    """Unit quaternion -> axis-angle with angle in [0, pi], as ``rotations.quat_to_axis_angle``."""
    q = quat_normalize(q_in)
    if q[0] < wp.float64(0.0):
        q = -q
    w = q[0]
    s = wp.sqrt(q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    k = wp.float64(0.0)
    if s < wp.float64(1.0e-8):
        k = wp.float64(2.0) / wp.max(w, wp.float64(_EPS))
    else:
        k = wp.float64(2.0) * wp.atan2(s, w) / s
    return wp.vec3d(q[1] * k, q[2] * k, q[3] * k)


@wp.func
def _slerp(q0: wp.vec4d, q1_in: wp.vec4d, t: wp.float64) -> wp.vec4d:
    """The short way round, as ``rotations.slerp`` (linear weights where sin(theta) < 1e-9)."""
    dot = wp.dot(q0, q1_in)
    q1 = q1_in
    if dot < wp.float64(0.0):
        q1 = -q1_in
    dot = wp.min(wp.abs(dot), wp.float64(1.0))
    theta = wp.acos(dot)
    sin_theta = wp.sin(theta)
    w0 = wp.float64(1.0) - t
    w1 = t
    if not (sin_theta < wp.float64(1.0e-9)):
        w0 = wp.sin((wp.float64(1.0) - t) * theta) / sin_theta
        w1 = wp.sin(t * theta) / sin_theta
    return quat_normalize(w0 * q0 + w1 * q1)


@wp.kernel
def _resample_aa(
    aa_in: wp.array2d[wp.vec3d],
    i0_in: wp.array[int],
    i1_in: wp.array[int],
    frac_in: wp.array[wp.float64],
    aa_out: wp.array2d[wp.vec3d],
):
    t, j = wp.tid()
    i0 = i0_in[t]
    i1 = i1_in[t]
    f = frac_in[t]
    if f == wp.float64(0.0):
        aa_out[t, j] = aa_in[i0, j]  # on a source frame: the input bit for bit
    elif f == wp.float64(1.0):
        aa_out[t, j] = aa_in[i1, j]
    else:
        aa_out[t, j] = _quat_to_aa(_slerp(_aa_to_quat(aa_in[i0, j]), _aa_to_quat(aa_in[i1, j]), f))


@wp.kernel
def _skeleton_fk(
    parents: wp.array[int],
    offsets: wp.array[wp.vec3d],
    aa_in: wp.array2d[wp.vec3d],
    pelvis_in: wp.array[wp.vec3d],
    pos_out: wp.array2d[wp.vec3d],
    quat_out: wp.array2d[wp.vec4d],
):
    t = wp.tid()
    nj = parents.shape[0]
    pos_out[t, 0] = pelvis_in[t]
    quat_out[t, 0] = _aa_to_quat(aa_in[t, 0])
    j = int(1)  # noqa: UP018 (a dynamic Warp variable, mutated in the loop)
    while j < nj:  # while, not range(): Warp's run-time range() iterator costs more than the body here
        p = parents[j]
        qp = quat_out[t, p]
        pos_out[t, j] = pos_out[t, p] + rotate(qp, offsets[j])
        quat_out[t, j] = quat_mul(qp, _aa_to_quat(aa_in[t, j]))
        j += 1
    # World orientations as rotations.matrix_to_quat returns them: unit, w >= 0.
    j = int(0)  # noqa: UP018
    while j < nj:
        q = quat_normalize(quat_out[t, j])
        if q[0] < wp.float64(0.0):
            q = -q
        quat_out[t, j] = q
        j += 1


_CPU = None


def _cpu():
    global _CPU
    if _CPU is None:
        from warploco.warp_setup import init_warp

        init_warp()
        _CPU = wp.get_device("cpu")
    return _CPU


def _vec3d(x: np.ndarray) -> wp.array:
    """(..., 3) float64 host array as a vec3d Warp array on the CPU (aliasing when contiguous)."""
    x = np.ascontiguousarray(x, dtype=np.float64)
    return wp.array(x.reshape(x.shape[:-1] + (3,)), dtype=wp.vec3d, device=_cpu(), copy=False)


def resample_axis_angle(aa: np.ndarray, i0: np.ndarray, i1: np.ndarray, frac: np.ndarray) -> np.ndarray:
    """Slerp of axis-angle rotations ``aa`` (T, J, 3) between frames ``i0`` and ``i1`` (T_out,) int with
    fractions ``frac`` (T_out,) in [0, 1]; a fraction of exactly 0 (1) copies frame ``i0`` (``i1``).
    Returns (T_out, J, 3) float64, angles in [0, pi] (off the source frames)."""
    aa = np.ascontiguousarray(aa, dtype=np.float64)
    if aa.ndim != 3 or aa.shape[2] != 3:
        raise ValueError(f"resample_axis_angle: aa must be (T, J, 3), got {aa.shape}")
    n_out, nj = len(frac), aa.shape[1]
    i0 = np.ascontiguousarray(i0, dtype=np.int32)
    i1 = np.ascontiguousarray(i1, dtype=np.int32)
    if n_out and (min(i0.min(), i1.min()) < 0 or max(i0.max(), i1.max()) >= aa.shape[0]):
        raise ValueError(f"resample_axis_angle: frame indices outside [0, {aa.shape[0]})")
    dev = _cpu()
    out = wp.empty((n_out, nj), dtype=wp.vec3d, device=dev)
    if n_out and nj:
        wp.launch(
            _resample_aa,
            dim=(n_out, nj),
            inputs=[
                _vec3d(aa),
                wp.array(i0, dtype=int, device=dev, copy=False),
                wp.array(i1, dtype=int, device=dev, copy=False),
                wp.array(np.ascontiguousarray(frac, dtype=np.float64), dtype=wp.float64, device=dev, copy=False),
            ],
            outputs=[out],
            device=dev,
        )
    return out.numpy().reshape(n_out, nj, 3)


def skeleton_fk(
    parents: np.ndarray, offsets: np.ndarray, aa: np.ndarray, pelvis_pos: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics of a joint tree from axis-angle rotations.

    Args:
        parents: (J,) parent index of each joint, parents[0] = -1, parents[j] < j.
        offsets: (J, 3) rest offset of each joint from its parent (row 0 unused).
        aa: (T, J, 3) axis-angle; ``aa[:, 0]`` the root's world orientation, the others local rotations.
        pelvis_pos: (T, 3) root world position.

    Returns: joint positions (T, J, 3) and world orientations (T, J, 4) (w, x, y, z), unit with w >= 0;
    float64.
    """
    parents = np.ascontiguousarray(parents, dtype=np.int32)
    aa = np.ascontiguousarray(aa, dtype=np.float64)
    t, nj = aa.shape[0], parents.shape[0]
    if aa.shape != (t, nj, 3) or np.shape(pelvis_pos) != (t, 3) or np.shape(offsets) != (nj, 3):
        raise ValueError(
            f"skeleton_fk: expected aa (T, {nj}, 3), pelvis_pos (T, 3), offsets ({nj}, 3); got {aa.shape}, "
            f"{np.shape(pelvis_pos)}, {np.shape(offsets)}"
        )
    if nj == 0 or parents[0] != -1 or np.any(parents[1:] >= np.arange(1, nj)) or np.any(parents[1:] < 0):
        raise ValueError(f"skeleton_fk: parents must have parents[0] = -1 and 0 <= parents[j] < j, got {parents}")
    dev = _cpu()
    pos = wp.empty((t, nj), dtype=wp.vec3d, device=dev)
    quat = wp.empty((t, nj), dtype=wp.vec4d, device=dev)
    if t:
        wp.launch(
            _skeleton_fk,
            dim=t,
            inputs=[
                wp.array(parents, dtype=int, device=dev, copy=False),
                _vec3d(offsets),
                _vec3d(aa),
                _vec3d(pelvis_pos),
            ],
            outputs=[pos, quat],
            device=dev,
        )
    return pos.numpy().reshape(t, nj, 3), quat.numpy().reshape(t, nj, 4)
