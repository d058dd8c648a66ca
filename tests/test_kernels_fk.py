"""kernels/fk.py: batched FK against C MuJoCo, its adjoint against finite differences, and the point IK."""

import mujoco
import numpy as np
import pytest
import warp as wp

from warploco import robot
from warploco.kernels import fk


@pytest.fixture(scope="module")
def mj():
    m = robot.compile_model()
    return m, mujoco.MjData(m)


def _random_qpos(rng, n, m, spread=1.0):
    lo, hi = m.jnt_range[1:, 0], m.jnt_range[1:, 1]
    qpos = np.zeros((n, m.nq))
    qpos[:, :3] = rng.normal(size=(n, 3))
    quat = rng.normal(size=(n, 4))
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    mid, half = (lo + hi) / 2, (hi - lo) / 2
    qpos[:, 7:] = mid + spread * half * rng.uniform(-1, 1, size=(n, m.nq - 7))
    return qpos


def _quat_close(a, b):
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))


@pytest.mark.parametrize("source", ["description", "mjmodel"])
def test_fk_matches_mujoco(cpu, rng, mj, source):
    m, d = mj
    if source == "description":
        model = fk.fk_model(robot.H1, points=fk.site_points(robot.H1, robot.H1.site_names), device=cpu)
    else:
        model = fk.fk_model_from_mjmodel(m, device=cpu)
    assert model.joint_names == robot.JOINT_NAMES
    assert model.body_names == tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, m.nbody))
    np.testing.assert_allclose(model.joint_range, m.jnt_range[1:])
    qpos = _random_qpos(rng, 64, m)
    xpos, xquat, points = fk.fk_numpy(model, qpos)
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in model.point_names]
    for i in range(len(qpos)):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(xpos[i], d.xpos[1:], atol=1e-5)
        assert _quat_close(xquat[i], d.xquat[1:]).max() < 1e-5
        np.testing.assert_allclose(points[i], d.site_xpos[sites], atol=1e-5)


def test_end_effector_points_default(cpu):
    model = fk.fk_model(device=cpu)
    assert model.point_names == robot.END_EFFECTOR_SITES
    with pytest.raises(ValueError, match="no site 'nose'"):
        fk.site_points(robot.H1, ["nose"])
    with pytest.raises(ValueError, match="unknown body 'tail'"):
        fk.fk_model(robot.H1, points=[("p", "tail", (0, 0, 0))], device=cpu)


def test_fk_rejects_bad_shapes(cpu):
    model = fk.fk_model(device=cpu)
    data = fk.fk_data(model, 4)
    with pytest.raises(ValueError, match=r"qpos shape \(4, 25\)"):
        fk.forward_kinematics_qpos(model, wp.zeros((4, 25), dtype=float, device=cpu), data)
    with pytest.raises(ValueError, match="joint_q"):
        fk.forward_kinematics(model, data.root_pos, data.root_quat, wp.zeros((4, 18), dtype=float, device=cpu), data)


@wp.kernel
def _weighted_sum(
    points: wp.array2d[wp.vec3],
    wpts: wp.array2d[wp.vec3],
    xpos: wp.array2d[wp.vec3],
    wxpos: wp.array2d[wp.vec3],
    xquat: wp.array2d[wp.quat],
    wxquat: wp.array2d[wp.quat],
    out: wp.array[float],
):
    i, j = wp.tid()
    if j < points.shape[1]:
        wp.atomic_add(out, 0, wp.dot(points[i, j], wpts[i, j]))
    wp.atomic_add(out, 0, wp.dot(xpos[i, j], wxpos[i, j]) + wp.dot(xquat[i, j], wxquat[i, j]))


