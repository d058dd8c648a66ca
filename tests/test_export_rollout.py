"""Rollout file: round trip, poses equal C MuJoCo FK, hand targets, and clear errors for bad files."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest

from warploco import robot
from warploco.export import rollout as ro


def stepped_rollout(num_frames: int = 12, num_envs: int = 2, seed: int = 0) -> dict:
    """Arrays of a short C MuJoCo rollout: random torques from the standing pose, 4 substeps per frame."""
    rng = np.random.default_rng(seed)
    m = ro.default_model()
    d = mujoco.MjData(m)
    arrays = {k: [] for k in ("qpos", "qvel", "command", "action", "done")}
    states = []
    for e in range(num_envs):
        d.qpos[:] = robot.standing_qpos()
        d.qpos[0:2] = (0.3 * e, -0.2 * e)
        d.qvel[:] = 0.0
        states.append((d.qpos.copy(), d.qvel.copy()))
    rows = {k: [] for k in arrays}
    for _t in range(num_frames):
        for k in rows:
            rows[k] = []
        for e in range(num_envs):
            d.qpos[:], d.qvel[:] = states[e]
            a = rng.uniform(-1, 1, robot.NUM_JOINTS)
            cmd = np.concatenate([rng.uniform(-1, 1, 3), rng.uniform(-0.5, 0.5, 6)])
            rows["qpos"].append(d.qpos.copy())
            rows["qvel"].append(d.qvel.copy())
            rows["command"].append(cmd)
            rows["action"].append(a)
            rows["done"].append(bool(rng.random() < 0.1))
            d.ctrl[:] = 20.0 * a
            for _ in range(4):
                mujoco.mj_step(m, d)
            states[e] = (d.qpos.copy(), d.qvel.copy())
        for k in arrays:
            arrays[k].append(np.stack(rows[k]))
    out = {k: np.stack(v) for k, v in arrays.items()}
    out["env_ids"] = np.arange(num_envs) * 3
    return out


@pytest.fixture(scope="module")
def arrays():
    return stepped_rollout()


def test_round_trip_and_fk(tmp_path, arrays):
    path = ro.write_rollout(tmp_path / "r.npz", **arrays)
    r = ro.load_rollout(path)
    assert r.num_frames == 12 and r.num_envs == 2 and r.fps == 50.0
    assert r.joint_names == robot.JOINT_NAMES
    assert r.body_names == robot.H1.body_names
    np.testing.assert_array_equal(r.qpos, arrays["qpos"])
    np.testing.assert_array_equal(r.done, arrays["done"])
    np.testing.assert_array_equal(r.env_ids, [0, 3])
    m = ro.default_model()
    d = mujoco.MjData(m)
    for t, e in ((0, 0), (5, 1), (11, 0)):
        d.qpos[:] = r.qpos[t, e]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_array_equal(r.body_pos[t, e], d.xpos[1:])
        np.testing.assert_array_equal(r.body_quat[t, e], d.xquat[1:])
    assert r.body_pos.shape == (12, 2, len(robot.H1.body_names), 3)
    # the robot moved under the random torques: poses differ between frames
    assert np.abs(r.body_pos[-1] - r.body_pos[0]).max() > 1e-3


def test_hand_targets_world_matches_heading_frame(tmp_path, arrays):
    r = ro.load_rollout(ro.write_rollout(tmp_path / "r.npz", **arrays))
    for t, e in ((0, 1), (7, 0)):
        q = r.qpos[t, e, 3:7] / np.linalg.norm(r.qpos[t, e, 3:7])
        xaxis = np.array(
            [1 - 2 * (q[2] ** 2 + q[3] ** 2), 2 * (q[1] * q[2] + q[0] * q[3]), 2 * (q[1] * q[3] - q[0] * q[2])]
        )
        yaw = np.arctan2(xaxis[1], xaxis[0])
        rz = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1]])
        for h, sl in enumerate((slice(3, 6), slice(6, 9))):
            want = r.qpos[t, e, :3] + rz @ r.command[t, e, sl]
            np.testing.assert_allclose(r.hand_target_w[t, e, h], want, atol=1e-12)
            # inverse: back to the heading frame gives the command
            np.testing.assert_allclose(rz.T @ (r.hand_target_w[t, e, h] - r.qpos[t, e, :3]), r.command[t, e, sl])


def test_random_qpos_rollout_float32_inputs(tmp_path, rng, random_qpos):
    qpos = random_qpos(rng, 6).reshape(3, 2, -1).astype(np.float32)
    path = ro.write_rollout(
        tmp_path / "sub" / "r.npz",
        qpos=qpos,
        qvel=np.zeros((3, 2, 25), np.float32),
        command=np.zeros((3, 2, 9), np.float32),
        action=np.zeros((3, 2, 19), np.float32),
        done=np.zeros((3, 2), bool),
        env_ids=[4, 9],
        fps=25.0,
    )
    r = ro.load_rollout(path)
    assert r.fps == 25.0 and r.qpos.dtype == np.float64
    pos, _ = ro.forward_kinematics(ro.default_model(), qpos.astype(np.float64))
    np.testing.assert_array_equal(r.body_pos, pos)


def _rewrite(src, dst, **changes):
    with np.load(src) as z:
        data = {k: z[k] for k in z.files}
    for k, v in changes.items():
        if v is None:
            data.pop(k)
        else:
            data[k] = v
    np.savez(dst, **data)
    return dst


@pytest.mark.parametrize(
    "change, match",
    [
        ({"format_version": np.int64(2)}, "field 'format_version': expected 1, got 2"),
        ({"format": np.array("something-else")}, "field 'format': expected 'warploco-rollout'"),
        (
            {"body_names": np.array(robot.H1.body_names[:-2])},
            "'body_names': missing bodies right_shoulder_yaw_link, right_elb",
        ),
        ({"qvel": None}, "missing field.*'qvel'"),
        ({"action": np.zeros((12, 2, 18))}, "field 'action': expected shape \\(12, 2, 19\\)"),
        ({"fps": np.float64(0.0)}, "field 'fps'"),
    ],
)
def test_bad_files_name_file_and_field(tmp_path, arrays, change, match):
    good = ro.write_rollout(tmp_path / "good.npz", **arrays)
    bad = _rewrite(good, tmp_path / "bad.npz", **change)
    with pytest.raises(ro.RolloutError, match=match) as info:
        ro.load_rollout(bad)
    assert str(bad) in str(info.value)


def test_zero_frames_and_missing_file(tmp_path, arrays):
    empty = {k: v[:0] if k != "env_ids" else v for k, v in arrays.items()}
    out = tmp_path / "empty.npz"
    with pytest.raises(ro.RolloutError, match="zero frames"):
        ro.write_rollout(out, **empty)
    assert list(tmp_path.iterdir()) == []  # nothing half-written
    good = ro.write_rollout(tmp_path / "good.npz", **arrays)
    with np.load(good) as z:
        data = {k: z[k] for k in z.files}
    for k in ("qpos", "qvel", "command", "action", "done", "body_pos", "body_quat", "hand_target_w"):
        data[k] = data[k][:0]
    np.savez(tmp_path / "zero.npz", **data)
    with pytest.raises(ro.RolloutError, match=r"zero\.npz: field 'qpos': zero frames"):
        ro.load_rollout(tmp_path / "zero.npz")
    with pytest.raises(FileNotFoundError, match="nope.npz"):
        ro.load_rollout(tmp_path / "nope.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(ro.RolloutError, match="junk.npz: not a rollout"):
        ro.load_rollout(tmp_path / "junk.npz")


def test_nonfinite_input_rejected(tmp_path, arrays):
    bad = dict(arrays)
    bad["qpos"] = arrays["qpos"].copy()
    bad["qpos"][3, 1, 10] = np.nan
    with pytest.raises(ro.RolloutError, match="field 'qpos': contains NaN"):
        ro.write_rollout(tmp_path / "r.npz", **bad)
    assert not (tmp_path / "r.npz").exists()
