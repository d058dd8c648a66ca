"""Retargeting quality: the per-clip numbers of the report (issue 4 acceptance), the stance criterion
they are measured on, and the table that prints them.

**Stance frames are the source human's.** A foot's contact starts on a frame where its SMPL ball-of-foot
joint (:data:`SOURCE_FOOT_JOINTS`) is less than :data:`STANCE_HEIGHT` above its floor level and
slower than :data:`STANCE_SPEED` horizontally, and lasts while it stays below :data:`STANCE_HOLD_HEIGHT`
and :data:`STANCE_HOLD_SPEED` (hysteresis per foot, :func:`stance_mask`, :func:`source_stance`).
The retargeter plants the robot's balls of the feet on exactly these frames (``retarget.build_targets``)
and the foot skate below is measured on them (:func:`foot_contacts`). A stance detected on the
robot's own feet would be circular: a robot foot sliding faster than ``STANCE_SPEED`` would never
count as in stance, so such a metric could never report more than 0.2 m/s however badly the feet slid.

Metrics of one clip (:func:`clip_metrics`):

- ``kp_err_mean`` / ``kp_err_max`` [m] (primary): distance from each H1 key point
  (``retarget.H1_KEYPOINTS``) to its IK target, the human motion *re-posed on the robot's
  proportions* (every robot rest bone turned by the human joint orienting it, hung from its
  parent's target; stance balls locked). This is what the IK tracks: it measures the solver, the
  joint limits and the reach of the robot, not the difference in build between human and robot.
- ``kp_err_human_mean`` / ``kp_err_human_max`` [m]: distance from each H1 key point that has a
  human joint (all but the foot sites) to the **scaled human joint itself**: scaled pelvis path +
  ``scale`` (joint - pelvis), after the same vertical grounding shift as the targets (no stance
  lock): the acceptance text's literal "distance to its scaled human target". It is anchored at
  the pelvis and much larger, because the two bodies differ in ways one global scale (fitted on
  thigh + shank, so the leg *lengths* match) cannot absorb: the H1's hip joints sit 17 cm below
  the pelvis origin, 4 cm forward of it and 17.5 cm apart, and from the hip pitch joint down its
  legs hang 20 cm either side of the midline, against the scaled human's hips 9 cm below the
  pelvis and 14 cm apart with knees and ankles about 10 cm off the midline. With the pelvis
  matched, every leg point is 8-9 cm off vertically (the scaled human's feet stand about 8 cm
  above the floor that the targets ground) and 5-15 cm horizontally; the H1's arms are longer
  (hand site 83 cm from the midline in the T-pose, the scaled human wrist 70 cm). On the synthetic
  set: 12-13 cm mean (pelvis < 1 cm, shoulders 6-7, hips 9, knees and elbows 14, ankles, balls
  and hands 15-17), against 2-6 mm for ``kp_err_mean``.
- ``limit_violations`` (count of (frame, joint) entries outside the range) and
  ``limit_violation_max`` [rad].
- ``foot_skate`` [m/s]: mean horizontal speed of the robot's foot points (per foot the foot site
  and the ball, :data:`ROBOT_FOOT_POINTS`) over their contact frames (:func:`foot_contacts`): the
  source's foot of that side is in stance **and** the point's target is on the ground (less than
  ``STANCE_HEIGHT`` above the grounded height, the sole capsule's radius). Both conditions come
  from the source motion only, never from the robot's. The second keeps the foot site out while
  it rotates about the planted ball in heel rise (it is then off the ground, and moves 5-8 cm/s
  horizontally in the target itself when walking at 1-1.4 m/s); the ball, locked on the ground on
  every stance frame, always counts.
- ``source_foot_skate`` [m/s]: the mean horizontal speed of the source's ball-of-foot joints over
  its stance frames (how well the source itself plants its feet; the robot cannot be expected to
  do better). Here the stance comes from the very points measured, so it is below ``STANCE_SPEED``
  by construction; a generator's planting is tested independently (``tests/test_synthetic.py``).
- ``penetration`` [m]: depth of the lowest robot geom point below the floor z = 0 (:class:`RobotGeoms`).
- ``jerk`` / ``jerk_30hz`` [rad/s^3]: mean absolute joint jerk at the output rate and after linear
  resampling to :data:`JERK_RATE` (30 Hz, the rate of the public H1 retarget it is compared with,
  :func:`joint_jerk`); ``point_jerk_30hz`` / ``source_point_jerk_30hz`` [m/s^3]: the same for the
  robot's key points and for the scaled human joints (the source's own jerk, which a faithful
  retarget keeps: the parameter-free baseline of the jerk columns).
- ``skate_floor_mean`` / ``_median`` [m/s], ``skate_share_0p5`` / ``_1p0``: the near-floor foot skate
  (:func:`near_floor_skate`): speed of the robot's foot points over pairs of frames on which they
  are less than :data:`NEAR_FLOOR` above the ground, whatever the source did, and the share of those
  frames faster than 0.5 / 1 m/s; ``source_skate_floor_*``: the same on the source's balls of the
  feet above their floor level (the baseline).

Speeds are central differences (one-sided at the clip ends) of the horizontal positions, except the
foot skate, which uses the displacement between consecutive contact frames (:func:`foot_skate`).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from warploco import robot
from warploco import rotations as rot
from warploco.imitation.motion_lib import heading
from warploco.imitation.smpl import JOINT_INDEX, HumanMotion

STANCE_HEIGHT = 0.03
"""Stance: a foot's ball less than this above its lowest position in the clip [m] ..."""
STANCE_SPEED = 0.2
"""... and slower than this horizontally [m/s]."""
SOURCE_FOOT_JOINTS = ("left_foot", "right_foot")
"""SMPL joints (the balls of the feet, the lowest joints of a standing foot) whose stance is the feet's."""
ROBOT_FOOT_POINTS = (("left_foot", "left_ball"), ("right_foot", "right_ball"))
"""Robot key points of the left / right foot whose speed on that foot's stance frames is the foot skate."""


