"""SMPL skeleton, forward kinematics (AMASS semantics), body-model skeletons, rotation helpers."""

from __future__ import annotations

import numpy as np
import pytest

from warploco import rotations as rot
from warploco.imitation import smpl
from warploco.imitation.amass import AmassClip
from warploco.imitation.smpl import (
    NEUTRAL_OFFSETS,
    SMPL_JOINT_NAMES,
    SMPL_PARENTS,
    BodyModelError,
    HumanMotion,
    Skeleton,
    forward_kinematics,
    motion_from_clip,
    rest_pose_positions,
)

# The fact sheet (shared/reference/README.md), copied here independently of the module.
FACT_NAMES = (
    "pelvis left_hip right_hip spine1 left_knee right_knee spine2 left_ankle right_ankle spine3 left_foot "
    "right_foot neck left_collar right_collar head left_shoulder right_shoulder left_elbow right_elbow "
    "left_wrist right_wrist"
).split()
FACT_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19]
FACT_OFFSETS = np.array(
    [
        [-0.00179506, -0.22333345, 0.02821913],
        [0.06951974, -0.09140623, -0.00681534],
        [-0.06767048, -0.09052168, -0.00431982],
        [-0.00253286, 0.10896323, -0.02669631],
        [0.03427655, -0.3751986, -0.0044958],
        [-0.03829005, -0.38256901, -0.00885003],
        [0.00548703, 0.13518043, 0.00109247],
        [-0.0135957, -0.39796036, -0.04369333],
        [0.01577377, -0.39841465, -0.0423118],
        [0.001457, 0.05292223, 0.02542457],
        [0.02635814, -0.05579088, 0.1192884],
        [-0.02537175, -0.04814396, 0.12334795],
        [-0.00277839, 0.21387036, -0.04285703],
        [0.07884474, 0.1217493, -0.03408961],
        [-0.08175919, 0.11883283, -0.03861529],
        [0.00515184, 0.06496961, 0.05134897],
        [0.09097693, 0.0304689, -0.00886815],
        [-0.09601238, 0.03255117, -0.00914307],
        [0.25961225, -0.01277206, -0.02745644],
        [-0.25374196, -0.01332922, -0.02140098],
        [0.24923363, 0.00898603, -0.00117092],
        [-0.25529808, 0.00777229, -0.00555919],
    ]
)


def _cumulative(offsets):
    pos = np.zeros((22, 3))
    for i in range(22):
        pos[i] = offsets[i] + (pos[FACT_PARENTS[i]] if i else 0.0)
    return pos


def test_tree_and_neutral_offsets_are_the_fact_sheet():
    assert list(SMPL_JOINT_NAMES) == FACT_NAMES
    assert list(SMPL_PARENTS) == FACT_PARENTS
    np.testing.assert_array_equal(NEUTRAL_OFFSETS, FACT_OFFSETS)
    assert not NEUTRAL_OFFSETS.flags.writeable


def test_fk_of_the_neutral_skeleton_at_zero_pose_reproduces_the_fact_sheet_positions():
    t = 3
    trans = np.array([[0.0, 0.0, 0.0], [1.0, -2.0, 0.5], [0.3, 0.2, 0.1]])
    pos, quat = forward_kinematics(Skeleton.neutral(), np.zeros((t, 3)), np.zeros((t, 21, 3)), trans)
    expected = _cumulative(FACT_OFFSETS)
    np.testing.assert_allclose(pos, expected[None] + trans[:, None], atol=1e-12)
    np.testing.assert_allclose(quat, np.broadcast_to([1.0, 0, 0, 0], (t, 22, 4)), atol=1e-15)
    # Spot-check embedded numbers: left ankle = J0 + left_hip + left_knee + left_ankle offsets.
    np.testing.assert_allclose(pos[0, 7], [0.08840553, -1.08789864, -0.02678534], atol=1e-8)
    # Right wrist: J0 + spine1 + spine2 + spine3 + right_collar + right_shoulder + right_elbow + right_wrist.
    np.testing.assert_allclose(pos[0, 21], [-0.6841955, 0.21955951, -0.04667867], atol=1e-8)


