"""warploco/robot.py: the H1 table and its MJCF against the fact sheet's numbers (embedded here, as C
MuJoCo computes them from shared/reference/h1_facts.xml), bad input, and the PD settling test."""

from __future__ import annotations

import dataclasses

import mujoco
import numpy as np
import pytest

from warploco.robot import (
    FLOOR_GEOM,
    H1,
    JOINT_NAMES,
    SpecOptions,
    compile_model,
    lowest_geom_point,
    standing_height,
    standing_qpos,
)

# From h1_facts.xml (C MuJoCo 3.17): joint order, ranges [rad], motor torque limits [N m].
FACT_JOINTS = (
    "left_hip_yaw", "left_hip_roll", "left_hip_pitch", "left_knee", "left_ankle",
    "right_hip_yaw", "right_hip_roll", "right_hip_pitch", "right_knee", "right_ankle",
    "torso",
    "left_shoulder_pitch", "left_shoulder_roll", "left_shoulder_yaw", "left_elbow",
    "right_shoulder_pitch", "right_shoulder_roll", "right_shoulder_yaw", "right_elbow",
)  # fmt: skip
FACT_RANGES = np.array([
    [-0.43, 0.43], [-0.43, 0.43], [-1.57, 1.57], [-0.26, 2.05], [-0.87, 0.52],
    [-0.43, 0.43], [-0.43, 0.43], [-1.57, 1.57], [-0.26, 2.05], [-0.87, 0.52],
    [-2.35, 2.35],
    [-2.87, 2.87], [-0.34, 3.11], [-1.3, 4.45], [-1.25, 2.61],
    [-2.87, 2.87], [-3.11, 0.34], [-4.45, 1.3], [-1.25, 2.61],
])  # fmt: skip
FACT_TORQUE_LIMITS = np.array(
    [200, 200, 200, 300, 40, 200, 200, 200, 300, 40, 200, 40, 40, 18, 18, 40, 40, 18, 18], dtype=np.float64
)
FACT_BODIES = (
    "world", "pelvis",
    "left_hip_yaw_link", "left_hip_roll_link", "left_hip_pitch_link", "left_knee_link", "left_ankle_link",
    "right_hip_yaw_link", "right_hip_roll_link", "right_hip_pitch_link", "right_knee_link", "right_ankle_link",
    "torso_link",
    "left_shoulder_pitch_link", "left_shoulder_roll_link", "left_shoulder_yaw_link", "left_elbow_link",
    "right_shoulder_pitch_link", "right_shoulder_roll_link", "right_shoulder_yaw_link", "right_elbow_link",
)  # fmt: skip
FACT_TOTAL_MASS = 51.437
# Site world positions [m] at the zero pose: root at (0, 0, 1.06), identity orientation, zero joints.
FACT_SITES_ZERO_POSE = {
    "left_hand": (0.29850000000000004, 0.213529619380808, 1.151613670136458),
    "right_hand": (0.29850000000000004, -0.213529619380808, 1.151613670136458),
    "left_foot": (0.089468, 0.20285999999999998, 0.029799999999999986),
    "right_foot": (0.089468, -0.20285999999999998, 0.029799999999999986),
    "imu": (-0.04452, -0.01891, 1.33756),
}


@pytest.fixture(scope="module")
def model() -> mujoco.MjModel:
    return compile_model(H1, SpecOptions())


def test_mjcf_sizes_and_mass(model):
    assert (model.nq, model.nv, model.nu, model.nbody) == (26, 25, 19, 21)
    assert tuple(model.body(i).name for i in range(model.nbody)) == FACT_BODIES
    assert float(model.body_mass.sum()) == pytest.approx(FACT_TOTAL_MASS, abs=0.01)
    assert H1.total_mass == pytest.approx(FACT_TOTAL_MASS, abs=1e-9)


def test_mjcf_joints_and_torque_limits(model):
    assert JOINT_NAMES == FACT_JOINTS
    assert model.jnt_type[0] == mujoco.mjtJoint.mjJNT_FREE
    assert tuple(model.joint(i).name for i in range(1, model.njnt)) == FACT_JOINTS
    assert (model.jnt_type[1:] == mujoco.mjtJoint.mjJNT_HINGE).all()
    assert model.jnt_limited[1:].all()
    np.testing.assert_array_equal(model.jnt_range[1:], FACT_RANGES)
    assert tuple(model.actuator(i).name for i in range(model.nu)) == FACT_JOINTS
    assert (model.actuator_trnid[:, 0] == np.arange(1, model.njnt)).all()
    np.testing.assert_array_equal(model.actuator_ctrlrange, np.stack([-FACT_TORQUE_LIMITS, FACT_TORQUE_LIMITS], 1))
    np.testing.assert_array_equal(H1.joint_array("range"), FACT_RANGES)
    np.testing.assert_array_equal(H1.joint_array("torque_limit"), FACT_TORQUE_LIMITS)