# --------------------------------------------------------------------------------------------
# Stance and foot skate


def horizontal_speed(points: np.ndarray, fps: float) -> np.ndarray:
    """Horizontal speed [m/s] of points (T, F, 3) [m] at ``fps`` [Hz], central differences. Shape: (T, F)."""
    return np.linalg.norm(np.gradient(points[..., :2], 1.0 / fps, axis=0), axis=-1)


def stance_mask(
    points: np.ndarray,
    fps: float,
    *,
    height: float = STANCE_HEIGHT,
    speed: float = STANCE_SPEED,
    hold_height: float | None = None,
    hold_speed: float | None = None,
) -> np.ndarray:
    """Contact frames of each point (T, F) bool, with hysteresis per point: a contact starts where the
    point is slower than ``speed`` [m/s] horizontally and less than ``height`` [m] above its floor
    level (:func:`floor_level`), and lasts as long as it stays slower than ``hold_speed`` and lower
    than ``hold_height`` (default: :data:`STANCE_HOLD_HEIGHT`, :data:`STANCE_HOLD_SPEED`, never
    below the entry thresholds). A contact is thus a run of "hold" frames that contains at least
    one "enter" frame: a fast footwork step that dips above the strict thresholds for a frame or two
    mid-stance stays one contact instead of flickering, and a foot that is only low (or only slow)
    never starts one. ``hold_height=height, hold_speed=speed`` gives the plain (no hysteresis) mask.

    Args:
        points: (T, F, 3) world positions [m], z up.
        fps: frame rate [Hz].
    """
    hold_height = max(height, STANCE_HOLD_HEIGHT if hold_height is None else hold_height)
    hold_speed = max(speed, STANCE_HOLD_SPEED if hold_speed is None else hold_speed)
    v = horizontal_speed(points, fps)
    slow = v < speed
    above = points[..., 2] - floor_level(points[..., 2], slow, fps)
    enter = slow & (above < height)
    hold = (v < hold_speed) & (above < hold_height)
    return hysteresis(enter, hold)