def test_root_orientation_pivots_about_j0_and_trans_is_added_unrotated():
    """AMASS: pelvis = trans + J0 whatever the root orientation; y-up -> z-up by root_orient."""
    skel = Skeleton.neutral()
    up = np.array([[np.pi / 2, 0.0, 0.0]])  # +90 deg about x: SMPL y (up) -> world z
    trans = np.array([[0.5, 0.25, 1.0]])
    pos, quat = forward_kinematics(skel, up, np.zeros((1, 21, 3)), trans)
    j0 = FACT_OFFSETS[0]
    np.testing.assert_allclose(pos[0, 0], trans[0] + j0, atol=1e-12)
    rest = _cumulative(FACT_OFFSETS)
    r = rot.axis_angle_to_matrix(up[0])
    np.testing.assert_allclose(pos[0], trans[0] + j0 + (rest - j0) @ r.T, atol=1e-12)
    assert pos[0, 15, 2] > pos[0, 0, 2] + 0.4 > pos[0, 10, 2] + 0.4  # head up, feet down: z up
    np.testing.assert_allclose(quat[0], np.broadcast_to(rot.axis_angle_to_quat(up[0]), (22, 4)), atol=1e-12)


def _fk_reference(offsets, root, body, trans):
    """Per-frame FK with Rodrigues' formula, written independently of the module."""

    def rodrigues(a):
        th = np.linalg.norm(a)
        if th < 1e-12:
            return np.eye(3)
        k = a / th
        kx = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
        return np.eye(3) + np.sin(th) * kx + (1 - np.cos(th)) * kx @ kx

    out = np.zeros((len(root), 22, 3))
    for f in range(len(root)):
        glob = [None] * 22
        for i in range(22):
            local = rodrigues(root[f] if i == 0 else body[f, i - 1])
            if i == 0:
                glob[0], out[f, 0] = local, trans[f] + offsets[0]
            else:
                p = FACT_PARENTS[i]
                glob[i] = glob[p] @ local
                out[f, i] = out[f, p] + glob[p] @ offsets[i]
    return out, glob


def test_fk_matches_an_independent_reference_on_random_poses(rng):
    root, body, trans = rng.normal(size=(5, 3)), 0.7 * rng.normal(size=(5, 21, 3)), rng.normal(size=(5, 3))
    pos, quat = forward_kinematics(Skeleton.neutral(), root, body, trans)
    ref, glob_last = _fk_reference(FACT_OFFSETS, root, body, trans)
    np.testing.assert_allclose(pos, ref, atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(quat[-1]), np.stack(glob_last), atol=1e-12)
    assert np.allclose(np.linalg.norm(quat, axis=-1), 1.0)


def test_fk_rejects_bad_shapes():
    with pytest.raises(ValueError, match="body_pose"):
        forward_kinematics(Skeleton.neutral(), np.zeros((2, 3)), np.zeros((2, 22, 3)), np.zeros((2, 3)))


def test_rest_pose_positions_in_the_robot_frame():
    p = rest_pose_positions(Skeleton.neutral())
    rest = _cumulative(FACT_OFFSETS)
    np.testing.assert_allclose(p, (rest - rest[0])[:, [2, 0, 1]], atol=1e-15)  # (x, y, z) = (z_s, x_s, y_s)
    assert np.all(p[0] == 0.0)
    assert p[15, 2] > 0.5 and p[7, 2] < -0.8  # head up, ankles down
    assert p[1, 1] > 0 > p[2, 1] and p[20, 1] > 0.5 > -0.5 > p[21, 1]  # left is +y
    assert p[10, 0] > p[7, 0] + 0.1  # toes forward (+x)


