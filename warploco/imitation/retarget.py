"""Human motion (SMPL joints, :class:`~warploco.imitation.smpl.HumanMotion`) -> H1 motion library.

Pipeline, batched over every frame of every clip at once:

1. **Shape fit.** The H1's key points (:data:`H1_KEYPOINTS`: pelvis, hips, knees, ankles, foot sites,
   balls of the feet, shoulders, elbows, hand sites) are matched to SMPL joints. A global scale
   ``s`` is fitted by least squares between the human rest pose (``rest_pose_positions``, a T-pose)
   and the H1 in its T-pose (:data:`T_POSE`) over the leg bones (thigh, shank): they set the stride
   length and pelvis height, so stance feet stay consistent with the scaled root motion. The robot's
   own bone vectors (parent key point -> key point, rest pose) replace the human's: the target of a
   key point is its parent's target plus the robot rest bone rotated by the human joint that
   orients it (e.g. knee = hip + R_hip(t) (robot thigh)); the pelvis target is the human pelvis
   path scaled by ``s``. The targets are thus the human motion re-posed on the robot's proportions.
   The H1 has only a torso yaw joint: the human trunk's lean (the swing of spine3 over the pelvis)
   goes to the robot's pelvis orientation (:func:`trunk_pelvis_rotation`), so the shoulders hang
   where the human's are and the hips' pitch / roll keep the legs on the human's.
2. **Contacts and grounding.** Stance frames of each foot are the source's (the SMPL ball of the
   foot low and slow, with hysteresis per foot: a contact starts low and slow and lasts while the
   ball stays below a looser height and speed, :func:`warploco.imitation.quality.source_stance`);
   off stance the foot's targets are raised to the source ball's clearance above its floor
   (:func:`_lift_swing_feet`). Targets are shifted
   vertically so the stance balls (the H1's toe-capsule axis, its pivot in heel rise) lie on the
   ground (at the capsule radius); during each stance the ball target is locked at its mean
   ground position and weighted up. The lock's correction moves the whole body (the stance feet's
   mean) and the foot's own points (the rest), interpolated across swings, so no target jumps.
3. **IK.** :class:`warploco.kernels.ik.PointIK` (Warp Levenberg-Marquardt, analytic Jacobian, hard
   joint limits) solves every 4th frame (``first_pass_stride``) in parallel from a per-frame guess
   (root from the human pelvis pose, joints at the default pose, a weak pull toward it), the frames
   between are interpolated. The solution is smoothed in time (Gaussian, ``smooth_sigma`` frames)
   and a second IK pass over all frames starts from the smoothed trajectory, regularised toward it:
   every frame is warm-started from its neighbours without serialising the frames (which would
   forfeit the GPU's parallelism). The jerk term: ``polish_passes`` more rounds of smoothing
   (``polish_sigma``) and IK pulled toward the smooth path (``polish_reg``), so that joints the key
   points leave free (a straight arm's yaw) and the contact transitions follow a smooth path while
   the stance locks (weighted up) and the hard limits hold. Last, the jerk-penalised fit
   (``jerk_cutoff``): each clip's joint angles and root pose become the least-squares trajectory
   with a third-difference (jerk) penalty, a zero-phase low-pass (half amplitude at 8.5 Hz by
   default) that removes the targets' capture noise and the per-frame solutions' jitter; the joints
   are clipped into their limits after it.
4. **Post.** Frames whose lowest geom point is below the floor are lifted (smoothly); quality is
   measured (:func:`warploco.imitation.quality.clip_metrics`: key-point errors to the targets and to
   the scaled human joints, limits, foot skate on the source's stance frames, penetration) and the
   library is built with velocities by finite differences.

:func:`retarget_stream` (`warploco retarget`) runs this over thousands of files in batches of
``max_batch_frames`` with shards, a manifest (resume) and bad clips reported by name.
"""

from __future__ import annotations

import functools
import logging
import math
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from warploco import robot
from warploco import rotations as rot
from warploco.imitation import quality
from warploco.imitation.motion_lib import MotionLibrary
from warploco.imitation.smpl import JOINT_INDEX, SMPL_TO_ROBOT, HumanMotion, Skeleton, rest_pose_positions

log = logging.getLogger(__name__)


@dataclass(frozen=True, kw_only=True)
class KeyPoint:
    """A robot point with an IK target built from the human motion."""

    name: str
    body: str
    """Robot body carrying the point."""
    offset: tuple[float, float, float]
    """Point in the body frame [m]."""
    human: str | None
    """SMPL joint at the same place (scale fit, contacts), or None."""
    parent: str | None
    """Key point whose target this one hangs from (None: the root, which follows the human pelvis)."""
    frame: str
    """SMPL joint whose world rotation orients the robot's rest bone parent -> this point."""
    weight: float = 1.0
    """IK weight [1/m^2]."""


_SIDE_TABLE = (
    # name, body, offset [m], human joint, parent key point, orienting joint, weight; "~" = "left_" / "right_"
    ("~hip", "~hip_roll_link", (0.0, 0.0, 0.0), "~hip", "pelvis", "pelvis", 1.0),
    ("~knee", "~knee_link", (0.0, 0.0, 0.0), "~knee", "~hip", "~hip", 1.0),
    ("~ankle", "~ankle_link", (0.0, 0.0, 0.0), "~ankle", "~knee", "~knee", 1.0),
    ("~foot", "~ankle_link", (0.05, 0.0, -0.056), None, "~ankle", "~ankle", 1.0),  # the foot site
    ("~ball", "~ankle_link", (0.14, 0.0, -0.056), "~foot", "~ankle", "~ankle", 1.0),  # toe axis; SMPL "foot" = ball
    ("~shoulder", "~shoulder_roll_link", (0.0, 0.0, 0.0), "~shoulder", "pelvis", "spine3", 1.0),
    ("~elbow", "~elbow_link", (0.0, 0.0, 0.0), "~elbow", "~shoulder", "~shoulder", 1.0),
    ("~hand", "~elbow_link", (0.28, 0.0, -0.015), "~wrist", "~elbow", "~elbow", 2.0),  # the hand site
)


def _side(s: str) -> tuple[KeyPoint, ...]:
    def sub(x):
        return None if x is None else x.replace("~", f"{s}_")

    return tuple(
        KeyPoint(name=sub(n), body=sub(b), offset=o, human=sub(h), parent=sub(p), frame=sub(f), weight=w)
        for n, b, o, h, p, f, w in _SIDE_TABLE
    )


H1_KEYPOINTS: tuple[KeyPoint, ...] = (
    KeyPoint(name="pelvis", body="pelvis", offset=(0, 0, 0), human="pelvis", parent=None, frame="pelvis"),
    *_side("left"),
    *_side("right"),
)
"""SMPL -> H1 correspondences (fact sheet; hands = the hand sites, feet = foot sites and balls)."""

T_POSE: dict[str, float] = {"left_shoulder_roll": math.pi / 2, "right_shoulder_roll": -math.pi / 2}
T_POSE.update({"left_elbow": math.pi / 2, "right_elbow": math.pi / 2})
"""Joint angles [rad] (others 0) putting the H1 in the SMPL rest pose: arms straight out sideways."""


