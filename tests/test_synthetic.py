"""Synthetic AMASS clips: format, commanded speeds and turn rates, grounded and planted feet, reach."""

from __future__ import annotations

import logging
import os
from pathlib import Path

import numpy as np
import pytest

from warploco import rotations as rot
from warploco.imitation import synthetic
from warploco.imitation.amass import load_clip
from warploco.imitation.quality import STANCE_HEIGHT, STANCE_SPEED, source_foot_skate, source_stance
from warploco.imitation.smpl import JOINT_INDEX as J
from warploco.imitation.smpl import motion_from_clip
from warploco.imitation.synthetic import CLIP_SPECS, generate_clips

log = logging.getLogger(__name__)
SPECS = {s.name: s for s in CLIP_SPECS}


@pytest.fixture(scope="module")
def clip_dir(tmp_path_factory):
    root = tmp_path_factory.mktemp("amass")
    return root, generate_clips(root, seed=0)


@pytest.fixture(scope="module")
def motions(clip_dir):
    """name -> (motion at 120 Hz, motion at 50 Hz), via the loader."""
    root, paths = clip_dir
    out = {}
    for p in paths:
        name = p.name.removesuffix("_poses.npz")
        out[name] = tuple(motion_from_clip(load_clip(p, fps=f, expect="smplh", root=root)) for f in (120.0, 50.0))
    return out


def _heading(motion):
    """Unwrapped yaw (T,) of the pelvis forward axis (SMPL +z) in the world."""
    fwd = rot.quat_rotate(motion.joint_rot[:, 0], np.array([0.0, 0.0, 1.0]))
    return np.unwrap(np.arctan2(fwd[:, 1], fwd[:, 0]))


def test_files_are_amass_smplh_byte_format(clip_dir):
    root, paths = clip_dir
    assert 10 <= len(paths) <= 14
    assert sorted(os.listdir(root / "Synthetic")) == sorted(p.name for p in paths)  # no temp files left
    for p in paths:
        assert p.parent == root / "Synthetic" and p.name.endswith("_poses.npz")
        with np.load(p, allow_pickle=False) as f:
            assert sorted(f.files) == ["betas", "dmpls", "gender", "mocap_framerate", "poses", "trans"]
            t = f["poses"].shape[0]
            assert f["poses"].shape == (t, 156) and f["poses"].dtype == np.float64
            assert f["trans"].shape == (t, 3) and f["trans"].dtype == np.float64
            assert f["dmpls"].shape == (t, 8) and not f["dmpls"].any()
            np.testing.assert_array_equal(f["betas"], np.zeros(16))
            assert f["gender"].shape == () and str(f["gender"]) == "neutral"
            assert float(f["mocap_framerate"]) == 120.0
            assert 3.0 <= (t - 1) / 120.0 <= 8.0
            assert np.all(np.isfinite(f["poses"])) and not f["poses"][:, 66:].any()


def test_same_seed_same_bytes_other_seed_other_motion(clip_dir, tmp_path):
    _, paths = clip_dir
    again = generate_clips(tmp_path / "a", seed=0)
    assert [p.read_bytes() for p in again] == [p.read_bytes() for p in paths]
    other = generate_clips(tmp_path / "b", seed=1, specs=CLIP_SPECS[:1])
    assert other[0].read_bytes() != paths[0].read_bytes()


@pytest.mark.parametrize("name", [n for n, s in SPECS.items() if s.stepping])
def test_commanded_speed_and_turn_rate(motions, name):
    spec = SPECS[name]
    m, _ = motions[name]
    pelvis = m.joint_pos[:, 0]
    vel = np.gradient(pelvis[:, :2], 1.0 / m.fps, axis=0)
    yaw = _heading(m)
    # Velocity in the heading frame (pelvic rotation oscillates around the heading; it averages out).
    c, s = np.cos(yaw), np.sin(yaw)
    fwd, left = c * vel[:, 0] + s * vel[:, 1], -s * vel[:, 0] + c * vel[:, 1]
    speed = np.linalg.norm(vel, axis=1).mean()
    rate = np.polyfit(np.arange(m.num_frames) / m.fps, yaw, 1)[0]
    target = np.hypot(spec.speed, spec.lateral)
    log.info(
        "%s: speed %.3f m/s (target %.2f), yaw rate %.3f rad/s (target %.2f)", name, speed, target, rate, spec.yaw_rate
    )
    if target > 0:
        assert abs(speed - target) <= 0.15 * target
        assert abs(fwd.mean() - spec.speed) <= 0.15 * target and abs(left.mean() - spec.lateral) <= 0.15 * target
    else:
        assert speed < 0.15  # turning in place: only sway
    if spec.yaw_rate:
        assert abs(rate - spec.yaw_rate) <= 0.1 * abs(spec.yaw_rate)
    else:
        assert abs(rate) < 0.02


def test_cadence_rises_with_walking_speed(motions):
    def steps_per_second(m):
        ball = m.joint_pos[:, [J["left_foot"], J["right_foot"]], 2]
        planted = ball < 1e-6
        landings = np.sum(planted[1:] & ~planted[:-1])
        return landings / ((m.num_frames - 1) / m.fps)

    cad = [steps_per_second(motions[n][0]) for n in ("walk_0p5", "walk_1p0", "walk_1p4")]
    assert 1.4 < cad[0] < cad[1] < cad[2] < 2.3, cad


