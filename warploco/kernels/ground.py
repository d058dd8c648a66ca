"""Ground the reset states: move each reset env's root up or down so that its lowest geom point sits
a small clearance above the floor (z = 0), keeping the kinematics of that env consistent.

:func:`lift_to_ground` runs after ``mujoco_warp.kinematics`` on freshly reset states. For every env
in the mask it computes the lowest world z of the robot's geoms (:func:`geom_lowest_z`, the formula
of ``warploco.robot.geom_lowest_z``), shifts ``qpos[2]`` by ``dz = clearance - lowest`` and adds the
same ``dz`` to the z of every world position that kinematics wrote for the robot (body frames and
inertial frames, joint anchors, geoms, sites, subtree centres of mass; the world body's subtree
holds the robot too, its mass is the robot's). A pure translation leaves
orientations and com-based quantities unchanged, so the result equals a fresh ``kinematics`` call on
the shifted state without paying for one. Envs outside the mask are not written.
(``subtree_com`` is MuJoCo's ``com_pos`` output, not ``kinematics``': where only ``kinematics`` ran
before this kernel, as in ``H1GoalEnv``'s reset, the shifted ``subtree_com`` of a reset env is still
the pre-reset one. The env reads it there only for end-effector velocities it discards, and the next
physics step recomputes it.)

Shapes: N worlds, NQ qpos size, G geoms, B bodies, J joints, S sites; ``*_ids`` select the robot's.
"""

from __future__ import annotations

import mujoco
import numpy as np
import warp as wp

from warploco.kernels._validate import check_array

wp.set_module_options({"enable_backward": False})

GEOM_SPHERE = wp.constant(int(mujoco.mjtGeom.mjGEOM_SPHERE))
GEOM_CAPSULE = wp.constant(int(mujoco.mjtGeom.mjGEOM_CAPSULE))
GEOM_CYLINDER = wp.constant(int(mujoco.mjtGeom.mjGEOM_CYLINDER))
GEOM_BOX = wp.constant(int(mujoco.mjtGeom.mjGEOM_BOX))
SUPPORTED_GEOMS = (int(GEOM_SPHERE), int(GEOM_CAPSULE), int(GEOM_CYLINDER), int(GEOM_BOX))
"""``mujoco.mjtGeom`` values whose lowest point :func:`geom_lowest_z` knows."""


@wp.struct
class GroundParams:
    """The robot's geoms and the positions a root translation moves (build with :func:`ground_params`)."""

    clearance: float
    """Height of the lowest geom point above z = 0 after the lift [m]."""
    geom_ids: wp.array[wp.int32]
    """Robot geoms (lowest point over these; their ``geom_xpos`` is shifted). Shape: (G_r,)."""
    geom_type: wp.array[wp.int32]
    """``mujoco.mjtGeom`` of each robot geom. Shape: (G_r,)."""
    geom_size: wp.array[wp.vec3]
    """MuJoCo sizes of each robot geom [m]. Shape: (G_r,)."""
    body_ids: wp.array[wp.int32]
    """Robot bodies (``xpos``, ``xipos`` shifted). Shape: (B_r,)."""
    subtree_ids: wp.array[wp.int32]
    """Bodies whose subtree mass is the robot's (``subtree_com`` shifted): the robot's and the
    (massless) world body's. Shape: (B_s,)."""
    joint_ids: wp.array[wp.int32]
    """Robot joints (``xanchor`` shifted). Shape: (J_r,)."""
    site_ids: wp.array[wp.int32]
    """Robot sites (``site_xpos`` shifted). Shape: (S_r,)."""


