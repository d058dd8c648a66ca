"""Quaternion and frame helpers (``wp.func``) shared by every kernel.

Quaternions are **(w, x, y, z)** stored in ``wp.quat`` exactly as MuJoCo Warp stores them
(``q[0]`` is w). Warp's built-in quaternion operations assume (x, y, z, w), so kernels in warploco
use only these functions on MuJoCo-ordered quaternions.

Heading frame: the yaw-only frame of an orientation (rotation about world z by the yaw of the body
x axis projected onto the ground plane).
"""

from __future__ import annotations

from typing import Any

import warp as wp

# quat_mul, quat_normalize and rotate are generic over the scalar type (wp.quat / wp.vec3 and
# wp.quatd / wp.vec3d): the float64 instance serves the FK kernel's float64 overload (gradcheck).


@wp.func
def quat_mul(a: Any, b: Any):
    """Hamilton product a * b of (w, x, y, z) quaternions."""
    return type(a)(
        a[0] * b[0] - a[1] * b[1] - a[2] * b[2] - a[3] * b[3],
        a[0] * b[1] + a[1] * b[0] + a[2] * b[3] - a[3] * b[2],
        a[0] * b[2] - a[1] * b[3] + a[2] * b[0] + a[3] * b[1],
        a[0] * b[3] + a[1] * b[2] - a[2] * b[1] + a[3] * b[0],
    )


@wp.func
def quat_conj(q: wp.quat) -> wp.quat:
    """Conjugate (the inverse of a unit quaternion)."""
    return wp.quat(q[0], -q[1], -q[2], -q[3])


@wp.func
def quat_normalize(q: Any):
    """Unit quaternion in the direction of ``q`` (identity if ``q`` is zero)."""
    n = wp.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    zero = type(n)(0.0)
    if n < type(n)(1.0e-12):
        return type(q)(type(n)(1.0), zero, zero, zero)
    return type(q)(q[0] / n, q[1] / n, q[2] / n, q[3] / n)


@wp.func
def rotate(q: Any, v: Any):
    """Rotate ``v`` by unit quaternion ``q`` (body to world for a body orientation)."""
    u = type(v)(q[1], q[2], q[3])
    t = type(q[0])(2.0) * wp.cross(u, v)
    return v + q[0] * t + wp.cross(u, t)


@wp.func
def rotate_inv(q: wp.quat, v: wp.vec3) -> wp.vec3:
    """Rotate ``v`` by the inverse of unit quaternion ``q`` (world to body)."""
    u = wp.vec3(-q[1], -q[2], -q[3])
    t = 2.0 * wp.cross(u, v)
    return v + q[0] * t + wp.cross(u, t)


@wp.func
def yaw_of(q: wp.quat) -> float:
    """Heading angle [rad]: yaw of the body x axis projected on the ground plane."""
    # x axis of the rotation matrix: (1 - 2(y^2+z^2), 2(xy + wz), 2(xz - wy))
    fx = 1.0 - 2.0 * (q[2] * q[2] + q[3] * q[3])
    fy = 2.0 * (q[1] * q[2] + q[0] * q[3])
    return wp.atan2(fy, fx)


@wp.func
def yaw_quat(yaw: float) -> wp.quat:
    """Rotation by ``yaw`` [rad] about world z."""
    h = 0.5 * yaw
    return wp.quat(wp.cos(h), 0.0, 0.0, wp.sin(h))


@wp.func
def to_heading(q: wp.quat, v: wp.vec3) -> wp.vec3:
    """Express world vector ``v`` in the heading frame of orientation ``q``."""
    yaw = yaw_of(q)
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec3(c * v[0] + s * v[1], -s * v[0] + c * v[1], v[2])


@wp.func
def from_heading(q: wp.quat, v: wp.vec3) -> wp.vec3:
    """Express heading-frame vector ``v`` of orientation ``q`` in the world frame."""
    yaw = yaw_of(q)
    c = wp.cos(yaw)
    s = wp.sin(yaw)
    return wp.vec3(c * v[0] - s * v[1], s * v[0] + c * v[1], v[2])


@wp.func
def projected_gravity(q: wp.quat) -> wp.vec3:
    """World gravity direction (0, 0, -1) expressed in the body frame of ``q``."""
    return rotate_inv(q, wp.vec3(0.0, 0.0, -1.0))


@wp.func
def quat_from_qpos(qpos: wp.array2d[float], world: int, adr: int) -> wp.quat:
    """The (w, x, y, z) quaternion stored at ``qpos[world, adr:adr + 4]``, normalised."""
    return quat_normalize(wp.quat(qpos[world, adr], qpos[world, adr + 1], qpos[world, adr + 2], qpos[world, adr + 3]))


@wp.func
def vec3_from_row(a: wp.array2d[float], row: int, adr: int) -> wp.vec3:
    """``a[row, adr:adr + 3]`` as a vec3."""
    return wp.vec3(a[row, adr], a[row, adr + 1], a[row, adr + 2])


@wp.func
def is_finite3(v: wp.vec3) -> bool:
    """All three components are finite."""
    return wp.isfinite(v[0]) and wp.isfinite(v[1]) and wp.isfinite(v[2])
