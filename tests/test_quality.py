"""imitation/quality.py: the stance criterion, foot skate on the source's stance frames (not the robot's
own), the key-point errors to the IK targets and to the scaled human joints, the summary and table."""

import numpy as np
import pytest

from warploco import robot
from warploco.imitation import quality, retarget, smpl

FPS = 50.0
NAMES = tuple(k.name for k in retarget.H1_KEYPOINTS)
GROUND = robot.FOOT_CAPSULE_RADIUS


def _metrics(points, targets, stance, *, human=None, source_feet=None, q=None, lowest=None):
    t = points.shape[0]
    rng = robot.H1.joint_array("range")
    return quality.clip_metrics(
        q=np.zeros((t, rng.shape[0])) if q is None else q,
        points=points,
        targets=targets,
        human_targets=targets if human is None else human,
        stance=stance,
        source_feet_pos=np.zeros((t, 2, 3)) if source_feet is None else source_feet,
        lowest=np.zeros(t) if lowest is None else lowest,
        fps=FPS,
        joint_range=rng,
        point_names=NAMES,
    )


def _clip(t=101):
    """Key points and targets all still, the feet on the ground; returns (points, targets, foot indices)."""
    targets = np.zeros((t, len(NAMES), 3))
    targets[..., 2] = 1.0
    feet = {n: NAMES.index(n) for foot in quality.ROBOT_FOOT_POINTS for n in foot}
    targets[:, list(feet.values()), 2] = GROUND
    return targets.copy(), targets, feet


def test_stance_mask_needs_low_and_slow():
    t = np.arange(101) / FPS
    planted = np.zeros((101, 1, 3))
    assert quality.stance_mask(planted, FPS).all()
    assert quality.foot_skate(planted, FPS, quality.stance_mask(planted, FPS)) == 0.0
    sliding = np.stack([0.02 * t, np.zeros_like(t), np.full_like(t, 0.005)], -1)[:, None]
    assert quality.foot_skate(sliding, FPS, quality.stance_mask(sliding, FPS)) == pytest.approx(0.02)
    lifted = sliding.copy()
    lifted[50:, 0, 2] = 0.2  # above the height threshold for half the clip: those frames are not stance
    fast = np.stack([3.0 * t, np.zeros_like(t), np.zeros_like(t)], -1)[:, None]  # low but swinging
    both = np.concatenate([lifted, fast], axis=1)
    stance = quality.stance_mask(both, FPS)
    assert 45 <= stance[:, 0].sum() <= 51 and not stance[:, 1].any()
    assert quality.foot_skate(both, FPS, stance) == pytest.approx(0.02)
    assert quality.foot_skate(both, FPS, np.zeros((101, 2), dtype=bool)) == 0.0
    with pytest.raises(ValueError, match="foot_pos"):
        quality.foot_skate(np.zeros((1, 2, 3)), FPS, np.ones((1, 2), dtype=bool))
    with pytest.raises(ValueError, match="stance shape"):
        quality.foot_skate(both, FPS, np.ones((101, 1), dtype=bool))


def test_robot_foot_sliding_on_source_stance_is_skate():
    """The left foot is in stance in the source for the whole clip, but the robot's left foot (site and
    ball) slides along the floor at 0.5 m/s: that is 0.5 m/s of skate. The old metric, stance taken from
    the robot's own feet (low and slower than 0.2 m/s), never saw it."""
    points, targets, feet = _clip()
    t = np.arange(points.shape[0]) / FPS
    left = [feet["left_foot"], feet["left_ball"]]
    points[:, left, 0] += 0.5 * t[:, None]
    right = [feet["right_foot"], feet["right_ball"]]
    points[:, right, 0] += 3.0 * t[:, None]  # the right foot swings fast (and is not in stance): ignored
    points[:, right, 2] = targets[:, right, 2] = 0.2
    stance = np.zeros((points.shape[0], 2), dtype=bool)
    stance[:, 0] = True
    m = _metrics(points, targets, stance)
    assert m["foot_skate"] >= 0.4
    assert m["foot_skate"] == pytest.approx(0.5)
    robot_feet = points[:, left + right]
    assert quality.foot_skate(robot_feet, FPS, quality.stance_mask(robot_feet, FPS)) == 0.0  # circular: blind

    still = _metrics(targets, targets, stance)  # a robot that tracks the planted targets: no skate
    assert still["foot_skate"] == 0.0 and still["kp_err_max"] == 0.0