def ground_params(mjm: mujoco.MjModel, clearance: float, *, device=None) -> GroundParams:
    """A :class:`GroundParams` for every non-world body of a C MuJoCo model and its geoms, joints, sites.

    The robot is everything not attached to the world body (the floor and lights stay put).
    Raises ``ValueError`` for a negative or non-finite clearance or a robot geom type other than
    sphere, capsule, cylinder or box.
    """
    clearance = float(clearance)
    if not (np.isfinite(clearance) and clearance >= 0.0):
        raise ValueError(f"resets.ground_clearance must be finite and >= 0 m, got {clearance}")
    geoms = np.flatnonzero(mjm.geom_bodyid != 0)
    bad = sorted({int(t) for t in mjm.geom_type[geoms]} - set(SUPPORTED_GEOMS))
    if bad:
        raise ValueError(f"robot geoms: unsupported mjtGeom types {bad}; expected sphere/capsule/cylinder/box")
    bodies = np.arange(1, mjm.nbody)
    subtrees = np.arange(mjm.nbody) if mjm.body_mass[0] == 0.0 else bodies
    joints = np.flatnonzero(mjm.jnt_bodyid != 0)
    sites = np.flatnonzero(mjm.site_bodyid != 0)
    i32 = lambda x: wp.array(np.asarray(x, np.int32), dtype=wp.int32, device=device)  # noqa: E731
    p = GroundParams()
    p.clearance = clearance
    p.geom_ids = i32(geoms)
    p.geom_type = i32(mjm.geom_type[geoms])
    p.geom_size = wp.array(np.asarray(mjm.geom_size[geoms], np.float32), dtype=wp.vec3, device=device)
    p.body_ids = i32(bodies)
    p.subtree_ids = i32(subtrees)
    p.joint_ids = i32(joints)
    p.site_ids = i32(sites)
    return p


@wp.func
def geom_lowest_z(geom_type: int, size: wp.vec3, center_z: float, xmat: wp.mat33) -> float:
    """Lowest world z [m] of a sphere, capsule, cylinder or box (MuJoCo sizes) centred at height
    ``center_z`` with orientation ``xmat``; ``center_z`` for any other type."""
    az = wp.vec3(xmat[2, 0], xmat[2, 1], xmat[2, 2])  # world z of each local axis
    cz = wp.abs(az[2])
    drop = wp.float32(0.0)
    if geom_type == GEOM_SPHERE:
        drop = size[0]
    elif geom_type == GEOM_CAPSULE:
        drop = size[1] * cz + size[0]
    elif geom_type == GEOM_CYLINDER:
        drop = size[1] * cz + size[0] * wp.sqrt(wp.max(0.0, 1.0 - cz * cz))
    elif geom_type == GEOM_BOX:
        drop = wp.abs(az[0]) * size[0] + wp.abs(az[1]) * size[1] + wp.abs(az[2]) * size[2]
    return center_z - drop


@wp.func
def _shift_z(a: wp.array2d[wp.vec3], worldid: int, ids: wp.array[wp.int32], dz: float):
    for k in range(ids.shape[0]):
        p = a[worldid, ids[k]]
        a[worldid, ids[k]] = wp.vec3(p[0], p[1], p[2] + dz)


@wp.kernel
def _lift_to_ground(
    # Model:
    params: GroundParams,
    # Data in:
    mask_in: wp.array[wp.bool],
    geom_xmat_in: wp.array2d[wp.mat33],
    # Data in/out:
    qpos: wp.array2d[float],
    geom_xpos: wp.array2d[wp.vec3],
    xpos: wp.array2d[wp.vec3],
    xipos: wp.array2d[wp.vec3],
    xanchor: wp.array2d[wp.vec3],
    site_xpos: wp.array2d[wp.vec3],
    subtree_com: wp.array2d[wp.vec3],
    # Data out:
    lift_out: wp.array[float],
):
    worldid = wp.tid()
    if not mask_in[worldid]:
        return
    lowest = wp.float32(wp.inf)
    for k in range(params.geom_ids.shape[0]):
        g = params.geom_ids[k]
        z = geom_lowest_z(params.geom_type[k], params.geom_size[k], geom_xpos[worldid, g][2], geom_xmat_in[worldid, g])
        lowest = wp.min(lowest, z)
    dz = params.clearance - lowest
    if not wp.isfinite(dz):  # no robot geom or a broken state: leave it (sanitised elsewhere)
        dz = 0.0
    qpos[worldid, 2] = qpos[worldid, 2] + dz
    _shift_z(geom_xpos, worldid, params.geom_ids, dz)
    _shift_z(xpos, worldid, params.body_ids, dz)
    _shift_z(xipos, worldid, params.body_ids, dz)
    _shift_z(subtree_com, worldid, params.subtree_ids, dz)
    _shift_z(xanchor, worldid, params.joint_ids, dz)
    _shift_z(site_xpos, worldid, params.site_ids, dz)
    lift_out[worldid] = dz


