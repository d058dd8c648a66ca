"""kernels/observations.py: policy/critic layout and scales against NumPy, clip, capture."""

import numpy as np
import pytest
import warp as wp
from np_oracles import quat_to_matrix

from warploco.envs.config import ObservationCfg
from warploco.kernels import observations as ko

A, E, NQ, NV = 19, 4, 26, 25


_np_mat = quat_to_matrix


def _random_state(rng, n):
    qpos = rng.normal(size=(n, NQ))
    qpos[:, 2] = rng.uniform(0.3, 1.2, n)
    quat = rng.normal(size=(n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, 3:7] = quat * rng.uniform(0.9, 1.1, (n, 1))  # not exactly unit: the kernel normalises
    qvel = rng.normal(scale=2.0, size=(n, NV))
    perm = rng.permutation(A)  # a non-trivial address map: the kernel must use it
    return {
        "qpos": qpos.astype(np.float32),
        "qvel": qvel.astype(np.float32),
        "qpos_adr": (7 + perm).astype(np.int32),
        "dof_adr": (6 + perm).astype(np.int32),
        "default_q": rng.uniform(-0.5, 0.5, A).astype(np.float32),
        "last_action": rng.normal(size=(n, A)).astype(np.float32),
        "command": rng.normal(size=(n, 9)).astype(np.float32),
        "ee_pos_h": rng.normal(scale=0.5, size=(n, E, 3)).astype(np.float32),
    }


def _np_obs(s, cfg):
    qpos, qvel = s["qpos"].astype(np.float64), s["qvel"].astype(np.float64)
    q = qpos[:, 3:7] / np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
    R = _np_mat(q)
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    c, sn = np.cos(yaw), np.sin(yaw)
    v = qvel[:, 0:3]
    lin_h = np.stack([c * v[:, 0] + sn * v[:, 1], -sn * v[:, 0] + c * v[:, 1], v[:, 2]], 1)
    grav = -R[:, 2, :]  # R^T (0, 0, -1)
    cs = cfg.command_scale
    cmd_scale = np.array([cs[0], cs[1], cs[2]] + [cs[3]] * 6)
    policy = np.concatenate(
        [
            qvel[:, 3:6] * cfg.ang_vel_scale,
            grav,
            (qpos[:, s["qpos_adr"]] - s["default_q"]) * cfg.joint_pos_scale,
            qvel[:, s["dof_adr"]] * cfg.joint_vel_scale,
            s["last_action"],
            s["command"] * cmd_scale,
        ],
        axis=1,
    )
    critic = np.concatenate(
        [policy, lin_h * cfg.lin_vel_scale, qpos[:, 2:3], s["ee_pos_h"].reshape(len(qpos), -1)], axis=1
    )
    return np.clip(policy, -cfg.clip, cfg.clip), np.clip(critic, -cfg.clip, cfg.clip)


def _launch(s, cfg, device):
    n = len(s["qpos"])
    dtypes = {"ee_pos_h": wp.vec3}
    arrs = {
        k: wp.array(v, dtype=dtypes[k], device=device) if k in dtypes else wp.array(v, device=device)
        for k, v in s.items()
    }
    policy = wp.zeros((n, ko.POLICY_OBS_DIM), dtype=float, device=device)
    critic = wp.zeros((n, ko.CRITIC_OBS_DIM), dtype=float, device=device)
    args = [arrs[k] for k in ("qpos", "qvel", "qpos_adr", "dof_adr", "default_q", "last_action", "command", "ee_pos_h")]
    ko.compute_observations(ko.obs_params(cfg), *args, policy, critic)
    return policy, critic, args


def test_layout_constants():
    assert ko.POLICY_OBS_DIM == 72 and ko.CRITIC_OBS_DIM == 88
    for slices, dim in ((ko.POLICY_SLICES, ko.POLICY_OBS_DIM), (ko.CRITIC_SLICES, ko.CRITIC_OBS_DIM)):
        covered = np.concatenate([np.arange(dim)[s] for s in slices.values()])
        np.testing.assert_array_equal(np.sort(covered), np.arange(dim))  # a partition, no gaps or overlaps


@pytest.mark.parametrize(
    "cfg",
    [
        ObservationCfg(),
        ObservationCfg(
            ang_vel_scale=0.7,
            joint_pos_scale=1.3,
            joint_vel_scale=0.1,
            lin_vel_scale=3.0,
            command_scale=(1.5, 2.5, 0.5, 2.0),
        ),
    ],
)
def test_observations_match_numpy(cpu, rng, cfg):
    s = _random_state(rng, 257)
    policy, critic, _ = _launch(s, cfg, cpu)
    ref_p, ref_c = _np_obs(s, cfg)
    np.testing.assert_allclose(policy.numpy(), ref_p, atol=2e-5, rtol=1e-5)
    np.testing.assert_allclose(critic.numpy(), ref_c, atol=2e-5, rtol=1e-5)
    # Named blocks, spot checks of the physics conventions.
    p = policy.numpy()
    g = p[:, ko.POLICY_SLICES["projected_gravity"]]
    np.testing.assert_allclose(np.linalg.norm(g, axis=1), 1.0, atol=1e-5)
    np.testing.assert_allclose(critic.numpy()[:, ko.CRITIC_SLICES["base_height"]][:, 0], s["qpos"][:, 2])


def test_heading_frame_velocity_ignores_pitch_and_roll(cpu, rng):
    """A base yawed by psi and pitched: the heading-frame velocity undoes only the yaw."""
    n = 64
    s = _random_state(rng, n)
    yaw = rng.uniform(-np.pi, np.pi, n)
    pitch = rng.uniform(-0.5, 0.5, n)
    qz = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1)
    qy = np.stack([np.cos(pitch / 2), 0 * yaw, np.sin(pitch / 2), 0 * yaw], 1)
    w1, x1, y1, z1 = qz.T
    w2, x2, y2, z2 = qy.T
    q = np.stack(  # Hamilton product qz * qy: R = Rz(yaw) Ry(pitch)
        [
            w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2,
            w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
            w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2,
            w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2,
        ],
        axis=1,
    )
    s["qpos"][:, 3:7] = q
    v_h = rng.normal(size=(n, 3))
    v_w = np.stack(
        [
            np.cos(yaw) * v_h[:, 0] - np.sin(yaw) * v_h[:, 1],
            np.sin(yaw) * v_h[:, 0] + np.cos(yaw) * v_h[:, 1],
            v_h[:, 2],
        ],
        1,
    )
    s["qvel"][:, :3] = v_w
    cfg = ObservationCfg(lin_vel_scale=1.0)
    _, critic, _ = _launch(s, cfg, cpu)
    np.testing.assert_allclose(critic.numpy()[:, ko.CRITIC_SLICES["base_lin_vel"]], v_h, atol=2e-5)


