"""imitation/retarget.py: shape fit and targets, contacts, smoothing, and the acceptance numbers on the
synthetic set (run with ``-s`` to see the quality table)."""

import numpy as np
import pytest

from warploco import robot
from warploco import rotations as rot
from warploco.imitation import amass, quality, retarget, smpl, synthetic
from warploco.kernels import fk


def _standing_t_pose(n=6, yaw=0.7, fps=50.0):
    """A human standing still in the SMPL rest pose (T-pose), facing ``yaw``."""
    r = rot.quat_to_matrix(rot.axis_angle_to_quat(np.array([0.0, 0.0, yaw]))) @ smpl.SMPL_TO_ROBOT
    root = np.tile(rot.matrix_to_axis_angle(r), (n, 1))
    skel = smpl.Skeleton.neutral()
    pos, quat = smpl.forward_kinematics(skel, root, np.zeros((n, 21, 3)), np.tile([1.0, 2.0, 0.9], (n, 1)))
    return smpl.HumanMotion("tpose", "tpose.npz", fps, pos, quat, np.zeros(16), "neutral"), yaw


@pytest.fixture(scope="module")
def model(cpu):
    return retarget.ik_model(device=cpu)


def test_scale_is_the_leg_length_ratio(model):
    rest = retarget.robot_rest_keypoints(model)
    human = smpl.rest_pose_positions(smpl.Skeleton.neutral())
    s = retarget.fit_scale(human, rest)
    j = smpl.JOINT_INDEX
    names = model.point_names
    for side in ("left", "right"):
        h = np.linalg.norm(human[j[f"{side}_ankle"]] - human[j[f"{side}_hip"]])
        r = np.linalg.norm(rest[names.index(f"{side}_ankle")] - rest[names.index(f"{side}_hip")])
        assert abs(s * h - r) / r < 0.02
    assert 1.0 < s < 1.1


def test_rest_pose_targets_are_the_robot_t_pose(cpu, model):
    """A human in the SMPL rest pose gives targets that are the H1's T-pose key points (re-posed
    rigidly), and the IK puts the H1 in that T-pose. The scaled human targets are the human's own
    rest joints, scaled about the pelvis, shifted by the same grounding as the targets."""
    motion, yaw = _standing_t_pose()
    rest = retarget.robot_rest_keypoints(model)
    human_rest = smpl.rest_pose_positions(smpl.Skeleton.neutral())
    s = retarget.fit_scale(human_rest, rest)
    t = retarget.build_targets(motion, rest, s)
    rz = rot.axis_angle_to_quat(np.array([0.0, 0.0, yaw]))
    rel = t.pos - t.pos[:, :1]
    np.testing.assert_allclose(rel, np.broadcast_to(rot.quat_rotate(rz, rest), rel.shape), atol=1e-9)
    np.testing.assert_allclose(np.abs(rot.quat_mul(rot.quat_conj(rz), t.root_quat[0]))[0], 1.0, atol=1e-9)
    balls = [model.point_names.index(n) for n in ("left_ball", "right_ball")]
    np.testing.assert_allclose(t.pos[:, balls, 2], robot.FOOT_CAPSULE_RADIUS, atol=1e-9)
    assert t.stance.shape == (motion.num_frames, 2) and t.stance.all()  # standing still: both feet in stance

    names = model.point_names
    with_human = [i for i, k in enumerate(retarget.H1_KEYPOINTS) if k.human is not None]
    without = sorted(set(range(len(names))) - set(with_human))
    assert [names[i] for i in without] == ["left_foot", "right_foot"]  # the foot sites have no SMPL joint
    assert np.isnan(t.human_pos[:, without]).all() and np.isfinite(t.human_pos[:, with_human]).all()
    np.testing.assert_allclose(t.human_pos[:, 0], t.pos[:, 0], atol=1e-9)  # same pelvis path, same grounding
    j = [smpl.JOINT_INDEX[retarget.H1_KEYPOINTS[i].human] for i in with_human]
    want = rot.quat_rotate(rz, s * (human_rest[j] - human_rest[smpl.JOINT_INDEX["pelvis"]]))
    np.testing.assert_allclose(t.human_pos[:, with_human] - t.human_pos[:, :1], np.broadcast_to(want, (6, *want.shape)),
                               atol=1e-9)  # fmt: skip
    # The bodies differ: the H1's hips are 17 cm below its pelvis origin, the scaled human's 9 cm.
    hip = names.index("left_hip")
    assert 0.07 < t.human_pos[0, hip, 2] - t.pos[0, hip, 2] < 0.09

    res = retarget.retarget_motions([motion], device=cpu)
    lib = res.library
    t_pose = np.zeros(robot.NUM_JOINTS)
    for name, val in retarget.T_POSE.items():
        t_pose[robot.JOINT_NAMES.index(name)] = val
    np.testing.assert_allclose(lib.q, np.broadcast_to(t_pose, lib.q.shape), atol=0.05)
    clip = res.report["clips"][0]
    assert clip["kp_err_max"] < 5e-3
    assert clip["penetration"] < 1e-3
    assert clip["foot_skate"] < 1e-3 and clip["source_foot_skate"] == 0.0
    # Measured against the scaled human, the error is the difference in build (module docstring of quality).
    assert 0.05 < clip["kp_err_human_mean"] < clip["kp_err_human_max"] < 0.2


