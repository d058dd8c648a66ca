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

A non-finite term (NaN/Inf input) is replaced by 0, so one broken env never poisons a batch mean.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import warp as wp

from warploco.kernels._validate import check_array as _check
from warploco.robot import END_EFFECTOR_SITES, NUM_JOINTS

if TYPE_CHECKING:
    from warploco.config import RewardCfg

wp.set_module_options({"enable_backward": False})

REWARD_TERMS: tuple[str, ...] = (
    "lin_vel",
    "yaw_rate",
    "hand_pos",
    "action",
    "action_rate",
    "prior",
    "alive",
    "termination",
)
"""Names of the columns of ``terms_out`` / ``episode_sums``."""
NUM_REWARD_TERMS = len(REWARD_TERMS)
ERROR_NAMES: tuple[str, ...] = ("lin_vel", "yaw_rate", "hand_pos")
"""Columns of ``errors_out``: planar velocity error [m/s], yaw-rate error [rad/s], mean hand error [m]."""
KIND_L2 = wp.constant(0)
"""Tracking term ``-w * e``."""
KIND_EXP = wp.constant(1)
"""Tracking term ``w * exp(-e / sigma^2)``."""

vec8 = wp.types.vector(length=NUM_REWARD_TERMS, dtype=wp.float32)
_NUM_TERMS = wp.constant(NUM_REWARD_TERMS)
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
    from warploco.config import RewardKind

    if not policy_dt > 0.0:
        raise ValueError(f"policy_dt must be > 0 s, got {policy_dt}")
    weights = []
    for name in REWARD_TERMS[:6]:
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

    total = wp.float32(0.0)
    for k in range(_NUM_TERMS):
        scale = params.dt
        if k == _NUM_TERMS - 1:  # termination: subtracted once, not per second
            scale = 1.0
        x = finite_or_zero(t[k] * scale)
        terms_out[i, k] = x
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

    Graph-capturable; see the module docstring for the terms.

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
        terms_out: each term (``REWARD_TERMS`` order), already multiplied by dt. Shape: (N, 8) float32.
        episode_sums: running sums of the terms, ``+= terms_out`` (in/out). Shape: (N, 8) float32.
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
