"""imitation/motion_lib.py: velocities, MuJoCo layout, sampling, hand targets, round trip, validation."""

import mujoco
import numpy as np
import pytest

from warploco import robot
from warploco import rotations as rot
from warploco.imitation.motion_lib import FORMAT_VERSION, MotionLibrary

FPS = 50.0


def _trajectory(n, yaw_rate, v, t0=0.0, pitch=0.2, seed=0):
    """Root moving at constant world velocity ``v`` and turning at ``yaw_rate`` about world z, pitched
    by ``pitch`` (body y); joints oscillating around the default pose."""
    t = t0 + np.arange(n) / FPS
    root_pos = np.array([0.0, 0.0, robot.standing_height()]) + t[:, None] * np.asarray(v)
    q_yaw = rot.axis_angle_to_quat(np.stack([0 * t, 0 * t, yaw_rate * t], -1))
    q_pitch = rot.axis_angle_to_quat(np.array([0.0, pitch, 0.0]))
    root_quat = rot.quat_mul(q_yaw, np.broadcast_to(q_pitch, q_yaw.shape))
    phase = np.random.default_rng(seed).uniform(0, 2 * np.pi, robot.NUM_JOINTS)
    q = robot.H1.default_joint_pos + 0.1 * np.sin(2.0 * t[:, None] + phase)
    return q, root_pos, root_quat, t, phase


@pytest.fixture(scope="module")
def lib():
    parts = [_trajectory(40, 0.5, (0.8, 0.1, 0.0)), _trajectory(25, -1.0, (0.0, 0.3, 0.0), seed=1)]
    return MotionLibrary.from_trajectories(
        fps=FPS,
        clip_names=["a", "b"],
        clip_sources=["a.npz", "b.npz"],
        clip_length=[40, 25],
        q=np.concatenate([p[0] for p in parts]),
        root_pos=np.concatenate([p[1] for p in parts]),
        root_quat=np.concatenate([p[2] for p in parts]),
        metrics={"kp_err_mean": [0.01, 0.02]},
    )


def test_velocities_by_finite_differences(lib):
    assert lib.num_clips == 2 and lib.num_frames == 65
    np.testing.assert_array_equal(lib.clip_start, [0, 40])
    a, b = lib.clip_slice(0), lib.clip_slice(1)
    np.testing.assert_allclose(lib.root_lin_vel[a], np.tile([0.8, 0.1, 0.0], (40, 1)), atol=1e-9)
    np.testing.assert_allclose(lib.root_lin_vel[b], np.tile([0.0, 0.3, 0.0], (25, 1)), atol=1e-9)
    np.testing.assert_allclose(lib.root_ang_vel[a], np.tile([0.0, 0.0, 0.5], (40, 1)), atol=1e-9)
    np.testing.assert_allclose(lib.root_ang_vel[b], np.tile([0.0, 0.0, -1.0], (25, 1)), atol=1e-9)
    # Joint velocities: analytic 0.2 cos(2t + phase), central differences inside the clip.
    _, _, _, t, phase = _trajectory(40, 0.5, (0.8, 0.1, 0.0))
    np.testing.assert_allclose(lib.qd[a][1:-1], (0.2 * np.cos(2.0 * t[:, None] + phase))[1:-1], atol=2e-4)


def test_qpos_qvel_layout_matches_mujoco(lib):
    """qpos/qvel follow MuJoCo's free-joint layout: integrating qvel over one frame (mj_integratePos)
    from frame k reproduces frame k+1, and the default state equals robot.standing_qpos."""
    m = robot.compile_model()
    frames = np.arange(5, 30)
    qpos, qvel = lib.qpos_qvel(frames)
    assert qpos.shape == (25, m.nq) and qvel.shape == (25, m.nv)
    nxt, _ = lib.qpos_qvel(frames + 1)
    mid_qvel = 0.5 * (qvel + lib.qpos_qvel(frames + 1)[1])
    for i in range(len(frames)):
        q = qpos[i].copy()
        mujoco.mj_integratePos(m, q, mid_qvel[i], 1.0 / FPS)
        np.testing.assert_allclose(q[:3], nxt[i, :3], atol=1e-9)
        assert min(np.abs(q[3:7] - nxt[i, 3:7]).max(), np.abs(q[3:7] + nxt[i, 3:7]).max()) < 1e-9
        np.testing.assert_allclose(q[7:], nxt[i, 7:], atol=1e-4)
    # The body-frame angular velocity is the world one rotated into the pelvis frame.
    world = lib.root_ang_vel[frames]
    np.testing.assert_allclose(rot.quat_rotate(lib.root_quat[frames], qvel[:, 3:6]), world, atol=1e-12)
    stand = MotionLibrary.from_trajectories(
        fps=FPS,
        clip_names=["s"],
        clip_sources=["s"],
        clip_length=[2],
        q=np.tile(robot.H1.default_joint_pos, (2, 1)),
        root_pos=np.tile(robot.standing_qpos()[:3], (2, 1)),
        root_quat=np.tile([1.0, 0, 0, 0], (2, 1)),
    )
    qpos, qvel = stand.qpos_qvel(np.array([0]))
    np.testing.assert_allclose(qpos[0], robot.standing_qpos())
    np.testing.assert_allclose(qvel[0], 0.0)