@dataclass(frozen=True, kw_only=True)
class RetargetConfig:
    """Retargeting settings (defaults: the H1)."""

    keypoints: tuple[KeyPoint, ...] = H1_KEYPOINTS
    scale_bones: tuple[str, ...] = ("left_knee", "right_knee", "left_ankle", "right_ankle")
    """Key points whose rest bone (parent -> point) fits the global scale (thigh and shank)."""
    iterations: int = 20
    """LM iterations of the first IK pass."""
    first_pass_stride: int = 4
    """The first pass solves every ``first_pass_stride``-th frame (and each clip's last) from the
    default pose and interpolates the frames between; the second pass then solves every frame from
    that (smoothed) guess. 1: every frame."""
    refine_iterations: int = 2
    """LM iterations of the second pass (warm-started from the smoothed first pass). With the first
    pass on every 4th frame and the jerk-penalised fit, (2, 2) refine / polish iterations give the
    per-clip report of (8, 4) on the 4 real + 14 synthetic clips to 0.032 cm (key points), 9.4 rad/s^3
    (joint jerk at 30 Hz) and 0.012 m/s (near-floor skate), against 0.026 cm, 9.0 and 0.009 for (3, 2)
    (issue 21; most frames converge in a few steps from the smoothed guess)."""
    ik_rtol: float = 1.0e-4
    """A frame's LM iterations stop once a step lowers its cost by less than this (relative;
    :meth:`warploco.kernels.ik.PointIK.solve`): 1e-4 gives the report of 1e-5 to < 0.001 cm and
    0.1 rad/s^3 on the 18-clip set with ~12 % less IK time (the float32 cost barely moves below it)."""
    reg_default: float = 1.0e-4
    """First pass: pull toward the default pose [1/rad^2] (resolves redundancy, e.g. a straight arm's yaw)."""
    reg_smooth: float = 1.0e-2
    """Second pass: pull toward the smoothed first pass [1/rad^2]."""
    smooth_sigma: float = 1.0
    """Gaussian smoothing of joint angles and root pose [frames] (0: none)."""
    stance_height: float = quality.STANCE_HEIGHT
    """Contact: SMPL ball of the foot less than this above its lowest point in the clip [m] ..."""
    stance_speed: float = quality.STANCE_SPEED
    """... and slower than this horizontally [m/s]."""
    stance_hold_height: float = quality.STANCE_HOLD_HEIGHT
    """Contact hysteresis: a started stance lasts while the ball stays below this height [m] ..."""
    stance_hold_speed: float = quality.STANCE_HOLD_SPEED
    """... and slower than this [m/s] (:func:`warploco.imitation.quality.stance_mask`)."""
    trunk_to_pelvis: float = 1.0
    """Share of the human trunk's lean over its pelvis (the swing of spine3 relative to the pelvis:
    pitch and roll, not the twist) that the H1's pelvis takes (:func:`trunk_pelvis_rotation`): the H1
    has only a torso yaw joint, so a stooped trunk must come from the pelvis orientation, with the
    hips' pitch keeping the legs where the human's are. 0: the pelvis follows the human pelvis."""
    swing_clearance: bool = True
    """Raise swinging feet to the source ball's height above its floor (:func:`_lift_swing_feet`)."""
    polish_passes: int = 1
    """Smoothing passes after the second IK pass: smooth (``polish_sigma``), then ``polish_iterations``
    LM iterations pulled toward the smoothed trajectory with ``polish_reg`` (the jerk term: a
    redundant joint, e.g. a straight arm's shoulder yaw, keeps its smoothed path)."""
    polish_sigma: float = 2.5
    """Gaussian smoothing of the polish passes [frames at the output rate]."""
    polish_reg: float = 0.2
    """Pull toward the smoothed trajectory in the polish passes [1/rad^2]."""
    polish_iterations: int = 2
    """LM iterations per polish pass."""
    jerk_cutoff: float = 8.5
    """The jerk term's cutoff [Hz] (0: off): after the polish passes, the joint angles and the root
    pose of each clip become the minimiser of |y - x|^2 + lam |D^3 y|^2 (D^3: third differences at
    the output rate; :func:`warploco.kernels.ik.jerk_smooth`), a zero-phase low-pass whose amplitude
    gain is 1/2 at this frequency (:func:`warploco.kernels.ik.jerk_lambda`). The IK's per-frame solutions
    carry the targets' high-frequency content (capture noise, amplified by the long robot bones
    that the human joint rotations turn) and LM jitter; on the real clips most of the joint jerk
    is above 10 Hz. Joint limits are enforced after it (clipped), penetration by the lift after it.
    Off at output rates of at most twice the cutoff (nothing above it to remove)."""
    stance_lock_z: float = 1.0
    """Share of the vertical stance lock (ball to the ground) applied."""
    stance_lock_xy: float = 1.0
    """Share of the horizontal stance lock applied."""
    max_foot_pitch: float = math.radians(20.0)
    """Largest flat-foot pitch correction of a clip's ankles [rad] (:func:`foot_pitch_offset`)."""
    stance_weight: float = 10.0
    """Weight multiplier of a locked stance ball."""
    body_follows_feet_xy: float = 1.0
    """Share of the stance feet's horizontal lock correction applied to the whole body (the vertical one always is)."""
    max_batch_frames: int = 262_144
    """Frames solved together (memory bound: about 2 kB per frame)."""
    cpu_threads: int = 0
    """On the CPU, batches solved side by side in threads (0: one per core; :func:`cpu_threads`)."""
    post_threads: int = 0
    """Threads for each batch's per-clip post-processing (0: by device, :func:`post_threads`)."""
    loader_workers: int = -1
    """Processes loading clips and building targets ahead of the solver in a streamed run (-1: by
    device, :func:`loader_workers`)."""
    loader_thread: bool = True
    """Without loader processes, a streamed run loads clips and builds their targets in one thread
    ahead of the solver (the IK kernels release the GIL, so the two overlap) instead of between batches."""
    cpu_stream_batch_frames: int = 16_384
    """On the CPU, a streamed run's batches hold at most this many frames (and ``max_batch_frames``):
    the loader (thread or processes) builds the next batches' targets while one is solved, instead of
    the solver threads waiting for a whole 262 k-frame batch to load."""


@dataclass
class RetargetResult:
    """A motion library and its quality report (``report["clips"]``: one dict per clip)."""

    library: MotionLibrary | None
    report: dict = field(default_factory=dict)

    def save(self, path: str | Path, *, indent: int | None = 2) -> Path:
        """Write the library to ``path`` (.npz) and the report next to it (``<stem>.report.json``,
        ``indent``: None writes one line, with the C encoder), each atomically; returns the report's
        path. Raises ``ValueError`` if no clip survived."""
        import json

        from warploco.atomic import write_text_atomic

        path = Path(path)
        if self.library is None:
            raise ValueError(f"{path}: no clip could be retargeted; nothing written")
        self.library.save(path)
        report = path.with_suffix(".report.json")
        write_text_atomic(report, json.dumps(self.report, indent=indent) + "\n")
        return report


# --------------------------------------------------------------------------------------------
# Shape fit and targets


def ik_model(config: RetargetConfig = RetargetConfig(), device=None):
    """:class:`~warploco.kernels.fk.FkModel` of the H1 whose points are ``config.keypoints``."""
    from warploco.kernels import fk

    return fk.fk_model(robot.H1, points=[(k.name, k.body, k.offset) for k in config.keypoints], device=device)


def robot_rest_keypoints(model) -> np.ndarray:
    """Key points of the H1 in :data:`T_POSE`, root at the origin, identity orientation. Shape: (K, 3)."""
    from warploco.kernels import fk

    qpos = np.zeros((1, model.nq))
    qpos[0, 3] = 1.0
    for name, val in T_POSE.items():
        qpos[0, 7 + model.joint_names.index(name)] = val
    return fk.fk_numpy(model, qpos)[2][0]


def fit_scale(human_rest: np.ndarray, robot_rest: np.ndarray, config: RetargetConfig = RetargetConfig()) -> float:
    """Least-squares ``s`` minimising sum |robot bone - s human bone|^2 over ``config.scale_bones``.

    Args:
        human_rest: (22, 3) human rest pose [m], robot-like frame (``rest_pose_positions``).
        robot_rest: (K, 3) robot rest key points [m] (:func:`robot_rest_keypoints`).
    """
    kps = {k.name: (i, k) for i, k in enumerate(config.keypoints)}
    num = den = 0.0
    for name in config.scale_bones:
        i, k = kps[name]
        j, p = kps[k.parent]
        hb = human_rest[JOINT_INDEX[k.human]] - human_rest[JOINT_INDEX[p.human]]
        num += float(hb @ (robot_rest[i] - robot_rest[j]))
        den += float(hb @ hb)
    if not den > 0:
        raise ValueError("fit_scale: the scale bones have zero length in the human rest pose")
    return num / den


