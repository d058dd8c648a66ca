"""assets/h1_usd/h1.usda through newton's USD importer (``ModelBuilder.add_usd``) against the MJCF of
the same table in C MuJoCo: bodies, joints, limits, masses, drives, colliders, sites, and forward
kinematics (newton ``eval_fk`` on the CPU) at random configurations."""

from __future__ import annotations

import dataclasses

import mujoco
import newton
import numpy as np
import pytest
import warp as wp

from warploco.assets import ASSET_DIR, USD_FILE
from warploco.robot import H1, Site, SpecOptions, compile_model
from warploco.robot_usd import usd_text, write_usd

USD_PATH = ASSET_DIR / USD_FILE


def _name(label: str) -> str:
    return label.rsplit("/", 1)[-1]


@pytest.fixture(scope="module")
def mj() -> mujoco.MjModel:
    return compile_model(H1, SpecOptions())


@pytest.fixture(scope="module")
def imported():
    """(builder, add_usd result); the builder's default friction is changed first so that the
    test sees whether the USD's own material arrives."""
    builder = newton.ModelBuilder()
    builder.default_shape_cfg.mu = 0.3
    result = builder.add_usd(str(USD_PATH))
    return builder, result


def _dof_of(builder) -> dict[str, tuple[int, int]]:
    """Joint name -> (dof index, coordinate index) of each revolute joint."""
    out = {}
    for j, label in enumerate(builder.joint_label):
        if builder.joint_type[j] == newton.JointType.REVOLUTE:
            out[_name(label)] = (builder.joint_qd_start[j], builder.joint_q_start[j])
    return out


def test_bodies_and_joints(imported, mj):
    builder, result = imported
    mj_bodies = [mj.body(i).name for i in range(1, mj.nbody)]
    assert sorted(_name(lb) for lb in builder.body_label) == sorted(mj_bodies)
    assert builder.body_count == len(H1.bodies) == 20
    types = [int(t) for t in builder.joint_type]
    assert types.count(int(newton.JointType.FREE)) == 1
    assert types.count(int(newton.JointType.REVOLUTE)) == 19
    assert len(types) == 20
    free = types.index(int(newton.JointType.FREE))
    assert builder.joint_parent[free] == -1
    assert _name(builder.body_label[builder.joint_child[free]]) == "pelvis"
    assert sorted(_dof_of(builder)) == sorted(H1.joint_names)
    # each revolute joint connects the MJCF's parent and child bodies
    for j, label in enumerate(builder.joint_label):
        if j == free:
            continue
        mj_child = mj.body(mj.joint(_name(label)).bodyid[0])
        assert _name(builder.body_label[builder.joint_child[j]]) == mj_child.name
        assert _name(builder.body_label[builder.joint_parent[j]]) == mj.body(mj_child.parentid[0]).name
    assert result["physics_dt"] == pytest.approx(H1.timestep)
    np.testing.assert_allclose(builder.gravity, (0.0, 0.0, -9.81), rtol=1e-6)


def test_limits_drives_and_joint_parameters(imported, mj):
    builder, _ = imported
    dofs = _dof_of(builder)
    for j in H1.joints:
        dof, coord = dofs[j.name]
        lo, hi = mj.jnt_range[mj.joint(j.name).id]
        assert builder.joint_limit_lower[dof] == pytest.approx(lo, abs=1e-6), j.name
        assert builder.joint_limit_upper[dof] == pytest.approx(hi, abs=1e-6), j.name
        # USD drive gains are per degree; newton converts them back to per radian
        assert builder.joint_target_ke[dof] == pytest.approx(j.kp, rel=1e-6), j.name
        assert builder.joint_target_kd[dof] == pytest.approx(j.kd, rel=1e-6), j.name
        assert builder.joint_target_q[coord] == pytest.approx(j.default_pos, abs=1e-6), j.name
        assert builder.joint_effort_limit[dof] == pytest.approx(j.torque_limit, rel=1e-6), j.name
        assert builder.joint_armature[dof] == pytest.approx(mj.dof_armature[mj.joint(j.name).dofadr[0]], rel=1e-6)
        assert builder.joint_damping[dof] == pytest.approx(mj.dof_damping[mj.joint(j.name).dofadr[0]], rel=1e-6)


