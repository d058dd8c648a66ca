"""Batched forward kinematics of a floating-base tree of hinge joints, differentiable with ``wp.Tape``.

One thread per world walks the bodies in tree order (parents before children), reading each parent's
pose from the output arrays it wrote earlier in the same loop. Every output element is written exactly
once, so Warp's reverse pass (the loop replayed backwards) accumulates the adjoints correctly: the
gradients of body poses and key points reach the root pose and the joint angles.

Conventions are MuJoCo's (``mj_kinematics``): quaternions (w, x, y, z); a hinge rotates its body about
``axis`` (body frame) through ``anchor`` (body frame) by ``q - qref``; the free root takes its pose
from the inputs directly. Body indices here exclude MuJoCo's world body (pelvis = 0).

Tables come from a :class:`~warploco.robot.RobotDescription` (:func:`fk_model`) or a compiled
``MjModel`` (:func:`fk_model_from_mjmodel`); both give the same numbers for the H1. Key points
(``points``) are (body, offset) pairs: the end-effector sites by default, or whatever IK needs.

Public launchers: :func:`forward_kinematics` (root pose + joint angles: the differentiable path for
the pretraining loss, whose adjoints land in ``root_pos.grad``, ``root_quat.grad``, ``joint_q.grad``),
:func:`forward_kinematics_qpos` (MuJoCo qpos rows), :func:`fk_numpy` (host convenience), and
:class:`PointIK`, batched point-target inverse kinematics on the same tables (the retargeter's solver).
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import warp as wp

from warploco.kernels.math import quat_mul, quat_normalize, rotate

Point = tuple[str, str, tuple[float, float, float]]
"""A key point: (name, body name, offset in the body frame [m])."""


@dataclass(frozen=True, eq=False)
class FkModel:
    """Kinematic tables on one device (static; built once).

    ``nbody`` bodies in tree order, ``njoint`` hinge angles (``joint_q`` columns), ``npoint`` key points.
    """

    body_names: tuple[str, ...]
    point_names: tuple[str, ...]
    joint_names: tuple[str, ...]
    body_parent: wp.array
    """Parent body index, -1 for the root. Shape: (nbody,), int32."""
    body_pos: wp.array
    """Offset from the parent frame [m]. Shape: (nbody,), vec3."""
    body_quat: wp.array
    """Orientation in the parent frame (w, x, y, z). Shape: (nbody,), quat."""
    body_jnt: wp.array
    """Column of the body's hinge in ``joint_q``, -1 for none (root or welded). Shape: (nbody,), int32."""
    jnt_axis: wp.array
    """Hinge axis in the body frame (unit). Shape: (nbody,), vec3."""
    jnt_anchor: wp.array
    """Hinge anchor in the body frame [m]. Shape: (nbody,), vec3."""
    jnt_ref: wp.array
    """Hinge reference angle ``qpos0`` [rad] (rotation is by q - ref). Shape: (nbody,), float32."""
    point_body: wp.array
    """Body of each key point. Shape: (npoint,), int32."""
    point_pos: wp.array
    """Key point offset in its body frame [m]. Shape: (npoint,), vec3."""
    joint_range: np.ndarray
    """Joint limits (lower, upper) [rad], host copy. Shape: (njoint, 2)."""
    device: wp.context.Device

    @property
    def nbody(self) -> int:
        return len(self.body_names)

    @property
    def njoint(self) -> int:
        return len(self.joint_names)

    @property
    def npoint(self) -> int:
        return len(self.point_names)

    @property
    def nq(self) -> int:
        """Size of a MuJoCo qpos row: 3 + 4 + njoint."""
        return 7 + self.njoint

    def body_index(self, name: str) -> int:
        try:
            return self.body_names.index(name)
        except ValueError:
            raise ValueError(f"unknown body {name!r} (bodies: {', '.join(self.body_names)})") from None

    def point_index(self, name: str) -> int:
        try:
            return self.point_names.index(name)
        except ValueError:
            raise ValueError(f"unknown key point {name!r} (points: {', '.join(self.point_names)})") from None

    def ancestors(self, body: int) -> list[int]:
        """Bodies from ``body`` up to the root, inclusive (host side)."""
        parent = self.body_parent.numpy()
        chain = []
        while body >= 0:
            chain.append(int(body))
            body = int(parent[body])
        return chain


