"""Procedural human clips in the AMASS SMPL-H format (``*_poses.npz``, 120 Hz), for tests and the demo.

Each clip is built in Cartesian space first and then solved for joint angles, so that the stance
feet are planted exactly (the root translation follows from the planted feet, not the reverse):

1. a root path (heading yaw(t), planar position at the commanded heading-frame velocity / yaw
   rate) and a gait clock: cadence 1.55 + 0.3 v steps/s, duty factor 0.66 - 0.04 v (v in m/s);
2. footholds: each stance of each foot fixes the **ball of the foot** (SMPL ``*_foot`` joint) at
   z = 0, where the pelvis path will be over the ankle 50 % (- 12 % per m/s) into the stance,
   half the step width to the side. The foot is flat, then in terminal stance the heel rises (the
   foot pitches about the planted ball, accelerating into toe-off); in swing the ball travels to
   the next foothold (smoothstep, zero speed at both ends; purely vertical at lift-off / landing
   for a few percent of the swing), lifted by a bump, while the pitch continues smoothly, returns
   flat by 60 % of the swing and tips the toes up slightly before landing;
3. the pelvis: yaw = heading + pelvic rotation, obliquity, anterior tilt, lateral sway toward the
   stance foot; its height is a smooth curve below (a) a standing height with the knees bent
   5 + 3 v degrees and (b) the highest pelvis from which every planted (or landing) ankle is
   reachable with the knee bent >= 3 degrees: the inverted-pendulum dip at double support;
4. legs by analytic two-bone IK (hip 3-DoF, knee hinge, ankle from the foot orientation, knee
   pointing along the foot), exact for the planted feet; spine counter-rotation, head
   stabilisation, counter-swinging arms (amplitude rising with speed); reaching clips solve the
   reaching arm by the same IK toward forward / side / up targets;
5. ``trans = pelvis - J0`` (AMASS semantics) with the neutral skeleton of `smpl`.

Frames: world z up, x forward at heading 0, metres, radians. The foot skate of a clip is measured by
:func:`warploco.imitation.quality.source_foot_skate` (the stance criterion is documented there).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from warploco import rotations as rot
from warploco.atomic import atomic_path
from warploco.imitation.smpl import (
    JOINT_INDEX as J,
)
from warploco.imitation.smpl import (
    NUM_JOINTS,
    SMPL_TO_ROBOT,
    Skeleton,
    fk_local_matrices,
)

log = logging.getLogger(__name__)

SYNTH_FPS = 120.0
"""Frame rate of the written clips [Hz] (AMASS's usual capture rate)."""

_KNEE_MIN = np.deg2rad(3.0)  # the pelvis height keeps every knee bent at least this much
_ENVELOPE_SWING_FROM = 0.7  # swing phase from which the landing leg's reach limits the pelvis height
_PELVIS_SMOOTH = 15  # frames (0.125 s): half-width of the pelvis-height lower-envelope smoothing
_PITCH_FLAT_AT = 0.6  # swing phase by which the foot is flat again
_ARM_DOWN = 1.3  # rad, shoulder adduction from the T-pose (arms about 15 deg off the body)
_REACH_ORDER = ("forward", "side", "up")
# Fractions of the swing after lift-off / before landing in which the ball moves only vertically,
# for walking and for stepping in place (turns, side steps).
_LEAD_WALK, _LEAD_IN_PLACE = (0.0, 0.05), (0.1, 0.15)
_LIFT_BASE = 0.06  # m, ball lift peak of a step at zero speed (+ 0.03 m per m/s)
_KNEE_STAND, _KNEE_STAND_V = 5.0, 3.0  # deg, + deg per m/s: knee flexion of the highest pelvis
_TOE_OFF_V, _TOE_OFF_MAX, _HEEL_OFF_V, _DUTY_V = 0.6, 1.2, 0.12, 0.04
_FOOTHOLD, _FOOTHOLD_V = 0.5, 0.12  # fraction of stance (- per m/s) when the pelvis is over the ankle


@dataclass(frozen=True)
class ClipSpec:
    """One procedural clip.

    Attributes:
        name: file stem without ``_poses``.
        duration: [s].
        speed: forward speed in the heading frame [m/s].
        lateral: leftward speed in the heading frame [m/s].
        yaw_rate: heading rate [rad/s], + = turning left.
        stepping: True for a stepping gait (walks, turns, side steps), False for standing.
        reach_hand: ``"left"`` / ``"right"`` for a standing reach clip, else None.
        step_width: lateral distance between the ankles [m].
        trunk_pitch: forward lean of the trunk over the pelvis [rad], spread evenly over the three
            spine joints (a stooped walk: 45 deg = ``pi / 4``).
    """

    name: str
    duration: float
    speed: float = 0.0
    lateral: float = 0.0
    yaw_rate: float = 0.0
    stepping: bool = True
    reach_hand: str | None = None
    step_width: float = 0.17
    trunk_pitch: float = 0.0


CLIP_SPECS: tuple[ClipSpec, ...] = (
    ClipSpec("walk_0p5", 6.0, speed=0.5),
    ClipSpec("walk_1p0", 6.0, speed=1.0),
    ClipSpec("walk_1p4", 6.0, speed=1.4),
    ClipSpec("turn_in_place_left", 5.0, yaw_rate=0.8),
    ClipSpec("turn_in_place_right", 5.0, yaw_rate=-0.8),
    ClipSpec("walk_turn_left", 6.0, speed=1.0, yaw_rate=0.5),
    ClipSpec("walk_turn_right", 6.0, speed=1.0, yaw_rate=-0.5),
    ClipSpec("sidestep_left", 5.0, lateral=0.25, step_width=0.26),
    ClipSpec("sidestep_right", 5.0, lateral=-0.25, step_width=0.26),
    ClipSpec("reach_left", 7.0, stepping=False, reach_hand="left", step_width=0.2),
    ClipSpec("reach_right", 7.0, stepping=False, reach_hand="right", step_width=0.2),
    ClipSpec("stand", 4.0, stepping=False, step_width=0.2),
)
"""The default clip set written by `generate_clips`."""


# ------------------------------------------------------------------------------------ small helpers


def _min_jerk(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x**3 * (10.0 - 15.0 * x + 6.0 * x**2)


def _smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3.0 - 2.0 * x)


_SWING_PROFILE = _smoothstep  # horizontal progress of the swinging ball (zero speed at both ends)


def _bump(x: np.ndarray, a: float, b: float) -> np.ndarray:
    """x^a (1-x)^b scaled to peak 1 on [0, 1], zero outside."""
    x = np.clip(x, 0.0, 1.0)
    xm = a / (a + b)
    return x**a * (1.0 - x) ** b / (xm**a * (1.0 - xm) ** b)


def _smooth_below(c: np.ndarray, half: int) -> np.ndarray:
    """A smooth curve <= ``c`` (T,): a running minimum over +-half frames, then a Hann-weighted
    running mean over the same window (each mean only averages minima that include the frame
    itself, so the result never exceeds ``c``). The ends use edge padding."""
    win = np.lib.stride_tricks.sliding_window_view
    m = win(np.pad(c, half, mode="edge"), 2 * half + 1).min(axis=-1)
    k = np.hanning(2 * half + 3)[1:-1]
    return win(np.pad(m, half, mode="edge"), 2 * half + 1) @ (k / k.sum())


def _planar(yaw: np.ndarray, xy: np.ndarray) -> np.ndarray:
    """Rotate heading-frame (fwd, left) vectors (..., 2) by yaw (...) into the world plane."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.stack([c * xy[..., 0] - s * xy[..., 1], s * xy[..., 0] + c * xy[..., 1]], axis=-1)


def _hinge_geometry(u1: np.ndarray, u2: np.ndarray, h: np.ndarray) -> tuple[float, float, float]:
    """|u1 + R_h(k) u2|^2 = a + b cos k + c sin k."""
    par = np.dot(u2, h) * h
    return float(u1 @ u1 + u2 @ u2 + 2 * u1 @ par), float(2 * u1 @ (u2 - par)), float(2 * u1 @ np.cross(h, u2))


def _reach(u1: np.ndarray, u2: np.ndarray, h: np.ndarray, angle: float) -> float:
    a, b, c = _hinge_geometry(u1, u2, h)
    return float(np.sqrt(a + b * np.cos(angle) + c * np.sin(angle)))


def two_bone_ik(
    r_parent: np.ndarray,
    root: np.ndarray,
    target: np.ndarray,
    pole: np.ndarray,
    u1: np.ndarray,
    u2: np.ndarray,
    hinge: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Analytic IK of a joint chain root -> middle (hinge) -> end, batched over frames.

    Args:
        r_parent: (T, 3, 3) world rotation of the root joint's parent.
        root: (T, 3) world position of the root joint [m].
        target: (T, 3) world target of the end point [m].
        pole: (T, 3) world direction the middle joint should bend toward (need not be unit).
        u1: (3,) rest vector root -> middle, in the root joint's frame (the middle joint's offset).
        u2: (3,) rest vector middle -> end, in the middle joint's frame.
        hinge: (3,) unit axis of the middle joint in its parent's frame; + angle = flexion.

    Returns: root local rotation (T, 3, 3), hinge angle (T,) [rad], end-point error (T,) [m]
    (0 unless the target is out of reach).
    """
    d = target - root
    dist = np.linalg.norm(d, axis=-1)
    a, b, c = _hinge_geometry(u1, u2, hinge)
    amp, phi = np.hypot(b, c), np.arctan2(c, b)
    cos_arg = np.clip((dist**2 - a) / amp, -1.0, 1.0)
    angle = phi + np.arccos(cos_arg)
    v_local = u1 + rot.rotation_about(hinge, angle) @ u2  # (T, 3)
    a_l = v_local / np.linalg.norm(v_local, axis=-1, keepdims=True)
    b_l = hinge - np.sum(a_l * hinge, -1, keepdims=True) * a_l
    b_l /= np.linalg.norm(b_l, axis=-1, keepdims=True)
    a_w = d / dist[:, None]
    b_w = np.cross(pole, a_w)
    b_w /= np.linalg.norm(b_w, axis=-1, keepdims=True)
    frame_l = np.stack([a_l, b_l, np.cross(a_l, b_l)], axis=-1)
    frame_w = np.stack([a_w, b_w, np.cross(a_w, b_w)], axis=-1)
    r_world = frame_w @ np.swapaxes(frame_l, -1, -2)
    err = np.abs(np.linalg.norm(v_local, axis=-1) - dist)
    return np.swapaxes(r_parent, -1, -2) @ r_world, angle, err


# ------------------------------------------------------------------------------------------ gait


@dataclass(frozen=True)
class _Gait:
    step_freq: float  # steps/s
    duty: float  # stance fraction of a stride
    lift: float  # ball lift peak [m]
    lead: tuple[float, float]  # swing fractions with vertical-only ball motion after lift-off / before landing
    toe_off_pitch: float  # foot pitch at toe-off [rad]
    heel_off: float  # fraction of stance when the heel starts rising
    pelvis_rot: float  # amplitudes [rad] / [m]
    obliquity: float
    tilt: float
    sway: float
    arm_swing: float
    knee_stand: float  # knee flexion setting the standing pelvis height [rad]
    foothold: float  # fraction of stance at which the pelvis passes over the planted ankle


def _gait_for(spec: ClipSpec, rng: np.random.Generator) -> _Gait:
    v = float(np.hypot(spec.speed, spec.lateral))
    fwd = abs(spec.speed)
    jitter = rng.uniform(0.93, 1.07, size=6)
    return _Gait(
        step_freq=(1.55 + 0.3 * v + (0.15 if spec.speed == 0.0 else 0.0)) * jitter[0] ** 0.3,
        duty=0.66 - _DUTY_V * v,
        lift=(_LIFT_BASE + 0.03 * v) * jitter[1],
        lead=_LEAD_WALK if fwd >= 0.3 else _LEAD_IN_PLACE,
        toe_off_pitch=min(0.3 + _TOE_OFF_V * fwd, _TOE_OFF_MAX),
        heel_off=0.75 - _HEEL_OFF_V * fwd,
        pelvis_rot=(0.02 + 0.04 * fwd) * jitter[2],
        obliquity=0.05 * jitter[3],
        tilt=0.015,
        sway=(0.03 - 0.01 * v) * jitter[4],
        arm_swing=(0.08 + 0.22 * fwd) * jitter[5],
        knee_stand=np.deg2rad(_KNEE_STAND + _KNEE_STAND_V * fwd),
        foothold=_FOOTHOLD - _FOOTHOLD_V * fwd,
    )


def _root_path(t: np.ndarray, spec: ClipSpec, yaw0: float) -> tuple[np.ndarray, np.ndarray]:
    """Heading yaw (T,) and planar position (T, 2) of the commanded root motion, from (0, 0)."""
    w = spec.yaw_rate
    yaw = yaw0 + w * t
    v = np.array([spec.speed, spec.lateral])
    if abs(w) < 1e-12:
        return yaw, _planar(np.full_like(t, yaw0), t[..., None] * v)
    s = (np.sin(yaw) - np.sin(yaw0)) / w
    c = (np.cos(yaw) - np.cos(yaw0)) / w
    return yaw, np.stack([s * v[0] + c * v[1], -c * v[0] + s * v[1]], axis=-1)


def _foot_world_rot(yaw: np.ndarray, pitch: np.ndarray) -> np.ndarray:
    """World orientation (T, 3, 3) of a foot (ankle frame): yaw, then pitch (+ = toes down)."""
    return rot.rot_z(yaw) @ rot.rot_y(pitch) @ SMPL_TO_ROBOT


def _foot_tracks(t, spec, gait, skel, yaw0, phase0):
    """Ankle targets, foot orientations and stance masks of both feet (left, right).

    Returns: ankle (2, T, 3), foot rotation (2, T, 3, 3), pole (2, T, 3), stance (2, T) bool,
    swing phase (2, T) in [0, 1] (0 in stance).
    """
    stride = 2.0 / gait.step_freq
    t_stance = gait.duty * stride
    t_swing = stride - t_stance
    out = []
    for side, sign, foot in ((0, 1.0, J["left_foot"]), (1, -1.0, J["right_foot"])):
        ball_off = SMPL_TO_ROBOT @ skel.offsets[foot]  # ankle -> ball, flat foot at yaw 0
        offset = phase0 + 0.5 * side
        k = np.floor(t / stride - offset)
        t_on = (k + offset) * stride  # this stride's landing
        ks = np.stack([k, k + 1])
        t_mid = (ks + offset) * stride + gait.foothold * t_stance
        yaw_m, xy_m = _root_path(t_mid, spec, yaw0)
        ankle_xy = xy_m + _planar(
            yaw_m, np.stack([np.full_like(yaw_m, -0.01), np.full_like(yaw_m, sign * spec.step_width / 2)], -1)
        )
        ball_xy = ankle_xy + _planar(yaw_m, np.broadcast_to(ball_off[:2], yaw_m.shape + (2,)))
        if not spec.stepping:  # both feet planted for the whole clip
            ball_xy[:] = ball_xy[0, :1]
            yaw_m[:] = yaw_m[0, :1]
        dt = t - t_on
        stance = (dt < t_stance) | (not spec.stepping)
        tau = np.where(stance, 0.0, (dt - t_stance) / t_swing)
        prog = _SWING_PROFILE((tau - gait.lead[0]) / (1.0 - gait.lead[0] - gait.lead[1]))
        s_heel = np.clip((dt / t_stance - gait.heel_off) / (1.0 - gait.heel_off), 0.0, 1.0)
        # Heel rise accelerates into toe-off (pitch ~ s^2); in swing a cubic Hermite continues it with
        # the same rate and brings the foot flat by 60 % of the swing, then a small toes-up.
        pitch_stance = gait.toe_off_pitch * s_heel**2
        rate = 2.0 * gait.toe_off_pitch / ((1.0 - gait.heel_off) * t_stance)  # rad/s at toe-off
        r = np.clip(tau / _PITCH_FLAT_AT, 0.0, 1.0)
        slope = rate * _PITCH_FLAT_AT * t_swing
        hermite = gait.toe_off_pitch * (2 * r**3 - 3 * r**2 + 1) + slope * (r**3 - 2 * r**2 + r)
        pitch_swing = hermite - 0.1 * _bump(tau, 4.0, 2.0)
        pitch = np.where(stance, pitch_stance, pitch_swing) if spec.stepping else np.zeros_like(t)
        ball = np.zeros((t.size, 3))
        ball[:, :2] = ball_xy[0] + (ball_xy[1] - ball_xy[0]) * prog[:, None]
        ball[:, 2] = np.where(stance, 0.0, gait.lift * _bump(tau, 2.0, 3.0)) if spec.stepping else 0.0
        yaw = yaw_m[0] + np.angle(np.exp(1j * (yaw_m[1] - yaw_m[0]))) * prog
        r_foot = _foot_world_rot(yaw, pitch)
        ankle = ball - r_foot @ skel.offsets[foot]
        pole = np.stack([np.cos(yaw), np.sin(yaw), np.zeros_like(yaw)], -1)
        out.append((ankle, r_foot, pole, stance, tau))
    return tuple(np.stack(x) for x in zip(*out, strict=True))


def _pelvis_height(pelvis_xy, r_pelvis, ankles, planted, skel, gait):
    """Pelvis z (T,): a smooth curve below the standing height and the reach limits of the legs
    whose ankle must be reached exactly (``planted`` (2, T): in stance or about to land)."""
    limits, stands = [], []
    for side, (hip, knee, ankle) in enumerate(
        (("left_hip", "left_knee", "left_ankle"), ("right_hip", "right_knee", "right_ankle"))
    ):
        u1, u2, hx = skel.offsets[J[knee]], skel.offsets[J[ankle]], np.array([1.0, 0.0, 0.0])
        hip_off = r_pelvis @ skel.offsets[J[hip]]  # (T, 3)
        d_max = _reach(u1, u2, hx, _KNEE_MIN)
        dh2 = np.sum((pelvis_xy + hip_off[:, :2] - ankles[side, :, :2]) ** 2, axis=-1)
        if np.any(planted[side] & (dh2 >= d_max**2)):
            raise ValueError("synthetic gait: a foothold is out of the leg's reach (step too long)")
        lim = ankles[side, :, 2] - hip_off[:, 2] + np.sqrt(np.maximum(d_max**2 - dh2, 0.0))
        limits.append(np.where(planted[side], lim, np.inf))
        stands.append(ankles[side, :, 2].min() - hip_off[:, 2] + _reach(u1, u2, hx, gait.knee_stand))
    return _smooth_below(np.minimum(np.minimum(*stands), np.minimum(*limits)), _PELVIS_SMOOTH)


# ------------------------------------------------------------------------------------- synthesis


def synthesize(spec: ClipSpec, *, seed: int = 0, skeleton: Skeleton | None = None) -> tuple[np.ndarray, np.ndarray]:
    """AMASS SMPL-H ``poses`` (T, 156) [rad, axis-angle] and ``trans`` (T, 3) [m] of one clip at 120 Hz."""
    skel = skeleton or Skeleton.neutral()
    rng = np.random.default_rng([seed, sum(map(ord, spec.name))])
    gait = _gait_for(spec, rng)
    n = int(round(spec.duration * SYNTH_FPS)) + 1
    pad = 2 * _PELVIS_SMOOTH  # the gait is planned beyond the clip so the smoothing sees both ends
    t = np.arange(-pad, n + pad) / SYNTH_FPS
    yaw0, phase0 = rng.uniform(-np.pi, np.pi), rng.uniform(0.0, 1.0)
    stride = 2.0 / gait.step_freq
    ankle, r_foot, pole, stance, tau = _foot_tracks(t, spec, gait, skel, yaw0, phase0)
    planted = stance | (tau > _ENVELOPE_SWING_FROM)  # ankles that must be reached exactly

    # Pelvis: heading + gait oscillations (left heel strike at phase 0), sway toward the stance foot.
    heading, path = _root_path(t, spec, yaw0)
    g = 2.0 * np.pi * (t / stride - phase0) if spec.stepping else 2.0 * np.pi * 0.25 * t
    k = 1.0 if spec.stepping else 0.3
    p_yaw = heading - k * gait.pelvis_rot * np.cos(g)
    p_roll = k * gait.obliquity * np.sin(g)
    p_tilt = 0.03 + k * gait.tilt * np.cos(2 * g)
    r_pelvis = rot.rot_z(p_yaw) @ rot.rot_x(p_roll) @ rot.rot_y(p_tilt) @ SMPL_TO_ROBOT
    sway = (gait.sway if spec.stepping else 0.01) * np.sin(g - 0.3)
    pelvis = np.zeros((t.size, 3))
    pelvis[:, :2] = path + _planar(heading, np.stack([np.zeros(t.size), sway], -1))
    pelvis[:, 2] = _pelvis_height(pelvis[:, :2], r_pelvis, ankle, planted, skel, gait)
    crop = slice(pad, pad + n)
    t, ankle, r_foot, pole, heading, g = t[crop], ankle[:, crop], r_foot[:, crop], pole[:, crop], heading[crop], g[crop]
    planted = planted[:, crop]
    pelvis, r_pelvis, p_yaw, p_roll, p_tilt = pelvis[crop], r_pelvis[crop], p_yaw[crop], p_roll[crop], p_tilt[crop]

    local = np.broadcast_to(np.eye(3), (n, NUM_JOINTS, 3, 3)).copy()
    local[:, 0] = r_pelvis
    hx = np.array([1.0, 0.0, 0.0])  # knee hinge (SMPL x, the subject's left): + = flexion
    for side, names in enumerate((("left_hip", "left_knee", "left_ankle"), ("right_hip", "right_knee", "right_ankle"))):
        hip, knee, ank = (J[x] for x in names)
        hip_pos = pelvis + r_pelvis @ skel.offsets[hip]
        # An early-swing foot out of reach is pulled toward the hip (planted ankles are always reached).
        reach = hip_pos - ankle[side]
        dist = np.linalg.norm(reach, axis=-1)
        over = np.maximum(dist - _reach(skel.offsets[knee], skel.offsets[ank], hx, _KNEE_MIN), 0.0)
        ankle[side] += np.where(planted[side], 0.0, over / dist)[:, None] * reach
        r_hip, kang, err = two_bone_ik(
            r_pelvis, hip_pos, ankle[side], pole[side], skel.offsets[knee], skel.offsets[ank], hx
        )
        if err.max() > 1e-9:
            raise RuntimeError(f"synthetic {spec.name}: leg IK missed the ankle target by {err.max():.2e} m")
        local[:, hip], local[:, knee] = r_hip, rot.rot_x(kang)
        local[:, ank] = np.swapaxes(r_pelvis @ r_hip @ local[:, knee], -1, -2) @ r_foot[side]

    # Torso: counter-rotation and counter-roll spread over the spine, slight lean, head steady.
    turn_lead = 0.15 * spec.yaw_rate
    spine_yaw = -0.45 * (p_yaw - heading)
    lean = np.full(n, 0.01 + spec.trunk_pitch / 3)
    for name in ("spine1", "spine2", "spine3"):
        local[:, J[name]] = rot.rot_y(spine_yaw) @ rot.rot_z(-0.35 * p_roll) @ rot.rot_x(lean)
    resid = (p_yaw - heading) + 3 * spine_yaw
    local[:, J["neck"]] = rot.rot_y(-0.5 * resid + 0.5 * turn_lead) @ rot.rot_x(np.full(n, -0.03 - p_tilt / 2))
    local[:, J["head"]] = rot.rot_y(-0.5 * resid + 0.5 * turn_lead) @ rot.rot_z(0.05 * p_roll)

    # Arms: hang about 15 deg off the body, swing opposite to the same-side leg.
    for sign, side in ((1.0, "left"), (-1.0, "right")):
        swing = sign * gait.arm_swing * np.cos(g) if spec.stepping else 0.03 * np.sin(g + sign)
        local[:, J[f"{side}_shoulder"]] = rot.rot_x(swing) @ rot.rot_z(np.full(n, -sign * _ARM_DOWN))
        elbow = 0.3 + 0.25 * np.clip(-swing / max(gait.arm_swing, 1e-6), 0.0, 1.0)
        local[:, J[f"{side}_elbow"]] = rot.rotation_about(np.array([0.0, -sign, 0.0]), elbow)
    if spec.reach_hand is not None:
        _solve_reach(spec.reach_hand, local, pelvis, heading, t, skel)

    poses = np.zeros((n, 156))
    poses[:, :66] = rot.matrix_to_axis_angle(local).reshape(n, 66)
    return poses, pelvis - skel.offsets[0]


def _solve_reach(hand: str, local: np.ndarray, pelvis: np.ndarray, heading: np.ndarray, t: np.ndarray, skel) -> None:
    """Overwrite the ``hand`` arm of ``local`` (in place) with IK toward forward, side, up targets."""
    sign = 1.0 if hand == "left" else -1.0
    sh, el, wr = J[f"{hand}_shoulder"], J[f"{hand}_elbow"], J[f"{hand}_wrist"]
    pos, world = fk_local_matrices(skel, local, pelvis)
    rest = pos[:, wr] - pos[:, sh]  # hanging wrist relative to the shoulder, world
    c, s = np.cos(heading), np.sin(heading)
    targets = {"forward": (0.40, 0.05 * sign, 0.0), "side": (0.05, 0.40 * sign, -0.05), "up": (0.08, 0.05 * sign, 0.40)}
    weight, goal = np.zeros(t.size), np.zeros((t.size, 3))
    for i, key in enumerate(_REACH_ORDER):
        t0 = 0.5 + 2.1 * i  # 0.8 s out, 0.5 s hold, 0.8 s back
        w = _min_jerk((t - t0) / 0.8) - _min_jerk((t - t0 - 1.3) / 0.8)
        fx, fy, fz = targets[key]
        active = (t >= t0) & (t <= t0 + 2.1)
        goal[active] = np.stack([c * fx - s * fy, s * fx + c * fy, np.full(t.size, fz)], -1)[active]
        weight = np.where(active, w, weight)
    wrist_goal = pos[:, sh] + (1.0 - weight)[:, None] * rest + weight[:, None] * goal
    # The elbow bends toward back / out / down (heading frame (-1, 0.5 * sign, -1)).
    pole = np.stack([-c - 0.5 * sign * s, -s + 0.5 * sign * c, np.full(t.size, -1.0)], -1)
    hinge = np.array([0.0, -sign, 0.0])
    r_sh, ang, err = two_bone_ik(
        world[:, J[f"{hand}_collar"]], pos[:, sh], wrist_goal, pole, skel.offsets[el], skel.offsets[wr], hinge
    )
    if err.max() > 1e-6:
        raise RuntimeError(f"synthetic reach: arm IK missed the wrist target by {err.max():.2e} m")
    local[:, sh], local[:, el] = r_sh, rot.rotation_about(hinge, ang)


def write_clip(path: str | Path, poses: np.ndarray, trans: np.ndarray) -> Path:
    """Write an AMASS SMPL-H ``*_poses.npz`` atomically (temp file in the same folder + rename).

    Fields: ``poses`` (T, 156) float64, ``trans`` (T, 3) float64, ``betas`` (16,) zeros,
    ``gender`` ``np.array('neutral')``, ``mocap_framerate`` 120.0, ``dmpls`` (T, 8) zeros.
    """
    path = Path(path)
    with atomic_path(path) as tmp, open(tmp, "wb") as f:
        np.savez(
            f,
            poses=np.asarray(poses, dtype=np.float64),
            trans=np.asarray(trans, dtype=np.float64),
            betas=np.zeros(16),
            gender=np.array("neutral"),
            mocap_framerate=np.array(SYNTH_FPS),
            dmpls=np.zeros((len(poses), 8)),
        )
    return path


def generate_clips(out_dir: str | Path, *, seed: int = 0, specs: tuple[ClipSpec, ...] = CLIP_SPECS) -> list[Path]:
    """Write the procedural clip set as ``out_dir/Synthetic/<name>_poses.npz``.

    Args:
        out_dir: an AMASS-like root folder (created if needed).
        seed: varies cadence, amplitudes, start heading and gait phase; same seed, same bytes.
        specs: the clips (default `CLIP_SPECS`: 12 clips, 4-7 s).

    Returns: the written files, in ``specs`` order.
    """
    paths = []
    for spec in specs:
        poses, trans = synthesize(spec, seed=seed)
        paths.append(write_clip(Path(out_dir) / "Synthetic" / f"{spec.name}_poses.npz", poses, trans))
        log.debug("wrote %s (%d frames)", paths[-1], len(poses))
    return paths