STANCE_HOLD_HEIGHT = 0.045
"""Stance hysteresis: a contact, once started, lasts while the point stays below this height [m] ..."""
STANCE_HOLD_SPEED = 0.35
"""... and slower than this [m/s] (:func:`stance_mask`)."""


def hysteresis(enter: np.ndarray, hold: np.ndarray) -> np.ndarray:
    """Per column of (T, F) bool masks: the runs of ``hold | enter`` that contain an ``enter`` frame."""
    enter = np.asarray(enter, dtype=bool)
    hold = np.asarray(hold, dtype=bool) | enter
    out = np.zeros_like(hold)
    for f in range(hold.shape[1]):
        for s0, s1 in _runs(hold[:, f]):
            if enter[s0:s1, f].any():
                out[s0:s1, f] = True
    return out


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of every run of True in a 1-D mask."""
    d = np.diff(np.concatenate([[0], mask.astype(np.int8), [0]]))
    return list(zip(np.flatnonzero(d == 1), np.flatnonzero(d == -1), strict=True))


FLOOR_WINDOW = 1.0
"""Half-width [s] of the running floor level of a foot point (:func:`floor_level`)."""


def floor_level(z: np.ndarray, slow: np.ndarray, fps: float, *, window: float = FLOOR_WINDOW) -> np.ndarray:
    """Floor level under each point per frame (T, F) [m]: the lowest height of the point over its slow
    frames within +-``window`` seconds, never above the frame's own height.

    Real capture is not flat: the joint of a planted foot sits a few cm higher or lower from step to
    step (foot roll, marker placement, a sloped or drifting floor calibration), and one deep pose (a
    kneel pressing the toes down) would otherwise set a clip-wide minimum that leaves every other
    stance above the threshold. A running floor follows such drift; the synthetic set's exact floor
    is unchanged. Args: ``z`` (T, F) heights [m], ``slow`` (T, F) bool, ``fps`` [Hz].
    """
    big = np.where(slow, z, np.inf)
    r = max(int(round(window * fps)), 1)
    low = running_min(np.pad(big, ((r, r), (0, 0)), mode="edge"), 2 * r + 1)
    low = np.where(np.isfinite(low), low, z.min(axis=0, keepdims=True))
    return np.minimum(low, z)


def running_min(x: np.ndarray, width: int) -> np.ndarray:
    """Minimum of every window of ``width`` consecutive rows of ``x`` (N, F): row i of the result
    (N - width + 1, F) is ``x[i : i + width].min(axis=0)``. Van Herk / Gil-Werman: prefix and suffix
    minima within blocks of ``width`` rows, two passes whatever the width (the sliding-window view's
    ``min`` costs ``width`` comparisons per row)."""
    n, f = x.shape
    out = n - width + 1
    if out < 1:
        raise ValueError(f"running_min: {n} rows, fewer than the window of {width}")
    blocks = -(-n // width)
    pad = np.concatenate([x, np.full((blocks * width - n, f), np.inf)]).reshape(blocks, width, f)
    pre = np.minimum.accumulate(pad, axis=1).reshape(-1, f)
    suf = np.minimum.accumulate(pad[:, ::-1], axis=1)[:, ::-1].reshape(-1, f)
    return np.minimum(suf[:out], pre[width - 1 : width - 1 + out])


def foot_skate(foot_pos: np.ndarray, fps: float, stance: np.ndarray) -> float:
    """Mean horizontal sliding speed [m/s] of foot points while they should be still (0.0 if never).

    The speed of a point between two consecutive frames that are both in ``stance``:
    |x_xy[t+1] - x_xy[t]| * fps, averaged over all such frame pairs. Only displacements inside a
    contact run count: a central difference at a run's first or last frame would reach into the
    swing frame beside it and count the foot's approach or lift-off as sliding (on the synthetic
    walks that edge term was 14-18 cm/s on the robot against 0.6 cm/s inside the runs).

    Args:
        foot_pos: (T >= 2, F, 3) world positions [m], z up.
        fps: frame rate [Hz].
        stance: (T, F) bool, the frames on which each point should be still (e.g. the source's
            stance, :func:`source_stance`, repeated for every point of a foot).
    """
    foot_pos = np.asarray(foot_pos, dtype=np.float64)
    if foot_pos.ndim != 3 or foot_pos.shape[-1] != 3 or foot_pos.shape[0] < 2:
        raise ValueError(f"foot_skate: expected foot_pos (T >= 2, F, 3), got {foot_pos.shape}")
    stance = np.asarray(stance, dtype=bool)
    if stance.shape != foot_pos.shape[:2]:
        raise ValueError(f"foot_skate: stance shape {stance.shape}, expected {foot_pos.shape[:2]}")
    both = stance[1:] & stance[:-1]
    if not both.any():
        return 0.0
    step = np.linalg.norm(np.diff(foot_pos[..., :2], axis=0), axis=-1) * fps  # (T - 1, F)
    return float(step[both].mean())


JERK_RATE = 30.0
"""Rate [Hz] at which the joint jerk is also reported (``joint_jerk_30hz``): the rate of the public
H1 retarget it is compared with (issue 21)."""
NEAR_FLOOR = 0.03
"""Near-floor foot frame: a robot foot point less than this [m] above its grounded height (the sole
capsule radius) on two consecutive frames (:func:`near_floor_skate`)."""
FAST_SKATE = (0.5, 1.0)
"""Speeds [m/s] whose share of the near-floor foot frames is reported (``skate_share_0p5``, ``_1p0``)."""


def joint_jerk(q: np.ndarray, fps: float, *, rate: float | None = None) -> float:
    """Mean absolute joint jerk [rad/s^3]: third finite differences of ``q`` (T, J) [rad] at ``fps``
    [Hz], |q[t+3] - 3 q[t+2] + 3 q[t+1] - q[t]| * fps^3, averaged over frames and joints.

    With ``rate`` [Hz], ``q`` is first resampled to that rate by linear interpolation in time (the
    clip's first frame kept), so that clips at different output rates compare at one rate. 0.0 for
    fewer than 4 frames (at that rate)."""
    q = np.asarray(q, dtype=np.float64)
    if q.ndim != 2:
        raise ValueError(f"joint_jerk: expected q (T, J), got {q.shape}")
    if rate is not None and rate != fps:
        t_end = (q.shape[0] - 1) / fps
        x = np.arange(int(np.floor(t_end * rate + 1e-9)) + 1) * (fps / rate)  # sample positions, in frames
        i = np.minimum(np.floor(x).astype(np.int64), q.shape[0] - 1)
        w = (x - i)[:, None]
        q = q[i] * (1.0 - w) + q[np.minimum(i + 1, q.shape[0] - 1)] * w  # linear interpolation in time
        fps = rate
    if q.shape[0] < 4:
        return 0.0
    return float(np.abs(np.diff(q, n=3, axis=0)).mean() * fps**3)


def point_jerk(points: np.ndarray, fps: float, *, rate: float | None = None) -> float:
    """Mean absolute jerk [m/s^3] of points (T, K, 3) [m] per coordinate (:func:`joint_jerk` of the
    flattened coordinates): of the robot's key points, and of the scaled human joints beside it (the
    jerk the source motion itself has, which a faithful retarget cannot remove)."""
    points = np.asarray(points, dtype=np.float64)
    return joint_jerk(points.reshape(points.shape[0], -1), fps, rate=rate)


def near_floor_skate(
    foot_pos: np.ndarray,
    fps: float,
    *,
    ground: float = robot.FOOT_CAPSULE_RADIUS,
    height: float = NEAR_FLOOR,
    fast: Sequence[float] = FAST_SKATE,
) -> dict[str, float]:
    """Foot skate measured on the robot's own near-floor frames (no source stance involved).

    A pair of consecutive frames counts for a foot point when the point is less than ``height``
    above ``ground`` on both; its speed is |x_xy[t+1] - x_xy[t]| * fps. This is the measure of the
    public comparison in issue 21 (a near-floor foot that moves fast slides, whatever the source did):
    unlike :func:`foot_skate` it also sees frames that the source calls swing.

    Args:
        foot_pos: (T >= 2, F, 3) world positions [m] of the foot points.
        fps: frame rate [Hz].

    Returns: ``skate_floor_mean``, ``skate_floor_median`` [m/s], and ``skate_share_<v>`` (``0p5``,
    ``1p0``) the fraction of the counted frame pairs faster than each speed in ``fast``; all 0.0
    when no pair counts.
    """
    foot_pos = np.asarray(foot_pos, dtype=np.float64)
    if foot_pos.ndim != 3 or foot_pos.shape[-1] != 3 or foot_pos.shape[0] < 2:
        raise ValueError(f"near_floor_skate: expected foot_pos (T >= 2, F, 3), got {foot_pos.shape}")
    low = foot_pos[..., 2] - ground < height
    both = low[1:] & low[:-1]
    speed = np.linalg.norm(np.diff(foot_pos[..., :2], axis=0), axis=-1)[both] * fps
    out = {
        "skate_floor_mean": float(speed.mean()) if speed.size else 0.0,
        "skate_floor_median": float(np.median(speed)) if speed.size else 0.0,
    }
    for v in fast:
        out[f"skate_share_{v:.1f}".replace(".", "p")] = float((speed > v).mean()) if speed.size else 0.0
    return out


def foot_contacts(
    stance: np.ndarray,
    foot_targets: np.ndarray,
    *,
    ground: float = robot.FOOT_CAPSULE_RADIUS,
    height: float = STANCE_HEIGHT,
) -> np.ndarray:
    """Frames on which each robot foot point should be still: its foot is in stance in the source
    and its target is less than ``height`` [m] above ``ground``.

    Args:
        stance: (T, F) bool, the source stance of each point's foot (e.g. :func:`source_stance`
            repeated for the points of a foot).
        foot_targets: (T, F, 3) the points' targets [m] (the source motion re-posed on the robot).
        ground: target height of a point on the floor [m]: the H1's foot sites and balls lie on the
            sole capsules' axis, which the targets put at the capsule radius when grounded.

    Returns: (T, F) bool.
    """
    return np.asarray(stance, dtype=bool) & (foot_targets[..., 2] - ground < height)


def source_feet(motion: HumanMotion) -> np.ndarray:
    """World positions [m] of the source's :data:`SOURCE_FOOT_JOINTS` (left, right). Shape: (T, 2, 3)."""
    return motion.joint_pos[:, [JOINT_INDEX[j] for j in SOURCE_FOOT_JOINTS]]