def test_foot_site_in_heel_rise_is_not_in_contact():
    """On source stance frames the ball always counts; the foot site only while its target is on the
    ground (in heel rise it rotates about the ball, off the floor)."""
    points, targets, feet = _clip(t=60)
    site = feet["left_foot"]
    stance = np.zeros((60, 2), dtype=bool)
    stance[:40, 0] = True
    targets[30:40, site, 2] = GROUND + 0.05  # heel rise: the site's target lifts 5 cm
    order = [feet[n] for foot in quality.ROBOT_FOOT_POINTS for n in foot]  # left site, ball, right site, ball
    contact = quality.foot_contacts(np.repeat(stance, 2, axis=1), targets[:, order])
    np.testing.assert_array_equal(contact[:, 0], np.arange(60) < 30)
    np.testing.assert_array_equal(contact[:, 1], stance[:, 0])
    assert not contact[:, 2:].any()
    points[30:40, site, 0] = np.arange(10) * 0.002  # moves 10 cm/s while lifted: not skate
    assert _metrics(points, targets, stance)["foot_skate"] == 0.0
    points[10:20, site, 0] = np.arange(10) * 0.002  # ... but 10 cm/s while flat is
    assert _metrics(points, targets, stance)["foot_skate"] > 0.005


def test_key_point_errors_to_targets_and_to_the_scaled_human():
    points, targets, _ = _clip(t=20)
    no_human = [i for i, k in enumerate(retarget.H1_KEYPOINTS) if k.human is None]
    human = targets + np.array([0.0, 0.1, 0.0])
    human[:, no_human] = np.nan
    points[:, no_human] += 1.0  # the foot sites are far off their human targets, which do not exist
    m = _metrics(points, targets, np.zeros((20, 2), dtype=bool), human=human)
    assert m["kp_err_human_mean"] == pytest.approx(0.1) and m["kp_err_human_max"] == pytest.approx(0.1)
    assert m["kp_err_mean"] == pytest.approx(len(no_human) * np.sqrt(3) / len(NAMES))
    assert m["kp_err_max"] == pytest.approx(np.sqrt(3))
    with pytest.raises(ValueError, match="no key point has a human target"):
        _metrics(points, targets, np.zeros((20, 2), dtype=bool), human=np.full_like(targets, np.nan))


def test_limits_penetration_and_source_skate():
    points, targets, _ = _clip(t=30)
    q = np.zeros((30, robot.NUM_JOINTS))
    knee = robot.JOINT_NAMES.index("left_knee")
    q[3, knee] = robot.H1.joint_array("range")[knee, 1] + 0.1
    feet = np.zeros((30, 2, 3))
    feet[:, 1, 0] = 0.1 * np.arange(30) / FPS  # the source's right ball slides at 0.1 m/s
    stance = np.ones((30, 2), dtype=bool)
    m = _metrics(points, targets, stance, q=q, source_feet=feet, lowest=np.linspace(0.01, -0.004, 30))
    assert m["limit_violations"] == 1 and m["limit_violation_max"] == pytest.approx(0.1)
    assert m["penetration"] == pytest.approx(0.004)
    assert m["source_foot_skate"] == pytest.approx(0.05)  # mean over both feet's stance frames


def test_source_foot_skate_of_a_motion():
    n = 51
    pos = np.zeros((n, smpl.NUM_JOINTS, 3))
    pos[:, smpl.JOINT_INDEX["left_foot"], 0] = 0.1 * np.arange(n) / FPS
    motion = smpl.HumanMotion("m", "m.npz", FPS, pos, np.zeros((n, smpl.NUM_JOINTS, 4)), np.zeros(16), "neutral")
    assert quality.source_stance(motion).all()
    assert quality.source_foot_skate(motion) == pytest.approx(0.05)
    assert quality.source_foot_skate(motion, speed=0.05) == 0.0  # the sliding foot is no longer "in stance"
    only_left = np.zeros((n, 2), dtype=bool)
    only_left[:, 0] = True
    assert quality.source_foot_skate(motion, only_left) == pytest.approx(0.1)


def test_summary_and_table():
    def clip(name, frames, err, human, skate):
        return {
            "name": name, "frames": frames, "scale": 1.0, "kp_err_mean": err, "kp_err_max": 2 * err,
            "kp_err_human_mean": human, "kp_err_human_max": 2 * human, "limit_violations": 0,
            "limit_violation_max": 0.0, "foot_skate": skate, "source_foot_skate": 0.0, "penetration": 0.0,
        }  # fmt: skip

    clips = [clip("a", 100, 0.01, 0.1, 0.01), clip("b", 300, 0.03, 0.2, 0.02)]
    s = quality.summarize(clips)
    assert s["frames"] == 400 and s["clips"] == 2
    assert s["kp_err_mean"] == pytest.approx(0.025) and s["kp_err_human_mean"] == pytest.approx(0.175)
    assert s["kp_err_human_max"] == pytest.approx(0.4) and s["foot_skate"] == pytest.approx(0.0175)
    text = quality.format_table({"clips": clips, "summary": s, "skipped": [{"source": "x.npz", "error": "bad"}]})
    lines = text.splitlines()
    assert "human err mean [m]" in lines[0] and "human err max [m]" in lines[0]
    assert lines[-2].split() == ["ALL", "400", "0.0250", "0.0600", "0.1750", "0.4000", "0", "0.0e+00", "0.0175",
                                 "0.0000", "0.0000"]  # fmt: skip
    assert lines[-1] == "skipped x.npz: bad"