@dataclass(frozen=True, eq=False)
class FkData:
    """Per-world FK inputs (for :func:`forward_kinematics_qpos`) and outputs, allocated once."""

    root_pos: wp.array
    """Root position [m], world. Shape: (nworld,), vec3."""
    root_quat: wp.array
    """Root orientation (w, x, y, z), world (normalised inside the kernel). Shape: (nworld,), quat."""
    joint_q: wp.array
    """Hinge angles [rad]. Shape: (nworld, njoint)."""
    xpos: wp.array
    """Body positions [m], world. Shape: (nworld, nbody), vec3."""
    xquat: wp.array
    """Body orientations (w, x, y, z), world. Shape: (nworld, nbody), quat."""
    points: wp.array
    """Key point positions [m], world. Shape: (nworld, npoint), vec3."""

    @property
    def nworld(self) -> int:
        return self.xpos.shape[0]


# --------------------------------------------------------------------------------------------
# Tables


def site_points(desc=None, names: Sequence[str] | None = None) -> list[Point]:
    """Key points at the sites of ``desc`` (default: the H1's :data:`~warploco.robot.END_EFFECTOR_SITES`)."""
    from warploco import robot

    desc = desc or robot.H1
    names = robot.END_EFFECTOR_SITES if names is None else names
    sites = {s.name: (b.name, tuple(float(x) for x in s.pos)) for b in desc.bodies for s in b.sites}
    out = []
    for n in names:
        if n not in sites:
            raise ValueError(f"robot {desc.name!r} has no site {n!r} (sites: {', '.join(sites)})")
        out.append((n, *sites[n]))
    return out


def fk_model(desc=None, points: Sequence[Point] | None = None, device=None) -> FkModel:
    """Tables of a :class:`~warploco.robot.RobotDescription` (default: the H1).

    Args:
        desc: Robot description (bodies in tree order, one hinge per non-root body).
        points: Key points; default :func:`site_points` (the 4 end-effector sites).
        device: Warp device (default: Warp's default device).
    """
    from warploco import robot

    desc = desc or robot.H1
    names = desc.body_names
    index = {n: i for i, n in enumerate(names)}
    parent = [-1 if b.parent is None else index[b.parent] for b in desc.bodies]
    pos = [b.pos if b.parent is not None else (0.0, 0.0, 0.0) for b in desc.bodies]
    quat = [_unit(b.quat) if b.parent is not None else (1.0, 0.0, 0.0, 0.0) for b in desc.bodies]
    jnt, axis = [], []
    k = 0
    for b in desc.bodies:
        if b.joint is None:
            jnt.append(-1)
            axis.append((0.0, 0.0, 1.0))
        else:
            jnt.append(k)
            k += 1
            a = np.asarray(b.joint.axis, dtype=np.float64)
            axis.append(tuple(a / np.linalg.norm(a)))
    nb = len(names)
    return _make(
        names, desc.joint_names, parent, pos, quat, jnt, axis, [(0.0, 0.0, 0.0)] * nb, [0.0] * nb,
        desc.joint_array("range").reshape(-1, 2), site_points(desc) if points is None else points, device,
    )  # fmt: skip