def source_stance(
    motion: HumanMotion,
    *,
    height: float = STANCE_HEIGHT,
    speed: float = STANCE_SPEED,
    hold_height: float | None = None,
    hold_speed: float | None = None,
) -> np.ndarray:
    """Stance frames of the source's left / right foot (:func:`stance_mask` of its balls, with its
    hysteresis). Shape: (T, 2), bool."""
    return stance_mask(
        source_feet(motion), motion.fps, height=height, speed=speed, hold_height=hold_height, hold_speed=hold_speed
    )


def source_foot_skate(
    motion: HumanMotion,
    stance: np.ndarray | None = None,
    *,
    height: float = STANCE_HEIGHT,
    speed: float = STANCE_SPEED,
) -> float:
    """Foot skate [m/s] of a human motion: :func:`foot_skate` of its balls of the feet over ``stance``
    (T, 2) (default: :func:`source_stance` with ``height``, ``speed``) at the motion's own fps."""
    stance = source_stance(motion, height=height, speed=speed) if stance is None else stance
    return foot_skate(source_feet(motion), motion.fps, stance)


# --------------------------------------------------------------------------------------------
# Geometry: lowest point of the robot's geoms (ground penetration)


class RobotGeoms:
    """The H1's collision geoms (from the compiled MJCF) for a vectorised lowest-point computation.

    Args:
        model: an :class:`~warploco.kernels.fk.FkModel` of the H1 (its body order indexes ``xpos``).
    """

    def __init__(self, model):
        import mujoco

        m = robot.compile_model()
        ids = [g for g in range(m.ngeom) if m.geom_type[g] != mujoco.mjtGeom.mjGEOM_PLANE]
        names = [mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, int(m.geom_bodyid[g])) for g in ids]
        self.body = np.array([model.body_index(n) for n in names])
        self.pos, self.quat = m.geom_pos[ids].copy(), m.geom_quat[ids].copy()
        self.type, self.size = m.geom_type[ids].copy(), m.geom_size[ids].copy()

    def lowest(self, xpos: np.ndarray, xquat: np.ndarray) -> np.ndarray:
        """Lowest world z [m] over all geoms per frame. xpos (T, nbody, 3), xquat (T, nbody, 4) -> (T,)."""
        bq = xquat[:, self.body]
        cz = (xpos[:, self.body] + rot.quat_rotate(bq, self.pos))[..., 2]
        rz = rot.quat_to_matrix(rot.quat_mul(bq, self.quat))[..., 2, :]  # world z of each local axis
        return robot.geom_lowest_z(self.type, self.size, cz, rz).min(axis=1)