def test_mass_properties(imported, mj):
    builder, _ = imported
    assert sum(builder.body_mass) == pytest.approx(float(mj.body_mass.sum()), abs=1e-4)
    for b, label in enumerate(builder.body_label):
        i = mj.body(_name(label)).id
        assert builder.body_mass[b] == pytest.approx(mj.body_mass[i], rel=1e-6), label
        np.testing.assert_allclose(builder.body_com[b], mj.body_ipos[i], atol=1e-7, err_msg=label)
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, mj.body_iquat[i])
        rot = rot.reshape(3, 3)
        expected = rot @ np.diag(mj.body_inertia[i]) @ rot.T
        inertia = np.array(builder.body_inertia[b], dtype=np.float64).reshape(3, 3)  # float32 in newton
        scale = float(mj.body_inertia[i].max())
        np.testing.assert_allclose(inertia, expected, rtol=0, atol=1e-5 * scale, err_msg=label)


def test_colliders_material_and_filters(imported, mj):
    builder, _ = imported
    kinds = {
        int(newton.GeoType.SPHERE): mujoco.mjtGeom.mjGEOM_SPHERE,
        int(newton.GeoType.CAPSULE): mujoco.mjtGeom.mjGEOM_CAPSULE,
        int(newton.GeoType.CYLINDER): mujoco.mjtGeom.mjGEOM_CYLINDER,
        int(newton.GeoType.BOX): mujoco.mjtGeom.mjGEOM_BOX,
    }
    colliders = [s for s in range(builder.shape_count) if builder.shape_flags[s] & newton.ShapeFlags.COLLIDE_SHAPES]
    assert len(colliders) == mj.ngeom == sum(len(b.geoms) for b in H1.bodies)
    for s in colliders:
        g = mj.geom(_name(builder.shape_label[s]))
        assert int(kinds[int(builder.shape_type[s])]) == int(g.type[0]), g.name
        n = {int(mujoco.mjtGeom.mjGEOM_SPHERE): 1, int(mujoco.mjtGeom.mjGEOM_BOX): 3}.get(int(g.type[0]), 2)
        np.testing.assert_allclose(np.array(builder.shape_scale[s])[:n], g.size[:n], rtol=1e-6, err_msg=g.name)
        assert _name(builder.body_label[builder.shape_body[s]]) == mj.body(g.bodyid[0]).name
        assert builder.shape_material_mu[s] == pytest.approx(H1.friction[0])
        assert builder.shape_material_mu_torsional[s] == pytest.approx(H1.friction[1])
        assert builder.shape_material_mu_rolling[s] == pytest.approx(H1.friction[2])
    # contact excludes between non-adjacent bodies become filtered shape pairs
    pairs = {frozenset(p) for p in builder.shape_collision_filter_pairs}
    for a, b in H1.contact_excludes:
        sa = [s for s in colliders if _name(builder.body_label[builder.shape_body[s]]) == a]
        sb = [s for s in colliders if _name(builder.body_label[builder.shape_body[s]]) == b]
        assert sa and sb
        assert all(frozenset((x, y)) in pairs for x in sa for y in sb), (a, b)


def _random_qpos(mj, rng) -> np.ndarray:
    q = np.zeros(mj.nq)
    q[:3] = rng.uniform([-1.0, -1.0, 0.5], [1.0, 1.0, 1.5])
    quat = rng.normal(size=4)
    q[3:7] = quat / np.linalg.norm(quat)
    q[7:] = rng.uniform(mj.jnt_range[1:, 0], mj.jnt_range[1:, 1])
    return q


def _to_newton_q(mj, builder, qpos: np.ndarray) -> np.ndarray:
    """MuJoCo qpos (pos, quat wxyz, hinges) -> newton joint_q (pos, quat xyzw, revolutes by name)."""
    q = np.zeros(builder.joint_coord_count)
    for j, label in enumerate(builder.joint_label):
        start = builder.joint_q_start[j]
        if builder.joint_type[j] == newton.JointType.FREE:
            q[start : start + 3] = qpos[:3]
            q[start + 3 : start + 7] = qpos[[4, 5, 6, 3]]
        else:
            q[start] = qpos[mj.joint(_name(label)).qposadr[0]]
    return q


def _quat_close(a_wxyz, b_wxyz, atol: float) -> bool:
    a, b = np.asarray(a_wxyz), np.asarray(b_wxyz)
    return min(np.abs(a - b).max(), np.abs(a + b).max()) < atol