def test_smooth_keeps_linear_trends_and_damps_noise(rng):
    t = np.arange(50, dtype=np.float64)[:, None]
    line = 0.3 * t - 2.0
    np.testing.assert_allclose(retarget.smooth(line, 1.5), line, atol=1e-12)
    noisy = line + rng.normal(scale=0.1, size=line.shape)
    rms = lambda x: float(np.sqrt(np.mean(x**2)))  # noqa: E731
    inner = slice(5, -5)  # odd reflection pins the end values
    assert rms((retarget.smooth(noisy, 1.5) - line)[inner]) < 0.6 * rms((noisy - line)[inner])
    np.testing.assert_array_equal(retarget.smooth(line, 0.0), line)


@pytest.fixture(scope="module")
def synthetic_set(tmp_path_factory):
    root = tmp_path_factory.mktemp("amass")
    return root, synthetic.generate_clips(root, seed=0)


def test_stance_balls_locked_on_the_ground(synthetic_set, model):
    root, paths = synthetic_set
    motion = smpl.motion_from_clip(amass.load_clip(root / "Synthetic" / "walk_1p0_poses.npz", root=root))
    rest = retarget.robot_rest_keypoints(model)
    t = retarget.build_targets(motion, rest, 1.03)
    targets, weights, stance = t.pos, t.weight, t.stance
    src = motion.joint_pos[:, [smpl.JOINT_INDEX["left_foot"], smpl.JOINT_INDEX["right_foot"]]]
    np.testing.assert_array_equal(stance, quality.stance_mask(src, motion.fps, height=0.03, speed=0.2))
    runs = 0
    for f, side in enumerate(("left", "right")):
        b = model.point_names.index(f"{side}_ball")
        for s0, s1 in quality._runs(stance[:, f]):
            np.testing.assert_allclose(targets[s0:s1, b], np.broadcast_to(targets[s0, b], (s1 - s0, 3)), atol=1e-9)
            assert abs(targets[s0, b, 2] - robot.FOOT_CAPSULE_RADIUS) < 1e-9
            assert np.all(weights[s0:s1, b] > weights[s0:s1, 0])
            runs += 1
    assert runs >= 6  # a 6 s walk has several steps per foot