# --------------------------------------------------------------------------------------------
# Per-clip metrics, summary, table


def clip_metrics(
    *,
    q: np.ndarray,
    points: np.ndarray,
    targets: np.ndarray,
    human_targets: np.ndarray,
    stance: np.ndarray,
    source_feet_pos: np.ndarray,
    lowest: np.ndarray,
    fps: float,
    joint_range: np.ndarray,
    point_names: Sequence[str],
    root_pos: np.ndarray | None = None,
    root_quat: np.ndarray | None = None,
    source_root_pos: np.ndarray | None = None,
    source_root_quat: np.ndarray | None = None,
) -> dict[str, float]:
    """Quality of one retargeted clip (the metrics of the module docstring).

    Args:
        q: (T, 19) joint angles [rad].
        points: (T, K, 3) robot key points [m], world.
        targets: (T, K, 3) their IK targets (re-posed human) [m]; also the contact heights of the feet.
        human_targets: (T, K, 3) the scaled human joint of each key point [m]; NaN for key points
            without a human joint (left out of ``kp_err_human_*``).
        stance: (T, 2) bool, stance frames of the source's left / right foot.
        source_feet_pos: (T, 2, 3) the source's balls of the feet [m] (:func:`source_feet`).
        lowest: (T,) lowest robot geom point [m].
        fps: frame rate [Hz].
        joint_range: (19, 2) joint limits [rad].
        point_names: (K,) key point names (must include :data:`ROBOT_FOOT_POINTS`).
        root_pos, root_quat: (T, 3) [m], (T, 4) (w, x, y, z): the robot's root (pelvis) path.
        source_root_pos, source_root_quat: the scaled source pelvis path [m] (same grounding shift)
            and the source pelvis orientation in the robot's convention (x forward, z up).
            The four together (or none) add ``root_path_err`` [m] and ``heading_err`` [deg].

    Returns: ``kp_err_mean``, ``kp_err_max``, ``kp_err_human_mean``, ``kp_err_human_max`` [m],
    ``limit_violations`` [count], ``limit_violation_max`` [rad], ``foot_skate``,
    ``source_foot_skate`` [m/s], ``penetration`` [m], and (given the roots) ``root_path_err`` [m]
    (mean distance of the robot's root to the scaled source pelvis) and ``heading_err`` [deg]
    (mean absolute difference of the two headings, the yaw of the forward axis).
    """
    err = np.linalg.norm(points - targets, axis=-1)
    has_human = np.all(np.isfinite(human_targets), axis=(0, 2))
    if not has_human.any():
        raise ValueError("clip_metrics: no key point has a human target")
    err_h = np.linalg.norm(points[:, has_human] - human_targets[:, has_human], axis=-1)
    over = np.maximum(q - joint_range[:, 1], 0.0) + np.maximum(joint_range[:, 0] - q, 0.0)
    names = list(point_names)
    feet = [names.index(n) for foot in ROBOT_FOOT_POINTS for n in foot]
    per_point = np.repeat(stance, [len(foot) for foot in ROBOT_FOOT_POINTS], axis=1)  # each point: its foot's stance
    contact = foot_contacts(per_point, targets[:, feet])
    roots = (root_pos, root_quat, source_root_pos, source_root_quat)
    extra = {}
    if any(r is not None for r in roots):
        if any(r is None for r in roots):
            raise ValueError("clip_metrics: give all of root_pos, root_quat, source_root_pos, source_root_quat or none")
        dyaw = np.angle(np.exp(1j * (heading(root_quat) - heading(source_root_quat))))
        extra = {
            "root_path_err": float(np.linalg.norm(root_pos - source_root_pos, axis=-1).mean()),
            "heading_err": float(np.rad2deg(np.abs(dyaw)).mean()),
        }
    src = np.asarray(source_feet_pos, dtype=np.float64).copy()
    src[..., 2] -= floor_level(src[..., 2], horizontal_speed(src, fps) < STANCE_SPEED, fps)
    floor = near_floor_skate(points[:, feet], fps)
    with_human = points[:, has_human]
    jerks = {
        "point_jerk_30hz": point_jerk(with_human, fps, rate=JERK_RATE),
        "source_point_jerk_30hz": point_jerk(human_targets[:, has_human], fps, rate=JERK_RATE),
    }
    src_floor = near_floor_skate(src, fps, ground=0.0)
    return {
        **extra,
        "jerk": joint_jerk(q, fps),
        "jerk_30hz": joint_jerk(q, fps, rate=JERK_RATE),
        **jerks,
        **floor,
        **{f"source_{k}": v for k, v in src_floor.items()},
        "kp_err_mean": float(err.mean()),
        "kp_err_max": float(err.max()),
        "kp_err_human_mean": float(err_h.mean()),
        "kp_err_human_max": float(err_h.max()),
        "limit_violations": int((over > 0).sum()),
        "limit_violation_max": float(over.max()),
        "foot_skate": foot_skate(points[:, feet], fps, contact),
        "source_foot_skate": foot_skate(source_feet_pos, fps, stance),
        "penetration": float(max(0.0, -lowest.min())),
    }