def fk_model_from_mjmodel(m, points: Sequence[Point] | None = None, device=None) -> FkModel:
    """Tables of a compiled C MuJoCo ``MjModel`` with one free root body and hinge (or no) joints.

    Args:
        m: ``mujoco.MjModel``; body 1 must carry the free joint at qpos[0:7].
        points: Key points; default: every site of the model.
        device: Warp device.
    """
    import mujoco

    if m.nbody < 2 or m.body_jntnum[1] != 1 or m.jnt_type[m.body_jntadr[1]] != mujoco.mjtJoint.mjJNT_FREE:
        raise ValueError("fk_model_from_mjmodel: body 1 must be a floating root with one free joint")
    if m.jnt_qposadr[m.body_jntadr[1]] != 0:
        raise ValueError("fk_model_from_mjmodel: the free joint must come first in qpos")
    names = tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, m.nbody))
    parent, pos, quat, jnt, axis, anchor, ref, jnames, jrange = [], [], [], [], [], [], [], [], []
    for i in range(1, m.nbody):
        parent.append(int(m.body_parentid[i]) - 1)
        root = i == 1
        pos.append((0.0, 0.0, 0.0) if root else tuple(m.body_pos[i]))
        quat.append((1.0, 0.0, 0.0, 0.0) if root else tuple(m.body_quat[i]))
        if root or m.body_jntnum[i] == 0:
            jnt.append(-1)
            axis.append((0.0, 0.0, 1.0))
            anchor.append((0.0, 0.0, 0.0))
            ref.append(0.0)
            continue
        if m.body_jntnum[i] != 1 or m.jnt_type[m.body_jntadr[i]] != mujoco.mjtJoint.mjJNT_HINGE:
            raise ValueError(f"fk_model_from_mjmodel: body {names[i - 1]!r} must have exactly one hinge joint")
        j = int(m.body_jntadr[i])
        adr = int(m.jnt_qposadr[j])
        jnt.append(adr - 7)
        axis.append(tuple(m.jnt_axis[j]))
        anchor.append(tuple(m.jnt_pos[j]))
        ref.append(float(m.qpos0[adr]))
        jnames.append((adr - 7, mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_JOINT, j)))
        jrange.append((adr - 7, tuple(m.jnt_range[j])))
    if sorted(a for a, _ in jnames) != list(range(m.nq - 7)):
        raise ValueError("fk_model_from_mjmodel: qpos must be the free joint followed by one entry per hinge")
    joint_names = tuple(n for _, n in sorted(jnames))
    joint_range = np.asarray([r for _, r in sorted(jrange)], dtype=np.float64).reshape(-1, 2)
    if points is None:
        points = [
            (mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_SITE, s), names[m.site_bodyid[s] - 1], tuple(m.site_pos[s]))
            for s in range(m.nsite)
        ]
    return _make(names, joint_names, parent, pos, quat, jnt, axis, anchor, ref, joint_range, points, device)


def _make(names, joint_names, parent, pos, quat, jnt, axis, anchor, ref, joint_range, points, device) -> FkModel:
    device = wp.get_device(device)
    index = {n: i for i, n in enumerate(names)}
    for i, p in enumerate(parent):
        if p >= i or (p < 0) != (i == 0):
            raise ValueError(f"body {names[i]!r}: bodies must be in tree order with a single root first")
    pbody, ppos, pnames = [], [], []
    for name, body, off in points:
        if body not in index:
            raise ValueError(f"key point {name!r}: unknown body {body!r}")
        pbody.append(index[body])
        ppos.append(tuple(float(x) for x in off))
        pnames.append(name)
    if len(set(pnames)) != len(pnames):
        raise ValueError(f"duplicated key point names: {pnames}")

    def arr(x, dtype):
        return wp.array(np.asarray(x, dtype=np.int32 if dtype is wp.int32 else np.float32), dtype=dtype, device=device)

    return FkModel(
        body_names=tuple(names),
        point_names=tuple(pnames),
        joint_names=tuple(joint_names),
        body_parent=arr(parent, wp.int32),
        body_pos=arr(pos, wp.vec3),
        body_quat=arr([_unit(q) for q in quat], wp.quat),
        body_jnt=arr(jnt, wp.int32),
        jnt_axis=arr([np.asarray(a) / np.linalg.norm(a) for a in axis], wp.vec3),
        jnt_anchor=arr(anchor, wp.vec3),
        jnt_ref=arr(ref, wp.float32),
        point_body=arr(pbody, wp.int32),
        point_pos=arr(np.reshape(ppos, (-1, 3)), wp.vec3),
        joint_range=np.asarray(joint_range, dtype=np.float64),
        device=device,
    )