def test_retarget_synthetic_set_meets_acceptance(synthetic_set, cpu, model):
    """Issue 4 acceptance on the synthetic set: mean key-point error <= 5 cm, 0 joint-limit violations,
    foot skate <= 3 cm/s on the source's stance frames (source skate beside it), penetration <= 1 cm.
    The error to the scaled human joints (not the IK's targets) is printed beside the primary one."""
    root, paths = synthetic_set
    res = retarget.retarget_files(paths, amass_root=root, device=cpu)
    print("\n" + quality.format_table(res.report))
    assert not res.report["skipped"]
    clips = res.report["clips"]
    assert len(clips) == len(paths) == res.library.num_clips
    s = res.report["summary"]
    assert s["kp_err_mean"] <= 0.05
    assert s["limit_violations"] == 0 and s["limit_violation_max"] == 0.0
    for c in clips:
        assert c["kp_err_mean"] <= 0.05, c["name"]
        assert c["foot_skate"] <= 0.03, c["name"]
        assert c["penetration"] <= 0.01, c["name"]
    for c in clips:
        assert c["kp_err_mean"] < c["kp_err_human_mean"] < 0.15, c["name"]
    lib = res.library
    lo, hi = robot.H1.joint_array("range").T
    assert np.all(lib.q >= lo) and np.all(lib.q <= hi)
    for key in ("foot_skate", "source_foot_skate", "kp_err_human_mean", "kp_err_human_max"):
        np.testing.assert_allclose(lib.metrics[key], [c[key] for c in clips])
    assert lib.fps == 50.0 and lib.num_frames == sum(c["frames"] for c in clips)

    # The reported skate is the robot's foot speed on contact frames taken from the *source* (its stance,
    # the targets' heights): recompute it for a walk from the library (robot FK) and build_targets.
    i = [c["name"] for c in clips].index("Synthetic/walk_1p4_poses")
    motion = smpl.motion_from_clip(amass.load_clip(root / "Synthetic" / "walk_1p4_poses.npz", root=root))
    t = retarget.build_targets(motion, retarget.robot_rest_keypoints(model), clips[i]["scale"])
    f = lib.clip_slice(i)
    pts = fk.fk_numpy(model, np.concatenate([lib.root_pos[f], lib.root_quat[f], lib.q[f]], axis=1))[2]
    feet = [model.point_names.index(n) for n in ("left_foot", "left_ball", "right_foot", "right_ball")]
    contact = quality.foot_contacts(np.repeat(t.stance, 2, axis=1), t.pos[:, feet])
    skate = quality.foot_skate(pts[:, feet], lib.fps, contact)
    # the library stores float32 poses: frame-to-frame differences of their FK agree to ~0.01 cm/s; the
    # report's contacts also see the targets' grounding lift (a few frames), which build_targets lacks
    assert skate == pytest.approx(clips[i]["foot_skate"], rel=1e-3, abs=5e-4)
    assert contact[:, [1, 3]].sum() == t.stance.sum()  # the balls count on every source stance frame
    assert 0.7 * t.stance.sum() < contact[:, [0, 2]].sum() < t.stance.sum()  # the sites not in heel rise


def test_a_bad_clip_is_skipped_unless_strict(cpu):
    good, _ = _standing_t_pose(n=4)
    bad, _ = _standing_t_pose(n=4)
    bad.source, bad.name = "bad.npz", "bad"
    bad.joint_pos[2, 5] = np.nan
    res = retarget.retarget_motions([bad, good], device=cpu)
    assert [c["name"] for c in res.report["clips"]] == ["tpose"]
    assert res.report["skipped"][0]["source"] == "bad.npz" and "NaN" in res.report["skipped"][0]["error"]
    assert res.library.num_clips == 1
    with pytest.raises(ValueError, match="bad.npz: field 'joint_pos'"):
        retarget.retarget_motions([bad, good], device=cpu, strict=True)
    with pytest.raises(ValueError, match="no clips"):
        retarget.retarget_motions([], device=cpu)
    with pytest.raises(ValueError, match="empty clip list"):
        retarget.retarget_files([], device=cpu)


def test_body_model_skeleton_sets_the_scale_per_clip(synthetic_set, tmp_path, cpu):
    """With a body model, each clip's skeleton comes from its betas, and the scale is fitted per clip:
    a subject 10 % larger (betas[0] = 1 on a model whose first shape direction scales it) gets a
    scale 10 % smaller."""
    root, _ = synthetic_set
    joints = smpl.rest_joint_positions(smpl.Skeleton.neutral())
    shapedirs = np.zeros((smpl.NUM_JOINTS, 3, 16))
    shapedirs[:, :, 0] = 0.1 * joints
    model_path = tmp_path / "body_model.npz"
    np.savez(model_path, J_regressor=np.eye(smpl.NUM_JOINTS), v_template=joints, shapedirs=shapedirs)
    src = root / "Synthetic" / "stand_poses.npz"
    with np.load(src) as d:
        fields = dict(d)
    fields["betas"] = np.zeros(16)
    fields["betas"][0] = 1.0
    big = tmp_path / "big_poses.npz"
    np.savez(big, **fields)
    res = retarget.retarget_files([src, big], amass_root=root, device=cpu, body_model=model_path)
    s_neutral, s_big = (c["scale"] for c in res.report["clips"])
    neutral = retarget.fit_scale(
        smpl.rest_pose_positions(smpl.Skeleton.neutral()), retarget.robot_rest_keypoints(retarget.ik_model())
    )
    assert s_neutral == pytest.approx(neutral, rel=1e-9)
    assert s_big == pytest.approx(neutral / 1.1, rel=1e-9)
    with pytest.raises(ValueError, match="body model"):
        retarget.retarget_files([src], device=cpu, body_model=tmp_path / "missing.npz")