def test_sites_at_zero_pose_match_facts(model):
    data = mujoco.MjData(model)
    data.qpos[:] = 0.0
    data.qpos[2] = 1.06
    data.qpos[3] = 1.0
    mujoco.mj_kinematics(model, data)
    for name, expected in FACT_SITES_ZERO_POSE.items():
        np.testing.assert_allclose(data.site(name).xpos, expected, rtol=0, atol=1e-6, err_msg=name)


def test_standing_state_soles_touch_floor():
    model = compile_model(H1, SpecOptions(scene=True))
    data = mujoco.MjData(model)
    data.qpos[:] = standing_qpos(H1)
    mujoco.mj_kinematics(model, data)
    # the standing height is rounded up to 10 um (6 significant digits in the MJCF text)
    assert 0.0 <= lowest_geom_point(model, data) < 1e-5
    np.testing.assert_array_equal(model.key("stand").qpos, standing_qpos(H1))
    assert 0.95 < standing_height(H1) < 1.06  # knees bent: below the straight-leg 1.06 m


def _with_body(index: int, **changes):
    bodies = list(H1.bodies)
    bodies[index] = dataclasses.replace(bodies[index], **changes)
    return tuple(bodies)


def test_negative_mass_is_rejected():
    body = H1.bodies[4]
    bad = _with_body(4, inertial=dataclasses.replace(body.inertial, mass=-1.0))
    with pytest.raises(ValueError, match=rf"body '{body.name}'.*mass"):
        H1.replace(bodies=bad)


def test_inverted_joint_range_is_rejected():
    body = H1.bodies[5]
    bad = _with_body(5, joint=dataclasses.replace(body.joint, range=(1.0, -1.0), default_pos=0.0))
    with pytest.raises(ValueError, match=rf"joint '{body.joint.name}'.*lower 1.0 > upper -1.0"):
        H1.replace(bodies=bad)


def test_duplicated_body_name_is_rejected():
    name = H1.bodies[3].name
    bad = _with_body(8, name=name)
    with pytest.raises(ValueError, match=rf"body '{name}': duplicated body name"):
        H1.replace(bodies=bad)


def test_pd_settling_from_1cm():
    """Default standing state dropped from 1 cm, PD holding the default pose (tau = clip(kp (q0 - q)
    - kd qd, +-limit), updated every 5 ms physics step): during 0.3 s no geom goes deeper than 5 mm
    into the floor, and at the end both feet (ankle links) touch it."""
    model = compile_model(H1, SpecOptions(scene=True))
    data = mujoco.MjData(model)
    q0 = standing_qpos(H1)
    data.qpos[:] = q0
    data.qpos[2] += 0.01
    mujoco.mj_forward(model, data)
    kp, kd, limit = H1.joint_array("kp"), H1.joint_array("kd"), H1.joint_array("torque_limit")
    robot_geoms = [g for g in range(model.ngeom) if model.geom_bodyid[g] != 0]
    deepest = 0.0
    for _ in range(round(0.3 / model.opt.timestep)):
        data.ctrl[:] = np.clip(kp * (q0[7:] - data.qpos[7:]) - kd * data.qvel[6:], -limit, limit)
        mujoco.mj_step(model, data)
        mujoco.mj_kinematics(model, data)  # geometry of the state after the step
        deepest = min(deepest, lowest_geom_point(model, data, robot_geoms))
    assert deepest > -0.005, f"a geom went {-deepest * 1000:.2f} mm into the floor"
    assert deepest < -1e-4  # it did land (the feet reached the floor and pressed into it)

    mujoco.mj_forward(model, data)
    floor = model.geom(FLOOR_GEOM).id
    touching = set()
    for c in data.contact[: data.ncon]:
        if floor in (c.geom1, c.geom2) and c.dist <= 0.0:
            other = c.geom2 if c.geom1 == floor else c.geom1
            touching.add(model.body(model.geom_bodyid[other]).name)
    assert {"left_ankle_link", "right_ankle_link"} <= touching, touching
    assert data.qpos[2] > 0.9  # still upright after 0.3 s