def _unit(q) -> tuple[float, float, float, float]:
    q = np.asarray(q, dtype=np.float64)
    return tuple(q / np.linalg.norm(q))


def fk_data(model: FkModel, nworld: int, *, requires_grad: bool = False) -> FkData:
    """Zeroed FK buffers for ``nworld`` worlds (root quaternions set to identity)."""
    dev = model.device
    rq = np.zeros((nworld, 4), dtype=np.float32)
    rq[:, 0] = 1.0

    def z(shape, dtype):
        return wp.zeros(shape, dtype=dtype, device=dev, requires_grad=requires_grad)

    return FkData(
        root_pos=z(nworld, wp.vec3),
        root_quat=wp.array(rq, dtype=wp.quat, device=dev, requires_grad=requires_grad),
        joint_q=z((nworld, model.njoint), wp.float32),
        xpos=z((nworld, model.nbody), wp.vec3),
        xquat=z((nworld, model.nbody), wp.quat),
        points=z((nworld, model.npoint), wp.vec3),
    )


# --------------------------------------------------------------------------------------------
# Kernels


@wp.kernel
def _split_qpos(
    # Data in:
    qpos_in: wp.array2d[float],
    # Data out:
    root_pos_out: wp.array[wp.vec3],
    root_quat_out: wp.array[wp.quat],
    joint_q_out: wp.array2d[float],
):
    worldid, i = wp.tid()
    if i == 0:
        root_pos_out[worldid] = wp.vec3(qpos_in[worldid, 0], qpos_in[worldid, 1], qpos_in[worldid, 2])
        root_quat_out[worldid] = wp.quat(
            qpos_in[worldid, 3], qpos_in[worldid, 4], qpos_in[worldid, 5], qpos_in[worldid, 6]
        )
    joint_q_out[worldid, i] = qpos_in[worldid, 7 + i]


@wp.kernel
def _fk(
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
    # Data in:
    root_pos_in: wp.array[wp.vec3],
    root_quat_in: wp.array[wp.quat],
    joint_q_in: wp.array2d[float],
    # Data out:
    xpos_out: wp.array2d[wp.vec3],
    xquat_out: wp.array2d[wp.quat],
    point_out: wp.array2d[wp.vec3],
):
    worldid = wp.tid()
    for b in range(body_parent.shape[0]):
        parent = body_parent[b]
        pos = root_pos_in[worldid]
        quat = quat_normalize(root_quat_in[worldid])
        if parent >= 0:
            ppos = xpos_out[worldid, parent]
            pquat = xquat_out[worldid, parent]
            pos = ppos + rotate(pquat, body_pos[b])
            quat = quat_mul(pquat, body_quat[b])
        j = body_jnt[b]
        if j >= 0:
            anchor = pos + rotate(quat, jnt_anchor[b])
            half = 0.5 * (joint_q_in[worldid, j] - jnt_ref[b])
            s = wp.sin(half)
            ax = jnt_axis[b]
            quat = quat_mul(quat, wp.quat(wp.cos(half), s * ax[0], s * ax[1], s * ax[2]))
            pos = anchor - rotate(quat, jnt_anchor[b])
        xpos_out[worldid, b] = pos
        xquat_out[worldid, b] = quat
    for k in range(point_body.shape[0]):
        b = point_body[k]
        point_out[worldid, k] = xpos_out[worldid, b] + rotate(xquat_out[worldid, b], point_pos[k])


# --------------------------------------------------------------------------------------------
# Launchers