def test_real_clips_meet_the_issue_8_gates(cpu):
    """Issue 8 acceptance on the committed CMU clips and (when ../shared/data/amass is present; the AMASS
    licence forbids committing them) the two real AMASS samples: mean key-point error <= 2 cm, no limit
    violation, penetration <= 1 cm, foot skate <= 1.5 x the source's + 1 cm/s, root path <= 5 cm,
    heading <= 5 deg."""
    from pathlib import Path

    repo = Path(__file__).resolve().parents[1]
    paths = sorted((repo / "assets" / "motions" / "cmu").glob("*.bvh"))
    amass_dir = repo.parent / "shared" / "data" / "amass"
    paths += sorted(amass_dir.glob("*_poses.npz"))
    if len(paths) < 4:
        pytest.skip(f"the AMASS samples are not in {amass_dir} (not redistributable); CMU clips only")
    res = retarget.retarget_files(paths, device=cpu, strict=True)
    print("\n" + quality.format_table(res.report))
    for c in res.report["clips"]:
        assert c["kp_err_mean"] <= 0.02, c["name"]
        assert c["limit_violations"] == 0 and c["penetration"] <= 0.01, c["name"]
        assert c["foot_skate"] <= 1.5 * c["source_foot_skate"] + 0.01, c["name"]
        assert c["root_path_err"] <= 0.05 and c["heading_err"] <= 5.0, c["name"]
        # issue 21: the public H1 retarget's near-floor skate (mean 0.47 m/s, 13.4 % of near-floor foot
        # frames faster than 1 m/s) on every clip, and every clip under 2 cm
        assert c["kp_err_mean"] < 0.02, c["name"]
        assert c["skate_floor_mean"] <= 0.47 and c["skate_share_1p0"] <= 0.134, c["name"]


def test_polish_pass_lowers_the_joint_jerk(cpu):
    """The jerk term (smoothing + IK pulled toward the smooth path, then the jerk-penalised fit) on the
    committed CMU walk: joint jerk at 30 Hz under the public H1 retarget's 346 rad/s^3, key points
    still < 2 cm. The baseline (no temporal smoothing at all: frames solved independently) fails that bound."""
    import dataclasses
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "assets" / "motions" / "cmu" / "cmu_02_01_walk.bvh"
    res = retarget.retarget_files([path], device=cpu, strict=True)
    raw = dataclasses.replace(retarget.RetargetConfig(), smooth_sigma=0.0, polish_passes=0, jerk_cutoff=0.0)
    base = retarget.retarget_files([path], device=cpu, strict=True, config=raw)
    c, b = res.report["clips"][0], base.report["clips"][0]
    print(f"\njerk at 30 Hz: {c['jerk_30hz']:.0f} rad/s^3 (no smoothing: {b['jerk_30hz']:.0f})")
    assert c["jerk_30hz"] <= 346.0 < b["jerk_30hz"]
    assert c["kp_err_mean"] < 0.02 and c["limit_violations"] == 0