_FLOOR_KEYS = ("skate_floor_mean", "skate_floor_median", "skate_share_0p5", "skate_share_1p0")
_OPTIONAL_AVG = ("jerk", "jerk_30hz", "point_jerk_30hz", "source_point_jerk_30hz", *_FLOOR_KEYS)
_OPTIONAL_AVG += tuple(f"source_{k}" for k in _FLOOR_KEYS)


def summarize(clips: Sequence[dict]) -> dict:
    """Over all clips: frame-weighted means of the mean errors and skates, maxima of the maxima,
    sums of the counts. ``clips``: :func:`clip_metrics` dicts with ``frames``."""
    w = np.array([c["frames"] for c in clips], dtype=np.float64)

    def avg(k):
        return float(np.average([c[k] for c in clips], weights=w))

    def top(k):
        return max(c[k] for c in clips)

    return {
        "clips": len(clips),
        "frames": int(w.sum()),
        "kp_err_mean": avg("kp_err_mean"),
        "kp_err_max": top("kp_err_max"),
        "kp_err_human_mean": avg("kp_err_human_mean"),
        "kp_err_human_max": top("kp_err_human_max"),
        "limit_violations": sum(c["limit_violations"] for c in clips),
        "limit_violation_max": top("limit_violation_max"),
        "foot_skate": avg("foot_skate"),
        "source_foot_skate": avg("source_foot_skate"),
        "penetration": top("penetration"),
        **{k: avg(k) for k in _OPTIONAL_AVG if all(k in c for c in clips)},
        **({"jerk_30hz_max": top("jerk_30hz")} if all("jerk_30hz" in c for c in clips) else {}),
        **{k: avg(k) for k in ("root_path_err", "heading_err") if all(k in c for c in clips)},
    }