def forward_kinematics(
    model: FkModel, root_pos: wp.array, root_quat: wp.array, joint_q: wp.array, data: FkData
) -> None:
    """Body poses and key points of every world; recordable on a ``wp.Tape``.

    Args:
        model: Tables (:func:`fk_model`).
        root_pos: Root position [m]. Shape: (nworld,), vec3.
        root_quat: Root orientation (w, x, y, z), need not be unit. Shape: (nworld,), quat.
        joint_q: Hinge angles [rad] in ``model.joint_names`` order. Shape: (nworld, njoint).
        data: Outputs ``xpos``, ``xquat`` (nworld, nbody) and ``points`` (nworld, npoint) are written.
    """
    n = data.nworld
    if root_pos.shape != (n,) or root_quat.shape != (n,) or joint_q.shape != (n, model.njoint):
        raise ValueError(
            f"forward_kinematics: expected root_pos ({n},), root_quat ({n},), joint_q ({n}, {model.njoint}); "
            f"got {root_pos.shape}, {root_quat.shape}, {joint_q.shape}"
        )
    wp.launch(
        _fk,
        dim=n,
        inputs=[
            model.body_parent, model.body_pos, model.body_quat, model.body_jnt, model.jnt_axis, model.jnt_anchor,
            model.jnt_ref, model.point_body, model.point_pos, root_pos, root_quat, joint_q,
        ],
        outputs=[data.xpos, data.xquat, data.points],
        device=model.device,
    )  # fmt: skip


def forward_kinematics_qpos(model: FkModel, qpos: wp.array, data: FkData) -> None:
    """:func:`forward_kinematics` from MuJoCo-layout ``qpos`` (nworld, 7 + njoint): the root position,
    quaternion and hinge angles are first copied into ``data.root_pos/root_quat/joint_q``
    (differentiably, so ``qpos.grad`` is filled by a tape's backward pass)."""
    n = data.nworld
    if qpos.shape != (n, model.nq):
        raise ValueError(f"forward_kinematics_qpos: qpos shape {qpos.shape}, expected ({n}, {model.nq})")
    wp.launch(
        _split_qpos,
        dim=(n, model.njoint),
        inputs=[qpos],
        outputs=[data.root_pos, data.root_quat, data.joint_q],
        device=model.device,
    )
    forward_kinematics(model, data.root_pos, data.root_quat, data.joint_q, data)


def fk_numpy(model: FkModel, qpos: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Convenience host wrapper: ``qpos`` (n, 7 + njoint) -> ``xpos`` (n, nbody, 3), ``xquat``
    (n, nbody, 4), ``points`` (n, npoint, 3), float64 arrays (computed in float32)."""
    qpos = np.asarray(qpos, dtype=np.float32)
    if qpos.ndim != 2 or qpos.shape[1] != model.nq:
        raise ValueError(f"fk_numpy: qpos shape {qpos.shape}, expected (n, {model.nq})")
    data = fk_data(model, qpos.shape[0])
    forward_kinematics_qpos(model, wp.array(qpos, dtype=wp.float32, device=model.device), data)
    return (
        data.xpos.numpy().astype(np.float64),
        data.xquat.numpy().astype(np.float64),
        data.points.numpy().astype(np.float64),
    )


# --------------------------------------------------------------------------------------------
# Point-target inverse kinematics: damped Gauss-Newton (Levenberg-Marquardt) with box limits
#
# Unknowns per world (ndof = 6 + njoint): root translation (3, world), root rotation increment
# (3, world axis-angle, left-multiplied), hinge angles. Residuals: sqrt(w_k) (p_k - t_k) for every
# key point, sqrt(reg_j) (q_j - qref_j) for every hinge. The analytic Jacobian of a point is the
# identity for the root translation, e_i x (p - root) for the root rotation and axis_w x (p - anchor_w)
# for every hinge between the point's body and the root. Each iteration forms the normal equations in
# thread-local memory, damps them (Marquardt), solves by Cholesky, and fixes joints that sit on a
# limit and would be pushed out (one active-set re-solve); the step is then clamped into the limits,
# so iterates never violate them. A step is kept only if it lowers the cost (else the damping grows).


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
