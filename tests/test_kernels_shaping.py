"""kernels/rewards.py shaping terms and kernels/contacts.py against NumPy; the env's foot contacts against C MuJoCo."""

import dataclasses

import mujoco
import numpy as np
import pytest
import warp as wp

from warploco import robot
from warploco.config import RewardCfg, RewardTermCfg
from warploco.kernels import contacts as kc
from warploco.kernels import rewards as kr

A = 19
NQ, NV = 26, 25


def _cfg():
    w = dict(upright=1.1, base_height=9.0, lin_vel_z=2.0, ang_vel_xy=0.05, feet_air_time=1.3, foot_slip=0.25)
    w |= dict(joint_limits=1.0, torque=1e-5, joint_deviation=0.7)
    return RewardCfg(**{k: RewardTermCfg(weight=v) for k, v in w.items()}, base_height_target=0.98)


def _inputs(rng, n):
    lo, hi = robot.H1.joint_array("range").T
    qpos = np.zeros((n, NQ), np.float32)
    qpos[:, 2] = rng.uniform(0.7, 1.1, n)
    qpos[:, 7:] = rng.uniform(lo - 0.1, hi + 0.1, (n, A))
    return {
        "qpos": qpos,
        "qvel": rng.normal(size=(n, NV)).astype(np.float32),
        "projected_gravity": rng.normal(scale=0.3, size=(n, 3)).astype(np.float32),
        "base_ang_vel_b": rng.normal(size=(n, 3)).astype(np.float32),
        "command": rng.normal(scale=0.3, size=(n, 9)).astype(np.float32),
        "foot_contact": rng.random((n, 2)) < 0.5,
        "air_time": rng.uniform(0, 1, (n, 2)).astype(np.float32),
        "contact_time": rng.uniform(0, 1, (n, 2)).astype(np.float32),
        "ee_vel_w": rng.normal(size=(n, 4, 3)).astype(np.float32),
        "torque": rng.normal(scale=50, size=(n, A)).astype(np.float32),
    }


def _np_shaping(x, cfg, dt):
    f = {k: np.asarray(v, np.float64) for k, v in x.items() if k != "foot_contact"}
    c = x["foot_contact"]
    lo, hi, k = kr.shaping_joint_arrays(cfg, robot.JOINT_NAMES, robot.H1.joint_array("range"))
    q = f["qpos"][:, 7:]
    q0 = robot.H1.default_joint_pos
    g, om = f["projected_gravity"], f["base_ang_vel_b"]
    t_mode = np.where(c, f["contact_time"], f["air_time"])
    cmd = f["command"]
    moving = (np.linalg.norm(cmd[:, :2], axis=1) > cfg.moving_threshold) | (np.abs(cmd[:, 2]) > cfg.moving_threshold)
    air = np.where((c.sum(1) == 1) & moving, np.minimum(t_mode.min(1), cfg.air_time_threshold), 0.0)
    slip = (c * np.linalg.norm(f["ee_vel_w"][:, 2:4, :2], axis=2)).sum(1)
    cols = {
        "upright": -(g[:, 0] ** 2 + g[:, 1] ** 2),
        "base_height": -((f["qpos"][:, 2] - cfg.base_height_target) ** 2),
        "lin_vel_z": -(f["qvel"][:, 2] ** 2),
        "ang_vel_xy": -(om[:, 0] ** 2 + om[:, 1] ** 2),
        "feet_air_time": air,
        "foot_slip": -slip,
        "joint_limits": -(np.maximum(lo - q, 0) + np.maximum(q - hi, 0)).sum(1),
        "torque": -(f["torque"] ** 2).sum(1),
        "joint_deviation": -(k * np.abs(q - q0)).sum(1),
    }
    return np.stack([getattr(cfg, name).weight * cols[name] * dt for name in kr.SHAPING_TERMS], axis=1)