def _transform_point(pos, quat_xyzw, p) -> np.ndarray:
    x, y, z, w = quat_xyzw
    rot = np.zeros(9)
    mujoco.mju_quat2Mat(rot, np.array([w, x, y, z], dtype=np.float64))
    return np.asarray(pos) + rot.reshape(3, 3) @ np.asarray(p)


def _check_fk(builder, mj, rng, device, configs: int = 10) -> None:
    """Newton FK (``eval_fk``) of ``builder``'s model vs MuJoCo's ``mj_kinematics`` of ``mj`` at
    random configurations (joints uniform within their limits, random root pose): body positions
    and orientations, and site positions, to 1e-5."""
    model = builder.finalize(device=device)
    data = mujoco.MjData(mj)
    state = model.state()
    qd = wp.zeros(model.joint_dof_count, dtype=wp.float32, device=device)
    sites = [s for s in range(builder.shape_count) if builder.shape_flags[s] & newton.ShapeFlags.SITE]
    assert sorted(_name(builder.shape_label[s]) for s in sites) == sorted(mj.site(i).name for i in range(mj.nsite))
    for _ in range(configs):
        qpos = _random_qpos(mj, rng)
        data.qpos[:] = qpos
        mujoco.mj_kinematics(mj, data)
        q = wp.array(_to_newton_q(mj, builder, qpos), dtype=wp.float32, device=device)
        newton.eval_fk(model, q, qd, state)
        body_q = state.body_q.numpy().astype(np.float64)
        for b, label in enumerate(builder.body_label):
            i = mj.body(_name(label)).id
            np.testing.assert_allclose(body_q[b, :3], data.xpos[i], rtol=0, atol=1e-5, err_msg=label)
            assert _quat_close(body_q[b, [6, 3, 4, 5]], data.xquat[i], 1e-5), label
        for s in sites:  # hand, foot and IMU sites
            tf = np.asarray(builder.shape_transform[s], dtype=np.float64)
            b = builder.shape_body[s]
            p = _transform_point(body_q[b, :3], body_q[b, 3:], tf[:3])
            np.testing.assert_allclose(p, data.site(_name(builder.shape_label[s])).xpos, rtol=0, atol=1e-5)


def test_forward_kinematics_matches_mujoco(imported, mj, rng, cpu):
    builder, _ = imported
    _check_fk(builder, mj, rng, cpu, configs=10)


def test_non_coordinate_joint_axes(tmp_path, rng, cpu):
    """A joint axis that is not +x/+y/+z (tilted, or negative) gets a rotated joint frame in the
    USD; FK still matches MuJoCo."""
    bodies = list(H1.bodies)
    tilted = {"left_knee": (0.0, 0.6, 0.8), "right_hip_roll": (-1.0, 0.0, 0.0), "torso": (0.3, -0.2, 0.9)}
    for i, body in enumerate(bodies):
        if body.joint is not None and body.joint.name in tilted:
            bodies[i] = dataclasses.replace(body, joint=dataclasses.replace(body.joint, axis=tilted[body.joint.name]))
    desc = H1.replace(bodies=tuple(bodies))
    path = write_usd(tmp_path / "tilted.usda", desc)
    text = path.read_text(encoding="utf-8")
    not_y_or_z = [j for j in desc.joints if tuple(j.axis) not in ((0, 1, 0), (0, 0, 1))]
    assert text.count('physics:axis = "X"') == len(not_y_or_z) == 6  # 4 rolls (+x) and the 2 new ones
    builder = newton.ModelBuilder()
    builder.add_usd(str(path))
    _check_fk(builder, compile_model(desc, SpecOptions()), rng, cpu, configs=5)


def _with_body(body_name: str, /, **changes):
    """H1 with one body's fields changed."""
    bodies = tuple(dataclasses.replace(b, **changes) if b.name == body_name else b for b in H1.bodies)
    return H1.replace(bodies=bodies)


def test_bad_prim_names_are_rejected():
    leaf = H1.bodies[-1].name  # no children, so renaming it keeps the table valid
    with pytest.raises(ValueError, match="body 'joints': name reserved"):
        usd_text(_with_body(leaf, name="joints"))
    with pytest.raises(ValueError, match="site 'left-foot': not a valid USD prim name"):
        usd_text(_with_body("left_ankle_link", sites=(Site(name="left-foot", pos=(0.0, 0.0, 0.0)),)))
    with pytest.raises(ValueError, match="site 'left_ankle_link_geom0': another geom or site"):
        usd_text(_with_body("left_ankle_link", sites=(Site(name="left_ankle_link_geom0", pos=(0.0, 0.0, 0.0)),)))


