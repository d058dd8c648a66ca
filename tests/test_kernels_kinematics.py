"""kernels/kinematics.py: base state against NumPy, end effectors against C MuJoCo."""

import mujoco
import mujoco_warp as mjw
import numpy as np
import pytest
import warp as wp
from np_oracles import quat_to_matrix

from warploco.kernels import kinematics
from warploco.robot import END_EFFECTOR_SITES, H1, ROOT_BODY, SpecOptions, build_spec, standing_qpos

A = H1.num_joints
NQ, NV = 7 + A, 6 + A


_np_mat = quat_to_matrix


def _wrap(a):
    return np.angle(np.exp(1j * a))


def _heading_rot_T(yaw):
    """World -> heading frame rotations. Shape: (n, 3, 3)."""
    c, s = np.cos(yaw), np.sin(yaw)
    z, o = np.zeros_like(c), np.ones_like(c)
    return np.stack([np.stack([c, s, z], -1), np.stack([-s, c, z], -1), np.stack([z, z, o], -1)], 1)


def _random_states(rng, n):
    lo, hi = H1.joint_array("range").T
    qpos = np.tile(standing_qpos(H1), (n, 1))
    qpos[:, :3] += rng.uniform(-1.0, 1.0, size=(n, 3))
    quat = rng.normal(size=(n, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    qpos[:, 7:] = rng.uniform(lo, hi, size=(n, A))
    qvel = rng.normal(scale=1.0, size=(n, NV))
    return qpos.astype(np.float32), qvel.astype(np.float32)


def test_base_state_matches_numpy(cpu, rng):
    n = 64
    qpos, qvel = _random_states(rng, n)
    qpos[0, 3:7] = [np.cos(0.4), 0.0, 0.0, np.sin(0.4)]  # pure yaw of 0.8 rad
    outs = dict(
        lin=wp.zeros(n, dtype=wp.vec3, device=cpu),
        ang=wp.zeros(n, dtype=wp.vec3, device=cpu),
        yaw_rate=wp.zeros(n, dtype=wp.float32, device=cpu),
        grav=wp.zeros(n, dtype=wp.vec3, device=cpu),
        heading=wp.zeros(n, dtype=wp.float32, device=cpu),
    )
    kinematics.base_state(
        wp.array(qpos, dtype=wp.float32, device=cpu), wp.array(qvel, dtype=wp.float32, device=cpu), *outs.values()
    )
    got = {k: v.numpy() for k, v in outs.items()}

    q = qpos[:, 3:7].astype(np.float64)
    R = _np_mat(q / np.linalg.norm(q, axis=1, keepdims=True))
    yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    v_w, w_b = qvel[:, :3].astype(np.float64), qvel[:, 3:6].astype(np.float64)
    np.testing.assert_allclose(got["lin"], np.einsum("nij,nj->ni", _heading_rot_T(yaw), v_w), atol=2e-6)
    np.testing.assert_array_equal(got["ang"], qvel[:, 3:6])
    np.testing.assert_allclose(got["yaw_rate"], np.einsum("nij,nj->ni", R, w_b)[:, 2], atol=2e-6)
    np.testing.assert_allclose(got["grav"], -R[:, 2, :], atol=2e-6)
    np.testing.assert_allclose(_wrap(got["heading"] - yaw), 0.0, atol=2e-6)
    assert abs(got["heading"][0] - 0.8) < 1e-6
    assert np.all((got["heading"] > -np.pi - 1e-6) & (got["heading"] <= np.pi + 1e-6))


@pytest.fixture(scope="module")
def h1_scene():
    """C MuJoCo H1 scene model and its MuJoCo Warp copy on the CPU."""
    mjm = build_spec(H1, SpecOptions(scene=True)).compile()
    with wp.ScopedDevice("cpu"):
        m = mjw.put_model(mjm)
    return mjm, m


def test_end_effectors_match_c_mujoco(cpu, rng, h1_scene):
    mjm, m = h1_scene
    n = 8
    qpos, qvel = _random_states(rng, n)
    mjd = mujoco.MjData(mjm)
    site_ids = np.array([mjm.site(name).id for name in END_EFFECTOR_SITES], dtype=np.int32)
    site_bodyid = mjm.site_bodyid[site_ids].astype(np.int32)
    root_body = int(mjm.body_rootid[site_bodyid[0]])
    assert np.all(mjm.body_rootid[site_bodyid] == root_body) and root_body == mjm.body(ROOT_BODY).id

    with wp.ScopedDevice(cpu):
        d = mjw.put_data(mjm, mjd, nworld=n)
        d.qpos.assign(qpos)
        d.qvel.assign(qvel)
        mjw.kinematics(m, d)
        mjw.com_pos(m, d)
        mjw.com_vel(m, d)
        pos_h = wp.zeros((n, 4), dtype=wp.vec3)
        pos_w = wp.zeros((n, 4), dtype=wp.vec3)
        vel_w = wp.zeros((n, 4), dtype=wp.vec3)
        kinematics.end_effectors(
            d.qpos,
            d.site_xpos,
            d.subtree_com,
            d.cvel,
            wp.array(site_ids, dtype=wp.int32),
            wp.array(site_bodyid, dtype=wp.int32),
            root_body,
            pos_h,
            pos_w,
            vel_w,
        )
    got_h, got_w, got_v = pos_h.numpy(), pos_w.numpy(), vel_w.numpy()

    want_h = np.zeros((n, 4, 3))
    want_w = np.zeros((n, 4, 3))
    want_v = np.zeros((n, 4, 3))
    res = np.zeros(6)
    for w in range(n):
        mjd.qpos[:] = qpos[w]
        mjd.qvel[:] = qvel[w]
        mujoco.mj_forward(mjm, mjd)
        xmat = mjd.xmat[root_body].reshape(3, 3)
        yaw = np.arctan2(xmat[1, 0], xmat[0, 0])
        want_w[w] = mjd.site_xpos[site_ids]
        want_h[w] = (mjd.site_xpos[site_ids] - mjd.xpos[root_body]) @ _heading_rot_T(np.array([yaw]))[0].T
        for e, sid in enumerate(site_ids):
            mujoco.mj_objectVelocity(mjm, mjd, mujoco.mjtObj.mjOBJ_SITE, int(sid), res, 0)
            want_v[w, e] = res[3:]
    np.testing.assert_allclose(got_w, want_w, atol=1e-5)
    np.testing.assert_allclose(got_h, want_h, atol=1e-5)
    np.testing.assert_allclose(got_v, want_v, atol=1e-5, rtol=1e-5)
    # non-trivial states: the sites move, and the heading frame differs from the world frame
    assert np.abs(want_v).max() > 0.5 and np.abs(want_h - (want_w - qpos[:, None, :3])).max() > 0.1


def test_launchers_reject_bad_arrays(cpu):
    n = 2
    qpos = wp.zeros((n, NQ), dtype=wp.float32, device=cpu)
    qvel = wp.zeros((n, NV), dtype=wp.float32, device=cpu)
    v = wp.zeros(n, dtype=wp.vec3, device=cpu)
    f = wp.zeros(n, dtype=wp.float32, device=cpu)
    with pytest.raises(ValueError, match="yaw_rate_out: dtype"):
        kinematics.base_state(qpos, qvel, v, v, v, v, f)
    with pytest.raises(ValueError, match="qvel: shape"):
        kinematics.base_state(qpos, wp.zeros((n, 3), dtype=wp.float32, device=cpu), v, v, f, v, f)
    xpos = wp.zeros((n, 6), dtype=wp.vec3, device=cpu)
    com = wp.zeros((n, 5), dtype=wp.vec3, device=cpu)
    cvel = wp.zeros((n, 5), dtype=wp.spatial_vector, device=cpu)
    ids = wp.zeros(4, dtype=wp.int32, device=cpu)
    out = wp.zeros((n, 4), dtype=wp.vec3, device=cpu)
    kinematics.end_effectors(qpos, xpos, com, cvel, ids, ids, 1, out, out, out)  # valid
    with pytest.raises(ValueError, match="root_body"):
        kinematics.end_effectors(qpos, xpos, com, cvel, ids, ids, 5, out, out, out)
    with pytest.raises(ValueError, match="cvel: dtype"):
        kinematics.end_effectors(qpos, xpos, com, com, ids, ids, 1, out, out, out)
    with pytest.raises(ValueError, match="ee_vel_w_out: shape"):
        kinematics.end_effectors(
            qpos, xpos, com, cvel, ids, ids, 1, out, out, wp.zeros((n, 3), dtype=wp.vec3, device=cpu)
        )


def test_graph_capture_replay_matches_eager(cpu, rng):
    n, ns, nb, ne = 8, 6, 5, 4
    qpos, qvel = _random_states(rng, n)
    site_xpos = rng.normal(size=(n, ns, 3)).astype(np.float32)
    com = rng.normal(size=(n, nb, 3)).astype(np.float32)
    cvel = rng.normal(size=(n, nb, 6)).astype(np.float32)
    ids = wp.array(np.array([5, 0, 3, 2], np.int32), dtype=wp.int32, device=cpu)
    bodies = wp.array(np.array([4, 1, 2, 3], np.int32), dtype=wp.int32, device=cpu)

    def buffers():
        f = lambda x, dt=wp.float32: wp.array(x, dtype=dt, device=cpu)  # noqa: E731
        b = dict(qpos=f(qpos), qvel=f(qvel), xpos=f(site_xpos, wp.vec3), com=f(com, wp.vec3))
        b["cvel"] = f(cvel, wp.spatial_vector)
        for k in ("lin", "ang", "grav"):
            b[k] = wp.zeros(n, dtype=wp.vec3, device=cpu)
        for k in ("yaw_rate", "heading"):
            b[k] = wp.zeros(n, dtype=wp.float32, device=cpu)
        for k in ("pos_h", "pos_w", "vel_w"):
            b[k] = wp.zeros((n, ne), dtype=wp.vec3, device=cpu)
        return b

    def launch(b):
        kinematics.base_state(b["qpos"], b["qvel"], b["lin"], b["ang"], b["yaw_rate"], b["grav"], b["heading"])
        kinematics.end_effectors(
            b["qpos"], b["xpos"], b["com"], b["cvel"], ids, bodies, 1, b["pos_h"], b["pos_w"], b["vel_w"]
        )

    eager, graph = buffers(), buffers()
    launch(eager)
    with wp.ScopedCapture(device=cpu) as cap:
        launch(graph)
    assert not graph["pos_h"].numpy().any()
    wp.capture_launch(cap.graph)
    for k in eager:
        np.testing.assert_array_equal(graph[k].numpy(), eager[k].numpy(), err_msg=k)
    np.testing.assert_array_equal(graph["pos_w"].numpy(), site_xpos[:, [5, 0, 3, 2]])
