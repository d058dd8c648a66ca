"""Base state and end-effector kinematics, read from the solver's state.

- :func:`base_state`: root (pelvis) velocities and orientation features from ``qpos``/``qvel``
  (free-joint convention: ``qvel[0:3]`` world linear velocity, ``qvel[3:6]`` body angular velocity).
- :func:`end_effectors`: hand and foot sites relative to the pelvis in its heading frame, and their
  world positions and linear velocities, from MuJoCo Warp's ``site_xpos`` / ``subtree_com`` /
  ``cvel`` (valid after ``kinematics``, ``com_pos`` and ``com_vel`` of the same state).

Heading frame: the yaw-only frame of the pelvis (``warploco.kernels.math.to_heading``).
Shapes: N worlds, NQ / NV qpos / qvel sizes, E end-effector sites, S sites, B bodies.
"""

from __future__ import annotations

import warp as wp

from warploco.kernels import math as km
from warploco.kernels._validate import check_array

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _base_state(
    # Data in:
    qpos_in: wp.array2d[float],
    qvel_in: wp.array2d[float],
    # Data out:
    base_lin_vel_h_out: wp.array[wp.vec3],
    base_ang_vel_b_out: wp.array[wp.vec3],
    yaw_rate_out: wp.array[float],
    projected_gravity_out: wp.array[wp.vec3],
    heading_out: wp.array[float],
):
    worldid = wp.tid()
    q = km.quat_from_qpos(qpos_in, worldid, 3)
    lin_w = km.vec3_from_row(qvel_in, worldid, 0)
    ang_b = km.vec3_from_row(qvel_in, worldid, 3)
    base_lin_vel_h_out[worldid] = km.to_heading(q, lin_w)
    base_ang_vel_b_out[worldid] = ang_b
    yaw_rate_out[worldid] = km.rotate(q, ang_b)[2]
    projected_gravity_out[worldid] = km.projected_gravity(q)
    heading_out[worldid] = km.yaw_of(q)


def base_state(
    qpos: wp.array,
    qvel: wp.array,
    base_lin_vel_h_out: wp.array,
    base_ang_vel_b_out: wp.array,
    yaw_rate_out: wp.array,
    projected_gravity_out: wp.array,
    heading_out: wp.array,
) -> None:
    """Root velocities and orientation features of every env.

    Args:
        qpos: positions; root at ``[0:3]`` [m], root quaternion (w, x, y, z) at ``[3:7]``.
            Shape: (N, NQ), float32.
        qvel: velocities; root linear velocity (world) at ``[0:3]`` [m/s], root angular velocity
            (body frame) at ``[3:6]`` [rad/s]. Shape: (N, NV), float32.
        base_lin_vel_h_out: root linear velocity in the heading frame [m/s]. Shape: (N,), vec3.
        base_ang_vel_b_out: root angular velocity in the body frame [rad/s]. Shape: (N,), vec3.
        yaw_rate_out: world-z component of the root angular velocity [rad/s]. Shape: (N,), float32.
        projected_gravity_out: world (0, 0, -1) in the body frame [unit vector]. Shape: (N,), vec3.
        heading_out: heading (yaw) angle in (-pi, pi] [rad]. Shape: (N,), float32.
    """
    check_array("qpos", qpos, wp.float32, (None, None))
    n = qpos.shape[0]
    dev = qpos.device
    if qpos.shape[1] < 7:
        raise ValueError(f"qpos: shape {tuple(qpos.shape)} has no free-joint root (needs >= 7 columns)")
    check_array("qvel", qvel, wp.float32, (n, None), dev)
    if qvel.shape[1] < 6:
        raise ValueError(f"qvel: shape {tuple(qvel.shape)} has no free-joint root (needs >= 6 columns)")
    for name, arr in (
        ("base_lin_vel_h_out", base_lin_vel_h_out),
        ("base_ang_vel_b_out", base_ang_vel_b_out),
        ("projected_gravity_out", projected_gravity_out),
    ):
        check_array(name, arr, wp.vec3, (n,), dev)
    check_array("yaw_rate_out", yaw_rate_out, wp.float32, (n,), dev)
    check_array("heading_out", heading_out, wp.float32, (n,), dev)
    wp.launch(
        _base_state,
        dim=n,
        inputs=[qpos, qvel],
        outputs=[base_lin_vel_h_out, base_ang_vel_b_out, yaw_rate_out, projected_gravity_out, heading_out],
        device=dev,
    )