def test_clip(cpu, rng):
    s = _random_state(rng, 100)
    s["qvel"] *= 50.0
    s["command"] *= 10.0
    cfg = ObservationCfg(clip=0.5)
    policy, critic, _ = _launch(s, cfg, cpu)
    ref_p, ref_c = _np_obs(s, cfg)
    assert np.abs(policy.numpy()).max() <= 0.5 and np.abs(critic.numpy()).max() <= 0.5
    assert (np.abs(ref_c) == 0.5).mean() > 0.3  # the clip is active on many entries
    # float32 rotation of velocities ~100 m/s: absolute round-off ~1e-5.
    np.testing.assert_allclose(policy.numpy(), ref_p, atol=1e-4)
    np.testing.assert_allclose(critic.numpy(), ref_c, atol=1e-4)


def test_graph_replay_equals_eager(cpu, rng):
    s = _random_state(rng, 32)
    cfg = ObservationCfg()
    policy, critic, args = _launch(s, cfg, cpu)
    gp = wp.zeros_like(policy)
    gc = wp.zeros_like(critic)
    with wp.ScopedCapture(device=cpu) as cap:
        ko.compute_observations(ko.obs_params(cfg), *args, gp, gc)
    assert np.all(gp.numpy() == 0.0)  # nothing ran during capture
    wp.capture_launch(cap.graph)
    np.testing.assert_array_equal(gp.numpy(), policy.numpy())
    np.testing.assert_array_equal(gc.numpy(), critic.numpy())


def test_bad_inputs_raise(cpu, rng):
    s = _random_state(rng, 4)
    policy, critic, args = _launch(s, ObservationCfg(), cpu)
    p = ko.obs_params(ObservationCfg())
    bad = list(args)
    bad[5] = wp.zeros((4, 18), dtype=float, device=cpu)
    with pytest.raises(ValueError, match="last_action"):
        ko.compute_observations(p, *bad, policy, critic)
    bad = list(args)
    bad[2] = wp.zeros(A, dtype=wp.int64, device=cpu)
    with pytest.raises(ValueError, match="qpos_adr"):
        ko.compute_observations(p, *bad, policy, critic)
    with pytest.raises(ValueError, match="critic_out"):
        ko.compute_observations(p, *args, policy, wp.zeros((4, 87), dtype=float, device=cpu))
    with pytest.raises(ValueError, match="clip"):
        ko.obs_params(ObservationCfg(clip=0.0))
