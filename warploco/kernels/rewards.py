"""Reward of eq. 4 with per-term values for logging.

``r = -lv|v - v*|^2 - lh|p_h - p_h*|^2 - ls|a|^2 + lprior phi (+ options)``, term by term
(``REWARD_TERMS`` order), every term but the termination penalty multiplied by the policy step
``dt`` so that weights are per second (legged_gym convention); the termination penalty ``-w`` is
paid once, on the terminating step::

    lin_vel      e = |v_xy - v*_xy|^2 (heading frame)     L2: -w e   EXP: w exp(-e / sigma^2)
    yaw_rate     e = (yaw_rate - yaw*)^2                   L2 / EXP as above
    hand_pos     e = sum_h |p_h - p_h*|^2 (2 hands)        L2 / EXP as above
    action       -w |a|^2
    action_rate  -w |a - a_prev|^2
    prior        +w phi                                    phi in [0, 1] (kernels/prior.py)
    alive        +w if the env did not terminate
    termination  -w if the env terminated (fall or non-finite state; not a time-out)

Shaping terms (``SHAPING_TERMS``, options with their own weights, 0 = off; :func:`shaping_terms`
writes their columns, before :func:`compute_rewards` adds every column up)::

    upright          -w |g_xy|^2           projected gravity, body frame (flat orientation)
    base_height      -w (z - z*)^2         pelvis height vs ``base_height_target`` [m]
    lin_vel_z        -w v_z^2              vertical pelvis velocity [m/s]
    ang_vel_xy       -w |w_xy|^2           roll/pitch rate of the pelvis, body frame [rad/s]
    feet_air_time    +w min(t_mode, T)     biped single-stance time (Isaac Lab's feet_air_time_positive_biped):
                                           with exactly one foot down, the shorter of the two feet's
                                           current contact/air phase durations, capped at T
                                           (``air_time_threshold``); 0 unless the goal asks to move
                                           (|v*_xy| or |yaw*| above ``moving_threshold``)
    foot_slip        -w sum_f c_f |v_f,xy|  horizontal speed of feet in contact [m/s]
    joint_limits     -w sum_j dist(q_j, [lo_j, hi_j])   beyond the soft limits [rad]
    torque           -w sum_j tau_j^2      applied joint torques [N m]
    joint_deviation  -w sum_j k_j |q_j - q0_j|           per-joint weights ``k_j`` [rad]

Smoothness terms (``SMOOTH_TERMS``, after the shaping columns, :func:`smoothness_terms`)::

    action_accel     -w |a - 2 a_prev + a_prev2|^2   the action's second difference (a_prev2 = 0
                                                     and a_prev = 0 right after a reset)

A non-finite term (NaN/Inf input) is replaced by 0, so one broken env never poisons a batch mean.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from warploco.config import EQ4_TERMS, SHAPING_TERMS, SMOOTH_TERMS, RewardCfg, RewardKind
from warploco.kernels._validate import check_array as _check
from warploco.robot import END_EFFECTOR_SITES, NUM_JOINTS

wp.set_module_options({"enable_backward": False})

REWARD_TERMS: tuple[str, ...] = EQ4_TERMS + SHAPING_TERMS + SMOOTH_TERMS
"""Names of the columns of ``terms_out`` / ``episode_sums``."""
NUM_REWARD_TERMS = len(REWARD_TERMS)
_NUM_EQ4 = len(EQ4_TERMS)
ERROR_NAMES: tuple[str, ...] = ("lin_vel", "yaw_rate", "hand_pos")
"""Columns of ``errors_out``: planar velocity error [m/s], yaw-rate error [rad/s], mean hand error [m]."""
KIND_L2 = wp.constant(0)
"""Tracking term ``-w * e``."""
KIND_EXP = wp.constant(1)
"""Tracking term ``w * exp(-e / sigma^2)``."""

vec8 = wp.types.vector(length=_NUM_EQ4, dtype=wp.float32)
vec9 = wp.types.vector(length=len(SHAPING_TERMS), dtype=wp.float32)
_NUM_TERMS = wp.constant(_NUM_EQ4)
_TERMINATION = wp.constant(EQ4_TERMS.index("termination"))
_SHAPING0 = wp.constant(_NUM_EQ4)
_NUM_SHAPING = wp.constant(len(SHAPING_TERMS))
_NUM_EE = wp.constant(len(END_EFFECTOR_SITES))
_A = NUM_JOINTS


@wp.struct
class RewardParams:
    """Weights and kernels of the reward terms (build with :func:`reward_params`)."""

    weights: vec8
    """lambda of each term, ``REWARD_TERMS`` order, >= 0 (the sign comes from the term)."""
    kinds: wp.vec3i
    """Kind of lin_vel, yaw_rate, hand_pos: KIND_L2 (0) or KIND_EXP (1)."""
    sigmas: wp.vec3
    """Exp-kernel widths of lin_vel [m/s], yaw_rate [rad/s], hand_pos [m]."""
    dt: float
    """Policy step [s]; every term but ``termination`` (a one-off penalty) is multiplied by it."""


def reward_params(cfg: RewardCfg, policy_dt: float) -> RewardParams:
    """A :class:`RewardParams` from the config and the policy step ``policy_dt`` [s].

    Raises ``ValueError`` for a negative weight, a non-positive exp width, an exp kind on the action
    terms, or a non-positive ``policy_dt``.
    """
    if not policy_dt > 0.0:
        raise ValueError(f"policy_dt must be > 0 s, got {policy_dt}")
    weights = []
    for name in EQ4_TERMS[:6]:
        w = float(getattr(cfg, name).weight)
        if not w >= 0.0:
            raise ValueError(f"rewards.{name}.weight must be >= 0, got {w}")
        weights.append(w)
    for name in ("alive", "termination"):
        w = float(getattr(cfg, name))
        if not w >= 0.0:
            raise ValueError(f"rewards.{name} must be >= 0, got {w}")
        weights.append(w)
    for name in ("action", "action_rate", "prior"):
        if getattr(cfg, name).kind != RewardKind.L2:
            raise ValueError(f"rewards.{name}.kind must be l2")
    kinds, sigmas = [], []
    for name in ERROR_NAMES:
        t = getattr(cfg, name)
        exp = t.kind == RewardKind.EXP
        if exp and not t.sigma > 0.0:
            raise ValueError(f"rewards.{name}.sigma must be > 0 for an exp term, got {t.sigma}")
        kinds.append(int(KIND_EXP) if exp else int(KIND_L2))
        sigmas.append(float(t.sigma) if exp else 1.0)
    p = RewardParams()
    p.weights = vec8(*weights)
    p.kinds = wp.vec3i(*kinds)
    p.sigmas = wp.vec3(*sigmas)
    p.dt = float(policy_dt)
    return p


@wp.func
def tracking_term(e: float, weight: float, kind: int, sigma: float) -> float:
    """``-weight * e`` (L2) or ``weight * exp(-e / sigma^2)`` (EXP) for a squared error ``e``."""
    if kind == KIND_EXP:
        return weight * wp.exp(-e / (sigma * sigma))
    return -weight * e


@wp.func
def finite_or_zero(x: float) -> float:
    """``x`` if finite, else 0."""
    if wp.isfinite(x):
        return x
    return 0.0


@wp.kernel
def _compute_rewards(
    # Model:
    params: RewardParams,
    # Data in:
    base_lin_vel_h_in: wp.array[wp.vec3],
    yaw_rate_in: wp.array[float],
    command_in: wp.array2d[float],
    ee_pos_h_in: wp.array2d[wp.vec3],
    action_in: wp.array2d[float],
    last_action_in: wp.array2d[float],
    prior_in: wp.array[float],
    terminated_in: wp.array[wp.bool],
    # Data out:
    reward_out: wp.array[float],
    terms_out: wp.array2d[float],
    episode_sums: wp.array2d[float],
    errors_out: wp.array2d[float],
):
    i = wp.tid()
    w = params.weights
    v = base_lin_vel_h_in[i]
    dvx = v[0] - command_in[i, 0]
    dvy = v[1] - command_in[i, 1]
    e_lin = dvx * dvx + dvy * dvy
    dyaw = yaw_rate_in[i] - command_in[i, 2]
    e_yaw = dyaw * dyaw
    d_left = ee_pos_h_in[i, 0] - wp.vec3(command_in[i, 3], command_in[i, 4], command_in[i, 5])
    d_right = ee_pos_h_in[i, 1] - wp.vec3(command_in[i, 6], command_in[i, 7], command_in[i, 8])
    e_hand = wp.dot(d_left, d_left) + wp.dot(d_right, d_right)
    e_act = wp.float32(0.0)
    e_rate = wp.float32(0.0)
    for j in range(action_in.shape[1]):
        a = action_in[i, j]
        da = a - last_action_in[i, j]
        e_act += a * a
        e_rate += da * da
    term = terminated_in[i]

    t = vec8()
    t[0] = tracking_term(e_lin, w[0], params.kinds[0], params.sigmas[0])
    t[1] = tracking_term(e_yaw, w[1], params.kinds[1], params.sigmas[1])
    t[2] = tracking_term(e_hand, w[2], params.kinds[2], params.sigmas[2])
    t[3] = -w[3] * e_act
    t[4] = -w[4] * e_rate
    t[5] = w[5] * prior_in[i]
    t[6] = wp.where(term, 0.0, w[6])
    t[7] = wp.where(term, -w[7], 0.0)

    for k in range(_NUM_TERMS):
        scale = params.dt
        if k == _TERMINATION:  # subtracted once, not per second
            scale = 1.0
        terms_out[i, k] = finite_or_zero(t[k] * scale)
    total = wp.float32(0.0)
    for k in range(terms_out.shape[1]):  # eq. 4 columns and the shaping columns written before
        x = terms_out[i, k]
        episode_sums[i, k] = episode_sums[i, k] + x
        total += x
    reward_out[i] = total
    errors_out[i, 0] = finite_or_zero(wp.sqrt(e_lin))
    errors_out[i, 1] = finite_or_zero(wp.abs(dyaw))
    errors_out[i, 2] = finite_or_zero(0.5 * (wp.length(d_left) + wp.length(d_right)))


def compute_rewards(
    params: RewardParams,
    base_lin_vel_h: wp.array[wp.vec3],
    yaw_rate: wp.array[float],
    command: wp.array2d[float],
    ee_pos_h: wp.array2d[wp.vec3],
    action: wp.array2d[float],
    last_action: wp.array2d[float],
    prior: wp.array[float],
    terminated: wp.array[wp.bool],
    reward_out: wp.array[float],
    terms_out: wp.array2d[float],
    episode_sums: wp.array2d[float],
    errors_out: wp.array2d[float],
) -> None:
    """Reward of this policy step, its terms, the running episode sums and the tracking errors.

    Writes the ``EQ4_TERMS`` columns of ``terms_out``, then sums every column (the shaping columns
    must already hold this step's values, see :func:`shaping_terms`, or zeros) into ``reward_out``
    and ``episode_sums``. Graph-capturable; see the module docstring for the terms.

    Args:
        params: weights, kinds, widths, policy step.
        base_lin_vel_h: base linear velocity, heading frame [m/s]. Shape: (N,) vec3.
        yaw_rate: world-z angular velocity of the base [rad/s]. Shape: (N,) float32.
        command: goals, ``commands`` layout. Shape: (N, 9) float32.
        ee_pos_h: end effectors (hands first), pelvis-relative, heading frame [m]. Shape: (N, E) vec3.
        action: the processed action of this step. Shape: (N, A) float32.
        last_action: the action of the previous step. Shape: (N, A) float32.
        prior: motion-prior score phi in [0, 1]. Shape: (N,) float32.
        terminated: the episode ended this step by a fall or a non-finite state. Shape: (N,) bool.
        reward_out: sum of the terms. Shape: (N,) float32.
        terms_out: each term (``REWARD_TERMS`` order), already multiplied by dt. Shape: (N, K) float32.
        episode_sums: running sums of the terms, ``+= terms_out`` (in/out). Shape: (N, K) float32.
        errors_out: ``ERROR_NAMES``: |v_xy - v*_xy| [m/s], |yaw_rate - yaw*| [rad/s], mean over
            hands |p_h - p_h*| [m]; non-finite -> 0. Shape: (N, 3) float32.
    """
    n = reward_out.shape[0]
    dev = reward_out.device
    _check("reward_out", reward_out, wp.float32, (n,), dev)
    _check("terms_out", terms_out, wp.float32, (n, NUM_REWARD_TERMS), dev)
    _check("episode_sums", episode_sums, wp.float32, (n, NUM_REWARD_TERMS), dev)
    _check("errors_out", errors_out, wp.float32, (n, len(ERROR_NAMES)), dev)
    _check("base_lin_vel_h", base_lin_vel_h, wp.vec3, (n,), dev)
    _check("yaw_rate", yaw_rate, wp.float32, (n,), dev)
    _check("command", command, wp.float32, (n, 9), dev)
    _check("ee_pos_h", ee_pos_h, wp.vec3, (n, int(_NUM_EE)), dev)
    _check("action", action, wp.float32, (n, _A), dev)
    _check("last_action", last_action, wp.float32, (n, _A), dev)
    _check("prior", prior, wp.float32, (n,), dev)
    _check("terminated", terminated, wp.bool, (n,), dev)
    wp.launch(
        _compute_rewards,
        dim=n,
        inputs=[params, base_lin_vel_h, yaw_rate, command, ee_pos_h, action, last_action, prior, terminated],
        outputs=[reward_out, terms_out, episode_sums, errors_out],
        device=dev,
    )


# --------------------------------------------------------------------------------------------
# Shaping terms (SHAPING_TERMS), columns after the eq. 4 terms

_FOOT0 = wp.constant(len(END_EFFECTOR_SITES) - 2)
"""Index of the first foot among the end effectors (hands first, then feet)."""


@wp.struct
class ShapingParams:
    """Weights and settings of the shaping terms (build with :func:`shaping_params`)."""

    weights: vec9
    """lambda of each term, ``SHAPING_TERMS`` order, >= 0 (the sign comes from the term)."""
    base_height_target: float
    """Target pelvis height [m]."""
    air_time_threshold: float
    """Cap of the feet-air-time term [s]."""
    moving_threshold: float
    """Goal speed [m/s] / turning rate [rad/s] above which feet_air_time pays."""
    dt: float
    """Policy step [s]; every term is multiplied by it."""


def shaping_params(cfg: RewardCfg, policy_dt: float) -> ShapingParams:
    """A :class:`ShapingParams` from the config and the policy step ``policy_dt`` [s]."""
    if not policy_dt > 0.0:
        raise ValueError(f"policy_dt must be > 0 s, got {policy_dt}")
    weights = []
    for name in SHAPING_TERMS:
        t = getattr(cfg, name)
        if t.kind != RewardKind.L2:
            raise ValueError(f"rewards.{name}.kind must be l2")
        if not float(t.weight) >= 0.0:
            raise ValueError(f"rewards.{name}.weight must be >= 0, got {t.weight}")
        weights.append(float(t.weight))
    if not cfg.air_time_threshold > 0.0:
        raise ValueError(f"rewards.air_time_threshold must be > 0 s, got {cfg.air_time_threshold}")
    p = ShapingParams()
    p.weights = vec9(*weights)
    p.base_height_target = float(cfg.base_height_target)
    p.air_time_threshold = float(cfg.air_time_threshold)
    p.moving_threshold = float(cfg.moving_threshold)
    p.dt = float(policy_dt)
    return p


def shaping_joint_arrays(
    cfg: RewardCfg, joint_names, joint_range: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per-joint (soft lower limit, soft upper limit, deviation weight k_j) for :func:`shaping_terms`.

    Soft limits: ``soft_limit_factor`` of each range, centred [rad]. Deviation weights by joint name:
    hip yaw/roll ``deviation_hip``, torso ``deviation_torso``, shoulders/elbows ``deviation_arms``,
    other joints 0. Shapes: (A,) float32 each.
    """
    rng = np.asarray(joint_range, np.float64)
    if rng.shape != (len(joint_names), 2) or not np.all(rng[:, 0] <= rng[:, 1]):
        raise ValueError(f"joint_range: expected ({len(joint_names)}, 2) with lower <= upper, got {rng.shape}")
    mid, half = rng.mean(axis=1), 0.5 * (rng[:, 1] - rng[:, 0]) * cfg.soft_limit_factor
    k = np.zeros(len(joint_names))
    for j, name in enumerate(joint_names):
        if "hip_yaw" in name or "hip_roll" in name:
            k[j] = cfg.deviation_hip
        elif name == "torso":
            k[j] = cfg.deviation_torso
        elif "shoulder" in name or "elbow" in name:
            k[j] = cfg.deviation_arms
    return (mid - half).astype(np.float32), (mid + half).astype(np.float32), k.astype(np.float32)


@wp.kernel
def _shaping_terms(
    # Model:
    params: ShapingParams,
    qpos_adr: wp.array[wp.int32],
    default_q: wp.array[float],
    soft_lower: wp.array[float],
    soft_upper: wp.array[float],
    deviation_weight: wp.array[float],
    # Data in:
    qpos_in: wp.array2d[float],
    qvel_in: wp.array2d[float],
    projected_gravity_in: wp.array[wp.vec3],
    base_ang_vel_b_in: wp.array[wp.vec3],
    command_in: wp.array2d[float],
    foot_contact_in: wp.array2d[wp.bool],
    air_time_in: wp.array2d[float],
    contact_time_in: wp.array2d[float],
    ee_vel_w_in: wp.array2d[wp.vec3],
    torque_in: wp.array2d[float],
    # Data out:
    terms_out: wp.array2d[float],
):
    i = wp.tid()
    w = params.weights
    g = projected_gravity_in[i]
    dz = qpos_in[i, 2] - params.base_height_target
    vz = qvel_in[i, 2]
    om = base_ang_vel_b_in[i]

    # feet air time (biped): with exactly one foot down, the shorter phase time of the two feet
    n_down = wp.int32(0)
    t_min = wp.float32(1.0e9)
    slip = wp.float32(0.0)
    for f in range(2):
        down = foot_contact_in[i, f]
        t_mode = air_time_in[i, f]
        if down:
            n_down += 1
            t_mode = contact_time_in[i, f]
            v = ee_vel_w_in[i, _FOOT0 + f]
            slip += wp.sqrt(v[0] * v[0] + v[1] * v[1])
        t_min = wp.min(t_min, t_mode)
    air = wp.float32(0.0)
    speed = wp.sqrt(command_in[i, 0] * command_in[i, 0] + command_in[i, 1] * command_in[i, 1])
    moving = speed > params.moving_threshold or wp.abs(command_in[i, 2]) > params.moving_threshold
    if n_down == 1 and moving:
        air = wp.min(t_min, params.air_time_threshold)

    lim = wp.float32(0.0)
    dev = wp.float32(0.0)
    for j in range(qpos_adr.shape[0]):
        q = qpos_in[i, qpos_adr[j]]
        lim += wp.max(soft_lower[j] - q, 0.0) + wp.max(q - soft_upper[j], 0.0)
        dev += deviation_weight[j] * wp.abs(q - default_q[j])
    tau = wp.float32(0.0)
    for j in range(torque_in.shape[1]):
        tau += torque_in[i, j] * torque_in[i, j]

    t = vec9()
    t[0] = -w[0] * (g[0] * g[0] + g[1] * g[1])
    t[1] = -w[1] * dz * dz
    t[2] = -w[2] * vz * vz
    t[3] = -w[3] * (om[0] * om[0] + om[1] * om[1])
    t[4] = w[4] * air
    t[5] = -w[5] * slip
    t[6] = -w[6] * lim
    t[7] = -w[7] * tau
    t[8] = -w[8] * dev
    for k in range(_NUM_SHAPING):
        terms_out[i, _SHAPING0 + k] = finite_or_zero(t[k] * params.dt)


def shaping_terms(
    params: ShapingParams,
    qpos_adr: wp.array,
    default_q: wp.array,
    soft_lower: wp.array,
    soft_upper: wp.array,
    deviation_weight: wp.array,
    qpos: wp.array,
    qvel: wp.array,
    projected_gravity: wp.array,
    base_ang_vel_b: wp.array,
    command: wp.array,
    foot_contact: wp.array,
    air_time: wp.array,
    contact_time: wp.array,
    ee_vel_w: wp.array,
    torque: wp.array,
    terms_out: wp.array,
) -> None:
    """Write the ``SHAPING_TERMS`` columns of ``terms_out`` (already multiplied by dt). Graph-capturable.

    Run before :func:`compute_rewards`, which adds every column into the reward. See the module
    docstring for the terms; a non-finite term becomes 0.

    Args:
        params: weights and settings (:func:`shaping_params`).
        qpos_adr: qpos address of each actuated joint. Shape: (A,) int32.
        default_q: default joint angles [rad]. Shape: (A,) float32.
        soft_lower, soft_upper: soft joint limits [rad]. Shape: (A,) float32 each.
        deviation_weight: k_j of the joint-deviation term. Shape: (A,) float32.
        qpos: generalised positions (pelvis height at [2]). Shape: (N, NQ) float32.
        qvel: generalised velocities (world pelvis velocity at [0:3]). Shape: (N, NV) float32.
        projected_gravity: world -z in the pelvis frame. Shape: (N,) vec3.
        base_ang_vel_b: pelvis angular velocity, body frame [rad/s]. Shape: (N,) vec3.
        command: goals, ``commands`` layout. Shape: (N, 9) float32.
        foot_contact: feet touching the floor (left, right). Shape: (N, 2) bool.
        air_time, contact_time: per-foot phase timers [s] (``contacts.feet_timers``). Shape: (N, 2) float32.
        ee_vel_w: end-effector world velocities (hands, then feet) [m/s]. Shape: (N, E) vec3.
        torque: applied joint torques [N m]. Shape: (N, NU) float32.
        terms_out: the reward-term table; columns ``len(EQ4_TERMS):`` are written. Shape: (N, K) float32.
    """
    n = terms_out.shape[0]
    dev = terms_out.device
    _check("terms_out", terms_out, wp.float32, (n, NUM_REWARD_TERMS), dev)
    _check("qpos_adr", qpos_adr, wp.int32, (_A,), dev)
    for name, a in (("default_q", default_q), ("soft_lower", soft_lower), ("soft_upper", soft_upper)):
        _check(name, a, wp.float32, (_A,), dev)
    _check("deviation_weight", deviation_weight, wp.float32, (_A,), dev)
    _check("qpos", qpos, wp.float32, (n, None), dev)
    _check("qvel", qvel, wp.float32, (n, None), dev)
    _check("projected_gravity", projected_gravity, wp.vec3, (n,), dev)
    _check("base_ang_vel_b", base_ang_vel_b, wp.vec3, (n,), dev)
    _check("command", command, wp.float32, (n, 9), dev)
    _check("foot_contact", foot_contact, wp.bool, (n, 2), dev)
    _check("air_time", air_time, wp.float32, (n, 2), dev)
    _check("contact_time", contact_time, wp.float32, (n, 2), dev)
    _check("ee_vel_w", ee_vel_w, wp.vec3, (n, int(_NUM_EE)), dev)
    _check("torque", torque, wp.float32, (n, None), dev)
    wp.launch(
        _shaping_terms,
        dim=n,
        inputs=[
            params,
            qpos_adr,
            default_q,
            soft_lower,
            soft_upper,
            deviation_weight,
            qpos,
            qvel,
            projected_gravity,
            base_ang_vel_b,
            command,
            foot_contact,
            air_time,
            contact_time,
            ee_vel_w,
            torque,
        ],
        outputs=[terms_out],
        device=dev,
    )


# --------------------------------------------------------------------------------------------
# Smoothness terms (SMOOTH_TERMS), columns after the shaping terms

_SMOOTH0 = wp.constant(_NUM_EQ4 + len(SHAPING_TERMS))


@wp.kernel
def _smoothness_terms(
    # Model:
    w_accel: float,
    dt: float,
    # Data in:
    action_in: wp.array2d[float],
    last_action_in: wp.array2d[float],
    last_last_action_in: wp.array2d[float],
    # Data out:
    terms_out: wp.array2d[float],
):
    i = wp.tid()
    e = wp.float32(0.0)
    for j in range(action_in.shape[1]):
        d2 = action_in[i, j] - 2.0 * last_action_in[i, j] + last_last_action_in[i, j]
        e += d2 * d2
    terms_out[i, _SMOOTH0] = finite_or_zero(-w_accel * e * dt)


def smoothness_terms(
    cfg: RewardCfg,
    policy_dt: float,
    action: wp.array,
    last_action: wp.array,
    last_last_action: wp.array,
    terms_out: wp.array,
) -> None:
    """Write the ``SMOOTH_TERMS`` columns of ``terms_out`` (already multiplied by dt). Graph-capturable.

    Run before :func:`compute_rewards` (which adds every column into the reward).

    Args:
        cfg: the reward config (``action_accel``: weight >= 0, kind l2).
        policy_dt: policy step [s], > 0.
        action: this step's processed action. Shape: (N, A) float32.
        last_action: the previous step's action. Shape: (N, A) float32.
        last_last_action: the action two steps ago. Shape: (N, A) float32.
        terms_out: the reward-term table. Shape: (N, K) float32.
    """
    if not policy_dt > 0.0:
        raise ValueError(f"policy_dt must be > 0 s, got {policy_dt}")
    t = cfg.action_accel
    if t.kind != RewardKind.L2:
        raise ValueError("rewards.action_accel.kind must be l2")
    if not float(t.weight) >= 0.0:
        raise ValueError(f"rewards.action_accel.weight must be >= 0, got {t.weight}")
    n = terms_out.shape[0]
    dev = terms_out.device
    _check("terms_out", terms_out, wp.float32, (n, NUM_REWARD_TERMS), dev)
    for name, a in (("action", action), ("last_action", last_action), ("last_last_action", last_last_action)):
        _check(name, a, wp.float32, (n, _A), dev)
    wp.launch(
        _smoothness_terms,
        dim=n,
        inputs=[float(t.weight), float(policy_dt), action, last_action, last_last_action],
        outputs=[terms_out],
        device=dev,
    )