class Targets(NamedTuple):
    """IK targets of one clip and what the quality report measures against (:func:`build_targets`)."""

    pos: np.ndarray
    """Key point targets [m], world: the human re-posed on the robot's bones. Shape: (T, K, 3)."""
    weight: np.ndarray
    """IK weights [1/m^2]. Shape: (T, K)."""
    root_quat: np.ndarray
    """Initial root orientation (w, x, y, z) from the human pelvis. Shape: (T, 4)."""
    stance: np.ndarray
    """Stance frames of the source's left / right foot (:func:`~warploco.imitation.quality.source_stance`).
    Shape: (T, 2), bool."""
    human_pos: np.ndarray
    """The scaled human joint of each key point [m], world (scaled pelvis path + scale (joint -
    pelvis), the same vertical grounding shift as ``pos``, no stance lock); NaN for key points without
    a human joint. Shape: (T, K, 3)."""


def build_targets(
    motion: HumanMotion, robot_rest: np.ndarray, scale: float, config: RetargetConfig = RetargetConfig()
) -> Targets:
    """IK targets of one clip (steps 1-2 of the module docstring)."""
    kps = config.keypoints
    index = {k.name: i for i, k in enumerate(kps)}
    n = motion.num_frames
    stance = quality.source_stance(
        motion,
        height=config.stance_height,
        speed=config.stance_speed,
        hold_height=config.stance_hold_height,
        hold_speed=config.stance_hold_speed,
    )
    jrot = motion.joint_rot.copy()
    pel = JOINT_INDEX["pelvis"]
    jrot[:, pel] = trunk_pelvis_rotation(jrot[:, pel], jrot[:, JOINT_INDEX["spine3"]], config.trunk_to_pelvis)
    for f, side in enumerate(("left", "right")):
        a = JOINT_INDEX[f"{side}_ankle"]
        pitch = foot_pitch_offset(motion, side, stance[:, f], config.max_foot_pitch)
        jrot[:, a] = rot.quat_mul(jrot[:, a], rot.axis_angle_to_quat(np.array([-pitch, 0.0, 0.0])))
    pelvis = motion.joint_pos[:, JOINT_INDEX["pelvis"]]
    pelvis_path = pelvis[:1] + scale * (pelvis - pelvis[:1])  # the path scaled about its start ...
    pelvis_path[:, 2] = scale * pelvis[:, 2]  # ... and about the floor
    tgt = np.zeros((n, len(kps), 3))
    human = np.full((n, len(kps), 3), np.nan)
    with_human = [i for i, k in enumerate(kps) if k.human is not None]
    joints = [JOINT_INDEX[kps[i].human] for i in with_human]
    human[:, with_human] = pelvis_path[:, None] + scale * (motion.joint_pos[:, joints] - pelvis[:, None])
    parent = [-1 if k.parent is None else index[k.parent] for k in kps]
    for i, (k, p) in enumerate(zip(kps, parent, strict=True)):
        if p >= i:
            raise ValueError(f"key point {k.name!r}: parent {k.parent!r} must come earlier in the list")
    hung = [i for i, p in enumerate(parent) if p >= 0]
    bones = (robot_rest[hung] - robot_rest[[parent[i] for i in hung]]) @ SMPL_TO_ROBOT  # robot rest bones, SMPL frame
    offsets = _rotate(jrot[:, [JOINT_INDEX[kps[i].frame] for i in hung]], bones)  # (T, len(hung), 3), all at once
    for i, p in enumerate(parent):
        if p < 0:
            tgt[:, i] = pelvis_path
    for c, i in enumerate(hung):  # parents come first: each key point hangs from its parent's target
        tgt[:, i] = tgt[:, parent[i]] + offsets[:, c]
    weights = np.tile(np.array([k.weight for k in kps], dtype=np.float64), (n, 1))

    # Contacts from the source's balls of the feet; ground the stance balls, lock them.
    balls = [index[f"{s}_ball"] for s in ("left", "right")]
    ground = robot.FOOT_CAPSULE_RADIUS
    bz = tgt[:, balls, 2]
    dz = ground - (np.median(bz[stance]) if stance.any() else bz.min())
    tgt[..., 2] += dz
    human[..., 2] += dz
    # Lock each stance ball at its mean ground position: correction c_f = lock - raw target on the
    # stance frames of foot f. The stance feet's mean correction (interpolated across flights,
    # smoothed) moves the whole body, so a stance leg keeps the raw chain's geometry; each foot's
    # remainder c_f - body is interpolated across its swings (from / to 0 at clip ends in swing) and
    # moves its points (ankle, foot, ball).
    corr = np.full((2, n, 3), np.nan)
    for f in range(2):
        for s0, s1 in quality._runs(stance[:, f]):
            corr[f, s0:s1] = np.array([*tgt[s0:s1, balls[f], :2].mean(axis=0), ground]) - tgt[s0:s1, balls[f]]
            corr[f, s0:s1, 2] *= config.stance_lock_z
            corr[f, s0:s1, :2] *= config.stance_lock_xy
        weights[stance[:, f], balls[f]] *= config.stance_weight
    if stance.any():
        any_st = stance.any(axis=1)
        body = np.zeros((n, 3))
        body[any_st] = np.nanmean(corr[:, any_st], axis=0)
        body = smooth(_interp_gaps(body, any_st), 2.0)
        body[:, :2] *= config.body_follows_feet_xy
        tgt += body[:, None]
        for f, side in enumerate(("left", "right")):
            if stance[:, f].any():  # fades to 0 toward clip ends that are not stance
                known = stance[:, f].copy()
                known[[0, -1]] = True
                rel = _interp_gaps(np.nan_to_num(corr[f] - body), known)
                tgt[:, [index[f"{side}_{x}"] for x in ("ankle", "foot", "ball")]] += rel[:, None]
    if config.swing_clearance:
        _lift_swing_feet(tgt, motion, stance, scale, index, ground)
    root_quat = rot.quat_mul(jrot[:, JOINT_INDEX["pelvis"]], rot.matrix_to_quat(SMPL_TO_ROBOT.T))
    return Targets(pos=tgt, weight=weights, root_quat=rot.quat_continuous(root_quat), stance=stance, human_pos=human)


def _lift_swing_feet(tgt: np.ndarray, motion: HumanMotion, stance: np.ndarray, scale: float, index: dict,
                     ground: float) -> None:  # fmt: skip
    """Swing clearance, in place: off stance, each foot's targets (ankle, foot site, ball) are raised
    (smoothly, never lowered) until the ball and the foot site are at least as high above the ground
    as the source's ball is above its floor (scaled). The H1's foot, hung from the re-posed leg, can
    otherwise pass 1-2 cm over the floor at 3-4 m/s in mid-swing where the human's toes clear it by
    several cm: a near-floor foot moving fast, which is what the near-floor skate counts."""
    src = quality.source_feet(motion)
    slow = quality.horizontal_speed(src, motion.fps) < quality.STANCE_SPEED
    h = scale * (src[..., 2] - quality.floor_level(src[..., 2], slow, motion.fps))  # (T, 2)
    for f, side in enumerate(("left", "right")):
        pts = [index[f"{side}_{x}"] for x in ("ankle", "foot", "ball")]
        need = np.maximum(ground + h[:, f : f + 1] - tgt[:, pts[1:], 2], 0.0).max(axis=1)
        need[stance[:, f]] = 0.0
        lift = np.maximum(need, smooth(need[:, None], 2.0)[:, 0])
        lift[stance[:, f]] = 0.0  # a locked stance stays on the ground
        tgt[:, pts, 2] += lift[:, None]