@wp.kernel
def _end_effectors(
    # Model:
    site_ids: wp.array[wp.int32],
    site_bodyid: wp.array[wp.int32],
    root_body: int,
    # Data in:
    qpos_in: wp.array2d[float],
    site_xpos_in: wp.array2d[wp.vec3],
    subtree_com_in: wp.array2d[wp.vec3],
    cvel_in: wp.array2d[wp.spatial_vector],
    # Data out:
    ee_pos_h_out: wp.array2d[wp.vec3],
    ee_pos_w_out: wp.array2d[wp.vec3],
    ee_vel_w_out: wp.array2d[wp.vec3],
):
    worldid, eeid = wp.tid()
    q = km.quat_from_qpos(qpos_in, worldid, 3)
    root_pos = km.vec3_from_row(qpos_in, worldid, 0)
    p = site_xpos_in[worldid, site_ids[eeid]]
    ee_pos_w_out[worldid, eeid] = p
    ee_pos_h_out[worldid, eeid] = km.to_heading(q, p - root_pos)
    # cvel is the body's spatial velocity (angular; linear) about the subtree com of its root body
    cvel = cvel_in[worldid, site_bodyid[eeid]]
    offset = p - subtree_com_in[worldid, root_body]
    ee_vel_w_out[worldid, eeid] = wp.spatial_bottom(cvel) + wp.cross(wp.spatial_top(cvel), offset)


def end_effectors(
    qpos: wp.array,
    site_xpos: wp.array,
    subtree_com: wp.array,
    cvel: wp.array,
    site_ids: wp.array,
    site_bodyid: wp.array,
    root_body: int,
    ee_pos_h_out: wp.array,
    ee_pos_w_out: wp.array,
    ee_vel_w_out: wp.array,
) -> None:
    """End-effector positions and velocities of every env.

    The pelvis pose is read from ``qpos`` (free-joint root), so ``site_xpos``, ``subtree_com``
    and ``cvel`` must come from kinematics of the same ``qpos``/``qvel``.

    Args:
        qpos: positions; root position at ``[0:3]`` [m], quaternion (w, x, y, z) at ``[3:7]``.
            Shape: (N, NQ), float32.
        site_xpos: world site positions [m] (MuJoCo Warp ``Data.site_xpos``). Shape: (N, S), vec3.
        subtree_com: subtree centres of mass [m] (``Data.subtree_com``). Shape: (N, B), vec3.
        cvel: com-based body velocities (angular [rad/s]; linear [m/s]) about
            ``subtree_com[root_body]`` (``Data.cvel``). Shape: (N, B), spatial_vector.
        site_ids: site index of each end effector. Shape: (E,), int32.
        site_bodyid: body index of each end effector's site. Shape: (E,), int32.
        root_body: index of the root body of the sites' kinematic tree (MuJoCo ``body_rootid``).
        ee_pos_h_out: site positions relative to the pelvis, heading frame [m]. Shape: (N, E), vec3.
        ee_pos_w_out: world site positions [m]. Shape: (N, E), vec3.
        ee_vel_w_out: world linear velocities of the sites [m/s]. Shape: (N, E), vec3.
    """
    check_array("qpos", qpos, wp.float32, (None, None))
    n = qpos.shape[0]
    dev = qpos.device
    if qpos.shape[1] < 7:
        raise ValueError(f"qpos: shape {tuple(qpos.shape)} has no free-joint root (needs >= 7 columns)")
    check_array("site_xpos", site_xpos, wp.vec3, (n, None), dev)
    check_array("subtree_com", subtree_com, wp.vec3, (n, None), dev)
    nbody = subtree_com.shape[1]
    check_array("cvel", cvel, wp.spatial_vector, (n, nbody), dev)
    check_array("site_ids", site_ids, wp.int32, (None,), dev)
    ne = site_ids.shape[0]
    check_array("site_bodyid", site_bodyid, wp.int32, (ne,), dev)
    if not 0 <= int(root_body) < nbody:
        raise ValueError(f"root_body {root_body} is not a body index in [0, {nbody})")
    for name, arr in (("ee_pos_h_out", ee_pos_h_out), ("ee_pos_w_out", ee_pos_w_out), ("ee_vel_w_out", ee_vel_w_out)):
        check_array(name, arr, wp.vec3, (n, ne), dev)
    wp.launch(
        _end_effectors,
        dim=(n, ne),
        inputs=[site_ids, site_bodyid, int(root_body), qpos, site_xpos, subtree_com, cvel],
        outputs=[ee_pos_h_out, ee_pos_w_out, ee_vel_w_out],
        device=dev,
    )
