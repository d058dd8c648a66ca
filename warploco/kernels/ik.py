"""Batched point-target inverse kinematics on the FK tables of :mod:`warploco.kernels.fk` (the retargeter's solver).

Damped Gauss-Newton (Levenberg-Marquardt) with box limits, one thread per world (problem).
Unknowns per world (ndof = njoint + 6): hinge angles, root translation (3, world), root rotation
increment (3, world axis-angle, left-multiplied). Residuals: sqrt(w_k) (p_k - t_k) for every
key point, sqrt(reg_j) (q_j - qref_j) for every hinge. The analytic Jacobian of a point is the
identity for the root translation, e_i x (p - root) for the root rotation and axis_w x (p - anchor_w)
for every hinge between the point's body and the root. Each iteration forms the normal equations in
thread-local memory (the root's block from sums over the points, each hinge's world axis and anchor
once), damps them (Marquardt), solves by an envelope Cholesky (a leg's hinges couple only to that
leg's and the root's unknowns), and fixes joints that sit on a
limit and would be pushed out (one active-set re-solve); the step is then clamped into the limits,
so iterates never violate them. A step is kept only if it lowers the cost (else the damping grows).

Public: :class:`PointIK` (buffers allocated once; :meth:`PointIK.solve` is one launch: each thread
runs its world's whole LM loop, forward kinematics included, in thread-local memory and stops as
soon as its world has converged).
"""

from __future__ import annotations

import functools
from typing import Any

import numpy as np
import warp as wp

from warploco.kernels.fk import FkData, FkModel, fk_data, hinge_frame
from warploco.kernels.math import quat_mul, quat_normalize, rotate