_COLUMNS = (
    ("clip", "name", "{}"),
    ("frames", "frames", "{:d}"),
    ("scale", "scale", "{:.3f}"),
    ("kp err mean [m]", "kp_err_mean", "{:.4f}"),
    ("kp err max [m]", "kp_err_max", "{:.4f}"),
    ("human err mean [m]", "kp_err_human_mean", "{:.4f}"),
    ("human err max [m]", "kp_err_human_max", "{:.4f}"),
    ("limit viol [n]", "limit_violations", "{:d}"),
    ("limit max [rad]", "limit_violation_max", "{:.1e}"),
    ("skate [m/s]", "foot_skate", "{:.4f}"),
    ("src skate [m/s]", "source_foot_skate", "{:.4f}"),
    ("penetr. [m]", "penetration", "{:.4f}"),
    ("jerk [rad/s3]", "jerk", "{:.0f}"),
    ("jerk 30Hz", "jerk_30hz", "{:.0f}"),
    ("pt jerk 30Hz [m/s3]", "point_jerk_30hz", "{:.0f}"),
    ("src pt jerk", "source_point_jerk_30hz", "{:.0f}"),
    ("floor skate [m/s]", "skate_floor_mean", "{:.3f}"),
    ("> 0.5 m/s", "skate_share_0p5", "{:.1%}"),
    ("src floor skate", "source_skate_floor_mean", "{:.3f}"),
    ("root err [m]", "root_path_err", "{:.4f}"),
    ("heading err [deg]", "heading_err", "{:.2f}"),
)
"""Table columns: header, report key, format."""