@pytest.mark.parametrize("name", sorted(SPECS))
def test_feet_grounded_planted_and_skate_free(motions, name):
    m120, m50 = motions[name]
    feet = m120.joint_pos[:, [J["left_ankle"], J["right_ankle"], J["left_foot"], J["right_foot"]]]
    lowest = feet[..., 2].min(axis=1)
    assert lowest.min() > -1e-9  # no penetration
    assert np.all(lowest < 1e-6)  # some foot point on the ground on every frame (walk duty > 0.5)
    # A ball of the foot on the ground does not move at all between consecutive grounded frames.
    ball = m120.joint_pos[:, [J["left_foot"], J["right_foot"]]]
    on = (ball[1:, :, 2] < 1e-9) & (ball[:-1, :, 2] < 1e-9)
    slide = np.linalg.norm(ball[1:, :, :2] - ball[:-1, :, :2], axis=-1)[on]
    assert on.sum() > 0.4 * on.size and slide.max() < 1e-9
    # the metric without the quality report's contact hysteresis (that one also counts the lift-off and
    # touch-down frames below 4.5 cm / 0.35 m/s as stance): this test is about planted feet
    strict = source_stance(m50, hold_height=STANCE_HEIGHT, hold_speed=STANCE_SPEED)
    skate = source_foot_skate(m50, strict)
    log.info(
        "%s: source foot skate %.2f cm/s (50 Hz), %.2f cm/s (120 Hz)", name, 100 * skate, 100 * source_foot_skate(m120)
    )
    assert skate <= 0.01


@pytest.mark.parametrize("name", ["walk_0p5", "walk_1p0", "walk_1p4"])
def test_gait_angles_are_human_like(clip_dir, name):
    root, _ = clip_dir
    poses = np.load(root / "Synthetic" / f"{name}_poses.npz")["poses"]
    knee = np.degrees(np.linalg.norm(poses[:, 3 * J["left_knee"] : 3 * J["left_knee"] + 3], axis=1))
    assert 45.0 < knee.max() < 80.0  # swing peak
    assert knee.min() < 8.0  # nearly straight at landing
    elbows = np.degrees(np.linalg.norm(poses[:, 3 * J["left_elbow"] : 3 * J["left_elbow"] + 3], axis=1))
    assert 10.0 < elbows.min() and elbows.max() < 45.0


def test_arms_counter_swing_the_legs(motions):
    m, _ = motions["walk_1p4"]
    pos = m.joint_pos
    yaw = _heading(m)
    fwd = lambda i, j: np.cos(yaw) * (pos[:, i, 0] - pos[:, j, 0]) + np.sin(yaw) * (pos[:, i, 1] - pos[:, j, 1])  # noqa: E731
    left_arm = fwd(J["left_wrist"], J["left_shoulder"])
    left_leg = fwd(J["left_ankle"], J["left_hip"])
    right_leg = fwd(J["right_ankle"], J["right_hip"])
    assert np.corrcoef(left_arm, left_leg)[0, 1] < -0.5 and np.corrcoef(left_arm, right_leg)[0, 1] > 0.5


@pytest.mark.parametrize("hand", ["left", "right"])
def test_reach_clips_reach_forward_side_and_up(motions, hand):
    m, _ = motions[f"reach_{hand}"]
    sign = 1.0 if hand == "left" else -1.0
    yaw = _heading(m)
    d = m.joint_pos[:, J[f"{hand}_wrist"]] - m.joint_pos[:, J[f"{hand}_shoulder"]]
    fwd = np.cos(yaw) * d[:, 0] + np.sin(yaw) * d[:, 1]
    side = sign * (-np.sin(yaw) * d[:, 0] + np.cos(yaw) * d[:, 1])
    assert fwd.max() > 0.38 and side.max() > 0.38 and d[:, 2].max() > 0.38
    other = "right" if hand == "left" else "left"
    d_other = m.joint_pos[:, J[f"{other}_wrist"]] - m.joint_pos[:, J[f"{other}_shoulder"]]
    assert d_other[:, 2].max() < -0.4  # the other arm hangs


def test_write_clip_is_atomic(tmp_path, monkeypatch):
    poses, trans = synthetic.synthesize(SPECS["stand"])
    target = tmp_path / "Synthetic" / "stand_poses.npz"

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError, match="disk full"):
        synthetic.write_clip(target, poses, trans)
    assert os.listdir(target.parent) == []
    monkeypatch.undo()
    assert synthetic.write_clip(target, poses, trans) == target
    assert Path(target).exists() and os.listdir(target.parent) == ["stand_poses.npz"]


def test_two_bone_ik_reaches_reachable_targets(rng):
    u1, u2 = np.array([0.03, -0.38, 0.0]), np.array([-0.01, -0.40, -0.04])
    hinge = np.array([1.0, 0.0, 0.0])
    n = 50
    r_parent = rot.axis_angle_to_matrix(0.3 * rng.normal(size=(n, 3)))
    root = rng.normal(size=(n, 3))
    direction = rng.normal(size=(n, 3))
    direction /= np.linalg.norm(direction, axis=1, keepdims=True)
    target = root + direction * rng.uniform(0.3, 0.75, size=(n, 1))
    pole = np.cross(direction, rng.normal(size=(n, 3)))
    r_local, angle, err = synthetic.two_bone_ik(r_parent, root, target, pole, u1, u2, hinge)
    r1 = r_parent @ r_local
    end = root + r1 @ u1 + (r1 @ rot.rotation_about(hinge, angle)) @ u2
    np.testing.assert_allclose(end, target, atol=1e-10)
    assert err.max() < 1e-10
    middle = root + r1 @ u1
    # The middle joint bends toward the pole.
    off = middle - root - np.sum((middle - root) * direction, 1, keepdims=True) * direction
    assert np.all(np.sum(off * pole, axis=1) > 0)
