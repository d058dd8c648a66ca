"""kernels/fk.py: batched FK against C MuJoCo, and its adjoint against finite differences."""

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


def _quat_close(a, b):
    return np.minimum(np.abs(a - b).max(-1), np.abs(a + b).max(-1))


@pytest.mark.parametrize("source", ["description", "mjmodel"])
def test_fk_matches_mujoco(cpu, rng, mj, random_qpos, source):
    m, d = mj
    if source == "description":
        model = fk.fk_model(robot.H1, points=fk.site_points(robot.H1, robot.H1.site_names), device=cpu)
    else:
        model = fk.fk_model_from_mjmodel(m, device=cpu)
    assert model.joint_names == robot.JOINT_NAMES
    assert model.body_names == tuple(mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, i) for i in range(1, m.nbody))
    np.testing.assert_allclose(model.joint_range, m.jnt_range[1:])
    qpos = random_qpos(rng, 64)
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


def test_fk_adjoint_matches_finite_differences(cpu, rng, mj, random_qpos):
    """Gradient of a random linear function of (points, xpos, xquat) w.r.t. qpos, from ``wp.Tape``,
    against float64 central differences of C MuJoCo's kinematics."""
    m, d = mj
    model = fk.fk_model(device=cpu)
    n = 6
    qpos = random_qpos(rng, n)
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


@pytest.mark.parametrize("f64", [False, True])
def test_forward_only_kernel_equals_differentiable_kernel(cpu, rng, random_qpos, f64):
    """Without requires_grad the launcher takes the while-loop kernel: the same bits as the tape kernel."""
    model = fk.fk_model(robot.H1, points=fk.site_points(robot.H1, robot.H1.site_names), device=cpu)
    if f64:
        model = fk.fk_model_float64(model)
    vec, quat, sc = (wp.vec3d, wp.quatd, wp.float64) if f64 else (wp.vec3, wp.quat, wp.float32)
    qpos = random_qpos(rng, 37).astype(np.float64 if f64 else np.float32)
    out = {}
    for grad in (False, True):
        rp = wp.array(qpos[:, :3], dtype=vec, device=cpu, requires_grad=grad)
        rq = wp.array(qpos[:, 3:7], dtype=quat, device=cpu, requires_grad=grad)
        jq = wp.array(qpos[:, 7:], dtype=sc, device=cpu, requires_grad=grad)
        data = [wp.zeros((37, n), dtype=t, device=cpu) for n, t in ((model.nbody, vec), (model.nbody, quat))]
        pts = wp.zeros((37, model.npoint), dtype=vec, device=cpu)
        d = fk.FkData(root_pos=rp, root_quat=rq, joint_q=jq, xpos=data[0], xquat=data[1], points=pts)
        fk.forward_kinematics(model, rp, rq, jq, d)
        out[grad] = [a.numpy() for a in (d.xpos, d.xquat, d.points)]
    for a, b in zip(out[False], out[True], strict=True):
        assert np.array_equal(a, b)
    assert np.abs(out[False][2]).max() > 0.1  # the points were written
