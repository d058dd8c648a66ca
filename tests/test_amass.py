"""AMASS loader: SMPL-H / SMPL-X equivalence, resampling exactness, clip selection, bad input."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest

from warploco import rotations as rot
from warploco.imitation import amass
from warploco.imitation.amass import ClipError, load_clip, load_clips, select_clips
from warploco.imitation.smpl import motion_from_clip


def _motion(rng, t=40):
    """A smooth random body motion: root (T, 3), body (T, 63), hands (T, 90), trans (T, 3)."""
    s = np.linspace(0.0, 1.0, t)[:, None]
    root = np.array([np.pi / 2, 0.0, 0.0]) + 0.3 * np.sin(3 * s + rng.normal(size=3))
    body = 0.4 * np.sin(2 * s + rng.normal(size=63)) * rng.uniform(0.2, 1.0, size=63)
    hands = 0.1 * rng.normal(size=(t, 90))
    trans = np.cumsum(0.01 * rng.normal(size=(t, 3)), axis=0) + np.array([0.0, 0.0, 0.9])
    return root, body, hands, trans


def _write_smplh(path, root, body, hands, trans_, fps=60.0, **over):
    trans = trans_
    fields = dict(
        poses=np.concatenate([root, body, hands], axis=1),
        trans=trans,
        betas=np.linspace(-1, 1, 16),
        gender=np.array("female"),
        mocap_framerate=np.array(fps),
        dmpls=np.zeros((len(trans), 8)),
    )
    fields.update(over)
    fields = {k: v for k, v in fields.items() if v is not None}
    np.savez(path, **fields)
    return Path(path)


def _write_smplx(path, root, body, hands, trans_, fps=60.0, **over):
    trans = trans_
    t = len(trans)
    fields = dict(
        root_orient=root,
        pose_body=body,
        pose_hand=hands,
        pose_jaw=np.zeros((t, 3)),
        pose_eye=np.zeros((t, 6)),
        trans=trans,
        betas=np.linspace(-1, 1, 16),
        gender=np.array("female"),
        mocap_frame_rate=np.array(fps),
        surface_model_type=np.array("smplx"),
    )
    fields.update(over)
    fields = {k: v for k, v in fields.items() if v is not None}
    np.savez(path, **fields)
    return Path(path)


def test_smplh_and_smplx_files_of_one_motion_give_the_same_joint_trajectories(tmp_path, rng):
    motion = _motion(rng)
    h = load_clip(_write_smplh(tmp_path / "a_poses.npz", *motion), fps=50.0)
    x = load_clip(_write_smplx(tmp_path / "a_stageii.npz", *motion), fps=50.0)
    assert (h.format, x.format) == ("smplh", "smplx")
    assert h.num_frames == x.num_frames == 33  # 39 frames at 60 Hz = 0.65 s -> t = 0, 0.02, ..., 0.64
    mh, mx = motion_from_clip(h), motion_from_clip(x)
    np.testing.assert_allclose(mh.joint_pos, mx.joint_pos, atol=1e-12)
    np.testing.assert_allclose(mh.joint_rot, mx.joint_rot, atol=1e-12)
    assert mh.joint_pos.shape == (33, 22, 3) and mh.joint_rot.shape == (33, 22, 4)
    assert h.gender == x.gender == "female" and h.betas.shape == (16,)
    # The motion actually moves (the comparison is not between two constants).
    assert np.ptp(mh.joint_pos[:, 20], axis=0).max() > 0.05


def test_stage_ii_extras_are_not_unpickled(tmp_path, rng):
    """Real stage-II files carry a pickled `marker_meta` and a (T, 165) `poses`; neither is read."""
    root, body, hands, trans = _motion(rng)
    poses165 = np.concatenate([root, body, np.zeros((len(trans), 9)), hands], axis=1)
    path = _write_smplx(tmp_path / "b_stageii.npz", root, body, hands, trans, poses=poses165)
    with np.load(path) as f:
        extra = dict(f)
    extra["marker_meta"] = np.array([{"a": 1}], dtype=object)
    np.savez(path, **extra)
    clip = load_clip(path, fps=60.0)
    assert clip.format == "smplx"
    np.testing.assert_array_equal(clip.body_pose, body.reshape(-1, 21, 3))


def test_resampling_120_to_50_hz_of_constant_angular_velocity_is_exact(tmp_path):
    t120 = np.arange(241) / 120.0  # 2 s
    axis = np.array([0.3, -0.5, 0.8]) / np.linalg.norm([0.3, -0.5, 0.8])
    omega = 1.4  # rad/s: 2.8 rad at the end, so axis-angle stays below pi
    root = np.outer(omega * t120, axis)
    body_axes = np.random.default_rng(1).normal(size=(21, 3))
    body_axes /= np.linalg.norm(body_axes, axis=1, keepdims=True)
    rates = np.linspace(-1.2, 1.2, 21)
    body = (t120[:, None, None] * rates[None, :, None]) * body_axes[None]
    trans = np.stack([0.8 * t120, -0.3 * t120, np.full_like(t120, 0.95)], axis=1)
    path = _write_smplh(tmp_path / "spin_poses.npz", root, body.reshape(241, 63), np.zeros((241, 90)), trans, fps=120.0)
    clip = load_clip(path, fps=50.0)
    assert clip.fps == 50.0 and clip.num_frames == 101
    t50 = np.arange(101) / 50.0
    shared = np.arange(0, 101, 5)  # t = 0, 0.1, 0.2, ... exist at both rates
    np.testing.assert_allclose(clip.root_orient[shared], np.outer(omega * t50[shared], axis), atol=1e-6, rtol=0)
    exp_body = (t50[:, None, None] * rates[None, :, None]) * body_axes[None]
    np.testing.assert_allclose(clip.body_pose[shared], exp_body[shared], atol=1e-6, rtol=0)
    # Slerp is exact on a constant-rate rotation everywhere, not only at shared times.
    np.testing.assert_allclose(clip.root_orient, np.outer(omega * t50, axis), atol=1e-9, rtol=0)
    np.testing.assert_allclose(clip.body_pose, exp_body, atol=1e-9, rtol=0)
    np.testing.assert_allclose(clip.trans, np.stack([0.8 * t50, -0.3 * t50, np.full(101, 0.95)], 1), atol=1e-12)


def test_resampling_a_spin_past_pi_takes_the_short_way(tmp_path):
    """Axis-angle wraps at pi (the axis flips); resampling must still follow the physical rotation."""
    t120 = np.arange(241) / 120.0
    angle = 5.0 * t120  # 10 rad in 2 s: several wraps
    root_q = np.stack([np.cos(angle / 2), np.zeros_like(angle), np.zeros_like(angle), np.sin(angle / 2)], 1)
    root = rot.quat_to_axis_angle(root_q)  # what a file stores: angle in [0, pi]
    path = _write_smplh(
        tmp_path / "s_poses.npz", root, np.zeros((241, 63)), np.zeros((241, 90)), np.zeros((241, 3)), fps=120.0
    )
    clip = load_clip(path, fps=50.0)
    t50 = np.arange(clip.num_frames) / 50.0
    q = rot.axis_angle_to_quat(clip.root_orient)
    exp = np.stack([np.cos(2.5 * t50), np.zeros_like(t50), np.zeros_like(t50), np.sin(2.5 * t50)], 1)
    np.testing.assert_allclose(np.abs(np.sum(q * exp, axis=1)), 1.0, atol=1e-9)


def test_clip_on_the_target_rate_passes_through_unchanged(tmp_path, rng):
    motion = _motion(rng)
    clip = load_clip(_write_smplh(tmp_path / "c_poses.npz", *motion, fps=50.0), fps=50.0)
    np.testing.assert_array_equal(clip.root_orient, motion[0])
    np.testing.assert_array_equal(clip.body_pose, motion[1].reshape(-1, 21, 3))
    np.testing.assert_array_equal(clip.trans, motion[3])


def test_gender_as_bytes_str_or_one_element_array(tmp_path, rng):
    motion = _motion(rng)
    for i, g in enumerate([np.array(b"male"), np.array("Neutral"), np.array(["female"]), np.array([b"female"])]):
        clip = load_clip(_write_smplh(tmp_path / f"g{i}_poses.npz", *motion, gender=g))
        assert clip.gender in ("male", "neutral", "female")


def test_name_is_relative_to_the_root(tmp_path, rng):
    path = tmp_path / "CMU" / "07" / "07_01_poses.npz"
    path.parent.mkdir(parents=True)
    _write_smplh(path, *_motion(rng))
    assert load_clip(path, root=tmp_path).name == "CMU/07/07_01_poses"
    assert load_clip(path).name == "07_01_poses"


# --------------------------------------------------------------------------------------- bad input


def _smplh_bad(tmp, rng, **over):
    return _write_smplh(tmp / "bad_poses.npz", *_motion(rng), **over)


def _smplx_bad(tmp, rng, **over):
    return _write_smplx(tmp / "bad_stageii.npz", *_motion(rng), **over)


def _truncated(tmp, rng):
    good = _write_smplh(tmp / "bad_poses.npz", *_motion(rng))
    data = good.read_bytes()
    good.write_bytes(data[: len(data) // 2])
    return good


def _garbage(tmp, rng):
    path = tmp / "bad_poses.npz"
    path.write_bytes(b"this is not a zip archive at all")
    return path


BAD_CASES = {
    "missing trans": (lambda d, r: _smplh_bad(d, r, trans=None), "trans"),
    "missing betas": (lambda d, r: _smplh_bad(d, r, betas=None), "betas"),
    "missing gender": (lambda d, r: _smplh_bad(d, r, gender=None), "gender"),
    "missing frame rate": (lambda d, r: _smplh_bad(d, r, mocap_framerate=None), "mocap_framerate"),
    "missing smplx pose_body": (lambda d, r: _smplx_bad(d, r, pose_body=None), "pose_body"),
    "missing smplx frame rate": (lambda d, r: _smplx_bad(d, r, mocap_frame_rate=None), "mocap_frame_rate"),
    "poses wrong width": (lambda d, r: _smplh_bad(d, r, poses=np.zeros((40, 150))), "poses"),
    "poses wrong length": (lambda d, r: _smplh_bad(d, r, poses=np.zeros((39, 156))), "poses"),
    "trans wrong shape": (lambda d, r: _smplh_bad(d, r, trans=np.zeros((40, 2))), "trans"),
    "betas 2-D": (lambda d, r: _smplh_bad(d, r, betas=np.zeros((40, 16))), "betas"),
    "dmpls wrong shape": (lambda d, r: _smplh_bad(d, r, dmpls=np.zeros((40, 3))), "dmpls"),
    "pose_body wrong shape": (lambda d, r: _smplx_bad(d, r, pose_body=np.zeros((40, 60))), "pose_body"),
    "pose_hand wrong shape": (lambda d, r: _smplx_bad(d, r, pose_hand=np.zeros((40, 45))), "pose_hand"),
    "poses not numeric": (lambda d, r: _smplh_bad(d, r, poses=np.full((40, 156), "x")), "poses"),
    "NaN in poses": (lambda d, r: _smplh_bad(d, r, poses=np.where(np.eye(40, 156) > 0, np.nan, 0.0)), "poses"),
    "Inf in trans": (lambda d, r: _smplh_bad(d, r, trans=np.full((40, 3), np.inf)), "trans"),
    "NaN in root_orient": (lambda d, r: _smplx_bad(d, r, root_orient=np.full((40, 3), np.nan)), "root_orient"),
    "NaN in betas": (lambda d, r: _smplh_bad(d, r, betas=np.full(16, np.nan)), "betas"),
    "frame rate zero": (lambda d, r: _smplh_bad(d, r, mocap_framerate=np.array(0.0)), "mocap_framerate"),
    "frame rate negative": (lambda d, r: _smplx_bad(d, r, mocap_frame_rate=np.array(-120.0)), "mocap_frame_rate"),
    "frame rate NaN": (lambda d, r: _smplh_bad(d, r, mocap_framerate=np.array(np.nan)), "mocap_framerate"),
    "frame rate array": (lambda d, r: _smplh_bad(d, r, mocap_framerate=np.array([60.0, 60.0])), "mocap_framerate"),
    "undetectable format": (lambda d, r: _smplh_bad(d, r, poses=None), "poses"),
    "pickled gender": (lambda d, r: _smplh_bad(d, r, gender=np.array([{"g": 1}], dtype=object)), "gender"),
    "truncated archive": (_truncated, "<file>"),
    "not an archive": (_garbage, "<file>"),
    "one frame": (
        lambda d, r: _write_smplh(d / "bad_poses.npz", *(x[:1] for x in _motion(r))),
        "trans",
    ),
    "zero frames": (
        lambda d, r: _write_smplh(d / "bad_poses.npz", *(x[:0] for x in _motion(r))),
        "trans",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_clip_raises_clip_error_naming_file_and_field(case, tmp_path, rng):
    make, field = BAD_CASES[case]
    path = make(tmp_path, rng)
    before = sorted(os.listdir(tmp_path))
    for fps in (50.0, 60.0):  # resampled, and at the file's own rate (passed through)
        with pytest.raises(ClipError) as err:
            load_clip(path, fps=fps)
        assert isinstance(err.value, ValueError)
        assert err.value.field == field
        assert str(path) in str(err.value) and f"'{field}'" in str(err.value)
    assert sorted(os.listdir(tmp_path)) == before  # nothing written


def test_smplx_file_where_smplh_is_expected(tmp_path, rng):
    path = _write_smplx(tmp_path / "x_stageii.npz", *_motion(rng))
    with pytest.raises(ClipError, match=r"x_stageii\.npz: field 'pose_body': expected a smplh file"):
        load_clip(path, expect="smplh")
    assert load_clip(path, expect="smplx").format == "smplx"
    h = _write_smplh(tmp_path / "h_poses.npz", *_motion(rng))
    with pytest.raises(ClipError, match="field 'poses': expected a smplx file"):
        load_clip(h, expect="smplx")


def test_missing_file_and_bad_arguments(tmp_path):
    with pytest.raises(ClipError, match="nope_poses.npz: field '<file>'"):
        load_clip(tmp_path / "nope_poses.npz")
    with pytest.raises(ValueError, match="expect"):
        load_clip(tmp_path / "nope_poses.npz", expect="smpl")
    with pytest.raises(ValueError, match="fps"):
        load_clip(tmp_path / "nope_poses.npz", fps=0.0)


def test_load_clips_skips_bad_clips_unless_strict(tmp_path, rng):
    good = _write_smplh(tmp_path / "good_poses.npz", *_motion(rng))
    bad = _garbage(tmp_path, rng)
    clips, skipped = load_clips([good, bad])
    assert [c.source for c in clips] == [str(good)] and [s[0] for s in skipped] == [str(bad)]
    with pytest.raises(ClipError):
        load_clips([good, bad], strict=True)


# ---------------------------------------------------------------------------------- clip selection


@pytest.fixture
def amass_root(tmp_path):
    for rel in ["CMU/07/07_01_poses.npz", "CMU/07/07_02_poses.npz", "CMU/08/08_01_poses.npz", "KIT/3/walk_stageii.npz"]:
        p = tmp_path / rel
        p.parent.mkdir(parents=True, exist_ok=True)
        p.write_bytes(b"")
    return tmp_path


def test_select_clips_by_path_glob_and_list_file(amass_root, tmp_path_factory):
    rel = lambda paths: [p.relative_to(amass_root).as_posix() for p in paths]  # noqa: E731
    assert rel(select_clips(amass_root, "CMU/07/07_01_poses.npz")) == ["CMU/07/07_01_poses.npz"]
    assert rel(select_clips(amass_root, "CMU/**/*_poses.npz")) == [
        "CMU/07/07_01_poses.npz",
        "CMU/07/07_02_poses.npz",
        "CMU/08/08_01_poses.npz",
    ]
    assert rel(select_clips(amass_root, ["KIT/**/*.npz", "CMU/08/*.npz", "KIT/3/walk_stageii.npz"])) == [
        "KIT/3/walk_stageii.npz",
        "CMU/08/08_01_poses.npz",
    ]
    listing = tmp_path_factory.mktemp("lists") / "clips.txt"
    listing.write_text("# my clips\nCMU/07/07_02_poses.npz  # a walk\n\n  KIT/**/*.npz\n")
    assert rel(select_clips(amass_root, listing)) == ["CMU/07/07_02_poses.npz", "KIT/3/walk_stageii.npz"]
    assert rel(select_clips(amass_root, str(listing))) == ["CMU/07/07_02_poses.npz", "KIT/3/walk_stageii.npz"]


def test_select_clips_empty_result_is_an_error(amass_root, tmp_path):
    with pytest.raises(ValueError, match="no clip"):
        select_clips(amass_root, "HDM05/**/*.npz")
    with pytest.raises(ValueError, match="no clip"):
        select_clips(amass_root, [])
    empty = tmp_path / "empty.txt"
    empty.write_text("# nothing\n")
    with pytest.raises(ValueError, match="no clip"):
        select_clips(amass_root, empty)
    with pytest.raises(ValueError, match="not a folder"):
        select_clips(amass_root / "missing", "*.npz")


def test_resample_times_keeps_shared_times_exact():
    idx = amass.resample_times(241, 120.0, 50.0)
    assert idx.size == 101 and idx[-1] == 240.0
    assert np.all(idx[::5] == np.arange(0, 241, 12))  # exactly on source frames
    assert amass.resample_times(10, 30.0, 30.0).tolist() == list(range(10))