def test_body_pos_are_mujoco_sites(lib):
    m = robot.compile_model()
    d = mujoco.MjData(m)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in robot.END_EFFECTOR_SITES]
    assert lib.body_names == robot.END_EFFECTOR_SITES and lib.joint_names == robot.JOINT_NAMES
    qpos, _ = lib.qpos_qvel(np.arange(lib.num_frames))
    for i in range(0, lib.num_frames, 7):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(lib.body_pos[i], d.site_xpos[sites], atol=1e-5)


def test_hand_targets_are_heading_frame(lib):
    """Hand targets do not change when the whole motion is rotated about world z and translated."""
    h = lib.hand_targets()
    assert h.shape == (lib.num_frames, 2, 3)
    yaw = 1.1
    rz = rot.axis_angle_to_quat(np.array([0.0, 0.0, yaw]))
    turned = MotionLibrary.from_trajectories(
        fps=FPS,
        clip_names=lib.clip_names,
        clip_sources=lib.clip_sources,
        clip_length=lib.clip_length,
        q=lib.q,
        root_pos=rot.quat_rotate(rz, lib.root_pos) + np.array([3.0, -2.0, 0.0]),
        root_quat=rot.quat_mul(np.broadcast_to(rz, lib.root_quat.shape), lib.root_quat),
    )
    np.testing.assert_allclose(turned.hand_targets(), h, atol=1e-5)
    # Near the default pose the H1's hands are ahead of the pelvis (forearms forward), left hand on the left.
    assert np.all(h[:, :, 0] > 0.1) and np.all(h[:, 0, 1] > 0.1) and np.all(h[:, 1, 1] < -0.1)


def test_sample_uniform_over_frames(lib):
    rng = np.random.default_rng(0)
    clip, frame = lib.sample(20000, rng)
    assert clip.shape == frame.shape == (20000,)
    assert np.all(frame >= 0) and np.all(frame < lib.clip_length[clip])
    share = np.bincount(clip, minlength=2) / clip.size
    np.testing.assert_allclose(share, lib.clip_length / lib.num_frames, atol=0.015)
    g = lib.global_index(clip, frame)
    assert np.all((g >= 0) & (g < lib.num_frames))
    with pytest.raises(IndexError):
        lib.global_index(np.array([1]), np.array([25]))


def test_round_trip(tmp_path, lib):
    path = lib.save(tmp_path / "lib.npz")
    assert not list(tmp_path.glob("*.tmp"))
    back = MotionLibrary.load(path)
    for key in ("q", "qd", "root_pos", "root_quat", "root_lin_vel", "root_ang_vel", "body_pos", "clip_start"):
        np.testing.assert_array_equal(getattr(back, key), getattr(lib, key))
    assert back.clip_names == lib.clip_names and back.clip_sources == lib.clip_sources
    assert back.fps == lib.fps and back.joint_names == lib.joint_names
    np.testing.assert_array_equal(back.metrics["kp_err_mean"], [0.01, 0.02])


def _corrupt(tmp_path, lib, **changes):
    path = lib.save(tmp_path / "lib.npz")
    with np.load(path) as data:
        fields = dict(data)
    for k, v in changes.items():
        if v is None:
            fields.pop(k)
        else:
            fields[k] = v
    bad = tmp_path / "bad.npz"
    np.savez(bad, **fields)
    return bad


@pytest.mark.parametrize(
    ("change", "field", "match"),
    [
        (lambda lib: {"format_version": np.int64(FORMAT_VERSION + 1)}, "format_version", "expected 1"),
        (lambda lib: {"q": None}, "q", "missing"),
        (lambda lib: {"q": lib.q[:, :5]}, "q", r"shape \(65, 19\)"),
        (lambda lib: {"q": np.where(np.arange(65)[:, None] == 3, np.nan, lib.q)}, "q", "NaN"),
        (lambda lib: {"clip_length": np.array([40, 20])}, "q", r"shape \(60, 19\)"),
        (lambda lib: {"clip_start": np.array([0, 41])}, "clip_start", "back to back"),
        (lambda lib: {"clip_length": np.array([64, 1]), "clip_start": np.array([0, 64])}, "clip_length", "2 frames"),
        (lambda lib: {"fps": np.float64(0.0)}, "fps", "positive"),
        (lambda lib: {"root_quat": 2.0 * lib.root_quat}, "root_quat", "unit"),
        (lambda lib: {"clip_names": np.array(["a"])}, "clip_sources", "one per clip"),
    ],
)
def test_load_validation(tmp_path, lib, change, field, match):
    bad = _corrupt(tmp_path, lib, **change(lib))
    with pytest.raises(ValueError, match=match) as err:
        MotionLibrary.load(bad)
    assert str(bad) in str(err.value) and f"'{field}'" in str(err.value)


def test_load_unreadable(tmp_path, lib):
    path = lib.save(tmp_path / "lib.npz")
    truncated = tmp_path / "trunc.npz"
    truncated.write_bytes(path.read_bytes()[:500])
    with pytest.raises(ValueError, match=r"trunc.npz: field '<file>'"):
        MotionLibrary.load(truncated)
    with pytest.raises(ValueError, match=r"missing.npz: field '<file>'"):
        MotionLibrary.load(tmp_path / "missing.npz")
