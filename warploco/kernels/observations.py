"""Policy and critic observations (DESIGN.md: Observation), computed from qpos/qvel directly.

Because the kernel reads only the generalised state, the last action, the command and the
end-effector positions, pretraining builds observations from reference states with the very same
launcher, so the pretrained actor sees the RL layout exactly.

Policy layout (``POLICY_OBS_DIM = 72``)::

    [0:3]   base angular velocity, body frame * ang_vel_scale            [rad/s]
    [3:6]   projected gravity (world (0, 0, -1) in the body frame)        [-]
    [6:25]  (q - q_default) * joint_pos_scale                              [rad]
    [25:44] qd * joint_vel_scale                                           [rad/s]
    [44:63] last action                                                    [-]
    [63:72] command (vx*, vy*, yaw*, p_L*, p_R*) * command scales          [m/s, rad/s, m]

Critic layout (``CRITIC_OBS_DIM = 88``): the policy block, then::

    [72:75] base linear velocity, heading frame * lin_vel_scale            [m/s]
    [75]    base height qpos[2]                                            [m]
    [76:88] end-effector positions, pelvis-relative, heading frame (E = 4) [m]

Every entry is clipped to [-clip, clip]. Non-finite inputs are not sanitised here: the state is
sanitised upstream (``terminations.sanitize_state``) and actions by ``control.process_actions``.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import warp as wp

from warploco.kernels import math as km
from warploco.kernels._validate import check_array as _check
from warploco.robot import END_EFFECTOR_SITES, NUM_JOINTS

if TYPE_CHECKING:
    from warploco.config import ObservationCfg

wp.set_module_options({"enable_backward": False})

NUM_EE = len(END_EFFECTOR_SITES)
_A = NUM_JOINTS
POLICY_SLICES: dict[str, slice] = {
    "base_ang_vel": slice(0, 3),
    "projected_gravity": slice(3, 6),
    "joint_pos": slice(6, 6 + _A),
    "joint_vel": slice(6 + _A, 6 + 2 * _A),
    "last_action": slice(6 + 2 * _A, 6 + 3 * _A),
    "command": slice(6 + 3 * _A, 15 + 3 * _A),
}
"""Blocks of the policy observation."""
POLICY_OBS_DIM = 15 + 3 * _A
"""Length of the policy observation (72 for the H1)."""
CRITIC_SLICES: dict[str, slice] = {
    **POLICY_SLICES,
    "base_lin_vel": slice(POLICY_OBS_DIM, POLICY_OBS_DIM + 3),
    "base_height": slice(POLICY_OBS_DIM + 3, POLICY_OBS_DIM + 4),
    "ee_pos": slice(POLICY_OBS_DIM + 4, POLICY_OBS_DIM + 4 + 3 * NUM_EE),
}
"""Blocks of the critic observation (the policy blocks first)."""
CRITIC_OBS_DIM = POLICY_OBS_DIM + 4 + 3 * NUM_EE
"""Length of the critic observation (88 for the H1)."""

_JPOS = wp.constant(POLICY_SLICES["joint_pos"].start)
_JVEL = wp.constant(POLICY_SLICES["joint_vel"].start)
_ACT = wp.constant(POLICY_SLICES["last_action"].start)
_CMD = wp.constant(POLICY_SLICES["command"].start)
_LINV = wp.constant(CRITIC_SLICES["base_lin_vel"].start)
_HEIGHT = wp.constant(CRITIC_SLICES["base_height"].start)
_EE = wp.constant(CRITIC_SLICES["ee_pos"].start)
_NUM_EE = wp.constant(NUM_EE)


@wp.struct
class ObsParams:
    """Observation scales (build with :func:`obs_params`)."""

    ang_vel_scale: float
    joint_pos_scale: float
    joint_vel_scale: float
    lin_vel_scale: float
    """Critic: base linear velocity."""
    command_scale: wp.vec4
    """Scales of (vx*, vy*, yaw*, hand targets)."""
    clip: float
    """Every entry is clipped to [-clip, clip]."""


def obs_params(cfg: ObservationCfg) -> ObsParams:
    """An :class:`ObsParams` from the config; raises ``ValueError`` for a non-positive clip."""
    if not cfg.clip > 0.0:
        raise ValueError(f"observation clip must be > 0, got {cfg.clip}")
    if len(cfg.command_scale) != 4:
        raise ValueError(f"command_scale needs 4 values (vx, vy, yaw, hands), got {cfg.command_scale}")
    p = ObsParams()
    p.ang_vel_scale = float(cfg.ang_vel_scale)
    p.joint_pos_scale = float(cfg.joint_pos_scale)
    p.joint_vel_scale = float(cfg.joint_vel_scale)
    p.lin_vel_scale = float(cfg.lin_vel_scale)
    p.command_scale = wp.vec4(*(float(s) for s in cfg.command_scale))
    p.clip = float(cfg.clip)
    return p


@wp.func
def _put(obs: wp.array2d[float], i: int, k: int, value: float, clip: float):
    obs[i, k] = wp.clamp(value, -clip, clip)


@wp.func
def _put_both(policy: wp.array2d[float], critic: wp.array2d[float], i: int, k: int, value: float, clip: float):
    v = wp.clamp(value, -clip, clip)
    policy[i, k] = v
    critic[i, k] = v


@wp.kernel
def _base_observations(
    # Model:
    params: ObsParams,
    # Data in:
    qpos_in: wp.array2d[float],
    qvel_in: wp.array2d[float],
    command_in: wp.array2d[float],
    ee_pos_h_in: wp.array2d[wp.vec3],
    # Data out:
    policy_out: wp.array2d[float],
    critic_out: wp.array2d[float],
):
    i = wp.tid()
    c = params.clip
    q = km.quat_from_qpos(qpos_in, i, 3)
    ang = km.vec3_from_row(qvel_in, i, 3)  # MuJoCo free joint: body-frame angular velocity
    grav = km.projected_gravity(q)
    lin = km.to_heading(q, km.vec3_from_row(qvel_in, i, 0))  # world-frame linear velocity -> heading
    for k in range(3):
        _put_both(policy_out, critic_out, i, k, ang[k] * params.ang_vel_scale, c)
        _put_both(policy_out, critic_out, i, 3 + k, grav[k], c)
        _put(critic_out, i, _LINV + k, lin[k] * params.lin_vel_scale, c)
    cs = params.command_scale
    _put_both(policy_out, critic_out, i, _CMD + 0, command_in[i, 0] * cs[0], c)
    _put_both(policy_out, critic_out, i, _CMD + 1, command_in[i, 1] * cs[1], c)
    _put_both(policy_out, critic_out, i, _CMD + 2, command_in[i, 2] * cs[2], c)
    for k in range(6):
        _put_both(policy_out, critic_out, i, _CMD + 3 + k, command_in[i, 3 + k] * cs[3], c)
    _put(critic_out, i, _HEIGHT, qpos_in[i, 2], c)
    for e in range(_NUM_EE):
        p = ee_pos_h_in[i, e]
        for k in range(3):
            _put(critic_out, i, _EE + 3 * e + k, p[k], c)


@wp.kernel
def _joint_observations(
    # Model:
    params: ObsParams,
    qpos_adr: wp.array[wp.int32],
    dof_adr: wp.array[wp.int32],
    default_q: wp.array[float],
    # Data in:
    qpos_in: wp.array2d[float],
    qvel_in: wp.array2d[float],
    last_action_in: wp.array2d[float],
    # Data out:
    policy_out: wp.array2d[float],
    critic_out: wp.array2d[float],
):
    i, j = wp.tid()
    c = params.clip
    q = qpos_in[i, qpos_adr[j]]
    qd = qvel_in[i, dof_adr[j]]
    _put_both(policy_out, critic_out, i, _JPOS + j, (q - default_q[j]) * params.joint_pos_scale, c)
    _put_both(policy_out, critic_out, i, _JVEL + j, qd * params.joint_vel_scale, c)
    _put_both(policy_out, critic_out, i, _ACT + j, last_action_in[i, j], c)


def compute_observations(
    params: ObsParams,
    qpos: wp.array2d[float],
    qvel: wp.array2d[float],
    qpos_adr: wp.array[wp.int32],
    dof_adr: wp.array[wp.int32],
    default_q: wp.array[float],
    last_action: wp.array2d[float],
    command: wp.array2d[float],
    ee_pos_h: wp.array2d[wp.vec3],
    policy_out: wp.array2d[float],
    critic_out: wp.array2d[float],
) -> None:
    """Write the policy and critic observations (layouts in the module docstring). Graph-capturable.

    Args:
        params: scales and clip.
        qpos: generalised positions; root position [m] and (w, x, y, z) quaternion first.
            Shape: (N, NQ) float32.
        qvel: generalised velocities; root world linear [m/s] and body angular [rad/s] velocity
            first. Shape: (N, NV) float32.
        qpos_adr: qpos address of each actuated joint. Shape: (A,) int32.
        dof_adr: qvel address of each actuated joint. Shape: (A,) int32.
        default_q: default joint angles [rad]. Shape: (A,) float32.
        last_action: the previous (processed) action. Shape: (N, A) float32.
        command: goals, ``commands`` layout. Shape: (N, 9) float32.
        ee_pos_h: end effectors (left/right hand, left/right foot), pelvis-relative, heading frame [m].
            Shape: (N, E) vec3.
        policy_out: Shape: (N, POLICY_OBS_DIM) float32.
        critic_out: Shape: (N, CRITIC_OBS_DIM) float32.
    """
    n = policy_out.shape[0]
    dev = policy_out.device
    _check("policy_out", policy_out, wp.float32, (n, POLICY_OBS_DIM), dev)
    _check("critic_out", critic_out, wp.float32, (n, CRITIC_OBS_DIM), dev)
    _check("qpos", qpos, wp.float32, (n, None), dev)
    _check("qvel", qvel, wp.float32, (n, None), dev)
    if qpos.shape[1] < 7 or qvel.shape[1] < 6:
        raise ValueError(f"qpos/qvel: need a free root joint first, got {qpos.shape} / {qvel.shape}")
    _check("qpos_adr", qpos_adr, wp.int32, (_A,), dev)
    _check("dof_adr", dof_adr, wp.int32, (_A,), dev)
    _check("default_q", default_q, wp.float32, (_A,), dev)
    _check("last_action", last_action, wp.float32, (n, _A), dev)
    _check("command", command, wp.float32, (n, 9), dev)
    _check("ee_pos_h", ee_pos_h, wp.vec3, (n, NUM_EE), dev)
    wp.launch(
        _base_observations,
        dim=n,
        inputs=[params, qpos, qvel, command, ee_pos_h],
        outputs=[policy_out, critic_out],
        device=dev,
    )
    wp.launch(
        _joint_observations,
        dim=(n, _A),
        inputs=[params, qpos_adr, dof_adr, default_q, qpos, qvel, last_action],
        outputs=[policy_out, critic_out],
        device=dev,
    )