def test_joint_jerk_at_the_output_rate_and_resampled(rng):
    """A cubic a t^3 has jerk 6a at any rate (30 Hz from 60 Hz lands on the same samples); a linear
    ramp has none; noise on a smooth path is what a jerk term must remove (the noisy baseline fails a
    bound that its smoothed copy meets)."""
    t = np.arange(121) / 60.0
    q = np.stack([0.5 * t**3, 2.0 * t], axis=-1)
    assert quality.joint_jerk(q, 60.0) == pytest.approx(0.5 * 6.0 * 0.5, rel=1e-9)  # mean over the 2 joints
    assert quality.joint_jerk(q, 60.0, rate=30.0) == pytest.approx(1.5, rel=1e-9)
    assert quality.joint_jerk(q[:, 1:], 60.0) == pytest.approx(0.0, abs=1e-6)
    assert quality.joint_jerk(q[:3], 60.0) == 0.0
    noisy = np.sin(t)[:, None] + rng.normal(scale=0.01, size=(t.size, 1))
    bound = 50.0
    assert quality.joint_jerk(noisy, 60.0, rate=30.0) > bound
    assert quality.joint_jerk(retarget.smooth(noisy, 3.0), 60.0, rate=30.0) < bound
    with pytest.raises(ValueError, match="q"):
        quality.joint_jerk(np.zeros(5), 60.0)


def test_near_floor_skate_counts_the_robots_low_feet():
    """Near-floor frames are the robot's own (no source stance): a foot sliding on the floor at 0.8 m/s
    counts whole (share > 0.5 m/s = 1, > 1 m/s = 0), a foot swinging fast 10 cm up does not, a planted
    foot adds zeros."""
    n = 51
    t = np.arange(n) / FPS
    slide = np.stack([0.8 * t, np.zeros(n), np.full(n, GROUND + 0.01)], -1)
    swing = np.stack([3.0 * t, np.zeros(n), np.full(n, GROUND + 0.1)], -1)
    planted = np.tile([0.0, 0.3, GROUND], (n, 1))
    m = quality.near_floor_skate(np.stack([slide, swing], 1), FPS)
    assert m["skate_floor_mean"] == pytest.approx(0.8) and m["skate_share_0p5"] == 1.0 and m["skate_share_1p0"] == 0.0
    m = quality.near_floor_skate(np.stack([slide, swing, planted], 1), FPS)
    assert m["skate_floor_mean"] == pytest.approx(0.4) and m["skate_share_0p5"] == pytest.approx(0.5)
    assert m["skate_floor_median"] == pytest.approx(0.4)
    assert quality.near_floor_skate(swing[:, None], FPS)["skate_floor_mean"] == 0.0
    with pytest.raises(ValueError, match="foot_pos"):
        quality.near_floor_skate(np.zeros((1, 1, 3)), FPS)


def test_stance_hysteresis_keeps_a_fast_contact_whole():
    """A planted ball whose speed blips to 0.3 m/s for two frames mid-stance (fast footwork, capture
    noise) stays one contact with hysteresis; the plain thresholds (the baseline) split it in two. A
    foot that is low but always moving at 0.3 m/s never starts a contact."""
    n = 60
    x = np.zeros(n)
    x[30:] = 0.3 * 2 / FPS  # the ball jumps 1.2 cm over frames 29-30 (0.3 m/s central differences)
    ball = np.stack([x, np.zeros(n), np.zeros(n)], -1)[:, None]
    plain = quality.stance_mask(ball, FPS, hold_height=0.0, hold_speed=0.0)
    assert len(quality._runs(plain[:, 0])) == 2
    hyst = quality.stance_mask(ball, FPS)
    assert len(quality._runs(hyst[:, 0])) == 1 and hyst.all()
    creep = np.stack([0.3 * np.arange(n) / FPS, np.zeros(n), np.zeros(n)], -1)[:, None]
    assert not quality.stance_mask(creep, FPS).any()
    np.testing.assert_array_equal(quality.hysteresis(np.array([[0], [1], [0], [0]]), np.array([[1], [1], [1], [0]])),
                                  [[1], [1], [1], [0]])  # fmt: skip


def test_running_min_equals_the_sliding_window_min(rng):
    """The two-pass block running minimum (floor_level's) against NumPy's sliding-window view, with inf
    entries (floor_level's non-slow frames), windows of 1 row, of the whole array, and in between."""
    for n, w in ((5, 5), (6, 5), (101, 101), (300, 101), (301, 3), (40, 1)):
        x = rng.normal(size=(n, 2))
        x[rng.random(x.shape) < 0.3] = np.inf
        want = np.lib.stride_tricks.sliding_window_view(x, w, axis=0).min(axis=-1)
        np.testing.assert_array_equal(quality.running_min(x, w), want)
    with pytest.raises(ValueError, match="fewer than the window"):
        quality.running_min(np.zeros((3, 1)), 4)