def format_table(report: dict) -> str:
    """The per-clip quality table (plus an ``ALL`` row from ``report["summary"]``, skipped clips and
    throughput) as text. ``report``: ``retarget.RetargetResult.report``."""
    rows = [[c[0] for c in _COLUMNS]]
    for clip in report.get("clips", []):
        rows.append([fmt.format(clip[key]) if key in clip else "" for _, key, fmt in _COLUMNS])
    if "summary" in report and report["clips"]:
        s = {**report["summary"], "name": "ALL"}
        rows.append([fmt.format(s[key]) if key in s else "" for _, key, fmt in _COLUMNS])
    widths = [max(len(r[i]) for r in rows) for i in range(len(_COLUMNS))]
    lines = [
        "  ".join(c.rjust(w) if i else c.ljust(w) for i, (c, w) in enumerate(zip(r, widths, strict=True))) for r in rows
    ]
    lines.insert(1, "-" * len(lines[0]))
    for sk in report.get("skipped", []):
        lines.append(f"skipped {sk['source']}: {sk['error']}")
    t = report.get("timing")
    if t:
        lines.append(
            f"{t['frames']} frames on {report.get('device')}: {t['frames_per_s']:.0f} frames/s "
            f"(IK {t['ik_s']:.2f} s, total {t['total_s']:.2f} s, compile excluded)"
        )
    return "\n".join(lines)