def lift_to_ground(
    params: GroundParams,
    mask: wp.array,
    qpos: wp.array,
    geom_xpos: wp.array,
    geom_xmat: wp.array,
    xpos: wp.array,
    xipos: wp.array,
    xanchor: wp.array,
    site_xpos: wp.array,
    subtree_com: wp.array,
    lift_out: wp.array,
) -> None:
    """Move the root of every env in ``mask`` so that its lowest robot geom point is at ``params.clearance``.

    Needs the kinematics (``geom_xpos``, ``geom_xmat``) of the current ``qpos``; afterwards the
    position arrays are those of the shifted state (module docstring). Envs outside the mask are
    untouched, ``lift_out`` included. Graph-capturable (no host reads, no allocation).

    Args:
        params: robot geoms and id lists (:func:`ground_params`).
        mask: which envs to lift. Shape: (N,) bool.
        qpos: generalised positions; ``qpos[:, 2]`` (root z [m]) is shifted. Shape: (N, NQ) float32.
        geom_xpos: geom centres [m] (in/out). Shape: (N, G) vec3.
        geom_xmat: geom orientations. Shape: (N, G) mat33.
        xpos, xipos: body frame and body com positions [m] (in/out). Shape: (N, B) vec3.
        xanchor: joint anchors [m] (in/out). Shape: (N, J) vec3.
        site_xpos: site positions [m] (in/out). Shape: (N, S) vec3.
        subtree_com: subtree centres of mass [m] (in/out). Shape: (N, B) vec3.
        lift_out: the shift dz applied to each lifted env [m] (> 0: up). Shape: (N,) float32.
    """
    if not isinstance(params, GroundParams.cls):
        raise ValueError(f"params: expected GroundParams, got {type(params).__name__}")
    check_array("qpos", qpos, wp.float32, (None, None))
    n = qpos.shape[0]
    dev = qpos.device
    if qpos.shape[1] < 7:
        raise ValueError(f"qpos: shape {tuple(qpos.shape)} has no free-joint root (needs >= 7 columns)")
    check_array("mask", mask, wp.bool, (n,), dev)
    check_array("geom_xpos", geom_xpos, wp.vec3, (n, None), dev)
    ng = geom_xpos.shape[1]
    check_array("geom_xmat", geom_xmat, wp.mat33, (n, ng), dev)
    check_array("xpos", xpos, wp.vec3, (n, None), dev)
    nb = xpos.shape[1]
    check_array("xipos", xipos, wp.vec3, (n, nb), dev)
    check_array("subtree_com", subtree_com, wp.vec3, (n, nb), dev)
    check_array("xanchor", xanchor, wp.vec3, (n, None), dev)
    check_array("site_xpos", site_xpos, wp.vec3, (n, None), dev)
    check_array("lift_out", lift_out, wp.float32, (n,), dev)
    for name, ids, size in (
        ("geom_ids", params.geom_ids, ng),
        ("body_ids", params.body_ids, nb),
        ("subtree_ids", params.subtree_ids, nb),
        ("joint_ids", params.joint_ids, xanchor.shape[1]),
        ("site_ids", params.site_ids, site_xpos.shape[1]),
    ):
        if ids.device != dev:
            raise ValueError(f"params.{name} is on {ids.device}, the state on {dev}")
        if ids.shape[0] > size:
            raise ValueError(f"params.{name}: {ids.shape[0]} ids for {size} entries (params of another model?)")
    wp.launch(
        _lift_to_ground,
        dim=n,
        inputs=[params, mask, geom_xmat],
        outputs=[qpos, geom_xpos, xpos, xipos, xanchor, site_xpos, subtree_com, lift_out],
        device=dev,
    )