def test_collider_poses_match_mujoco(imported, mj):
    """Collider frames: newton's shape transforms on top of the imported body poses (the USD's
    authored joint-zero pose, before any FK) vs MuJoCo's geom frames at ``qpos0``."""
    builder, _ = imported
    data = mujoco.MjData(mj)
    mujoco.mj_kinematics(mj, data)  # qpos0: the pose the USD bodies are authored in
    for s in range(builder.shape_count):
        if not builder.shape_flags[s] & newton.ShapeFlags.COLLIDE_SHAPES:
            continue
        g = mj.geom(_name(builder.shape_label[s]))
        body = np.asarray(builder.body_q[builder.shape_body[s]], dtype=np.float64)
        tf = np.asarray(builder.shape_transform[s], dtype=np.float64)
        pos = _transform_point(body[:3], body[3:], tf[:3])
        np.testing.assert_allclose(pos, data.geom_xpos[g.id], rtol=0, atol=1e-5, err_msg=g.name)
        # symmetric solids: the local z axis (capsule/cylinder axis) up to sign; boxes: all axes
        bx, by, bz, bw = body[3:]
        tx, ty, tz, tw = tf[3:]
        world = np.zeros(4)
        mujoco.mju_mulQuat(world, np.array([bw, bx, by, bz]), np.array([tw, tx, ty, tz]))
        rot = np.zeros(9)
        mujoco.mju_quat2Mat(rot, world)
        rot, ref = rot.reshape(3, 3), data.geom_xmat[g.id].reshape(3, 3)
        if g.type[0] == mujoco.mjtGeom.mjGEOM_BOX:
            np.testing.assert_allclose(rot, ref, atol=1e-5, err_msg=g.name)
        elif g.type[0] != mujoco.mjtGeom.mjGEOM_SPHERE:
            assert abs(abs(float(rot[:, 2] @ ref[:, 2])) - 1.0) < 1e-6, g.name


def test_usd_validators_report_no_errors():
    """OpenUSD's own validators (UsdPhysics joint / rigid body / collider / articulation checkers,
    stage metadata, material bindings, ...) find nothing wrong with the stage."""
    from pxr import Usd, UsdValidation

    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    names = {v.GetMetadata().name for v in validators}
    assert {"usdPhysicsValidators:PhysicsJointChecker", "usdPhysicsValidators:RigidBodyChecker"} <= names
    stage = Usd.Stage.Open(str(USD_PATH))
    errors = UsdValidation.ValidationContext(validators).Validate(stage)
    assert not errors, [e.GetMessage() for e in errors]


def test_stage_layout():
    from pxr import Usd, UsdGeom, UsdPhysics

    stage = Usd.Stage.Open(str(USD_PATH))
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert UsdPhysics.GetStageKilogramsPerUnit(stage) == 1.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z
    robot = stage.GetDefaultPrim()
    assert robot.GetPath() == f"/{H1.name}" and robot.HasAPI(UsdPhysics.ArticulationRootAPI)
    for body in H1.bodies:
        prim = stage.GetPrimAtPath(f"/{H1.name}/{body.name}")
        assert prim.HasAPI(UsdPhysics.RigidBodyAPI) and prim.HasAPI(UsdPhysics.MassAPI), body.name
        assert UsdPhysics.MassAPI(prim).GetMassAttr().Get() == pytest.approx(body.inertial.mass, rel=1e-7)
    joints = [p for p in stage.Traverse() if p.IsA(UsdPhysics.Joint)]
    assert len(joints) == 19 and all(p.IsA(UsdPhysics.RevoluteJoint) for p in joints)
    knee = UsdPhysics.RevoluteJoint(stage.GetPrimAtPath(f"/{H1.name}/joints/left_knee"))
    assert knee.GetLowerLimitAttr().Get() == pytest.approx(-14.896902673, rel=1e-6)  # degrees
    assert knee.GetUpperLimitAttr().Get() == pytest.approx(117.456348, rel=1e-6)