@functools.cache
def _ik_kernel(njoint: int, maxchain: int, nbody: int, npoint: int):
    ndof = 6 + njoint
    depth = max(maxchain - 6, 1)  # hinges between a point's body and the root, at most
    Mat = wp.types.matrix(shape=(ndof, ndof), dtype=wp.float32)
    Vec = wp.types.vector(length=ndof, dtype=wp.float32)
    Cols = wp.types.matrix(shape=(depth, 3), dtype=wp.float32)
    Ids = wp.types.vector(length=depth, dtype=wp.int32)
    Bodies = wp.types.matrix(shape=(nbody, 3), dtype=wp.float32)
    BodyPos = Bodies
    BodyQuat = wp.types.matrix(shape=(nbody, 4), dtype=wp.float32)
    Points = wp.types.matrix(shape=(npoint, 3), dtype=wp.float32)
    Joints = wp.types.vector(length=njoint, dtype=wp.float32)

    @wp.func
    def chol_solve(a: Any, b: Any, first: Any):
        # a = L L^T in place (lower triangle), then two triangular solves; returns a^-1 b. Envelope
        # (profile) Cholesky: row i of a, and so of L, is zero left of column first[i] (a leg's hinges
        # couple only to that leg's and the root's unknowns), so those products are skipped. The
        # inner loops with bounds known only at run time are while loops: Warp's range() iterator
        # (any sign of step) cost several times the multiply-add on the CPU.
        for j in range(ndof):
            fj = first[j]
            s = a[j, j]
            k = fj
            while k < j:
                s -= a[j, k] * a[j, k]
                k += 1
            d = wp.sqrt(wp.max(s, 1.0e-12))
            a[j, j] = d
            i = j + 1
            while i < ndof:
                fi = first[i]
                if fi <= j:
                    t = a[i, j]
                    k = wp.max(fi, fj)
                    while k < j:
                        t -= a[i, k] * a[j, k]
                        k += 1
                    a[i, j] = t / d
                i += 1
        x = b
        for i in range(ndof):
            s = x[i]
            k = first[i]
            while k < i:
                s -= a[i, k] * x[k]
                k += 1
            x[i] = s / a[i, i]
        for ii in range(ndof):
            i = ndof - 1 - ii
            s = x[i]
            k = i + 1
            while k < ndof:
                if first[k] <= i:
                    s -= a[k, i] * x[k]
                k += 1
            x[i] = s / a[i, i]
        return x

    @wp.kernel(enable_backward=False, module="unique")
    def ik_solve(
        # Model:
        body_parent: wp.array[int],
        body_pos: wp.array[wp.vec3],
        body_quat: wp.array[wp.quat],
        body_jnt: wp.array[int],
        jnt_axis: wp.array[wp.vec3],
        jnt_anchor: wp.array[wp.vec3],
        jnt_ref: wp.array[float],
        point_body: wp.array[int],
        point_pos: wp.array[wp.vec3],
        jnt_lower: wp.array[float],
        jnt_upper: wp.array[float],
        chol_first: wp.array[int],
        # Data in:
        target_in: wp.array2d[wp.vec3],
        weight_in: wp.array2d[float],
        qref_in: wp.array2d[float],
        reg_in: wp.array[float],
        root_pos_in: wp.array[wp.vec3],
        root_quat_in: wp.array[wp.quat],
        joint_q_in: wp.array2d[float],
        iterations: int,
        lam_init: float,
        lam_min: float,
        lam_max: float,
        rtol: float,
        # Data out (the accepted solution and its FK):
        root_pos_out: wp.array[wp.vec3],
        root_quat_out: wp.array[wp.quat],
        joint_q_out: wp.array2d[float],
        xpos_out: wp.array2d[wp.vec3],
        xquat_out: wp.array2d[wp.quat],
        points_out: wp.array2d[wp.vec3],
        cost_out: wp.array[float],
    ):
        w = wp.tid()
        # Candidate (starts at the initial guess) and accepted state, in thread-local memory.
        c_rp = root_pos_in[w]
        c_rq = root_quat_in[w]
        c_q = Joints()
        for j in range(njoint):
            c_q[j] = joint_q_in[w, j]
        c_bpos = BodyPos()
        c_bquat = BodyQuat()
        c_pts = Points()
        rp = c_rp
        rq = c_rq
        jq = c_q
        bpos = c_bpos
        bquat = c_bquat
        pts = c_pts
        cost = float(1.0e30)  # noqa: UP018 (Warp dynamic variables, mutated in the loop)
        lam = float(lam_init)
        for it in range(iterations + 1):
            # Forward kinematics of the candidate (as warploco.kernels.fk.forward_kinematics).
            rqn = quat_normalize(c_rq)
            for b in range(nbody):
                parent = body_parent[b]
                pos = c_rp
                quat = rqn
                if parent >= 0:
                    pv = c_bquat[parent]
                    pquat = wp.quat(pv[0], pv[1], pv[2], pv[3])
                    pos = c_bpos[parent] + rotate(pquat, body_pos[b])
                    quat = quat_mul(pquat, body_quat[b])
                j = body_jnt[b]
                if j >= 0:
                    pos, quat = hinge_frame(pos, quat, jnt_anchor[b], jnt_axis[b], c_q[j] - jnt_ref[b])
                c_bpos[b] = pos
                c_bquat[b] = wp.vec4(quat[0], quat[1], quat[2], quat[3])
            for k in range(npoint):
                pb = point_body[k]
                pv = c_bquat[pb]
                c_pts[k] = c_bpos[pb] + rotate(wp.quat(pv[0], pv[1], pv[2], pv[3]), point_pos[k])
            # Accept the candidate if it lowers the cost.
            c = float(0.0)  # noqa: UP018
            for k in range(npoint):
                d = c_pts[k] - target_in[w, k]
                c += weight_in[w, k] * wp.dot(d, d)
            for j in range(njoint):
                e = c_q[j] - qref_in[w, j]
                c += reg_in[j] * e * e
            c = 0.5 * c
            done = int(0)  # noqa: UP018
            if c <= cost:
                if cost - c <= rtol * c:
                    done = 1  # converged: a step that lowers the cost by less than rtol (relative)
                cost = c
                lam = wp.max(lam * 0.3, lam_min)
                rp = c_rp
                rq = c_rq
                jq = c_q
                bpos = c_bpos
                bquat = c_bquat
                pts = c_pts
            else:
                lam = wp.min(lam * 5.0, lam_max)
                if lam >= lam_max:
                    done = 1  # no descent step left
            if it == iterations or done != 0:
                break

            # Normal equations at the accepted state. Unknowns: the hinges (index j), then the root's
            # translation (R .. R + 2) and rotation (R + 3 .. R + 5), R = njoint. Per point (weight wk,
            # residual r, dp = p - root): the root's columns are e_i (translation) and e_i x dp
            # (rotation), so its 6 x 6 block and gradient are sums over the points (s0 = sum wk,
            # s1 = sum wk dp, s2 = sum wk dp dp^T): [[s0 I, -[s1]x], [[s1]x, tr(s2) I - s2]]; a hinge
            # column c couples to them through wk c (translation) and wk dp x c (rotation), and to the
            # chain's other hinges through wk c . c'.
            a = Mat()
            g = Vec()
            axes = Bodies()  # world axis and anchor of each body's hinge, once per iteration
            anchors = Bodies()
            for b in range(nbody):
                if body_jnt[b] >= 0:
                    bv = bquat[b]
                    q = wp.quat(bv[0], bv[1], bv[2], bv[3])
                    ax = rotate(q, jnt_axis[b])
                    an = bpos[b] + rotate(q, jnt_anchor[b])
                    for i in range(3):
                        axes[b, i] = ax[i]
                        anchors[b, i] = an[i]
            s0 = float(0.0)  # noqa: UP018 (Warp dynamic variables, mutated in the loop)
            s1 = wp.vec3(0.0)
            s2 = wp.mat33(0.0)
            gt = wp.vec3(0.0)
            gr = wp.vec3(0.0)
            for k in range(npoint):
                wk = weight_in[w, k]
                if wk > 0.0:
                    p = pts[k]
                    r = p - target_in[w, k]
                    dp = p - rp
                    s0 += wk
                    s1 += wk * dp
                    s2 += wk * wp.outer(dp, dp)
                    gt += wk * r
                    gr += wk * wp.cross(dp, r)
                    ids = Ids()
                    cols = Cols()
                    n = int(0)  # noqa: UP018
                    b = point_body[k]
                    while b >= 0:
                        j = body_jnt[b]
                        if j >= 0:
                            cr = wp.cross(wp.vec3(axes[b, 0], axes[b, 1], axes[b, 2]),
                                          p - wp.vec3(anchors[b, 0], anchors[b, 1], anchors[b, 2]))  # fmt: skip
                            ids[n] = j
                            cols[n, 0] = cr[0]
                            cols[n, 1] = cr[1]
                            cols[n, 2] = cr[2]
                            n += 1
                        b = body_parent[b]
                    u = int(0)  # noqa: UP018 (while loops: cheaper than range() with run-time bounds)
                    while u < n:
                        iu = ids[u]
                        wc = wk * wp.vec3(cols[u, 0], cols[u, 1], cols[u, 2])
                        g[iu] += wp.dot(wc, r)
                        rc = wp.cross(dp, wc)
                        for i in range(3):
                            a[njoint + i, iu] += wc[i]
                            a[iu, njoint + i] += wc[i]
                            a[njoint + 3 + i, iu] += rc[i]
                            a[iu, njoint + 3 + i] += rc[i]
                        v = int(0)  # noqa: UP018
                        while v <= u:
                            iv = ids[v]
                            h = wp.dot(wc, wp.vec3(cols[v, 0], cols[v, 1], cols[v, 2]))
                            a[iu, iv] += h
                            if u != v:
                                a[iv, iu] += h
                            v += 1
                        u += 1
            t0 = njoint  # root translation
            r0 = njoint + 3  # root rotation
            tr = s2[0, 0] + s2[1, 1] + s2[2, 2]
            for i in range(3):
                a[t0 + i, t0 + i] = s0
                g[t0 + i] = gt[i]
                g[r0 + i] = gr[i]
                for m in range(3):
                    a[r0 + i, r0 + m] = -s2[i, m]
                a[r0 + i, r0 + i] += tr
            a[t0 + 0, r0 + 1] = s1[2]
            a[t0 + 0, r0 + 2] = -s1[1]
            a[t0 + 1, r0 + 0] = -s1[2]
            a[t0 + 1, r0 + 2] = s1[0]
            a[t0 + 2, r0 + 0] = s1[1]
            a[t0 + 2, r0 + 1] = -s1[0]
            for i in range(3):
                for m in range(3):
                    a[r0 + m, t0 + i] = a[t0 + i, r0 + m]
            for j in range(njoint):
                a[j, j] += reg_in[j]
                g[j] += reg_in[j] * (jq[j] - qref_in[w, j])
            mu = lam
            for i in range(ndof):
                a[i, i] += mu * a[i, i] + 1.0e-6
            dx = chol_solve(a, -g, chol_first)
            # Joints on a limit that the step pushes outwards are held fixed: re-solve without them.
            fixed = int(0)  # noqa: UP018
            for j in range(njoint):
                qj = jq[j]
                if (qj + dx[j] < jnt_lower[j] and qj <= jnt_lower[j] + 1.0e-5) or (
                    qj + dx[j] > jnt_upper[j] and qj >= jnt_upper[j] - 1.0e-5
                ):
                    fixed += 1
                    for i in range(ndof):
                        a[j, i] = 0.0
                        a[i, j] = 0.0
                    a[j, j] = 1.0
                    g[j] = 0.0
            if fixed > 0:
                dx = chol_solve(a, -g, chol_first)
            # Candidate = state (+) step, clamped into the limits.
            c_rp = rp + wp.vec3(dx[njoint], dx[njoint + 1], dx[njoint + 2])
            om = wp.vec3(dx[njoint + 3], dx[njoint + 4], dx[njoint + 5])
            ang = wp.length(om)
            dq = wp.quat(1.0, 0.0, 0.0, 0.0)
            if ang > 1.0e-9:
                sa = wp.sin(0.5 * ang) / ang
                dq = wp.quat(wp.cos(0.5 * ang), sa * om[0], sa * om[1], sa * om[2])
            c_rq = quat_normalize(quat_mul(dq, rq))
            for j in range(njoint):
                c_q[j] = wp.clamp(jq[j] + dx[j], jnt_lower[j], jnt_upper[j])

        root_pos_out[w] = rp
        root_quat_out[w] = rq
        for j in range(njoint):
            joint_q_out[w, j] = jq[j]
        for b in range(nbody):
            bv = bquat[b]
            xpos_out[w, b] = bpos[b]
            xquat_out[w, b] = wp.quat(bv[0], bv[1], bv[2], bv[3])
        for k in range(npoint):
            points_out[w, k] = pts[k]
        cost_out[w] = cost

    return ik_solve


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
        self._lower = wp.array(model.joint_range[:, 0].astype(np.float32), device=dev)
        self._upper = wp.array(model.joint_range[:, 1].astype(np.float32), device=dev)
        jnt = model.body_jnt.numpy()
        chains = [[int(jnt[i]) for i in model.ancestors(int(b)) if jnt[i] >= 0] for b in model.point_body.numpy()]
        depth = max(len(c) for c in chains)
        self._kernel = _ik_kernel(model.njoint, 6 + depth, model.nbody, model.npoint)
        # Envelope of the normal matrix (hinges first, then the root's 6): row j's first nonzero
        # column is the lowest hinge that shares a key point's chain with hinge j; the root rows are full.
        first = np.arange(model.njoint + 6)
        first[model.njoint :] = 0
        for c in chains:
            for j in c:
                first[j] = min(first[j], *c)
        self._first = wp.array(first.astype(np.int32), dtype=int, device=dev)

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
        cur, cand = self.cur, self.cand
        wp.launch(
            self._kernel,
            dim=n,
            inputs=[
                m.body_parent, m.body_pos, m.body_quat, m.body_jnt, m.jnt_axis, m.jnt_anchor, m.jnt_ref, m.point_body,
                m.point_pos, self._lower, self._upper, self._first,
                target, weight, qref, reg, cand.root_pos, cand.root_quat, cand.joint_q,
                int(iterations), float(lam_init), float(lam_min), float(lam_max), float(rtol),
                cur.root_pos, cur.root_quat, cur.joint_q, cur.xpos, cur.xquat, cur.points, self.cost,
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
