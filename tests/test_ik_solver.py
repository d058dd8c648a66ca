"""kernels/ik.py: one step of the one-launch LM solver (analytic normal equations with the root block
from sums over the points, envelope Cholesky, forward kinematics in the thread) equals a damped
Gauss-Newton step computed in NumPy from a finite-difference Jacobian, and the returned poses are
the FK of the returned configuration."""

import numpy as np
import warp as wp

from warploco import robot
from warploco import rotations as rot
from warploco.imitation import retarget
from warploco.kernels import fk


def _points(model64, root_pos, root_quat, q):
    """Key points (npoint, 3) of one configuration by the float64 FK (finite differences need it)."""
    dev = model64.device
    data = fk.FkData(
        root_pos=wp.array(root_pos[None], dtype=wp.vec3d, device=dev),
        root_quat=wp.array(root_quat[None], dtype=wp.quatd, device=dev),
        joint_q=wp.array(q[None], dtype=wp.float64, device=dev),
        xpos=wp.zeros((1, model64.nbody), dtype=wp.vec3d, device=dev),
        xquat=wp.zeros((1, model64.nbody), dtype=wp.quatd, device=dev),
        points=wp.zeros((1, model64.npoint), dtype=wp.vec3d, device=dev),
    )
    fk.forward_kinematics(model64, data.root_pos, data.root_quat, data.joint_q, data)
    return data.points.numpy()[0]


def test_one_lm_step_is_the_damped_gauss_newton_step(cpu, rng):
    from warploco.kernels import ik

    model = retarget.ik_model(device=cpu)
    model64 = fk.fk_model_float64(model)
    nj = model.njoint
    q0 = robot.H1.default_joint_pos + rng.uniform(-0.2, 0.2, nj)
    lo, hi = model.joint_range.T
    q0 = np.clip(q0, lo + 0.3, hi - 0.3)  # away from the limits: no joint is fixed or clamped
    rp0 = np.array([0.1, -0.2, 1.0])
    rq0 = rot.axis_angle_to_quat(np.array([0.1, -0.05, 0.4]))
    turn = rot.axis_angle_to_quat(np.array([0.03, 0.02, -0.04]))
    target = _points(model64, rp0 + [0.02, -0.01, 0.015], rot.quat_mul(turn, rq0), q0 + rng.uniform(-0.05, 0.05, nj))
    weight = rng.uniform(0.5, 2.0, model.npoint)
    qref = q0 + rng.uniform(-0.1, 0.1, nj)
    reg = rng.uniform(1e-3, 1e-2, nj)
    lam0 = 1e-3

    def residual(x):
        rq = rot.quat_mul(rot.axis_angle_to_quat(x[nj + 3 :]), rq0)
        p = _points(model64, rp0 + x[nj : nj + 3], rq, q0 + x[:nj])
        return np.concatenate([(np.sqrt(weight)[:, None] * (p - target)).ravel(), np.sqrt(reg) * (q0 + x[:nj] - qref)])

    x0 = np.zeros(nj + 6)  # unknowns: hinges, root translation, root rotation (world, left-multiplied)
    eps = 1e-6
    jac = np.stack([(residual(x0 + eps * e) - residual(x0 - eps * e)) / (2 * eps) for e in np.eye(nj + 6)], axis=1)
    a = jac.T @ jac
    g = jac.T @ residual(x0)
    mu = max(lam0 * 0.3, 1e-6)  # the damping after the initial guess is accepted
    a[np.diag_indices_from(a)] += mu * np.diag(a) + 1e-6
    dx = -np.linalg.solve(a, g)

    solver = ik.PointIK(model, 1)
    solver.cand.root_pos.assign(rp0[None].astype(np.float32))
    solver.cand.root_quat.assign(rq0[None].astype(np.float32))
    solver.cand.joint_q.assign(q0[None].astype(np.float32))
    dev = model.device
    cur = solver.solve(
        wp.array(target[None].astype(np.float32), dtype=wp.vec3, device=dev),
        wp.array(weight[None].astype(np.float32), device=dev),
        wp.array(qref[None].astype(np.float32), device=dev),
        wp.array(reg.astype(np.float32), device=dev),
        iterations=1, lam_init=lam0,
    )  # fmt: skip
    np.testing.assert_allclose(cur.joint_q.numpy()[0], q0 + dx[:nj], atol=2e-4)
    np.testing.assert_allclose(cur.root_pos.numpy()[0], rp0 + dx[nj : nj + 3], atol=1e-4)
    want_q = rot.quat_mul(rot.axis_angle_to_quat(dx[nj + 3 :]), rq0)
    assert abs(float(np.dot(cur.root_quat.numpy()[0], want_q))) > 1 - 1e-7
    # the step was taken (it lowers the cost) and the returned poses are the FK of the returned configuration
    assert 0.5 * np.sum(residual(dx) ** 2) < 0.5 * np.sum(residual(x0) ** 2)
    qpos = np.concatenate([cur.root_pos.numpy(), cur.root_quat.numpy(), cur.joint_q.numpy()], axis=1)
    xpos, xquat, pts = fk.fk_numpy(model, qpos.astype(np.float64))
    np.testing.assert_allclose(cur.points.numpy(), pts, atol=2e-5)
    np.testing.assert_allclose(cur.xpos.numpy(), xpos, atol=2e-5)
    assert solver.cost.numpy()[0] == np.float32(solver.cost.numpy()[0]) and solver.cost.numpy()[0] > 0