def test_jerk_term_brings_the_start_walk_stop_clip_under_the_unitree_jerk(cpu):
    """Issue 21 on the committed CMU start-walk-stop clip (the real clip whose polish pass alone leaves
    it at ~400 rad/s^3): with the jerk-penalised fit (``jerk_cutoff``) its joint jerk at 30 Hz is
    under the public H1 retarget's 346 rad/s^3 with the key points < 2 cm, no limit violation, no
    penetration and the near-floor skate under the Unitree figures (mean 0.47 m/s); the same pipeline
    without it (``jerk_cutoff=0``, the baseline row) is over 346."""
    import dataclasses
    from pathlib import Path

    path = Path(__file__).resolve().parents[1] / "assets" / "motions" / "cmu" / "cmu_131_01_start_walk_stop_3dsmax.bvh"
    res = retarget.retarget_files([path], device=cpu, strict=True)
    off = dataclasses.replace(retarget.RetargetConfig(), jerk_cutoff=0.0)
    base = retarget.retarget_files([path], device=cpu, strict=True, config=off)
    c, b = res.report["clips"][0], base.report["clips"][0]
    print(f"\ncmu_131 jerk at 30 Hz: {c['jerk_30hz']:.0f} rad/s^3, kp {100 * c['kp_err_mean']:.2f} cm"
          f" (no jerk fit: {b['jerk_30hz']:.0f}, {100 * b['kp_err_mean']:.2f} cm)")  # fmt: skip
    assert c["jerk_30hz"] <= 346.0 < b["jerk_30hz"]
    assert c["kp_err_mean"] < 0.02 and c["limit_violations"] == 0 and c["penetration"] <= 0.01
    assert c["skate_floor_mean"] <= 0.47 and c["skate_share_0p5"] <= b["skate_share_0p5"] + 0.01
    lo, hi = robot.H1.joint_array("range").T
    assert np.all(res.library.q >= lo) and np.all(res.library.q <= hi)


def test_trunk_lean_goes_to_the_pelvis_not_its_twist():
    """The pelvis takes the swing of the chest (pitch / roll of its up axis) but not the twist about it
    (left to the torso yaw joint); share 0 keeps the human pelvis."""
    pelvis = rot.axis_angle_to_quat(np.array([[0.0, 0.3, 0.0]]))  # SMPL frame: y up, a 0.3 rad turn
    pitch = rot.axis_angle_to_quat(np.array([[np.pi / 4, 0.0, 0.0]]))  # 45 deg forward about SMPL x
    twist = rot.axis_angle_to_quat(np.array([[0.0, 0.5, 0.0]]))
    chest = rot.quat_mul(pelvis, rot.quat_mul(pitch, twist))
    got = retarget.trunk_pelvis_rotation(pelvis, chest)
    want = rot.quat_mul(pelvis, pitch)
    assert abs(float(np.sum(got * want))) == pytest.approx(1.0, abs=1e-9)
    np.testing.assert_allclose(retarget.trunk_pelvis_rotation(pelvis, chest, 0.0), pelvis, atol=1e-12)


def test_stooped_walk_meets_the_2cm_gate(tmp_path, cpu):
    """A synthetic walk with the trunk pitched 45 deg (the H1 has no torso pitch joint): the lean goes to
    the pelvis and the hips, and the mean key-point error stays < 2 cm with no limit violation and no
    penetration > 1 cm. The baseline row (trunk_to_pelvis=0: the pelvis follows the human pelvis, the
    shoulders are out of reach) is several times worse."""
    import dataclasses
    import math

    spec = synthetic.ClipSpec("stooped_walk", 3.0, speed=0.8, trunk_pitch=math.pi / 4)
    poses, trans = synthetic.synthesize(spec, seed=0)
    path = synthetic.write_clip(tmp_path / "Synthetic" / "stooped_walk_poses.npz", poses, trans)
    res = retarget.retarget_files([path], amass_root=tmp_path, device=cpu, strict=True)
    upright = dataclasses.replace(retarget.RetargetConfig(), trunk_to_pelvis=0.0)
    base = retarget.retarget_files([path], amass_root=tmp_path, device=cpu, strict=True, config=upright)
    c, b = res.report["clips"][0], base.report["clips"][0]
    print(f"\nstooped walk: kp err {100 * c['kp_err_mean']:.2f} cm (baseline {100 * b['kp_err_mean']:.2f} cm)")
    assert c["kp_err_mean"] < 0.02 and c["limit_violations"] == 0 and c["penetration"] <= 0.01
    assert b["kp_err_mean"] > 3.0 * c["kp_err_mean"]
    # the pelvis pitches forward with the trunk: the robot's pelvis up axis leans ~45 deg on average
    up = rot.quat_rotate(res.library.root_quat, np.array([0.0, 0.0, 1.0]))
    assert 35.0 < np.degrees(np.arccos(np.clip(up[:, 2], -1, 1))).mean() < 55.0
