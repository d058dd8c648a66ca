"""Action processing and PD control (DESIGN.md: Action).

Two stages, each a private kernel behind a public launcher:

- :func:`process_actions`: the policy's raw action -> a finite action clipped to
  ``[-clip, clip]``; every NaN/Inf entry becomes 0 and is counted per env.
- :func:`pd_torques`: PD target ``q* = q_default + action_scale * a`` -> joint torque
  ``tau = kp (q* - q) - kd qd`` clipped to the motor limits, once per physics substep.

Shapes: N worlds, A actuated joints (19 for the H1), NQ / NV the model's qpos / qvel sizes.
Launchers only validate shapes and dtypes (no device sync, no allocation) and launch, so they
can be recorded in a (CPU or CUDA) graph. :func:`check_array` is the validation helper the other
launchers of ``warploco.kernels`` share.
"""

from __future__ import annotations

import warp as wp

from warploco.kernels._validate import check_array

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _process_actions(
    # Model:
    clip: float,
    # Data in:
    action_in: wp.array2d[float],
    # Data out:
    action_out: wp.array2d[float],
    nonfinite_count_out: wp.array[wp.int32],
):
    worldid, actid = wp.tid()
    a = action_in[worldid, actid]
    if not wp.isfinite(a):
        a = 0.0
        wp.atomic_add(nonfinite_count_out, worldid, 1)
    action_out[worldid, actid] = wp.clamp(a, -clip, clip)


def process_actions(action_in: wp.array, clip: float, action_out: wp.array, nonfinite_count: wp.array) -> None:
    """Sanitise and clip the policy's actions.

    Every non-finite entry (NaN, +-Inf) becomes 0 and adds 1 to its env's counter; then every
    entry is clipped to ``[-clip, clip]``. ``action_out`` may be ``action_in`` (in place).

    Args:
        action_in: raw actions [unitless]. Shape: (N, A), float32.
        clip: clip bound (> 0) [unitless].
        action_out: processed actions (written). Shape: (N, A), float32.
        nonfinite_count: running count of non-finite entries per env (incremented). Shape: (N,), int32.
    """
    check_array("action_in", action_in, wp.float32, (None, None))
    n, na = action_in.shape
    dev = action_in.device
    check_array("action_out", action_out, wp.float32, (n, na), dev)
    check_array("nonfinite_count", nonfinite_count, wp.int32, (n,), dev)
    wp.launch(
        _process_actions,
        dim=(n, na),
        inputs=[float(clip), action_in],
        outputs=[action_out, nonfinite_count],
        device=dev,
    )


@wp.func
def pd_torque(kp: float, kd: float, target: float, q: float, qd: float, limit: float) -> float:
    """``kp (target - q) - kd qd`` [N m], 0 when not finite, clamped to ``[-limit, limit]``."""
    tau = kp * (target - q) - kd * qd
    if not wp.isfinite(tau):
        tau = 0.0
    return wp.clamp(tau, -limit, limit)


@wp.kernel
def _pd_torques(
    # Model:
    qpos_adr: wp.array[wp.int32],
    dof_adr: wp.array[wp.int32],
    default_q: wp.array[float],
    kp: wp.array[float],
    kd: wp.array[float],
    torque_limit: wp.array[float],
    action_scale: float,
    # Data in:
    qpos_in: wp.array2d[float],
    qvel_in: wp.array2d[float],
    action_in: wp.array2d[float],
    # Data out:
    ctrl_out: wp.array2d[float],
):
    worldid, actid = wp.tid()
    q = qpos_in[worldid, qpos_adr[actid]]
    qd = qvel_in[worldid, dof_adr[actid]]
    target = default_q[actid] + action_scale * action_in[worldid, actid]
    ctrl_out[worldid, actid] = pd_torque(kp[actid], kd[actid], target, q, qd, torque_limit[actid])


def pd_torques(
    qpos: wp.array,
    qvel: wp.array,
    action: wp.array,
    qpos_adr: wp.array,
    dof_adr: wp.array,
    default_q: wp.array,
    kp: wp.array,
    kd: wp.array,
    torque_limit: wp.array,
    action_scale: float,
    ctrl_out: wp.array,
) -> None:
    """PD torques of the actuated joints, clipped to the motor limits (call once per substep).

    ``tau_j = clip(kp_j (q0_j + action_scale a_j - q_j) - kd_j qd_j, -lim_j, lim_j)``; a
    non-finite torque (from a non-finite state) becomes 0. Actuator j drives joint j.

    Args:
        qpos: joint positions [m, rad]. Shape: (N, NQ), float32.
        qvel: joint velocities [m/s, rad/s]. Shape: (N, NV), float32.
        action: processed actions (see :func:`process_actions`). Shape: (N, A), float32.
        qpos_adr: qpos address of each actuated joint. Shape: (A,), int32.
        dof_adr: qvel address of each actuated joint. Shape: (A,), int32.
        default_q: default joint angles q0 [rad]. Shape: (A,), float32.
        kp: stiffness [N m / rad]. Shape: (A,), float32.
        kd: damping [N m s / rad]. Shape: (A,), float32.
        torque_limit: symmetric motor limits (>= 0) [N m]. Shape: (A,), float32.
        action_scale: PD target offset per unit action [rad].
        ctrl_out: torques [N m] (MuJoCo ``ctrl`` of motor actuators). Shape: (N, A), float32.
    """
    check_array("qpos", qpos, wp.float32, (None, None))
    n = qpos.shape[0]
    dev = qpos.device
    check_array("action", action, wp.float32, (n, None), dev)
    na = action.shape[1]
    check_array("qvel", qvel, wp.float32, (n, None), dev)
    for name, arr in (("qpos_adr", qpos_adr), ("dof_adr", dof_adr)):
        check_array(name, arr, wp.int32, (na,), dev)
    for name, arr in (("default_q", default_q), ("kp", kp), ("kd", kd), ("torque_limit", torque_limit)):
        check_array(name, arr, wp.float32, (na,), dev)
    check_array("ctrl_out", ctrl_out, wp.float32, (n, na), dev)
    wp.launch(
        _pd_torques,
        dim=(n, na),
        inputs=[qpos_adr, dof_adr, default_q, kp, kd, torque_limit, float(action_scale), qpos, qvel, action],
        outputs=[ctrl_out],
        device=dev,
    )