def _launch(x, cfg, dt, device, terms=None):
    lo, hi, k = kr.shaping_joint_arrays(cfg, robot.JOINT_NAMES, robot.H1.joint_array("range"))
    n = len(x["qpos"])
    vec = {"projected_gravity": wp.vec3, "base_ang_vel_b": wp.vec3, "ee_vel_w": wp.vec3, "foot_contact": wp.bool}
    a = {key: wp.array(v, dtype=vec.get(key, wp.float32), device=device) for key, v in x.items()}
    terms = terms if terms is not None else wp.zeros((n, kr.NUM_REWARD_TERMS), dtype=float, device=device)
    f32 = lambda v: wp.array(np.asarray(v, np.float32), device=device)  # noqa: E731
    kr.shaping_terms(
        kr.shaping_params(cfg, dt),
        wp.array(np.arange(7, 7 + A, dtype=np.int32), device=device),
        f32(robot.H1.default_joint_pos),
        f32(lo),
        f32(hi),
        f32(k),
        a["qpos"],
        a["qvel"],
        a["projected_gravity"],
        a["base_ang_vel_b"],
        a["command"],
        a["foot_contact"],
        a["air_time"],
        a["contact_time"],
        a["ee_vel_w"],
        a["torque"],
        terms,
    )
    return terms