def test_fk_adjoint_matches_finite_differences(cpu, rng, mj):
    """Gradient of a random linear function of (points, xpos, xquat) w.r.t. qpos, from ``wp.Tape``,
    against float64 central differences of C MuJoCo's kinematics."""
    m, d = mj
    model = fk.fk_model(device=cpu)
    n = 6
    qpos = _random_qpos(rng, n, m)
    w = [rng.normal(size=(n, k, dim)) for k, dim in ((model.npoint, 3), (model.nbody, 3), (model.nbody, 4))]
    qp = wp.array(qpos.astype(np.float32), dtype=float, device=cpu, requires_grad=True)
    data = fk.fk_data(model, n, requires_grad=True)
    warr = [
        wp.array(x.astype(np.float32), dtype=t, device=cpu) for x, t in zip(w, (wp.vec3, wp.vec3, wp.quat), strict=True)
    ]
    out = wp.zeros(1, dtype=float, device=cpu, requires_grad=True)
    tape = wp.Tape()
    with tape:
        fk.forward_kinematics_qpos(model, qp, data)
        wp.launch(
            _weighted_sum,
            dim=(n, model.nbody),
            inputs=[data.points, warr[0], data.xpos, warr[1], data.xquat, warr[2]],
            outputs=[out],
            device=cpu,
        )
    tape.backward(out)
    grad = qp.grad.numpy()
    # The separate-input path (root pose + joint angles: what the pretraining loss uses) gets the same adjoint.
    rp = wp.array(qpos[:, :3].astype(np.float32), dtype=wp.vec3, device=cpu, requires_grad=True)
    rq = wp.array(qpos[:, 3:7].astype(np.float32), dtype=wp.quat, device=cpu, requires_grad=True)
    jq = wp.array(qpos[:, 7:].astype(np.float32), dtype=float, device=cpu, requires_grad=True)
    data2 = fk.fk_data(model, n, requires_grad=True)
    out2 = wp.zeros(1, dtype=float, device=cpu, requires_grad=True)
    tape2 = wp.Tape()
    with tape2:
        fk.forward_kinematics(model, rp, rq, jq, data2)
        wp.launch(
            _weighted_sum,
            dim=(n, model.nbody),
            inputs=[data2.points, warr[0], data2.xpos, warr[1], data2.xquat, warr[2]],
            outputs=[out2],
            device=cpu,
        )
    tape2.backward(out2)
    sep = np.concatenate([rp.grad.numpy(), rq.grad.numpy(), jq.grad.numpy()], axis=1)
    np.testing.assert_allclose(sep, grad, rtol=1e-6, atol=1e-6)

    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, s) for s in model.point_names]

    def f(i, q):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        return (d.site_xpos[sites] * w[0][i]).sum() + (d.xpos[1:] * w[1][i]).sum() + (d.xquat[1:] * w[2][i]).sum()

    eps = 1e-6
    num = np.zeros_like(qpos)
    for i in range(n):
        for k in range(m.nq):
            e = np.zeros(m.nq)
            e[k] = eps
            num[i, k] = (f(i, qpos[i] + e) - f(i, qpos[i] - e)) / (2 * eps)
    # float32 kernel vs float64 differences: agreement to ~1e-6 of the gradient's scale.
    np.testing.assert_allclose(grad, num, atol=1e-4 * np.abs(num).max())


# --------------------------------------------------------------------------------------------
# Point IK


def _ik_points():
    pts = [("pelvis", "pelvis", (0, 0, 0))]
    for s in ("left", "right"):
        pts += [
            (f"{s}_knee", f"{s}_knee_link", (0, 0, 0)),
            (f"{s}_ankle", f"{s}_ankle_link", (0, 0, 0)),
            (f"{s}_foot", f"{s}_ankle_link", (0.05, 0, -0.056)),
            (f"{s}_shoulder", f"{s}_shoulder_roll_link", (0, 0, 0)),
            (f"{s}_elbow", f"{s}_elbow_link", (0, 0, 0)),
            (f"{s}_hand", f"{s}_elbow_link", (0.28, 0, -0.015)),
        ]
    return pts


