"""kernels/smpl_fk.py: the loader's Warp kernels (slerp resampling, SMPL forward kinematics) against the
NumPy reference code they replace (amass._resample_axis_angle_numpy, smpl._forward_kinematics_numpy)."""

import numpy as np
import pytest

from warploco import rotations as rot
from warploco.imitation import amass, smpl
from warploco.kernels import smpl_fk


def _random_aa(rng, shape):
    """Axis-angle rotations with every branch: tiny angles (< 1e-4 rad, Taylor), angles near pi, and
    consecutive frames whose quaternions have negative dot products (the short-way flip)."""
    axis = rng.normal(size=shape + (3,))
    axis /= np.linalg.norm(axis, axis=-1, keepdims=True)
    angle = rng.uniform(0.0, np.pi, size=shape + (1,))
    angle[::7] = rng.uniform(0.0, 5e-5, size=angle[::7].shape)
    angle[3::11] = np.pi - rng.uniform(0.0, 1e-3, size=angle[3::11].shape)
    return axis * angle


def _rot_dist(a, b):
    """Largest rotation-angle difference [rad] between two axis-angle arrays (4 asin(chord / 2) of the
    closer of q, -q: accurate near 0, unlike arccos of the dot product)."""
    qa, qb = rot.axis_angle_to_quat(a), rot.axis_angle_to_quat(b)
    chord = np.minimum(np.linalg.norm(qa - qb, axis=-1), np.linalg.norm(qa + qb, axis=-1))
    return float(np.max(4.0 * np.arcsin(np.minimum(chord / 2.0, 1.0))))


@pytest.mark.parametrize("src_fps", [120.0, 60.0, 33.0])
def test_resample_matches_numpy_reference(rng, src_fps):
    aa = _random_aa(rng, (90, 21))
    idx = amass.resample_times(90, src_fps, 50.0)
    got = amass.resample_axis_angle(aa, idx)
    ref = amass._resample_axis_angle_numpy(aa, idx)
    assert got.shape == ref.shape == (idx.size, 21, 3)
    np.testing.assert_allclose(got, ref, rtol=0, atol=1e-12)
    on = np.flatnonzero(idx == np.floor(idx))  # output times on a source frame: the input bit for bit
    assert on.size >= 2 and np.array_equal(got[on], aa[idx[on].astype(int)])
    # root-only input (T, 3) keeps its shape
    np.testing.assert_allclose(amass.resample_axis_angle(aa[:, 0], idx), ref[:, 0], rtol=0, atol=1e-12)


def test_resample_is_a_slerp_not_a_copy(rng):
    """Baseline row: nearest-frame copies are far off the slerp midpoints; the kernel is not."""
    aa = _random_aa(rng, (40, 5))
    idx = np.arange(39) + 0.5
    got = amass.resample_axis_angle(aa, idx)
    ref = amass._resample_axis_angle_numpy(aa, idx)
    assert _rot_dist(got, ref) < 1e-9
    assert _rot_dist(aa[:-1], ref) > 0.1  # the parameter-free baseline fails the same check


def test_skeleton_fk_matches_numpy_reference(rng):
    skel = smpl.Skeleton.neutral()
    t = 64
    root = _random_aa(rng, (t,))
    body = _random_aa(rng, (t, 21))
    trans = rng.normal(size=(t, 3))
    pos, quat = smpl.forward_kinematics(skel, root, body, trans)
    pos0, quat0 = smpl._forward_kinematics_numpy(skel, root, body, trans)
    assert pos.shape == (t, 22, 3) and quat.shape == (t, 22, 4)
    np.testing.assert_allclose(pos, pos0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(quat, quat0, rtol=0, atol=1e-12)  # same sign convention: w >= 0
    assert np.all(quat[..., 0] >= 0.0)
    np.testing.assert_allclose(np.linalg.norm(quat, axis=-1), 1.0, atol=1e-14)
    np.testing.assert_array_equal(pos[:, 0], trans + skel.offsets[0])
    # a skeleton from other joints (not the neutral offsets) goes through the kernel's tables too
    other = smpl.Skeleton(offsets=skel.offsets * 1.1)
    np.testing.assert_allclose(
        smpl.forward_kinematics(other, root, body, trans)[0],
        smpl._forward_kinematics_numpy(other, root, body, trans)[0],
        rtol=0,
        atol=1e-12,
    )


def test_motion_from_clip_matches_reference_on_a_real_sample():
    """An AMASS file through load_clip + motion_from_clip equals the NumPy pipeline it replaced."""
    from pathlib import Path

    path = Path(__file__).resolve().parents[2] / "shared" / "data" / "amass" / "bounce_armswing_poses.npz"
    if not path.exists():
        pytest.skip(f"{path} not present")
    src = amass.load_clip(path, fps=float(np.load(path)["mocap_framerate"]))
    clip = amass.load_clip(path, fps=50.0)
    idx = amass.resample_times(src.num_frames, src.fps, 50.0)
    np.testing.assert_allclose(clip.body_pose, amass._resample_axis_angle_numpy(src.body_pose, idx), atol=1e-12)
    np.testing.assert_allclose(clip.root_orient, amass._resample_axis_angle_numpy(src.root_orient, idx), atol=1e-12)
    motion = smpl.motion_from_clip(clip)
    pos0, quat0 = smpl._forward_kinematics_numpy(smpl.Skeleton.neutral(), clip.root_orient, clip.body_pose, clip.trans)
    np.testing.assert_allclose(motion.joint_pos, pos0, rtol=0, atol=1e-12)
    np.testing.assert_allclose(motion.joint_rot, quat0, rtol=0, atol=1e-12)


def test_bad_input():
    aa = np.zeros((5, 2, 3))
    with pytest.raises(ValueError, match=r"aa must be \(T, J, 3\)"):
        smpl_fk.resample_axis_angle(np.zeros((5, 2)), [0], [1], [0.5])
    with pytest.raises(ValueError, match="frame indices outside"):
        smpl_fk.resample_axis_angle(aa, [0], [5], [0.5])
    parents = np.array(smpl.SMPL_PARENTS)
    with pytest.raises(ValueError, match="expected aa"):
        smpl_fk.skeleton_fk(parents, smpl.NEUTRAL_OFFSETS, np.zeros((4, 21, 3)), np.zeros((4, 3)))
    bad = parents.copy()
    bad[5] = 7
    with pytest.raises(ValueError, match="parents must"):
        smpl_fk.skeleton_fk(bad, smpl.NEUTRAL_OFFSETS, np.zeros((4, 22, 3)), np.zeros((4, 3)))