def _fake_body_model(path, rng, *, n_joints=52, n_verts=80, n_betas=10, **over):
    v_template = rng.normal(size=(n_verts, 3))
    shapedirs = 0.01 * rng.normal(size=(n_verts, 3, n_betas))
    jreg = rng.uniform(size=(n_joints, n_verts))
    jreg /= jreg.sum(axis=1, keepdims=True)
    kintree = np.zeros((2, n_joints), dtype=np.int64)
    kintree[0, :22] = FACT_PARENTS
    kintree[0, 0] = 4294967295
    kintree[1] = np.arange(n_joints)
    fields = dict(J_regressor=jreg, v_template=v_template, shapedirs=shapedirs, kintree_table=kintree)
    fields.update(over)
    np.savez(path, **{k: v for k, v in fields.items() if v is not None})
    return path, fields


def test_skeleton_from_body_model_regresses_joints_for_betas(tmp_path, rng):
    path, f = _fake_body_model(tmp_path / "smplh_neutral.npz", rng)
    betas = np.linspace(-2, 2, 16)  # longer than the model's 10 directions: only zeros may be dropped
    betas[10:] = 0.0
    skel = Skeleton.from_body_model(path, betas)
    joints = f["J_regressor"][:22] @ (f["v_template"] + f["shapedirs"] @ betas[:10])
    np.testing.assert_allclose(smpl.rest_joint_positions(skel), joints, atol=1e-12)
    np.testing.assert_allclose(skel.offsets[4], joints[4] - joints[1], atol=1e-12)
    zero = Skeleton.from_body_model(path)
    np.testing.assert_allclose(smpl.rest_joint_positions(zero), f["J_regressor"][:22] @ f["v_template"], atol=1e-12)
    assert not np.allclose(skel.offsets, zero.offsets)


def test_identity_regressor_body_model_of_the_neutral_joints_is_the_neutral_skeleton(tmp_path, rng):
    joints = _cumulative(FACT_OFFSETS)
    path, _ = _fake_body_model(
        tmp_path / "m.npz", rng, J_regressor=np.eye(22), v_template=joints, shapedirs=np.zeros((22, 3, 4))
    )
    np.testing.assert_allclose(Skeleton.from_body_model(path, np.ones(4)).offsets, FACT_OFFSETS, atol=1e-15)


@pytest.mark.parametrize(
    "over, field",
    [
        (dict(J_regressor=None), "J_regressor"),
        (dict(v_template=np.zeros((80, 2))), "v_template"),
        (dict(J_regressor=np.zeros((52, 79))), "J_regressor"),
        (dict(J_regressor=np.zeros((10, 80))), "J_regressor"),
        (dict(shapedirs=np.zeros((80, 10))), "shapedirs"),
        (dict(v_template=np.full((80, 3), np.nan)), "v_template"),
        (dict(J_regressor=np.array([{"sparse": True}], dtype=object)), "J_regressor"),
        (dict(kintree_table=np.zeros((2, 52), dtype=np.int64)), "kintree_table"),
    ],
)
def test_bad_body_model_names_file_and_field(tmp_path, rng, over, field):
    path, _ = _fake_body_model(tmp_path / "bm.npz", rng, **over)
    with pytest.raises(BodyModelError, match=rf"bm\.npz: body model field '{field}'"):
        Skeleton.from_body_model(path)


def test_body_model_betas_beyond_its_shape_space_and_unreadable_file(tmp_path, rng):
    path, _ = _fake_body_model(tmp_path / "bm.npz", rng, n_betas=10)
    with pytest.raises(BodyModelError, match="shapedirs"):
        Skeleton.from_body_model(path, np.ones(16))
    junk = tmp_path / "junk.npz"
    junk.write_bytes(b"junk")
    with pytest.raises(BodyModelError, match="junk.npz"):
        Skeleton.from_body_model(junk)