def trunk_pelvis_rotation(pelvis: np.ndarray, chest: np.ndarray, share: float = 1.0) -> np.ndarray:
    """The pelvis orientation (T, 4) that carries the trunk's lean: the human pelvis ``pelvis``
    (T, 4), turned by ``share`` of the swing (the rotation without twist about the SMPL up axis y)
    from its own orientation to the chest's ``chest`` (spine3, T, 4).

    The H1's torso is rigid above the pelvis but for a yaw joint about the pelvis's up axis, so its
    shoulders can only hang where the human's are if the pelvis leans with the human trunk; the twist
    that is left over is the torso yaw. The robot hips then hang from the leaning pelvis while the
    thighs keep the human's world direction, so the hip pitch (and roll) joints take the lean. What
    is approximated: the human spine's bend is lumped into one pelvis rotation (the hip joints move
    back / up with it, by up to ~12 cm at a 45 deg stoop; the stance lock then moves the whole body
    so the feet stay planted), and the spine's lateral bend goes to the pelvis roll the same way.
    """
    up = np.array([0.0, 1.0, 0.0])
    rel = rot.quat_mul(rot.quat_conj(pelvis), chest)
    u = _rotate(rel, up)
    axis = np.cross(up, u)
    sin = np.linalg.norm(axis, axis=-1)
    ang = np.arctan2(sin, np.clip(u @ up, -1.0, 1.0))
    aa = np.where(sin[:, None] > 1e-12, axis / np.maximum(sin, 1e-12)[:, None], 0.0) * (share * ang)[:, None]
    return rot.quat_normalize(rot.quat_mul(pelvis, rot.axis_angle_to_quat(aa)))


def foot_pitch_offset(motion: HumanMotion, side: str, stance: np.ndarray, limit: float) -> float:
    """How much steeper [rad] (toe down) the source's ankle -> ball bone is on its stance frames (median)
    than in the SMPL rest pose, clipped to +-``limit``; 0 without stance frames.

    Where a skeleton puts the ankle centre and the ball joint sets the angle of that bone on a flat
    foot: 24.5 deg below horizontal in the SMPL rest pose, 10-35 deg in CMU captures. Taken as is, a
    flatter bone tilts the H1's sole toe-up (heel into the floor, the whole body then lifted) and a
    steeper one toe-down. The offset is removed from the ankle's rotation (about its lateral axis),
    so that the source's planted foot is the H1's flat foot (0 on the synthetic set by construction).
    """
    if not stance.any():
        return 0.0
    a, b = JOINT_INDEX[f"{side}_ankle"], JOINT_INDEX[f"{side}_foot"]

    def elevation(v: np.ndarray) -> np.ndarray:
        return np.arctan2(-v[..., 2], np.linalg.norm(v[..., :2], axis=-1))

    bone = motion.joint_pos[stance, b] - motion.joint_pos[stance, a]
    return float(np.clip(np.median(elevation(bone)) - elevation(_rest_foot_bone(side)), -limit, limit))


@functools.cache
def _rest_foot_bone(side: str) -> np.ndarray:
    """Ankle -> ball of the foot of the neutral SMPL rest pose (robot-like frame) [m]."""
    r = rest_pose_positions(Skeleton.neutral())
    return r[JOINT_INDEX[f"{side}_foot"]] - r[JOINT_INDEX[f"{side}_ankle"]]


def _interp_gaps(x: np.ndarray, known: np.ndarray) -> np.ndarray:
    """``x`` (T, D) with the rows outside ``known`` (T,) bool linearly interpolated (held at the ends)."""
    k = np.flatnonzero(known)
    return _interp_rows(np.arange(x.shape[0]), k, x[k])