def test_shaping_terms_match_numpy(cpu, rng):
    cfg, dt = _cfg(), 0.02
    x = _inputs(rng, 300)
    terms = _launch(x, cfg, dt, cpu).numpy()
    ne = len(kr.EQ4_TERMS)
    np.testing.assert_array_equal(terms[:, :ne], 0.0)  # eq. 4 columns untouched
    ns = ne + len(kr.SHAPING_TERMS)
    np.testing.assert_allclose(terms[:, ne:ns], _np_shaping(x, cfg, dt), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(terms[:, ns:], 0.0)  # smoothness columns untouched
    assert (terms[:, ne + kr.SHAPING_TERMS.index("feet_air_time")] > 0).any()
    assert (terms[:, ne + kr.SHAPING_TERMS.index("joint_limits")] < 0).any()


def test_feet_air_time_cases(cpu, rng):
    """Hand-made: single stance while moving pays min(phase times, cap); double stance or standing goal pays 0."""
    cfg, dt = _cfg(), 0.02
    x = _inputs(rng, 4)
    x["command"][:, :3] = [[0.5, 0, 0], [0.5, 0, 0], [0.0, 0.05, 0.0], [0.0, 0.0, 0.6]]
    x["foot_contact"][:] = [[True, False], [True, True], [True, False], [False, True]]
    x["contact_time"][:] = [[0.3, 0], [0.2, 0.4], [0.3, 0], [0, 0.9]]
    x["air_time"][:] = [[0, 0.2], [0, 0], [0, 0.2], [0.7, 0]]
    col = len(kr.EQ4_TERMS) + kr.SHAPING_TERMS.index("feet_air_time")
    got = _launch(x, cfg, dt, cpu).numpy()[:, col] / (cfg.feet_air_time.weight * dt)
    np.testing.assert_allclose(got, [0.2, 0.0, 0.0, cfg.air_time_threshold], atol=1e-6)


def test_compute_rewards_adds_shaping_columns(cpu, rng):
    cfg, dt = _cfg(), 0.02
    x = _inputs(rng, 64)
    terms = _launch(x, cfg, dt, cpu)
    n = 64
    z = lambda *s, dtype=float: wp.zeros(s, dtype=dtype, device=cpu)  # noqa: E731
    reward, sums = z(n), z(n, kr.NUM_REWARD_TERMS)
    kr.compute_rewards(
        kr.reward_params(cfg, dt),
        z(n, dtype=wp.vec3),
        z(n),
        z(n, 9),
        z(n, 4, dtype=wp.vec3),
        z(n, A),
        z(n, A),
        z(n),
        z(n, dtype=wp.bool),
        reward,
        terms,
        sums,
        z(n, 3),
    )
    t = terms.numpy()
    np.testing.assert_allclose(reward.numpy(), t.sum(1), rtol=1e-5, atol=1e-6)
    np.testing.assert_array_equal(sums.numpy(), t)


def test_shaping_params_reject_bad_config():
    with pytest.raises(ValueError, match="upright.weight"):
        kr.shaping_params(dataclasses.replace(_cfg(), upright=RewardTermCfg(weight=-1.0)), 0.02)
    with pytest.raises(ValueError, match="air_time_threshold"):
        kr.shaping_params(dataclasses.replace(_cfg(), air_time_threshold=0.0), 0.02)
    with pytest.raises(ValueError, match="joint_range"):
        kr.shaping_joint_arrays(_cfg(), robot.JOINT_NAMES, np.zeros((3, 2)))


def test_feet_timers(cpu):
    dt = 0.02
    contact = wp.array(np.array([[True, False], [False, False]]), dtype=wp.bool, device=cpu)
    length = wp.array(np.array([5, 1], np.int32), device=cpu)
    air = wp.array(np.array([[0.4, 0.1], [0.3, 0.3]], np.float32), device=cpu)
    con = wp.array(np.array([[0.0, 0.2], [0.5, 0.0]], np.float32), device=cpu)
    kc.feet_timers(dt, contact, length, air, con)
    # env 0: left touched down (air -> 0, contact dt), right lifted off (air dt, contact 0);
    # env 1: first step of an episode: both in the air from 0.
    np.testing.assert_allclose(air.numpy(), [[0.0, 0.12], [dt, dt]], atol=1e-7)
    np.testing.assert_allclose(con.numpy(), [[dt, 0.0], [0.0, 0.0]], atol=1e-7)


def test_foot_contacts_from_a_contact_list(cpu):
    # geoms: 0 floor, 1-2 left foot, 3 right foot, 4 other
    geom_foot = wp.array(np.array([-1, 0, 0, 1, -1], np.int32), device=cpu)
    pairs = np.array([[0, 1], [3, 0], [0, 4], [0, 2], [1, 3], [0, 3]], np.int32)
    world = np.array([0, 0, 1, 1, 2, 2], np.int32)
    dist = np.array([-0.001, 0.0005, -0.01, -0.002, -0.01, 0.01], np.float32)
    out = wp.zeros((3, 2), dtype=wp.bool, device=cpu)
    out.fill_(True)
    lists = (wp.array(pairs, dtype=wp.vec2i, device=cpu), wp.array(world, device=cpu), wp.array(dist, device=cpu))
    for nacon, expected in ((6, [[1, 0], [1, 0], [0, 0]]), (3, [[1, 0], [0, 0], [0, 0]])):
        kc.foot_contacts(geom_foot, 0, 0.0, wp.array(np.array([nacon], np.int32), device=cpu), *lists, out)
        np.testing.assert_array_equal(out.numpy(), np.array(expected, bool))
    with pytest.raises(ValueError, match="floor_geom"):
        kc.foot_contacts(geom_foot, 9, 0.0, wp.zeros(1, dtype=wp.int32, device=cpu), *lists, out)


def test_env_foot_contacts_match_c_mujoco():
    """Envs standing in the default pose have both feet down, as C MuJoCo's contact list of the same state says."""
    import torch

    from warploco.envs.h1_goal import H1GoalEnv
    from warploco.rl.presets import env_preset

    cfg = env_preset("paper")
    cfg.prior.reference = "standing_pose"
    cfg.resets.joint_pos_noise = cfg.resets.joint_vel_noise = cfg.resets.root_vel_noise = 0.0
    env = H1GoalEnv(cfg, num_envs=2, device="cpu", use_graph=False)
    for _ in range(10):
        env.step(torch.zeros(2, 19))
    m = env.mj_model
    got = env.foot_contact.numpy()
    qpos = env.qpos.cpu().numpy()
    d = mujoco.MjData(m)
    for i in range(2):
        d.qpos[:] = qpos[i]
        mujoco.mj_forward(m, d)
        feet = {m.body(b).id: f for f, b in enumerate(robot.FOOT_BODIES)}
        ref = np.zeros(2, bool)
        for c in d.contact[: d.ncon]:
            for g, other in ((c.geom1, c.geom2), (c.geom2, c.geom1)):
                if other == m.geom("floor").id and m.geom_bodyid[g] in feet and c.dist < 0:
                    ref[feet[m.geom_bodyid[g]]] = True
        np.testing.assert_array_equal(got[i], ref)
    assert got.all()  # standing on both feet