def test_motion_from_clip(rng):
    t = 7
    clip = AmassClip(
        name="CMU/01/01_01_poses",
        source="/data/CMU/01/01_01_poses.npz",
        format="smplh",
        fps=50.0,
        root_orient=rng.normal(size=(t, 3)),
        body_pose=0.3 * rng.normal(size=(t, 21, 3)),
        trans=rng.normal(size=(t, 3)),
        betas=np.zeros(16),
        gender="male",
    )
    m = motion_from_clip(clip)
    assert isinstance(m, HumanMotion) and m.num_frames == t and m.fps == 50.0
    assert m.joint_pos.shape == (t, 22, 3) and m.joint_rot.shape == (t, 22, 4)
    assert m.joint_pos.dtype == np.float64 and (m.name, m.gender) == ("CMU/01/01_01_poses", "male")
    np.testing.assert_allclose(m.joint_pos[:, 0], clip.trans + FACT_OFFSETS[0], atol=1e-12)


# ------------------------------------------------------------------------------------- rotations


def test_rotation_round_trips_and_conventions(rng):
    aa = rng.normal(size=(500, 3))
    aa *= (rng.uniform(0, np.pi - 1e-6, size=(500, 1))) / np.linalg.norm(aa, axis=1, keepdims=True)
    q = rot.axis_angle_to_quat(aa)
    np.testing.assert_allclose(rot.quat_to_axis_angle(q), aa, atol=1e-12)
    m = rot.quat_to_matrix(q)
    np.testing.assert_allclose(rot.matrix_to_quat(m), q, atol=1e-12)
    np.testing.assert_allclose(m @ np.swapaxes(m, -1, -2), np.broadcast_to(np.eye(3), m.shape), atol=1e-12)
    v = rng.normal(size=(500, 3))
    np.testing.assert_allclose(rot.quat_rotate(q, v), np.einsum("nij,nj->ni", m, v), atol=1e-12)
    np.testing.assert_allclose(rot.quat_to_matrix(rot.quat_mul(q[:-1], q[1:])), m[:-1] @ m[1:], atol=1e-12)
    # (w, x, y, z): +90 deg about z maps x to y.
    qz = rot.axis_angle_to_quat(np.array([0, 0, np.pi / 2]))
    np.testing.assert_allclose(qz, [np.sqrt(0.5), 0, 0, np.sqrt(0.5)], atol=1e-15)
    np.testing.assert_allclose(rot.quat_rotate(qz, np.array([1.0, 0, 0])), [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(rot.rot_z(np.pi / 2), rot.quat_to_matrix(qz), atol=1e-15)
    # Tiny and half-turn angles.
    for a in ([1e-10, 0, 0], [0, np.pi, 0], [0, 0, np.pi - 1e-9]):
        np.testing.assert_allclose(rot.matrix_to_axis_angle(rot.axis_angle_to_matrix(np.array(a))), a, atol=1e-8)


def test_slerp_and_continuity(rng):
    q0 = rot.axis_angle_to_quat(np.array([0.0, 0.0, 0.2]))
    q1 = rot.axis_angle_to_quat(np.array([0.0, 0.0, 1.4]))
    for t in (0.0, 0.25, 0.5, 1.0):
        np.testing.assert_allclose(
            rot.slerp(q0, q1, t), rot.axis_angle_to_quat(np.array([0, 0, 0.2 + 1.2 * t])), atol=1e-12
        )
    np.testing.assert_allclose(rot.slerp(q0, -q1, 0.5), rot.slerp(q0, q1, 0.5), atol=1e-12)  # short way
    flipped = (
        rot.axis_angle_to_quat(np.outer(np.linspace(0, 3, 20), [0, 1, 0]))
        * np.where(rng.uniform(size=20) < 0.5, -1, 1)[:, None]
    )
    cont = rot.quat_continuous(flipped)
    assert np.all(np.sum(cont[1:] * cont[:-1], axis=1) > 0)
    np.testing.assert_allclose(np.abs(np.sum(cont * flipped, axis=1)), 1.0, atol=1e-12)
