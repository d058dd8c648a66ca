"""Goal sampling, eq. 2: per-env goals g = (vx*, vy*, yaw_rate*, p_L*, p_R*) with 1-2 s timers.

Layout of a command row (``COMMAND_DIM = 9``, float32)::

    [0] vx*      forward velocity goal, heading frame [m/s]
    [1] vy*      lateral velocity goal, heading frame [m/s]
    [2] yaw*     turning-rate goal (world z) [rad/s]
    [3:6] p_L*   left hand target, pelvis-relative, heading frame [m]
    [6:9] p_R*   right hand target, pelvis-relative, heading frame [m]

Each env carries its own timer [s]. Every policy step ``update_commands`` counts it down by the
policy step ``dt``; an env whose timer runs out (or whose ``force`` flag is set, e.g. because it was
reset this step) draws a new goal and a new interval. Hand targets are rows of a reachable set
(``hand_targets``, e.g. :func:`default_hand_targets` or the motion library's hand positions) sorted
by distance from the default hand positions (:func:`order_by_distance`); a goal takes a row among
the first ``ceil(f * K)`` of them, ``f`` read from a 1-element device array (``hand_fraction``,
a curriculum the env grows from a start value to 1 without host syncs).

Goal modes (``CommandCfg.pure_yaw_prob`` / ``pure_backward_prob`` / ``default_hands_prob``; all 0
in the ``paper`` preset, which then makes exactly the draws it always made): after the draws above,
three more uniforms pick whether a non-standing goal turns on the spot (vx* = vy* = 0, |yaw*| in
``[min_pure_yaw, yaw bound]``, the sign of the first yaw draw, or the other sign if that side's bound
is below ``min_pure_yaw``), walks straight backwards (vx* in ``[vx_min, -min_backward]``, vy* = yaw* = 0)
or keeps the free draw, and whether the hands are the default-pose hands instead of a set row.

Intervals are drawn on the policy clock: a whole number of steps ``k`` uniform among the steps whose
duration ``k * dt`` lies in ``[interval_min, interval_max]``, so an interval never leaves that range
(a continuous draw counted down in steps would overshoot by up to one ``dt``).
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import numpy as np
import warp as wp

from warploco.kernels._validate import check_array as _check

if TYPE_CHECKING:
    from warploco.config import CommandCfg

wp.set_module_options({"enable_backward": False})

COMMAND_DIM = 9
"""Entries of a command row."""
COMMAND_SLICES: dict[str, slice] = {
    "lin_vel": slice(0, 2),
    "yaw_rate": slice(2, 3),
    "left_hand": slice(3, 6),
    "right_hand": slice(6, 9),
}
"""Blocks of a command row (see the module docstring)."""


@wp.struct
class CommandParams:
    """Goal ranges and timer settings (build with :func:`command_params`)."""

    interval_min: float
    """Shortest resampling interval [s]."""
    interval_max: float
    """Longest resampling interval [s]."""
    vx_min: float
    """Forward velocity goal range, heading frame [m/s]."""
    vx_max: float
    vy_min: float
    """Lateral velocity goal range, heading frame [m/s]."""
    vy_max: float
    yaw_min: float
    """Turning-rate goal range [rad/s]."""
    yaw_max: float
    standing_prob: float
    """Probability that a new goal has zero velocity and yaw rate."""
    dt: float
    """Policy step [s]."""
    modes: int
    """1: draw the goal modes below (three more uniforms per goal); 0: the original draws only."""
    pure_yaw_prob: float
    """Probability that a non-standing goal turns on the spot."""
    pure_backward_prob: float
    """Probability that a non-standing goal walks straight backwards."""
    min_pure_yaw: float
    """Smallest |yaw*| of a pure-yaw goal [rad/s]."""
    min_backward: float
    """Slowest backward speed of a pure-backward goal [m/s]."""
    default_hands_prob: float
    """Probability that the hand targets are ``default_left`` / ``default_right``."""
    default_left: wp.vec3
    """Default-pose left hand, pelvis-relative heading frame [m]."""
    default_right: wp.vec3
    """Default-pose right hand [m]."""


def command_params(cfg: CommandCfg, policy_dt: float, default_hands: np.ndarray | None = None) -> CommandParams:
    """A :class:`CommandParams` from the config and the policy step ``policy_dt`` [s].

    Args:
        default_hands: (left, right) default-pose hands [m], shape (2, 3); needed when
            ``cfg.default_hands_prob > 0`` (:func:`default_hand_positions`).

    Raises ``ValueError`` for a non-positive ``policy_dt``, an empty range, or a probability
    outside [0, 1].
    """
    if not policy_dt > 0.0:
        raise ValueError(f"policy_dt must be > 0 s, got {policy_dt}")
    lo, hi = cfg.resample_interval
    if not 0.0 < lo <= hi:
        raise ValueError(f"resample_interval must satisfy 0 < min <= max, got {(lo, hi)}")
    for name in ("lin_vel_x", "lin_vel_y", "yaw_rate"):
        a, b = getattr(cfg, name)
        if not a <= b:
            raise ValueError(f"{name}: min {a} > max {b}")
    if not 0.0 <= cfg.standing_prob <= 1.0:
        raise ValueError(f"standing_prob must be in [0, 1], got {cfg.standing_prob}")
    p = CommandParams()
    p.interval_min, p.interval_max = float(lo), float(hi)
    p.vx_min, p.vx_max = (float(v) for v in cfg.lin_vel_x)
    p.vy_min, p.vy_max = (float(v) for v in cfg.lin_vel_y)
    p.yaw_min, p.yaw_max = (float(v) for v in cfg.yaw_rate)
    p.standing_prob = float(cfg.standing_prob)
    p.dt = float(policy_dt)
    probs = {n: float(getattr(cfg, n)) for n in ("pure_yaw_prob", "pure_backward_prob", "default_hands_prob")}
    for name, v in probs.items():
        if not 0.0 <= v <= 1.0:
            raise ValueError(f"{name} must be in [0, 1], got {v}")
    if probs["pure_yaw_prob"] + probs["pure_backward_prob"] > 1.0:
        raise ValueError("pure_yaw_prob + pure_backward_prob must be <= 1")
    if probs["pure_yaw_prob"] > 0 and cfg.min_pure_yaw > max(abs(cfg.yaw_rate[0]), abs(cfg.yaw_rate[1])):
        raise ValueError(f"min_pure_yaw {cfg.min_pure_yaw} exceeds the yaw_rate range {cfg.yaw_rate}")
    if probs["pure_backward_prob"] > 0 and not cfg.lin_vel_x[0] <= -cfg.min_backward:
        raise ValueError(f"pure_backward_prob > 0 needs lin_vel_x[0] <= -min_backward, got {cfg.lin_vel_x[0]}")
    hands = np.zeros((2, 3)) if default_hands is None else np.asarray(default_hands, np.float64)
    if hands.shape != (2, 3):
        raise ValueError(f"default_hands: shape {hands.shape}, expected (2, 3)")
    if probs["default_hands_prob"] > 0 and default_hands is None:
        raise ValueError("default_hands_prob > 0 needs default_hands (the default-pose hand positions)")
    p.modes = int(any(v > 0 for v in probs.values()))
    p.pure_yaw_prob, p.pure_backward_prob = probs["pure_yaw_prob"], probs["pure_backward_prob"]
    p.default_hands_prob = probs["default_hands_prob"]
    p.min_pure_yaw, p.min_backward = float(cfg.min_pure_yaw), float(cfg.min_backward)
    p.default_left = wp.vec3(*hands[0].tolist())
    p.default_right = wp.vec3(*hands[1].tolist())
    return p


@wp.func
def interval_steps(t_min: float, t_max: float, dt: float) -> wp.vec2i:
    """Smallest and largest whole number of steps ``k`` with ``t_min <= k * dt <= t_max`` (>= 1).

    A range narrower than one step gives ``k = max(1, round(t_min / dt))`` for both.
    """
    k_lo = wp.max(int(wp.ceil(t_min / dt - 1.0e-4)), 1)
    k_hi = int(wp.floor(t_max / dt + 1.0e-4))
    if k_hi < k_lo:
        k_lo = wp.max(int(wp.round(t_min / dt)), 1)
        k_hi = k_lo
    return wp.vec2i(k_lo, k_hi)


@wp.kernel
def _update_commands(
    # Model:
    params: CommandParams,
    hand_targets: wp.array2d[wp.vec3],
    hand_fraction: wp.array[float],
    # Data in:
    force_in: wp.array[wp.bool],
    # Data in/out:
    rng_state: wp.array[wp.uint32],
    timer: wp.array[float],
    command: wp.array2d[float],
):
    i = wp.tid()
    t = timer[i] - params.dt
    if t >= 0.5 * params.dt and not force_in[i]:
        timer[i] = t
        return

    s = rng_state[i]
    # Always the same number of draws, in the same order (repeatable streams).
    stand = wp.randf(s) < params.standing_prob
    vx = wp.randf(s, params.vx_min, params.vx_max)
    vy = wp.randf(s, params.vy_min, params.vy_max)
    yaw = wp.randf(s, params.yaw_min, params.yaw_max)
    num_hands = hand_targets.shape[0]
    usable = wp.clamp(int(wp.ceil(hand_fraction[0] * float(num_hands) - 1.0e-4)), 1, num_hands)
    k = wp.randi(s, 0, usable)
    steps = interval_steps(params.interval_min, params.interval_max, params.dt)
    n = wp.randi(s, steps[0], steps[1] + 1)
    left = hand_targets[k, 0]
    right = hand_targets[k, 1]
    if params.modes != 0:
        u = wp.randf(s)
        mag = wp.randf(s)
        h = wp.randf(s)
        if u < params.pure_yaw_prob:
            positive = yaw >= 0.0
            if positive and params.yaw_max < params.min_pure_yaw:
                positive = False
            if (not positive) and -params.yaw_min < params.min_pure_yaw:
                positive = True
            bound = wp.where(positive, params.yaw_max, -params.yaw_min)
            yaw = params.min_pure_yaw + mag * (bound - params.min_pure_yaw)
            if not positive:
                yaw = -yaw
            vx = 0.0
            vy = 0.0
        elif u < params.pure_yaw_prob + params.pure_backward_prob:
            vx = params.vx_min + mag * (-params.min_backward - params.vx_min)
            vy = 0.0
            yaw = 0.0
        if h < params.default_hands_prob:
            left = params.default_left
            right = params.default_right
    rng_state[i] = s

    if stand:
        vx = 0.0
        vy = 0.0
        yaw = 0.0
    command[i, 0] = vx
    command[i, 1] = vy
    command[i, 2] = yaw
    for c in range(3):
        command[i, 3 + c] = left[c]
        command[i, 6 + c] = right[c]
    timer[i] = float(n) * params.dt


def update_commands(
    params: CommandParams,
    hand_targets: wp.array2d[wp.vec3],
    hand_fraction: wp.array[float],
    force_in: wp.array[wp.bool],
    rng_state: wp.array[wp.uint32],
    timer: wp.array[float],
    command: wp.array2d[float],
) -> None:
    """Count the goal timers down by ``params.dt`` and resample the goals of expired or forced envs.

    An env resamples when its timer drops below half a step or ``force_in`` is set: velocity and yaw
    rate uniform in their ranges (all three zero with probability ``standing_prob``), a hand pair
    ``hand_targets[k]`` with ``k`` uniform in ``[0, clamp(ceil(f * K), 1, K))``, ``f = hand_fraction[0]``,
    and a new timer of ``k_steps * dt`` (see the module
    docstring). A zero timer (fresh buffers) resamples on the first call. Graph-capturable.

    Args:
        params: ranges and the policy step.
        hand_targets: reachable (left, right) hand targets, pelvis-relative, heading frame [m].
            Shape: (K, 2) vec3, K >= 1; sorted easiest first (:func:`order_by_distance`).
        hand_fraction: fraction f of the set in use (the first ceil(f * K) rows), read on the device
            (graph-safe: change it in place, e.g. ``fill_``). Shape: (1,) float32.
        force_in: resample now regardless of the timer. Shape: (N,) bool.
        rng_state: per-env random state, advanced in place by resampling envs. Shape: (N,) uint32.
        timer: time left of the current goal [s], in/out. Shape: (N,) float32.
        command: goal rows (layout in the module docstring), in/out. Shape: (N, 9) float32.
    """
    n = command.shape[0]
    dev = command.device
    _check("command", command, wp.float32, (n, COMMAND_DIM), dev)
    _check("hand_targets", hand_targets, wp.vec3, (None, 2), dev)
    if hand_targets.shape[0] < 1:
        raise ValueError("hand_targets: need at least one (left, right) pair")
    _check("hand_fraction", hand_fraction, wp.float32, (1,), dev)
    _check("force_in", force_in, wp.bool, (n,), dev)
    _check("rng_state", rng_state, wp.uint32, (n,), dev)
    _check("timer", timer, wp.float32, (n,), dev)
    wp.launch(
        _update_commands,
        dim=n,
        inputs=[params, hand_targets, hand_fraction, force_in],
        outputs=[rng_state, timer, command],
        device=dev,
    )


# --------------------------------------------------------------------------------------------
# Default reachable set of hand targets (host side, C MuJoCo)


def default_hand_targets(
    num: int,
    seed: int,
    *,
    joint_radius: float = 0.8,
    torso_margin: float = 0.05,
    min_hand_distance: float = 0.1,
) -> np.ndarray:
    """A reachable set of (left, right) hand positions near the default pose, pelvis-relative, heading frame [m].

    Made by forward kinematics, so every target is reachable by construction: the pelvis is placed
    at the origin, upright (its heading frame is the world frame), the legs and the torso joint
    at the default pose; each of the 8 arm joints is its default angle + U(-joint_radius,
    joint_radius) [rad], clipped to the H1's joint limits (``joint_radius = inf``: uniform over the
    whole range); C MuJoCo's ``mj_kinematics`` gives the hand sites. A draw is rejected when a hand
    lies inside the torso box geom grown by ``torso_margin`` [m], below the pelvis (z < 0), or when
    the two hands are closer than ``min_hand_distance`` [m]; draws continue until ``num`` pairs are
    accepted. The set is returned sorted by distance from the default hand positions
    (:func:`order_by_distance`, easiest first). Deterministic for a given ``seed``.

    Returns:
        Shape: (num, 2, 3) float32; ``[k, 0]`` left hand, ``[k, 1]`` right hand.
    """
    import mujoco

    from warploco import robot

    if num < 1:
        raise ValueError(f"num must be >= 1, got {num}")
    if not joint_radius > 0.0:
        raise ValueError(f"joint_radius must be > 0 rad, got {joint_radius}")
    m = robot.compile_model()
    d = mujoco.MjData(m)
    arm = [j for j in robot.JOINT_NAMES if "shoulder" in j or "elbow" in j]
    adr = np.array([m.joint(j).qposadr[0] for j in arm])
    lo = np.array([m.joint(j).range[0] for j in arm])
    hi = np.array([m.joint(j).range[1] for j in arm])
    sites = [m.site(s).id for s in robot.HAND_SITES]
    pelvis = m.body(robot.ROOT_BODY).id
    box = m.geom("torso").id
    half = m.geom_size[box] + torso_margin

    base = robot.standing_qpos()
    base[:3] = 0.0
    q0 = base[adr]
    lo_draw, hi_draw = np.maximum(lo, q0 - joint_radius), np.minimum(hi, q0 + joint_radius)
    rng = np.random.default_rng(seed)
    out = np.empty((num, 2, 3), dtype=np.float64)
    count = 0
    max_draws = 1000 * num + 10_000
    for _ in range(max_draws):
        d.qpos[:] = base
        d.qpos[adr] = rng.uniform(lo_draw, hi_draw)
        mujoco.mj_kinematics(m, d)
        hands = d.site_xpos[sites] - d.xpos[pelvis]
        local = (hands - (d.geom_xpos[box] - d.xpos[pelvis])) @ d.geom_xmat[box].reshape(3, 3)
        in_torso = np.all(np.abs(local) <= half, axis=1).any()
        if in_torso or hands[:, 2].min() < 0.0 or np.linalg.norm(hands[0] - hands[1]) < min_hand_distance:
            continue
        out[count] = hands
        count += 1
        if count == num:
            return order_by_distance(out, default_hand_positions(m)).astype(np.float32)
    raise RuntimeError(f"only {count} of {num} hand targets accepted after {max_draws} draws")


def default_hand_positions(m=None) -> np.ndarray:
    """(left, right) hand sites of the default pose, pelvis-relative, heading frame [m]. Shape: (2, 3) float64.

    Args:
        m: A compiled H1 ``MjModel`` to use (default: compile one).
    """
    import mujoco

    from warploco import robot

    m = robot.compile_model() if m is None else m
    d = mujoco.MjData(m)
    d.qpos[:] = robot.standing_qpos()
    mujoco.mj_kinematics(m, d)
    return d.site_xpos[[m.site(s).id for s in robot.HAND_SITES]] - d.xpos[m.body(robot.ROOT_BODY).id]


def order_by_distance(hand_targets: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """The rows of a hand-target set sorted by ``sum_h |p_h - reference_h|^2`` (nearest first; stable).

    With ``reference`` the default hand positions this is the squared error the hand reward term sees
    at the default pose, so the first rows are the easiest goals (the curriculum's start).

    Args:
        hand_targets: Shape: (K, 2, 3) [m].
        reference: Shape: (2, 3) [m].

    Returns:
        Shape: (K, 2, 3), the dtype of ``hand_targets``.
    """
    t = np.asarray(hand_targets)
    if t.ndim != 3 or t.shape[1:] != (2, 3):
        raise ValueError(f"hand_targets: shape {t.shape}, expected (K, 2, 3)")
    ref = np.asarray(reference, np.float64)
    if ref.shape != (2, 3):
        raise ValueError(f"reference: shape {ref.shape}, expected (2, 3)")
    e = ((t.astype(np.float64) - ref) ** 2).sum(axis=(1, 2))
    return t[np.argsort(e, kind="stable")]


def hand_fraction_schedule(step: int, start: float, ramp_steps: int) -> float:
    """Curriculum fraction of the hand-target set after ``step`` policy steps: a linear ramp from
    ``start`` to 1 over ``ramp_steps`` steps (``ramp_steps == 0``: 1 from the start)."""
    if ramp_steps <= 0:
        return 1.0
    return float(min(1.0, start + (1.0 - start) * max(step, 0) / ramp_steps))


def interval_step_range(interval: tuple[float, float], policy_dt: float) -> tuple[int, int]:
    """Host copy of the kernel's :func:`interval_steps`: (fewest, most) policy steps per goal."""
    t_min, t_max = interval
    k_lo = max(math.ceil(np.float32(t_min) / np.float32(policy_dt) - 1.0e-4), 1)
    k_hi = math.floor(np.float32(t_max) / np.float32(policy_dt) + 1.0e-4)
    if k_hi < k_lo:
        k_lo = k_hi = max(math.floor(np.float32(t_min) / np.float32(policy_dt) + 0.5), 1)
    return int(k_lo), int(k_hi)
