"""Batched point-target inverse kinematics on the FK tables of :mod:`warploco.kernels.fk` (the retargeter's solver).

Damped Gauss-Newton (Levenberg-Marquardt) with box limits, one thread per world (problem).
Unknowns per world (ndof = 6 + njoint): root translation (3, world), root rotation increment
(3, world axis-angle, left-multiplied), hinge angles. Residuals: sqrt(w_k) (p_k - t_k) for every
key point, sqrt(reg_j) (q_j - qref_j) for every hinge. The analytic Jacobian of a point is the
identity for the root translation, e_i x (p - root) for the root rotation and axis_w x (p - anchor_w)
for every hinge between the point's body and the root. Each iteration forms the normal equations in
thread-local memory, damps them (Marquardt), solves by Cholesky, and fixes joints that sit on a
limit and would be pushed out (one active-set re-solve); the step is then clamped into the limits,
so iterates never violate them. A step is kept only if it lowers the cost (else the damping grows).

Public: :class:`PointIK` (buffers allocated once; :meth:`PointIK.solve` launches the FK and the
iteration kernel in turn).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import warp as wp

from warploco.kernels.fk import FkData, FkModel, fk_data, forward_kinematics
from warploco.kernels.math import quat_mul, quat_normalize, rotate


@functools.cache
def _ik_kernel(njoint: int, maxchain: int):
    ndof = 6 + njoint
    Mat = wp.types.matrix(shape=(ndof, ndof), dtype=wp.float32)
    Vec = wp.types.vector(length=ndof, dtype=wp.float32)
    Cols = wp.types.matrix(shape=(maxchain, 3), dtype=wp.float32)
    Ids = wp.types.vector(length=maxchain, dtype=wp.int32)

    @wp.func
    def chol_solve(a: Any, b: Any):
        # a = L L^T in place (lower triangle), then two triangular solves; returns a^-1 b.
        for j in range(ndof):
            s = a[j, j]
            for k in range(j):
                s -= a[j, k] * a[j, k]
            d = wp.sqrt(wp.max(s, 1.0e-12))
            a[j, j] = d
            for i in range(j + 1, ndof):
                t = a[i, j]
                for k in range(j):
                    t -= a[i, k] * a[j, k]
                a[i, j] = t / d
        x = b
        for i in range(ndof):
            s = x[i]
            for k in range(i):
                s -= a[i, k] * x[k]
            x[i] = s / a[i, i]
        for ii in range(ndof):
            i = ndof - 1 - ii
            s = x[i]
            for k in range(i + 1, ndof):
                s -= a[k, i] * x[k]
            x[i] = s / a[i, i]
        return x

    @wp.kernel(enable_backward=False, module="unique")
    def ik_iterate(
        # Model:
        body_parent: wp.array[int],
        body_jnt: wp.array[int],
        jnt_axis: wp.array[wp.vec3],
        jnt_anchor: wp.array[wp.vec3],
        point_body: wp.array[int],
        jnt_lower: wp.array[float],
        jnt_upper: wp.array[float],
        # Data in:
        target_in: wp.array2d[wp.vec3],
        weight_in: wp.array2d[float],
        qref_in: wp.array2d[float],
        reg_in: wp.array[float],
        cand_xpos_in: wp.array2d[wp.vec3],
        cand_xquat_in: wp.array2d[wp.quat],
        cand_points_in: wp.array2d[wp.vec3],
        solve: int,
        lam_min: float,
        lam_max: float,
        rtol: float,
        # Data in/out (candidate: read, then replaced by the next one; accepted state):
        cand_root_pos: wp.array[wp.vec3],
        cand_root_quat: wp.array[wp.quat],
        cand_joint_q: wp.array2d[float],
        root_pos: wp.array[wp.vec3],
        root_quat: wp.array[wp.quat],
        joint_q: wp.array2d[float],
        xpos: wp.array2d[wp.vec3],
        xquat: wp.array2d[wp.quat],
        points: wp.array2d[wp.vec3],
        cost: wp.array[float],
        lam: wp.array[float],
        done: wp.array[int],
    ):
        w = wp.tid()
        npoint = point_body.shape[0]
        # Accept the candidate if it lowers the cost.
        c = float(0.0)  # noqa: UP018 (a Warp dynamic variable, mutated in loops)
        for k in range(npoint):
            d = cand_points_in[w, k] - target_in[w, k]
            c += weight_in[w, k] * wp.dot(d, d)
        for j in range(njoint):
            e = cand_joint_q[w, j] - qref_in[w, j]
            c += reg_in[j] * e * e
        c = 0.5 * c
        if c <= cost[w]:
            if cost[w] - c <= rtol * c:
                done[w] = 1  # converged: a step that lowers the cost by less than rtol (relative)
            cost[w] = c
            lam[w] = wp.max(lam[w] * 0.3, lam_min)
            root_pos[w] = cand_root_pos[w]
            root_quat[w] = cand_root_quat[w]
            for j in range(njoint):
                joint_q[w, j] = cand_joint_q[w, j]
            for b in range(body_parent.shape[0]):
                xpos[w, b] = cand_xpos_in[w, b]
                xquat[w, b] = cand_xquat_in[w, b]
            for k in range(npoint):
                points[w, k] = cand_points_in[w, k]
        else:
            lam[w] = wp.min(lam[w] * 5.0, lam_max)
            if lam[w] >= lam_max:
                done[w] = 1  # no descent step left
        if solve == 0 or done[w] != 0:
            return

        # Normal equations at the accepted state.
        a = Mat()
        g = Vec()
        rp = root_pos[w]
        for k in range(npoint):
            wk = weight_in[w, k]
            if wk > 0.0:
                p = points[w, k]
                r = p - target_in[w, k]
                ids = Ids()
                cols = Cols()
                dp = p - rp
                for i in range(3):
                    ids[i] = i
                    cols[i, i] = 1.0
                    unit = wp.vec3(0.0)
                    unit[i] = 1.0
                    cr = wp.cross(unit, dp)
                    ids[3 + i] = 3 + i
                    cols[3 + i, 0] = cr[0]
                    cols[3 + i, 1] = cr[1]
                    cols[3 + i, 2] = cr[2]
                n = int(6)  # noqa: UP018
                b = point_body[k]
                while b >= 0:
                    j = body_jnt[b]
                    if j >= 0:
                        q = xquat[w, b]
                        ax = rotate(q, jnt_axis[b])
                        anchor = xpos[w, b] + rotate(q, jnt_anchor[b])
                        cr = wp.cross(ax, p - anchor)
                        ids[n] = 6 + j
                        cols[n, 0] = cr[0]
                        cols[n, 1] = cr[1]
                        cols[n, 2] = cr[2]
                        n += 1
                    b = body_parent[b]
                for u in range(n):
                    cu = wp.vec3(cols[u, 0], cols[u, 1], cols[u, 2])
                    iu = ids[u]
                    g[iu] += wk * wp.dot(cu, r)
                    for v in range(u + 1):
                        iv = ids[v]
                        h = wk * wp.dot(cu, wp.vec3(cols[v, 0], cols[v, 1], cols[v, 2]))
                        a[iu, iv] += h
                        if u != v:
                            a[iv, iu] += h
        for j in range(njoint):
            a[6 + j, 6 + j] += reg_in[j]
            g[6 + j] += reg_in[j] * (joint_q[w, j] - qref_in[w, j])
        mu = lam[w]
        for i in range(ndof):
            a[i, i] += mu * a[i, i] + 1.0e-6
        dx = chol_solve(a, -g)
        # Joints on a limit that the step pushes outwards are held fixed: re-solve without them.
        fixed = int(0)  # noqa: UP018
        for j in range(njoint):
            qj = joint_q[w, j]
            if (qj + dx[6 + j] < jnt_lower[j] and qj <= jnt_lower[j] + 1.0e-5) or (
                qj + dx[6 + j] > jnt_upper[j] and qj >= jnt_upper[j] - 1.0e-5
            ):
                fixed += 1
                for i in range(ndof):
                    a[6 + j, i] = 0.0
                    a[i, 6 + j] = 0.0
                a[6 + j, 6 + j] = 1.0
                g[6 + j] = 0.0
        if fixed > 0:
            dx = chol_solve(a, -g)
        # Candidate = state (+) step, clamped into the limits.
        cand_root_pos[w] = rp + wp.vec3(dx[0], dx[1], dx[2])
        om = wp.vec3(dx[3], dx[4], dx[5])
        ang = wp.length(om)
        dq = wp.quat(1.0, 0.0, 0.0, 0.0)
        if ang > 1.0e-9:
            s = wp.sin(0.5 * ang) / ang
            dq = wp.quat(wp.cos(0.5 * ang), s * om[0], s * om[1], s * om[2])
        cand_root_quat[w] = quat_normalize(quat_mul(dq, root_quat[w]))
        for j in range(njoint):
            cand_joint_q[w, j] = wp.clamp(joint_q[w, j] + dx[6 + j], jnt_lower[j], jnt_upper[j])

    return ik_iterate


class PointIK:
    """Batched point-target IK for ``nworld`` independent problems (buffers allocated once).

    Minimises ``0.5 sum_k w_k |p_k(x) - t_k|^2 + 0.5 sum_j reg_j (q_j - qref_j)^2`` over the root pose
    and the hinge angles, with ``model.joint_range`` as hard box limits (iterates stay inside).

    Args:
        model: Tables whose key points are the IK targets' points.
        nworld: Number of problems solved together (e.g. every frame of every clip).
    """

    def __init__(self, model: FkModel, nworld: int):
        self.model = model
        self.nworld = nworld
        dev = model.device
        self.cur = fk_data(model, nworld)
        self.cand = fk_data(model, nworld)
        self.cost = wp.zeros(nworld, dtype=wp.float32, device=dev)
        self.lam = wp.zeros(nworld, dtype=wp.float32, device=dev)
        self.done = wp.zeros(nworld, dtype=wp.int32, device=dev)
        self._lower = wp.array(model.joint_range[:, 0].astype(np.float32), device=dev)
        self._upper = wp.array(model.joint_range[:, 1].astype(np.float32), device=dev)
        jnt = model.body_jnt.numpy()
        depth = max(sum(1 for i in model.ancestors(int(b)) if jnt[i] >= 0) for b in model.point_body.numpy())
        self._kernel = _ik_kernel(model.njoint, 6 + depth)

    def solve(
        self,
        target: wp.array,
        weight: wp.array,
        qref: wp.array,
        reg: wp.array,
        *,
        iterations: int = 20,
        lam_init: float = 1.0e-2,
        lam_min: float = 1.0e-6,
        lam_max: float = 1.0e6,
        rtol: float = 1.0e-5,
    ) -> FkData:
        """Run ``iterations`` LM steps from the initial guess in ``self.cand`` (``root_pos``,
        ``root_quat``, ``joint_q``; joint angles must lie inside the limits).

        Args:
            target: Key point targets [m], world. Shape: (nworld, npoint), vec3.
            weight: Key point weights [1/m^2] (0 = ignored). Shape: (nworld, npoint).
            qref: Reference joint angles of the regulariser [rad]. Shape: (nworld, njoint).
            reg: Regulariser weight per joint [1/rad^2]. Shape: (njoint,).
            rtol: A world stops iterating once an accepted step lowers its cost by less than ``rtol``
                (relative), or when its damping reaches ``lam_max``.

        Returns:
            ``self.cur``: the accepted solution (root pose, joint angles, body poses, key points);
            ``self.cost`` holds the final cost per world.
        """
        m, n = self.model, self.nworld
        for name, arr, shape in (
            ("target", target, (n, m.npoint)),
            ("weight", weight, (n, m.npoint)),
            ("qref", qref, (n, m.njoint)),
            ("reg", reg, (m.njoint,)),
        ):
            if arr.shape != shape:
                raise ValueError(f"PointIK.solve: {name} shape {arr.shape}, expected {shape}")
        self.cost.fill_(1.0e30)
        self.lam.fill_(lam_init)
        self.done.zero_()
        cur, cand = self.cur, self.cand
        for it in range(iterations + 1):
            forward_kinematics(m, cand.root_pos, cand.root_quat, cand.joint_q, cand)
            wp.launch(
                self._kernel,
                dim=n,
                inputs=[
                    m.body_parent, m.body_jnt, m.jnt_axis, m.jnt_anchor, m.point_body, self._lower, self._upper,
                    target, weight, qref, reg, cand.xpos, cand.xquat, cand.points,
                    int(it < iterations), lam_min, lam_max, rtol,
                    cand.root_pos, cand.root_quat, cand.joint_q,
                    cur.root_pos, cur.root_quat, cur.joint_q, cur.xpos, cur.xquat, cur.points,
                    self.cost, self.lam, self.done,
                ],
                device=m.device,
            )  # fmt: skip
        return cur


# --------------------------------------------------------------------------------------------
# Lowest geom point (the retargeter's ground contact / penetration), on the solver's device

GEOM_SPHERE, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_BOX = 2, 3, 5, 6
"""``mujoco.mjtGeom`` values of the primitives :func:`lowest_geom_z` handles."""


@wp.kernel(enable_backward=False, module="unique")
def lowest_geom_z(
    body_xpos: wp.array2d[wp.vec3],
    body_xquat: wp.array2d[wp.quat],
    geom_body: wp.array[int],
    geom_pos: wp.array[wp.vec3],
    geom_quat: wp.array[wp.quat],
    geom_type: wp.array[int],
    geom_size: wp.array[wp.vec3],
    lowest: wp.array[float],
):
    """Per world: the lowest world z [m] over the geoms (spheres, capsules, cylinders, boxes; MuJoCo
    sizes; geom pose in its body's frame, (w, x, y, z) quaternions), as ``robot.geom_lowest_z``."""
    w = wp.tid()
    low = float(1.0e30)  # noqa: UP018 (a Warp dynamic variable, mutated in the loop)
    for g in range(geom_body.shape[0]):
        b = geom_body[g]
        q = body_xquat[w, b]
        c = body_xpos[w, b] + rotate(q, geom_pos[g])
        r = quat_mul(q, geom_quat[g])
        ax = rotate(r, wp.vec3(1.0, 0.0, 0.0))[2]  # world z of each local axis
        ay = rotate(r, wp.vec3(0.0, 1.0, 0.0))[2]
        az = rotate(r, wp.vec3(0.0, 0.0, 1.0))[2]
        s = geom_size[g]
        t = geom_type[g]
        drop = float(0.0)  # noqa: UP018 (a Warp dynamic variable)
        if t == 2:
            drop = s[0]
        elif t == 3:
            drop = s[1] * wp.abs(az) + s[0]
        elif t == 5:
            drop = s[1] * wp.abs(az) + s[0] * wp.sqrt(wp.max(0.0, 1.0 - az * az))
        else:
            drop = wp.abs(ax) * s[0] + wp.abs(ay) * s[1] + wp.abs(az) * s[2]
        low = wp.min(low, c[2] - drop)
    lowest[w] = low


def fk_lowest(model: FkModel, geoms, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Forward kinematics and lowest geom point of ``qpos`` (n, 7 + njoint) on ``model.device``,
    without bringing the body poses to the host: returns the key points (n, npoint, 3) and the
    lowest geom z (n,) [m], float64 (computed in float32).

    Args:
        geoms: a ``warploco.imitation.quality.RobotGeoms`` (its tables are copied to the device once).
    """
    from warploco.kernels.fk import forward_kinematics_qpos

    dev = model.device
    tables = getattr(geoms, "_device_tables", {}).get(str(dev))
    if tables is None:
        if not np.isin(geoms.type, (GEOM_SPHERE, GEOM_CAPSULE, GEOM_CYLINDER, GEOM_BOX)).all():
            raise ValueError(f"fk_lowest: unsupported geom types {sorted(set(geoms.type.tolist()))}")
        tables = (
            wp.array(geoms.body.astype(np.int32), dtype=int, device=dev),
            wp.array(geoms.pos.astype(np.float32), dtype=wp.vec3, device=dev),
            wp.array(geoms.quat.astype(np.float32), dtype=wp.quat, device=dev),
            wp.array(geoms.type.astype(np.int32), dtype=int, device=dev),
            wp.array(geoms.size.astype(np.float32), dtype=wp.vec3, device=dev),
        )
        geoms._device_tables = {**getattr(geoms, "_device_tables", {}), str(dev): tables}
    qpos = np.asarray(qpos, dtype=np.float32)
    data = fk_data(model, qpos.shape[0])
    forward_kinematics_qpos(model, wp.array(qpos, dtype=wp.float32, device=dev), data)
    low = wp.empty(qpos.shape[0], dtype=float, device=dev)
    wp.launch(lowest_geom_z, dim=qpos.shape[0], inputs=[data.xpos, data.xquat, *tables, low], device=dev)
    return data.points.numpy().astype(np.float64), low.numpy().astype(np.float64)


# --------------------------------------------------------------------------------------------
# Jerk-penalised smoothing of trajectories (the retargeter's jerk term), one thread per clip


@wp.func
def _dtd(i: int, j: int, n: int) -> wp.float64:
    """Entry (i, j) of D^T D for the third-difference operator D ((n - 3) x n, rows (-1, 3, -3, 1))."""
    c = wp.vec4d(wp.float64(-1.0), wp.float64(3.0), wp.float64(-3.0), wp.float64(1.0))
    s = wp.float64(0.0)
    r0 = wp.max(wp.max(i, j) - 3, 0)
    r1 = wp.min(wp.min(i, j), n - 4)
    for r in range(r0, r1 + 1):
        s += c[i - r] * c[j - r]
    return s


@wp.kernel(enable_backward=False, module="unique")
def jerk_smooth_kernel(
    clip_start: wp.array[int],
    clip_len: wp.array[int],
    lam: wp.float64,
    band: wp.array2d[wp.float64],
    x: wp.array2d[wp.float64],
):
    """Per clip c (thread): every column of ``x`` over the clip's rows becomes the minimiser y of
    |y - x|^2 + lam |D y|^2 (D: third differences), i.e. (I + lam D^T D) y = x, solved by a banded
    Cholesky factorisation (bandwidth 3, factor in ``band`` (N, 4): band[i, m] = L[i, i - m]).
    Clips shorter than 4 rows are left unchanged (no third difference)."""
    c = wp.tid()
    s0 = clip_start[c]
    n = clip_len[c]
    if n < 4:
        return
    for i in range(n):
        for m in range(3, -1, -1):  # L[i, j], j = i - m, from the leftmost band entry to the diagonal
            j = i - m
            if j >= 0:
                a = lam * _dtd(i, j, n)
                if m == 0:
                    a += wp.float64(1.0)
                for k in range(wp.max(i - 3, 0), j):
                    a -= band[s0 + i, i - k] * band[s0 + j, j - k]
                if m == 0:
                    band[s0 + i, 0] = wp.sqrt(a)
                else:
                    band[s0 + i, m] = a / band[s0 + j, 0]
    for d in range(x.shape[1]):
        for i in range(n):  # L y = x
            v = x[s0 + i, d]
            for m in range(1, wp.min(i, 3) + 1):
                v -= band[s0 + i, m] * x[s0 + i - m, d]
            x[s0 + i, d] = v / band[s0 + i, 0]
        for ii in range(n):  # L^T y' = y
            i = n - 1 - ii
            v = x[s0 + i, d]
            for m in range(1, wp.min(n - 1 - i, 3) + 1):
                v -= band[s0 + i + m, m] * x[s0 + i + m, d]
            x[s0 + i, d] = v / band[s0 + i, 0]


def jerk_lambda(cutoff_hz: float, fps: float) -> float:
    """Weight ``lam`` of the jerk term whose smoother (:func:`jerk_smooth`) halves the amplitude of a
    sinusoid at ``cutoff_hz`` [Hz] sampled at ``fps`` [Hz]: away from the clip ends its gain at f is
    1 / (1 + lam (2 sin(pi f / fps))^6), a zero-phase sixth-order low-pass, so lam = (2 sin(pi cutoff / fps))^-6."""
    if not 0.0 < cutoff_hz < fps / 2.0:
        raise ValueError(f"jerk_lambda: cutoff {cutoff_hz} Hz must lie in (0, fps / 2 = {fps / 2} Hz)")
    return float((2.0 * np.sin(np.pi * cutoff_hz / fps)) ** -6)


def jerk_smooth(x: np.ndarray, lengths, lam: float, device=None) -> np.ndarray:
    """Jerk-penalised smoothing of trajectories: per clip (consecutive rows of ``x`` (N, D), clip
    lengths ``lengths`` summing to N) and column, the minimiser y of |y - x|^2 + lam |D^3 y|^2 with
    D^3 the third finite difference (no boundary condition: a quadratic trend is kept exactly).
    Runs on ``device`` (float64); returns a new (N, D) float64 array."""
    x = np.asarray(x, dtype=np.float64)
    lengths = np.asarray(lengths, dtype=np.int64)
    if x.ndim != 2 or lengths.ndim != 1 or int(lengths.sum()) != x.shape[0] or (lengths < 0).any():
        raise ValueError(f"jerk_smooth: x (N, D) with N = sum(lengths); got {x.shape} and {lengths.sum()}")
    if not lam >= 0.0:
        raise ValueError(f"jerk_smooth: lam must be >= 0, got {lam}")
    if lam == 0.0 or x.size == 0:
        return x.copy()
    starts = wp.array(np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int32), dtype=int, device=device)
    counts = wp.array(lengths.astype(np.int32), dtype=int, device=device)
    xs = wp.array(np.ascontiguousarray(x), dtype=wp.float64, device=device)
    band = wp.empty((x.shape[0], 4), dtype=wp.float64, device=device)
    wp.launch(jerk_smooth_kernel, dim=len(lengths), inputs=[starts, counts, wp.float64(lam), band, xs], device=device)
    return xs.numpy()