def _solve(ik, targets, init, iterations=30, reg=1e-7):
    n, model = ik.nworld, ik.model
    ik.cand.root_pos.assign(init[:, :3].astype(np.float32))
    ik.cand.root_quat.assign(init[:, 3:7].astype(np.float32))
    ik.cand.joint_q.assign(init[:, 7:].astype(np.float32))
    cur = ik.solve(
        wp.array(targets.astype(np.float32), dtype=wp.vec3, device=model.device),
        wp.ones((n, model.npoint), dtype=float, device=model.device),
        wp.array(init[:, 7:].astype(np.float32), device=model.device),
        wp.full(model.njoint, reg, dtype=float, device=model.device),
        iterations=iterations,
    )
    return cur.points.numpy(), cur.joint_q.numpy(), cur.root_quat.numpy()


def test_point_ik_recovers_robot_configurations(cpu, rng, mj):
    """Targets from robot FK at random configurations; IK started from a perturbed (neighbouring-frame
    like) guess recovers every key point to < 1 mm and stays inside the joint limits."""
    m, _ = mj
    model = fk.fk_model(robot.H1, points=_ik_points(), device=cpu)
    n = 256
    truth = _random_qpos(rng, n, m, spread=0.6)
    _, _, targets = fk.fk_numpy(model, truth)
    init = truth.copy()
    init[:, :3] += rng.normal(scale=0.03, size=(n, 3))
    yaw = rng.normal(scale=0.1, size=n)
    dq = np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], axis=1)
    w1, v1 = dq[:, :1], dq[:, 1:]
    w2, v2 = truth[:, 3:4], truth[:, 4:7]
    init[:, 3:7] = np.concatenate([w1 * w2 - (v1 * v2).sum(1, keepdims=True), w1 * v2 + w2 * v1 + np.cross(v1, v2)], 1)
    lo, hi = model.joint_range[:, 0], model.joint_range[:, 1]
    init[:, 7:] = np.clip(truth[:, 7:] + rng.normal(scale=0.1, size=(n, 19)), lo, hi)
    points, q, _ = _solve(fk.PointIK(model, n), targets, init)
    err = np.linalg.norm(points - targets, axis=-1)
    assert err.max() < 1e-3, f"max key point error {err.max():.2e} m"
    assert np.all(q >= lo.astype(np.float32)) and np.all(q <= hi.astype(np.float32))


def test_point_ik_respects_limits_for_unreachable_targets(cpu, rng, mj):
    """Targets from configurations beyond the joint limits: iterates never leave the limits, and the
    joints that should be pushed past a limit end on it."""
    m, _ = mj
    model = fk.fk_model(robot.H1, points=_ik_points(), device=cpu)
    n = 64
    qpos = _random_qpos(rng, n, m, spread=0.3)
    knee = [model.joint_names.index(f"{s}_knee") for s in ("left", "right")]
    qpos[:, 7 + np.array(knee)] = -0.6  # hyper-extended: the limit is -0.26
    _, _, targets = fk.fk_numpy(model, qpos)
    init = qpos.copy()
    init[:, 7:] = robot.H1.default_joint_pos
    _, q, _ = _solve(fk.PointIK(model, n), targets, init, iterations=40)
    lo, hi = model.joint_range[:, 0].astype(np.float32), model.joint_range[:, 1].astype(np.float32)
    assert np.all(q >= lo) and np.all(q <= hi)
    np.testing.assert_allclose(q[:, knee], lo[knee][None].repeat(n, 0), atol=2e-2)


def test_point_ik_checks_shapes(cpu):
    model = fk.fk_model(robot.H1, points=_ik_points(), device=cpu)
    ik = fk.PointIK(model, 3)
    bad = wp.zeros((3, model.npoint + 1), dtype=wp.vec3, device=cpu)
    good_w = wp.zeros((3, model.npoint), dtype=float, device=cpu)
    q = wp.zeros((3, model.njoint), dtype=float, device=cpu)
    with pytest.raises(ValueError, match="target shape"):
        ik.solve(bad, good_w, q, wp.zeros(model.njoint, dtype=float, device=cpu))
