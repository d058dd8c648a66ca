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
:func:`forward_kinematics_qpos` (MuJoCo qpos rows) and :func:`fk_numpy` (host convenience). Batched
point-target inverse kinematics on the same tables (the retargeter's solver) is :mod:`warploco.kernels.ik`.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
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


def fk_model_float64(model: FkModel) -> FkModel:
    """The same tables in float64 (vec3d / quatd / float64), for the float64 overload of the FK kernel
    (:func:`forward_kinematics` with float64 inputs and outputs: double-precision gradient checks)."""

    def f64(a: wp.array, dtype) -> wp.array:
        return wp.array(np.asarray(a.numpy(), np.float64), dtype=dtype, device=model.device)

    return replace(
        model,
        body_pos=f64(model.body_pos, wp.vec3d),
        body_quat=f64(model.body_quat, wp.quatd),
        jnt_axis=f64(model.jnt_axis, wp.vec3d),
        jnt_anchor=f64(model.jnt_anchor, wp.vec3d),
        jnt_ref=f64(model.jnt_ref, wp.float64),
        point_pos=f64(model.point_pos, wp.vec3d),
    )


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


@wp.func
def hinge_frame(pos: Any, quat: Any, anchor: Any, axis: Any, angle: Any):
    """A body frame (``pos``, ``quat``: world position and orientation before its hinge) turned by ``angle``
    (joint angle minus its reference) about ``axis`` through ``anchor`` (both in the body frame): the new
    (position, orientation). The one hinge step of every FK loop here and in :mod:`warploco.kernels.ik`."""
    wanchor = pos + rotate(quat, anchor)
    half = type(angle)(0.5) * angle
    s = wp.sin(half)
    q = quat_mul(quat, type(quat)(wp.cos(half), s * axis[0], s * axis[1], s * axis[2]))
    return wanchor - rotate(q, anchor), q


@wp.func
def _body_frame(
    worldid: int,
    b: int,
    body_parent: wp.array[int],
    body_pos: wp.array(dtype=Any),
    body_quat: wp.array(dtype=Any),
    body_jnt: wp.array[int],
    jnt_axis: wp.array(dtype=Any),
    jnt_anchor: wp.array(dtype=Any),
    jnt_ref: wp.array(dtype=Any),
    root_pos_in: wp.array(dtype=Any),
    root_quat_in: wp.array(dtype=Any),
    joint_q_in: wp.array2d(dtype=Any),
    xpos_in: wp.array2d(dtype=Any),
    xquat_in: wp.array2d(dtype=Any),
):
    """World frame (position, orientation) of body ``b`` of world ``worldid``: its parent's frame (already in
    ``xpos_in`` / ``xquat_in``; the root pose for a root body) times its rest offset, then its hinge. The loop
    body of :func:`_fk` and :func:`_fk_fwd`."""
    parent = body_parent[b]
    pos = root_pos_in[worldid]
    quat = quat_normalize(root_quat_in[worldid])
    if parent >= 0:
        pquat = xquat_in[worldid, parent]
        pos = xpos_in[worldid, parent] + rotate(pquat, body_pos[b])
        quat = quat_mul(pquat, body_quat[b])
    j = body_jnt[b]
    if j >= 0:
        pos, quat = hinge_frame(pos, quat, jnt_anchor[b], jnt_axis[b], joint_q_in[worldid, j] - jnt_ref[b])
    return pos, quat


@wp.kernel
def _fk(
    # Model (generic over the scalar type: the float32 and float64 overloads are below):
    body_parent: wp.array[int],
    body_pos: wp.array(dtype=Any),
    body_quat: wp.array(dtype=Any),
    body_jnt: wp.array[int],
    jnt_axis: wp.array(dtype=Any),
    jnt_anchor: wp.array(dtype=Any),
    jnt_ref: wp.array(dtype=Any),
    point_body: wp.array[int],
    point_pos: wp.array(dtype=Any),
    # Data in:
    root_pos_in: wp.array(dtype=Any),
    root_quat_in: wp.array(dtype=Any),
    joint_q_in: wp.array2d(dtype=Any),
    # Data out:
    xpos_out: wp.array2d(dtype=Any),
    xquat_out: wp.array2d(dtype=Any),
    point_out: wp.array2d(dtype=Any),
):
    worldid = wp.tid()
    for b in range(body_parent.shape[0]):
        pos, quat = _body_frame(worldid, b, body_parent, body_pos, body_quat, body_jnt, jnt_axis, jnt_anchor, jnt_ref,
                                root_pos_in, root_quat_in, joint_q_in, xpos_out, xquat_out)  # fmt: skip
        xpos_out[worldid, b] = pos
        xquat_out[worldid, b] = quat
    for k in range(point_body.shape[0]):
        b = point_body[k]
        point_out[worldid, k] = xpos_out[worldid, b] + rotate(xquat_out[worldid, b], point_pos[k])


@wp.kernel(enable_backward=False, module="unique")
def _fk_fwd(
    # Model (generic over the scalar type, as _fk):
    body_parent: wp.array[int],
    body_pos: wp.array(dtype=Any),
    body_quat: wp.array(dtype=Any),
    body_jnt: wp.array[int],
    jnt_axis: wp.array(dtype=Any),
    jnt_anchor: wp.array(dtype=Any),
    jnt_ref: wp.array(dtype=Any),
    point_body: wp.array[int],
    point_pos: wp.array(dtype=Any),
    # Data in:
    root_pos_in: wp.array(dtype=Any),
    root_quat_in: wp.array(dtype=Any),
    joint_q_in: wp.array2d(dtype=Any),
    # Data out:
    xpos_out: wp.array2d(dtype=Any),
    xquat_out: wp.array2d(dtype=Any),
    point_out: wp.array2d(dtype=Any),
):
    """:func:`_fk` without adjoints, its loops as ``while`` loops (Warp's run-time ``range()`` iterator
    costs several times this loop body on the CPU; ``while`` loops have no reverse pass, hence the two
    kernels). The same arithmetic in the same order as :func:`_fk`: the same bits."""
    worldid = wp.tid()
    nbody = body_parent.shape[0]
    b = int(0)  # noqa: UP018 (a dynamic Warp variable, mutated in the loop)
    while b < nbody:
        pos, quat = _body_frame(worldid, b, body_parent, body_pos, body_quat, body_jnt, jnt_axis, jnt_anchor, jnt_ref,
                                root_pos_in, root_quat_in, joint_q_in, xpos_out, xquat_out)  # fmt: skip
        xpos_out[worldid, b] = pos
        xquat_out[worldid, b] = quat
        b += 1
    npoint = point_body.shape[0]
    k = int(0)  # noqa: UP018
    while k < npoint:
        pb = point_body[k]
        point_out[worldid, k] = xpos_out[worldid, pb] + rotate(xquat_out[worldid, pb], point_pos[k])
        k += 1


def _fk_types(vec: type, quat: type, scalar: type) -> dict:
    a, a2 = wp.array, wp.array2d
    tables = {"body_pos": a(dtype=vec), "body_quat": a(dtype=quat), "jnt_axis": a(dtype=vec),
              "jnt_anchor": a(dtype=vec), "jnt_ref": a(dtype=scalar), "point_pos": a(dtype=vec)}  # fmt: skip
    data = {"root_pos_in": a(dtype=vec), "root_quat_in": a(dtype=quat), "joint_q_in": a2(dtype=scalar),
            "xpos_out": a2(dtype=vec), "xquat_out": a2(dtype=quat), "point_out": a2(dtype=vec)}  # fmt: skip
    return tables | data


wp.overload(_fk, _fk_types(wp.vec3, wp.quat, wp.float32))  # production path
wp.overload(_fk, _fk_types(wp.vec3d, wp.quatd, wp.float64))  # float64 tables (fk_model_float64): gradcheck
wp.overload(_fk_fwd, _fk_types(wp.vec3, wp.quat, wp.float32))
wp.overload(_fk_fwd, _fk_types(wp.vec3d, wp.quatd, wp.float64))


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

    The differentiable kernel runs when any input or table has ``requires_grad`` (what a ``wp.Tape``
    needs); otherwise a forward-only one with the same results (bitwise) and cheaper loops.
    """
    n = data.nworld
    if root_pos.shape != (n,) or root_quat.shape != (n,) or joint_q.shape != (n, model.njoint):
        raise ValueError(
            f"forward_kinematics: expected root_pos ({n},), root_quat ({n},), joint_q ({n}, {model.njoint}); "
            f"got {root_pos.shape}, {root_quat.shape}, {joint_q.shape}"
        )
    # Adjoints are needed only where an input asks for gradients; otherwise the faster forward-only kernel.
    grad = any(a.requires_grad for a in (root_pos, root_quat, joint_q, model.body_pos, model.body_quat,
                                         model.jnt_axis, model.jnt_anchor, model.jnt_ref, model.point_pos))  # fmt: skip
    wp.launch(
        _fk if grad else _fk_fwd,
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
