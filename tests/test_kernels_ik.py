"""kernels/ik.py: the batched point IK recovers robot configurations, respects the joint limits, checks shapes."""

import numpy as np
import pytest
import warp as wp

from warploco import robot
from warploco.kernels import fk, ik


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


def _solve(solver, targets, init, iterations=30, reg=1e-7):
    n, model = solver.nworld, solver.model
    solver.cand.root_pos.assign(init[:, :3].astype(np.float32))
    solver.cand.root_quat.assign(init[:, 3:7].astype(np.float32))
    solver.cand.joint_q.assign(init[:, 7:].astype(np.float32))
    cur = solver.solve(
        wp.array(targets.astype(np.float32), dtype=wp.vec3, device=model.device),
        wp.ones((n, model.npoint), dtype=float, device=model.device),
        wp.array(init[:, 7:].astype(np.float32), device=model.device),
        wp.full(model.njoint, reg, dtype=float, device=model.device),
        iterations=iterations,
    )
    return cur.points.numpy(), cur.joint_q.numpy(), cur.root_quat.numpy()


def test_point_ik_recovers_robot_configurations(cpu, rng, random_qpos):
    """Targets from robot FK at random configurations; IK started from a perturbed (neighbouring-frame
    like) guess recovers every key point to < 1 mm and stays inside the joint limits."""
    model = fk.fk_model(robot.H1, points=_ik_points(), device=cpu)
    n = 256
    truth = random_qpos(rng, n, spread=0.6)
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
    points, q, _ = _solve(ik.PointIK(model, n), targets, init)
    err = np.linalg.norm(points - targets, axis=-1)
    assert err.max() < 1e-3, f"max key point error {err.max():.2e} m"
    assert np.all(q >= lo.astype(np.float32)) and np.all(q <= hi.astype(np.float32))


def test_point_ik_respects_limits_for_unreachable_targets(cpu, rng, random_qpos):
    """Targets from configurations beyond the joint limits: iterates never leave the limits, and the
    joints that should be pushed past a limit end on it."""
    model = fk.fk_model(robot.H1, points=_ik_points(), device=cpu)
    n = 64
    qpos = random_qpos(rng, n, spread=0.3)
    knee = [model.joint_names.index(f"{s}_knee") for s in ("left", "right")]
    qpos[:, 7 + np.array(knee)] = -0.6  # hyper-extended: the limit is -0.26
    _, _, targets = fk.fk_numpy(model, qpos)
    init = qpos.copy()
    init[:, 7:] = robot.H1.default_joint_pos
    _, q, _ = _solve(ik.PointIK(model, n), targets, init, iterations=40)
    lo, hi = model.joint_range[:, 0].astype(np.float32), model.joint_range[:, 1].astype(np.float32)
    assert np.all(q >= lo) and np.all(q <= hi)
    np.testing.assert_allclose(q[:, knee], lo[knee][None].repeat(n, 0), atol=2e-2)


def test_point_ik_checks_shapes(cpu):
    model = fk.fk_model(robot.H1, points=_ik_points(), device=cpu)
    solver = ik.PointIK(model, 3)
    bad = wp.zeros((3, model.npoint + 1), dtype=wp.vec3, device=cpu)
    good_w = wp.zeros((3, model.npoint), dtype=float, device=cpu)
    q = wp.zeros((3, model.njoint), dtype=float, device=cpu)
    with pytest.raises(ValueError, match="target shape"):
        solver.solve(bad, good_w, q, wp.zeros(model.njoint, dtype=float, device=cpu))


def test_lowest_geom_point_matches_numpy(cpu, rng, random_qpos):
    """kernels.ik.fk_lowest (FK + lowest geom z on the device) against the NumPy RobotGeoms.lowest on
    random poses, and against C MuJoCo's own geom placement (robot.lowest_geom_point) on a few."""
    import mujoco

    from warploco.imitation import quality, retarget

    model = retarget.ik_model(device=cpu)
    geoms = quality.RobotGeoms(model)
    qpos = random_qpos(rng, 64)
    points, low = ik.fk_lowest(model, geoms, qpos)
    xpos, xquat, pts = fk.fk_numpy(model, qpos)
    np.testing.assert_allclose(low, geoms.lowest(xpos, xquat), atol=2e-5)
    np.testing.assert_allclose(points, pts, atol=1e-5)
    m = robot.compile_model()
    d = mujoco.MjData(m)
    for i in range(4):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        assert low[i] == pytest.approx(robot.lowest_geom_point(m, d), abs=2e-5)