def _rotate(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """``rotations.quat_rotate`` of vectors ``v`` (..., 3) by quaternions ``q`` (..., 4) (w, x, y, z),
    broadcast (e.g. q (T, 4) and one v (3,), or q (T, K, 4) and v (K, 3)), with the cross products
    written out (np.cross's per-call overhead dominated the target building)."""
    w, x, y, z = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    vx, vy, vz = v[..., 0], v[..., 1], v[..., 2]
    tx, ty, tz = 2.0 * (y * vz - z * vy), 2.0 * (z * vx - x * vz), 2.0 * (x * vy - y * vx)  # t = 2 u x v
    return np.stack(
        [vx + w * tx + (y * tz - z * ty), vy + w * ty + (z * tx - x * tz), vz + w * tz + (x * ty - y * tx)], axis=-1
    )


def _interp_rows(t: np.ndarray, tk: np.ndarray, xk: np.ndarray) -> np.ndarray:
    """Rows ``xk`` (K, D) known at ``tk`` (K,, increasing) linearly interpolated at ``t`` (T,) (held
    beyond the ends). Shape: (T, D)."""
    j = np.clip(np.searchsorted(tk, t, side="right"), 1, len(tk) - 1) if len(tk) > 1 else np.zeros(len(t), int)
    i = np.maximum(j - 1, 0)
    span = np.where(tk[j] > tk[i], tk[j] - tk[i], 1)
    w = np.clip((t - tk[i]) / span, 0.0, 1.0)[:, None]
    return xk[i] * (1.0 - w) + xk[j] * w


def smooth(x: np.ndarray, sigma: float) -> np.ndarray:
    """Gaussian smoothing along axis 0 (``sigma`` in frames), with odd reflection at the ends so that
    linear trends are kept (the end values themselves are unchanged). Shape unchanged."""
    r = int(math.ceil(3.0 * sigma))
    n = x.shape[0]
    if sigma <= 0 or n < 3:
        return x.copy()
    r = min(r, n - 1)
    k = np.exp(-0.5 * (np.arange(-r, r + 1) / sigma) ** 2)
    k /= k.sum()
    pad = np.concatenate([2 * x[:1] - x[r:0:-1], x, 2 * x[-1:] - x[-2 : -r - 2 : -1]])
    return sum(k[i] * pad[i : i + n] for i in range(2 * r + 1))


# --------------------------------------------------------------------------------------------
# Batch driver


@dataclass
class _Clip:
    motion: HumanMotion
    scale: float
    targets: Targets
    info: dict = field(default_factory=dict)


def _prepare(motion: HumanMotion, skeleton: Skeleton, robot_rest: np.ndarray, config: RetargetConfig) -> _Clip:
    if motion.num_frames < 2:
        raise ValueError(f"{motion.source}: clip has {motion.num_frames} frame(s); expected at least 2")
    for key in ("joint_pos", "joint_rot"):
        if not np.all(np.isfinite(getattr(motion, key))):
            raise ValueError(f"{motion.source}: field '{key}': contains NaN or Inf")
    scale = fit_scale(rest_pose_positions(skeleton), robot_rest, config)
    return _Clip(motion, scale, build_targets(motion, robot_rest, scale, config))


def _solve(solver, arrays: dict, init: tuple, qref: np.ndarray, reg: np.ndarray, iterations: int, rtol: float):
    import warp as wp

    dev = solver.model.device
    solver.cand.root_pos.assign(wp.array(init[0].astype(np.float32), dtype=wp.vec3, device=dev))
    solver.cand.root_quat.assign(wp.array(init[1].astype(np.float32), dtype=wp.quat, device=dev))
    solver.cand.joint_q.assign(wp.array(init[2].astype(np.float32), device=dev))
    cur = solver.solve(
        arrays["targets"], arrays["weights"], wp.array(qref.astype(np.float32), device=dev),
        wp.array(reg.astype(np.float32), device=dev), iterations=iterations, rtol=rtol,
    )  # fmt: skip
    return (
        cur.root_pos.numpy().astype(np.float64),
        rot.quat_normalize(cur.root_quat.numpy()),
        cur.joint_q.numpy().astype(np.float64),
    )


def _retarget_batch(clips: list[_Clip], model, geoms: quality.RobotGeoms, config: RetargetConfig) -> tuple[list, float]:
    """IK + post-processing of clips solved together. Returns per-clip (root_pos, root_quat, q,
    metrics) and the IK wall time [s]."""
    import warp as wp

    from warploco.kernels import ik

    lengths = [c.motion.num_frames for c in clips]
    sl = [slice(a, a + n) for a, n in zip(np.cumsum([0, *lengths[:-1]]), lengths, strict=True)]
    n = sum(lengths)
    tgt = np.concatenate([c.targets.pos for c in clips])
    wgt = np.concatenate([c.targets.weight for c in clips])
    rq0 = np.concatenate([c.targets.root_quat for c in clips])
    dev = model.device
    arrays = {
        "targets": wp.array(tgt.astype(np.float32), dtype=wp.vec3, device=dev),
        "weights": wp.array(wgt.astype(np.float32), device=dev),
    }
    qdef = np.tile(robot.H1.default_joint_pos, (n, 1))
    lo, hi = model.joint_range[:, 0], model.joint_range[:, 1]
    t0 = time.perf_counter()
    solver = ik.PointIK(model, n)
    reg0 = np.full(model.njoint, config.reg_default)
    stride = max(int(config.first_pass_stride), 1)
    if stride == 1:
        rp, rq, q = _solve(solver, arrays, (tgt[:, 0], rq0, qdef), qdef, reg0, config.iterations, config.ik_rtol)
    else:  # the first pass on every stride-th frame (and each clip's last), interpolated in between
        keys = [np.unique(np.r_[np.arange(s.start, s.stop, stride), s.stop - 1]) for s in sl]
        k = np.concatenate(keys)
        sub = {
            "targets": wp.array(tgt[k].astype(np.float32), dtype=wp.vec3, device=dev),
            "weights": wp.array(wgt[k].astype(np.float32), device=dev),
        }
        rpk, rqk, qk = _solve(ik.PointIK(model, k.size), sub, (tgt[k, 0], rq0[k], qdef[k]), qdef[k], reg0,
                              config.iterations, config.ik_rtol)  # fmt: skip
        rp, rq, q = np.empty((n, 3)), np.empty((n, 4)), np.empty((n, model.njoint))
        at = 0
        for s, kk in zip(sl, keys, strict=True):
            m = slice(at, at + kk.size)
            at += kk.size
            frames = np.arange(s.start, s.stop)
            rp[s] = _interp_rows(frames, kk, rpk[m])
            rq[s] = rot.quat_normalize(_interp_rows(frames, kk, rot.quat_continuous(rqk[m])))
            q[s] = _interp_rows(frames, kk, qk[m])
    # Ground the targets where the first pass's H1 would go through the floor (e.g. a heel lower
    # than the robot's sole allows): the whole frame's targets move up, smoothly, before the second
    # pass, instead of lifting the solution afterwards (which would leave that lift as error).
    _, low1 = ik.fk_lowest(model, geoms, np.concatenate([rp, rq, q], axis=1))
    for c, s in zip(clips, sl, strict=True):
        up = np.maximum(-low1[s], 0.0)
        up = np.maximum(up, smooth(up, 2.0 * max(config.smooth_sigma, 1.0)))
        tgt[s, :, 2] += up[:, None]
        rp[s, 2] += up
        human = c.targets.human_pos.copy()
        human[..., 2] += up[:, None]
        c.targets = c.targets._replace(pos=tgt[s], human_pos=human)
    arrays["targets"] = wp.array(tgt.astype(np.float32), dtype=wp.vec3, device=dev)

    def smooth_clips(sigma: float) -> None:  # per clip: root path, root orientation, joints (within limits)
        for s in sl:
            rp[s] = smooth(rp[s], sigma)
            rq[s] = rot.quat_normalize(smooth(rot.quat_continuous(rq[s]), sigma))
            q[s] = np.clip(smooth(q[s], sigma), lo, hi)

    smooth_clips(config.smooth_sigma)  # then a second pass warm-started from (and pulled toward) the smooth path
    rp, rq, q = _solve(
        solver,
        arrays,
        (rp, rq, q),
        q,
        np.full(model.njoint, config.reg_smooth),
        config.refine_iterations,
        config.ik_rtol,
    )
    for _ in range(config.polish_passes):  # the jerk term: smooth, then IK pulled toward the smooth path
        smooth_clips(config.polish_sigma)
        rp, rq, q = _solve(
            solver,
            arrays,
            (rp, rq, q),
            q,
            np.full(model.njoint, config.polish_reg),
            config.polish_iterations,
            config.ik_rtol,
        )
    if 0 < config.jerk_cutoff < clips[0].motion.fps / 2:  # the jerk term: a jerk-penalised least-squares fit
        for s in sl:
            rq[s] = rot.quat_continuous(rq[s])
        lam = ik.jerk_lambda(config.jerk_cutoff, clips[0].motion.fps)
        y = ik.jerk_smooth(np.concatenate([q, rp, rq], axis=1), lengths, lam, device=dev)
        q, rp, rq = (
            np.clip(y[:, : q.shape[1]], lo, hi),
            y[:, q.shape[1] : q.shape[1] + 3],
            rot.quat_normalize(y[:, -4:]),
        )
    ik_s = time.perf_counter() - t0
    q = np.clip(q, lo, hi)  # float32 -> float64 rounding may sit 1e-8 outside a limit
    points, low = ik.fk_lowest(model, geoms, np.concatenate([rp, rq, q], axis=1))

    def finish(c: _Clip, s: slice):
        lift = np.maximum(-low[s], 0.0)  # lift frames whose lowest point is below the floor
        lift = np.maximum(lift, smooth(lift, 2.0 * max(config.smooth_sigma, 1.0)))
        root_pos = rp[s].copy()
        root_pos[:, 2] += lift
        pts = points[s] + np.array([0.0, 0.0, 1.0]) * lift[:, None, None]
        m = quality.clip_metrics(
            q=q[s], points=pts, targets=c.targets.pos, human_targets=c.targets.human_pos, stance=c.targets.stance,
            source_feet_pos=quality.source_feet(c.motion), lowest=low[s] + lift, fps=c.motion.fps,
            joint_range=model.joint_range, point_names=model.point_names, root_pos=root_pos, root_quat=rq[s],
            source_root_pos=c.targets.human_pos[:, 0], source_root_quat=c.targets.root_quat,
        )  # fmt: skip
        if not np.all(np.isfinite(pts)):
            m = None
        return root_pos, rq[s], q[s], m

    threads = post_threads(config, str(model.device), len(clips))
    if threads > 1:  # beside a GPU: the per-clip NumPy work would otherwise keep it waiting
        with ThreadPoolExecutor(max_workers=threads) as pool:
            out = list(pool.map(finish, clips, sl))
    else:
        out = [finish(c, s) for c, s in zip(clips, sl, strict=True)]
    return out, ik_s


def retarget_motions(
    motions: Sequence[HumanMotion],
    *,
    skeletons: Sequence[Skeleton] | None = None,
    config: RetargetConfig = RetargetConfig(),
    device: str | None = None,
    strict: bool = False,
    skipped: Sequence[tuple[str, str]] = (),
    clip_info: Sequence[dict] | None = None,
    progress: bool = True,
) -> RetargetResult:
    """Retarget human motions to the H1 (all frames batched). A clip that fails is skipped and
    reported in ``report["skipped"]`` (raised instead if ``strict``).

    Args:
        motions: clips at one common frame rate (e.g. 50 Hz from :func:`warploco.imitation.amass.load_clip`).
        skeletons: the rest skeleton of each clip (default: the neutral SMPL skeleton).
        device: Warp device (``cpu``, ``cuda:0``; default CUDA when present).
        skipped: (source, error) pairs of clips already dropped upstream (loading), for the report.
        clip_info: per clip, extra report fields (e.g. ``{"format": "bvh", "rig": "cmu_cgspeed"}``).
        progress: a progress bar over the batches when there are several.

    Returns: the library (None if no clip survived) and the report dict (printable by
    :func:`warploco.imitation.quality.format_table`).
    """
    from warploco.warp_setup import resolve_device

    device = resolve_device(None if device is None else str(device))
    if not motions:
        raise ValueError("retarget_motions: no clips to retarget")
    fps = {m.fps for m in motions}
    if len(fps) != 1:
        raise ValueError(f"retarget_motions: clips must share one frame rate, got {sorted(fps)}")
    skeletons = list(skeletons) if skeletons is not None else [Skeleton.neutral()] * len(motions)
    _, robot_rest, _ = _solver_model(config.keypoints, str(device))
    report = {"device": device, "skipped": [{"source": s, "error": e} for s, e in skipped], "clips": []}
    t_start = time.perf_counter()
    prepared = []
    infos = list(clip_info) if clip_info is not None else [{}] * len(motions)
    for motion, skel, extra in zip(motions, skeletons, infos, strict=True):
        try:
            prepared.append(_prepare(motion, skel, robot_rest, config))
            prepared[-1].info = dict(extra)
        except Exception as exc:
            if strict:
                raise
            log.warning("skipping %s: %s", motion.source, exc)
            report["skipped"].append({"source": motion.source, "error": str(exc)})
    return _retarget_clips(prepared, report, t_start, config=config, device=device, strict=strict, progress=progress)


def _retarget_clips(
    prepared: list[_Clip], report: dict, t_start: float, *, config: RetargetConfig, device: str, strict: bool,
    progress: bool,
) -> RetargetResult:  # fmt: skip
    """IK, metrics and library of clips whose targets are built (:func:`_prepare`); ``report`` gets
    their rows (and the skipped ones)."""
    from tqdm import tqdm

    from warploco.kernels import fk

    model, _, geoms = _solver_model(config.keypoints, str(device))
    fps = {c.motion.fps for c in prepared}
    if len(fps) > 1:
        raise ValueError(f"retarget_motions: clips must share one frame rate, got {sorted(fps)}")
    results, ik_s = [], 0.0
    threads = cpu_threads(config, device, len(prepared))
    limit = config.max_batch_frames
    if threads > 1:  # one batch per core: Warp's CPU kernels run on the calling thread, without the GIL
        limit = min(limit, -(-sum(c.motion.num_frames for c in prepared) // threads))
    batches = _batches(prepared, limit)
    with ThreadPoolExecutor(max_workers=max(threads, 1)) as pool:
        solve = lambda b: _retarget_batch(b, model, geoms, config)  # noqa: E731
        outs = pool.map(solve, batches) if threads > 1 else map(solve, batches)  # a GPU: this thread
        for batch, (out, dt) in tqdm(zip(batches, outs, strict=True), total=len(batches), desc="retarget",
                                     unit="batch", disable=len(batches) < 2 or not progress):  # fmt: skip
            ik_s += dt
            results += list(zip(batch, out, strict=True))
    kept = []
    for clip, (rp, rq, q, m) in results:
        if m is None:
            msg = f"{clip.motion.source}: IK produced non-finite values"
            if strict:
                raise RuntimeError(msg)
            report["skipped"].append({"source": clip.motion.source, "error": msg})
            continue
        info = {"name": clip.motion.name, "source": clip.motion.source, **clip.info, "frames": clip.motion.num_frames}
        m = {**info, "scale": clip.scale, **m}
        report["clips"].append(m)
        kept.append((clip, rp, rq, q))
    library = None
    if kept:
        keys = ("kp_err_mean", "kp_err_max", "kp_err_human_mean", "kp_err_human_max", "limit_violations")
        keys += ("limit_violation_max", "foot_skate", "source_foot_skate", "penetration", "scale")
        keys += ("root_path_err", "heading_err", "jerk", "jerk_30hz", "skate_floor_mean", "skate_share_0p5")
        keys += ("skate_share_1p0",)
        library = MotionLibrary.from_trajectories(
            fps=fps.pop(),
            clip_names=[c.motion.name for c, *_ in kept],
            clip_sources=[c.motion.source for c, *_ in kept],
            clip_length=[c.motion.num_frames for c, *_ in kept],
            q=np.concatenate([k[3] for k in kept]),
            root_pos=np.concatenate([k[1] for k in kept]),
            root_quat=np.concatenate([k[2] for k in kept]),
            metrics={k: np.array([c[k] for c in report["clips"]], dtype=np.float64) for k in keys},
            fk_model=fk.fk_model(device=device),
            clip_formats=[c.info.get("format", "") for c, *_ in kept],
            clip_rigs=[c.info.get("rig", "") for c, *_ in kept],
        )
        report["summary"] = quality.summarize(report["clips"])
    total = time.perf_counter() - t_start
    frames = sum(c["frames"] for c in report["clips"])
    report["timing"] = {"frames": frames, "ik_s": ik_s, "total_s": total, "frames_per_s": frames / max(total, 1e-9)}
    return RetargetResult(library=library, report=report)


def loader_workers(config: RetargetConfig, device: str) -> int:
    """Loader processes of :func:`retarget_stream`: ``config.loader_workers``, or by default none on
    the CPU (one loader thread there instead, ``loader_thread``) and one per spare core (up to 8)
    beside a GPU, whose batches would otherwise wait for the loading and target building of the next ones."""
    import os

    if config.loader_workers >= 0:
        return config.loader_workers
    if str(device).startswith("cpu"):
        return 0
    return max(0, min(8, len(os.sched_getaffinity(0)) - 1))


def post_threads(config: RetargetConfig, device: str, nclips: int) -> int:
    """Threads for the per-clip post-processing (lift, metrics) of a batch: ``config.post_threads``,
    or by default 1 on the CPU (its cores already solve batches side by side) and up to 8 beside a GPU."""
    import os

    n = config.post_threads
    if n <= 0:
        n = 1 if str(device).startswith("cpu") else min(8, len(os.sched_getaffinity(0)))
    return max(1, min(n, nclips))


def cpu_threads(config: RetargetConfig, device: str, nclips: int) -> int:
    """Threads that solve batches side by side: 1 on a GPU (one batch fills it), else
    ``config.cpu_threads`` (0: one per CPU core the process may use), at most one per clip."""
    import os

    if not str(device).startswith("cpu"):
        return 1
    n = config.cpu_threads or len(os.sched_getaffinity(0))
    return max(1, min(n, nclips))


def _batches(clips: list[_Clip], max_frames: int) -> list[list[_Clip]]:
    out, cur, count = [], [], 0
    for c in clips:
        if cur and count + c.motion.num_frames > max_frames:
            out.append(cur)
            cur, count = [], 0
        cur.append(c)
        count += c.motion.num_frames
    return out + ([cur] if cur else [])


_MODELS: dict = {}


def _solver_model(keypoints: tuple[KeyPoint, ...], device: str):
    """(IK model, robot rest key points, geoms) per device and key-point set, built (and the kernels
    compiled) once per process: a streamed run calls :func:`retarget_motions` once per batch."""
    key = (keypoints, device)
    if key not in _MODELS:
        model = ik_model(RetargetConfig(keypoints=keypoints), device)
        _warm_up(model)
        _MODELS[key] = (model, robot_rest_keypoints(model), quality.RobotGeoms(model))
    return _MODELS[key]


def _warm_up(model) -> None:
    """Compile (or load from the cache) the FK and IK kernels outside the timed section."""
    import warp as wp

    from warploco.kernels import ik

    solver = ik.PointIK(model, 1)
    z = wp.zeros((1, model.npoint), dtype=wp.vec3, device=model.device)
    w = wp.zeros((1, model.npoint), dtype=wp.float32, device=model.device)
    solver.solve(z, w, wp.zeros((1, model.njoint), dtype=wp.float32, device=model.device),
             wp.ones(model.njoint, dtype=wp.float32, device=model.device), iterations=1)  # fmt: skip


def load_motion_file(
    path: str | Path,
    *,
    amass_root: str | Path | None = None,
    body_model: str | Path | None = None,
    fps: float = 50.0,
    rig=None,
) -> tuple[HumanMotion, Skeleton, dict]:
    """One clip file -> (motion at ``fps``, its rest skeleton, ``{"format", "rig"}``).

    Raises:
        ValueError: an unsupported extension (only AMASS ``.npz`` and ``.bvh``), an empty file, or
            any loader error (:class:`~warploco.imitation.amass.ClipError`, :class:`~warploco.imitation.bvh.BvhError`),
            each naming the file.
    """
    from warploco.imitation import amass, bvh, smpl

    p = Path(path)
    suffix = p.suffix.lower()
    if suffix not in amass.CLIP_SUFFIXES:
        raise ValueError(f"{p}: unsupported file type {suffix or '(none)'!r}; expected an AMASS .npz or a .bvh")
    if p.is_file() and p.stat().st_size == 0:
        raise ValueError(f"{p}: field '<file>': empty file (0 bytes)")
    if suffix == ".bvh":
        b = bvh.load_motion(p, fps=fps, rig=rig, root=amass_root)
        return b.motion, b.skeleton, {"format": "bvh", "rig": b.rig}
    clip = amass.load_clip(p, fps=fps, root=amass_root)
    skel = smpl.Skeleton.from_body_model(body_model, clip.betas) if body_model else smpl.Skeleton.neutral()
    return smpl.motion_from_clip(clip, skel), skel, {"format": clip.format, "rig": "smpl"}


def _load_prepared(path, amass_root, body_model, fps, rig, robot_rest, config) -> tuple[str, object]:
    """Loader worker of :func:`retarget_stream`: ``("ok", prepared clip)`` or ``("error", message)``."""
    try:
        motion, skel, meta = load_motion_file(path, amass_root=amass_root, body_model=body_model, fps=fps, rig=rig)
        clip = _prepare(motion, skel, robot_rest, config)
        clip.info = dict(meta)
        return "ok", clip
    except Exception as exc:  # reported by the caller, which names the file
        return "error", str(exc)


def _check_loaders(body_model, rig):
    from warploco.imitation import bvh, smpl

    if body_model is not None:
        smpl.Skeleton.from_body_model(body_model)  # fail early (and once) on a bad file
    if rig is not None and not any(str(rig) == r.name for r in bvh.BUILTIN_RIGS):
        rig = bvh.load_rig(rig)  # fail early on a bad mapping file
    return rig


def retarget_files(
    paths: Sequence[str | Path],
    *,
    amass_root: str | Path | None = None,
    config: RetargetConfig = RetargetConfig(),
    device: str | None = None,
    strict: bool = False,
    body_model: str | Path | None = None,
    fps: float = 50.0,
    rig: str | Path | None = None,
) -> RetargetResult:
    """Load AMASS clips and BVH files (by extension; resampled to ``fps``), compute their joint
    trajectories, retarget them, all in memory (:func:`retarget_stream` streams many clips to disk).
    The report records each clip's ``format`` (``smplh`` / ``smplx`` / ``bvh``) and ``rig``
    (``smpl`` or the BVH rig).

    Args:
        paths: clip files (e.g. from :func:`warploco.imitation.amass.select_clips`): AMASS ``.npz``, ``.bvh``.
        amass_root: root folder (names the clips).
        body_model: SMPL-H / SMPL-X body-model ``.npz``: each AMASS clip's exact skeleton for its betas
            (default: the neutral skeleton). The scale is then fitted per clip.
        rig: BVH rig for every ``.bvh`` (a built-in name or a mapping file, :func:`warploco.imitation.bvh.load_rig`);
            default: detected per file from its joint names.

    Raises:
        ValueError: empty ``paths``, an unusable body model, or no clip could be loaded.
    """
    from tqdm import tqdm

    if not paths:
        raise ValueError("retarget_files: empty clip list")
    rig = _check_loaders(body_model, rig)
    motions, skeletons, skipped, info = [], [], [], []
    for p in tqdm(paths, desc="load clips", unit="clip", disable=len(paths) < 50):
        try:
            motion, skel, meta = load_motion_file(p, amass_root=amass_root, body_model=body_model, fps=fps, rig=rig)
            motions.append(motion)
            skeletons.append(skel)
            info.append(meta)
        except Exception as exc:
            if strict:
                raise
            log.warning("skipping %s", exc)
            skipped.append((str(p), str(exc)))
    if not motions:
        raise ValueError(f"retarget_files: none of the {len(paths)} clips could be loaded: {skipped[0][1]}")
    return retarget_motions(
        motions, skeletons=skeletons, config=config, device=device, strict=strict, skipped=skipped, clip_info=info
    )


# --------------------------------------------------------------------------------------------
# Streaming driver: thousands of clips, bounded memory, resumable


MANIFEST_VERSION = 1


@dataclass
class StreamResult:
    """What :func:`retarget_stream` wrote: the library (None if no clip survived) and the merged report
    (``report["skipped"]``: every clip that failed, with its reason)."""

    library: Path | None
    report: dict

    @property
    def failed(self) -> list[dict]:
        return self.report.get("skipped", [])


def parts_dir(out: str | Path) -> Path:
    """The folder of a streamed run's shards and manifest: ``<out stem>.parts`` beside ``out``."""
    out = Path(out)
    return out.with_name(out.stem + ".parts")


_RUN_ONLY = ("keypoints", "max_batch_frames", "cpu_threads", "cpu_stream_batch_frames", "loader_workers",
             "post_threads", "loader_thread")  # fmt: skip
"""Config fields that change how a run is split and scheduled, not its results (left out of the resume key)."""


def _settings_key(config: RetargetConfig, fps: float, body_model, rig) -> str:
    import dataclasses

    d = {k: v for k, v in dataclasses.asdict(config).items() if k not in _RUN_ONLY}
    return repr(sorted(d.items())) + f"|fps={fps}|body_model={body_model}|rig={rig}"


def retarget_stream(
    paths: Sequence[str | Path],
    *,
    out: str | Path,
    amass_root: str | Path | None = None,
    config: RetargetConfig = RetargetConfig(),
    device: str | None = None,
    strict: bool = False,
    body_model: str | Path | None = None,
    fps: float = 50.0,
    rig: str | Path | None = None,
    resume: bool = True,
    progress: bool = True,
    workers: int | None = None,
) -> StreamResult:
    """Retarget many clip files into the motion library ``out`` (.npz) and its report, streaming.

    Clips are loaded and solved in batches of at most ``config.max_batch_frames`` frames (output
    rate), so memory is bounded by one batch, whatever the number of clips; on a GPU one batch fills
    the device (all its frames are solved in parallel). Each finished batch is written as a shard
    (``<out stem>.parts/shard_<n>.npz`` + its report) and recorded in ``manifest.json`` there,
    atomically; a bad clip (unsupported, empty, corrupt, non-finite) is recorded with its reason and
    skipped (raised instead if ``strict``). With ``resume`` an interrupted run picks up where it
    stopped: clips already in the manifest (done or failed) are not redone, provided the settings
    match. At the end the shards are merged into ``out`` member by member (one shard's field in
    memory at a time) and the parts folder is removed. A tqdm bar shows clips and frames/s.
    ``workers`` processes load clips and build their targets ahead of the solver (default:
    :func:`loader_workers`; 0: in this process, in one thread beside the solver unless
    ``config.loader_thread`` is off). On the CPU, batches hold at most ``config.cpu_stream_batch_frames``.

    Raises:
        ValueError: empty ``paths``, a bad body model / rig file, or a manifest written with other
            settings (start afresh with ``resume=False``).
    """
    import json
    import shutil

    from tqdm import tqdm

    from warploco.atomic import write_text_atomic

    out = Path(out)
    if out.suffix != ".npz":
        raise ValueError(f"{out}: the motion library must be an .npz file")
    if not paths:
        raise ValueError("retarget_stream: empty clip list")
    rig = _check_loaders(body_model, rig)
    work = parts_dir(out)
    key = _settings_key(config, fps, body_model, rig)
    manifest = {"version": MANIFEST_VERSION, "settings": key, "shards": [], "done": [], "failed": []}
    mpath = work / "manifest.json"
    if work.exists() and not resume:
        shutil.rmtree(work)
    if mpath.exists():
        old = json.loads(mpath.read_text())
        if old.get("version") != MANIFEST_VERSION or old.get("settings") != key:
            raise ValueError(f"{mpath}: written with other settings (config, fps, body model or rig); "
                             "pass resume=False (--no-resume) to start afresh")  # fmt: skip
        manifest = old
        log.info("resuming %s: %d clips done, %d failed", work, len(manifest["done"]), len(manifest["failed"]))
    work.mkdir(parents=True, exist_ok=True)
    seen = set(manifest["done"]) | {f["source"] for f in manifest["failed"]}
    todo = [Path(p) for p in paths if str(p) not in seen]

    def save_manifest():
        write_text_atomic(mpath, json.dumps(manifest) + "\n")  # one line: the C encoder (indent is pure Python)

    from warploco.warp_setup import resolve_device

    device = resolve_device(None if device is None else str(device))
    _solver_model(config.keypoints, str(device))  # compile / load the kernels before the clock starts
    bar = tqdm(total=len(paths), initial=len(paths) - len(todo), desc="retarget", unit="clip", disable=not progress,
               dynamic_ncols=True)  # fmt: skip
    t0 = time.perf_counter()
    frames_done = 0
    ik_s = 0.0
    batch, batch_frames, batch_paths, failed_now, load_failed = [], 0, [], [], 0

    def flush():
        nonlocal batch, batch_frames, batch_paths, failed_now, load_failed, frames_done, ik_s
        if batch:
            rep = {"device": device, "skipped": [], "clips": []}
            res = _retarget_clips(batch, rep, time.perf_counter(), config=config, device=device, strict=strict,
                                  progress=False)  # fmt: skip
            n = len(manifest["shards"])
            shard = work / f"shard_{n:05d}.npz"
            if res.library is not None:
                res.save(shard, indent=None)  # a shard's report is read back, not by people
                manifest["shards"].append(shard.name)
            failed_now += res.report["skipped"]
            frames_done += res.report["timing"]["frames"]
            ik_s += res.report["timing"]["ik_s"]
        manifest["done"] += [str(p) for p in batch_paths]
        manifest["failed"] += failed_now
        save_manifest()
        bar.update(len(batch_paths) + load_failed)
        dt = time.perf_counter() - t0
        bar.set_postfix_str(f"{frames_done / max(dt, 1e-9):,.0f} frames/s, {len(manifest['failed'])} failed")
        batch, batch_frames, batch_paths, failed_now, load_failed = [], 0, [], [], 0

    _, robot_rest, _ = _solver_model(config.keypoints, str(device))
    args = (amass_root, body_model, fps, rig, robot_rest, config)
    workers = loader_workers(config, device) if workers is None else workers
    batch_limit = config.max_batch_frames
    if str(device).startswith("cpu"):
        batch_limit = min(batch_limit, config.cpu_stream_batch_frames)
    pool = None
    if workers > 0 and len(todo) > 1:
        import multiprocessing
        from concurrent.futures import ProcessPoolExecutor

        pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"))
    elif config.loader_thread and len(todo) > 1:
        pool = ThreadPoolExecutor(max_workers=1)  # overlaps the loading with the solver's kernels
        workers = 1

    def loaded():
        """(path, ("ok", clip) | ("error", msg)) in order; at most max(64 per worker, 256) clips are
        loaded ahead (they load while a batch is solved)."""
        if pool is None:
            for p in todo:
                yield p, _load_prepared(p, *args)
            return
        from collections import deque

        ahead = deque()
        it = iter(todo)
        for p in it:
            ahead.append((p, pool.submit(_load_prepared, p, *args)))
            if len(ahead) >= max(64 * workers, 256):
                q, f = ahead.popleft()
                yield q, f.result()
        while ahead:
            q, f = ahead.popleft()
            yield q, f.result()

    try:
        for p, (status, item) in loaded():
            if status == "error":
                if strict:
                    raise ValueError(item)
                log.warning("skipping %s", item)
                failed_now.append({"source": str(p), "error": item})
                load_failed += 1
                continue
            if batch and batch_frames + item.motion.num_frames > batch_limit:
                flush()
            batch.append(item)
            batch_paths.append(p)
            batch_frames += item.motion.num_frames
        flush()
    except BaseException:
        if not manifest["done"] and not manifest["failed"]:  # nothing to resume from: leave nothing behind
            shutil.rmtree(work, ignore_errors=True)
        raise
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    wall = time.perf_counter() - t0
    report = merge_shards([work / s for s in manifest["shards"]], out, failed=manifest["failed"])
    report["timing"] = {
        "frames": report.get("timing", {}).get("frames", 0),  # in the library (earlier runs' shards too)
        "frames_this_run": frames_done,
        "ik_s": ik_s,  # this run's
        "total_s": wall,  # this run's: loading, targets, IK, shards (compile excluded)
        "frames_per_s": frames_done / max(wall, 1e-9),
    }
    report["device"] = str(device) if device is not None else report.get("device")
    if report.get("clips"):
        write_text_atomic(out.with_suffix(".report.json"), json.dumps(report, indent=2) + "\n")
        shutil.rmtree(work)
        return StreamResult(library=out, report=report)
    return StreamResult(library=None, report=report)


def merge_shards(shards: Sequence[Path], out: Path, *, failed: Sequence[dict] = ()) -> dict:
    """Concatenate shard libraries (``MotionLibrary`` files of one run) into ``out`` without loading
    them whole: each member is written as one ``.npy`` entry of the output zip, shard by shard
    (``clip_start`` re-based). Returns the merged report (clips, skipped = ``failed``, summary);
    writes nothing when there are no shards."""
    import json
    import zipfile

    from warploco.atomic import atomic_path
    from warploco.imitation import motion_lib

    report = {"skipped": list(failed), "clips": []}
    if not shards:
        return report
    for s in shards:
        rep = json.loads(s.with_suffix(".report.json").read_text())
        report["clips"] += rep["clips"]
        report.setdefault("device", rep.get("device"))
    report["summary"] = quality.summarize(report["clips"])
    report["timing"] = {"frames": sum(c["frames"] for c in report["clips"])}
    files = [np.load(s, allow_pickle=False) for s in shards]
    try:
        keys = files[0].files
        per_clip = {"clip_names", "clip_sources", "clip_formats", "clip_rigs", "clip_length"}
        per_clip |= {k for k in keys if k.startswith("metric_")}
        frame = set(motion_lib._FRAME_FIELDS)
        with atomic_path(out) as tmp, zipfile.ZipFile(tmp, "w", zipfile.ZIP_STORED, allowZip64=True) as zf:
            for k in keys:
                if k in per_clip or k in frame or k == "clip_start":
                    heads = [f[k] for f in files] if k not in frame else None
                    if heads is not None:  # small per-clip arrays: concatenate in memory
                        arr = np.concatenate(heads)
                        if k == "clip_start":
                            lengths = np.concatenate([f["clip_length"] for f in files])
                            arr = np.concatenate([[0], np.cumsum(lengths)[:-1]]).astype(np.int64)
                        _write_member(zf, k, [arr])
                    else:
                        _write_member(zf, k, (f[k] for f in files), first=files[0][k], total=sum(
                            int(f["clip_length"].sum()) for f in files))  # fmt: skip
                else:  # run-wide scalars / names: the first shard's
                    _write_member(zf, k, [files[0][k]])
    finally:
        for f in files:
            f.close()
    return report


def _write_member(zf, key: str, chunks, *, first=None, total: int | None = None) -> None:
    """One ``key.npy`` entry: a header for the whole array, then each chunk's bytes (C order)."""
    chunks = iter(chunks)
    if first is None:
        first = next(chunks)
        chunks = iter([first])
        total = first.shape[0] if first.ndim else None
    shape = first.shape if total is None else (total, *first.shape[1:])
    header = {"descr": np.lib.format.dtype_to_descr(first.dtype), "fortran_order": False, "shape": shape}
    with zf.open(key + ".npy", "w", force_zip64=True) as fh:
        np.lib.format.write_array_header_2_0(fh, header)
        for c in chunks:
            fh.write(np.ascontiguousarray(c, dtype=first.dtype).tobytes())
