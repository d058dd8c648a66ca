"""The C MuJoCo evaluation engine: the same model and state quantities as the MuJoCo Warp env, the same
zero-action trajectory, falls marked and stepping stopped, perturbations validated and applied, and its
arrays accepted by the strict gate's Trace."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from warploco import robot
from warploco.config import EnvCfg
from warploco.kernels.commands import default_hand_positions
from warploco.rl import checkpoint as ck
from warploco.rl import engine_mujoco as em
from warploco.rl.config import PolicyCfg, RunnerCfg
from warploco.rl.presets import TrainCfg


def _env_cfg() -> EnvCfg:
    env = EnvCfg()
    env.sim.leg_collisions = True  # as the paper preset trains
    env.prior.reference = "standing_pose"
    return env


@pytest.fixture(scope="module")
def policy(tmp_path_factory):
    """A small random actor behind the checkpoint path (same spec as its ONNX export, tests/test_deployed.py)."""
    from warploco.export.deployed import DeployedPolicy

    torch.manual_seed(0)
    cfg = TrainCfg(
        preset="test", env=_env_cfg(), runner=RunnerCfg(policy=PolicyCfg(actor_hidden_dims=(16,))), num_envs=8
    )
    actor = ck.make_actor(cfg.runner)
    data = {"actor_state_dict": actor.state_dict(), "iter": 1, "infos": {"warploco": ck.make_meta(cfg)}}
    path = tmp_path_factory.mktemp("ckpt") / "model_1.pt"
    torch.save(data, path)
    return DeployedPolicy.from_checkpoint(path)


@pytest.fixture(scope="module")
def zero(policy):
    return em.ZeroActionPolicy(policy.spec)


@pytest.fixture(scope="module")
def model(policy):
    return em.model_for(policy.spec)


def _command(m, T: int, E: int, vx: float = 0.0) -> np.ndarray:
    c = np.zeros((T, E, 9))
    c[..., 0] = vx
    c[..., 3:] = default_hand_positions(m).reshape(6)
    return c


@pytest.fixture(scope="module")
def env():
    from warploco.envs.h1_goal import H1GoalEnv

    cfg = _env_cfg()
    for k in ("joint_pos_noise", "joint_vel_noise", "root_vel_noise"):
        setattr(cfg.resets, k, 0.0)
    cfg.resets.random_yaw = False
    return H1GoalEnv(cfg, num_envs=2, device="cpu")


def test_model_is_the_envs(env, model):
    e = env.mj_model
    for f in ("geom_contype", "geom_conaffinity", "geom_friction", "body_mass", "dof_damping", "dof_armature"):
        assert np.array_equal(getattr(model, f), getattr(e, f)), f
    for f in ("timestep", "iterations", "ls_iterations", "solver", "cone", "integrator"):
        assert getattr(model.opt, f) == getattr(e.opt, f), f
    assert em.build_model(EnvCfg().sim).geom_contype.tolist() != model.geom_contype.tolist()  # leg collisions differ


def test_zero_action_trajectory_equals_the_warp_env(env, zero, model):
    """Same initial state (the standing pose on the ground, no noise), zero action for 1 s in both engines."""
    T = 50
    r = em.rollout(zero, _command(model, T, 1), dt_policy=0.02, seed=0, resets=em.NO_RESET_NOISE)
    vel, hand = [], []
    for _ in range(T):
        env.step(torch.zeros(2, robot.NUM_JOINTS))
        vel.append(np.concatenate([env.base_lin_vel_h.numpy()[0, :2], env.yaw_rate.numpy()[:1]]))
        hand.append(env.ee_pos_h.numpy()[0, :2].reshape(6).copy())  # .numpy() of a CPU array is a view
    assert not r["fell"].any()
    # float32 MuJoCo Warp vs float64 C MuJoCo: measured 2e-6 m/s on the CPU
    assert np.abs(np.array(vel) - r["base_vel"][:, 0]).max() < 1e-4
    assert np.abs(np.array(hand) - r["hand_pos"][:, 0]).max() < 1e-3
    # standing by PD at the default pose: no lateral or turning motion, hands at the default pose (within 1 mm
    # after one step, 5 cm for 0.5 s as the pelvis pitches); the pose is not balanced: it tips forward
    # (measured vx 0.14 m/s at 1 s) and falls at ~2 s (test_zero_action_falls)
    v = r["base_vel"][:25, 0]
    assert np.abs(v[:, 0]).max() < 0.1 and np.abs(v[:, 1:]).max() < 0.01
    rest = default_hand_positions(model).reshape(6)
    assert np.abs(r["hand_pos"][0, 0] - rest).max() < 1e-3
    assert np.abs(r["hand_pos"][:25, 0] - rest).max() < 0.05
    assert np.isnan(r["prior"]).all()


def test_state_quantities_equal_the_env_kernels(env, model):
    from warploco.envs.h1_goal import mjw
    from warploco.kernels import kinematics as k_kin

    rng = np.random.default_rng(3)
    datas = []
    for _ in range(2):
        d = mujoco.MjData(model)
        em.initial_state(
            model, d, rng, {"joint_pos_noise_rad": 0.3, "joint_vel_noise_rad_s": 1.0, "root_vel_noise": 0.5}
        )
        d.qpos[:3] += rng.normal(size=3)
        mujoco.mj_kinematics(model, d)
        mujoco.mj_comPos(model, d)
        mujoco.mj_comVel(model, d)
        datas.append(d)
    env.data.qpos.assign(np.stack([d.qpos for d in datas]).astype(np.float32))
    env.data.qvel.assign(np.stack([d.qvel for d in datas]).astype(np.float32))
    mjw.kinematics(env.model, env.data)
    mjw.com_pos(env.model, env.data)
    mjw.com_vel(env.model, env.data)
    k_kin.base_state(
        env.data.qpos,
        env.data.qvel,
        env.base_lin_vel_h,
        env.base_ang_vel_b,
        env.yaw_rate,
        env.projected_gravity,
        env.heading,
    )
    env._end_effectors(env.ee_vel_w)
    q = em.state_quantities(model, datas)
    assert np.abs(q["base_lin_vel_h"] - env.base_lin_vel_h.numpy()).max() < 1e-5
    assert np.abs(q["yaw_rate"] - env.yaw_rate.numpy()).max() < 1e-5
    assert np.abs(q["ee_pos_h"] - env.ee_pos_h.numpy()).max() < 1e-5
    assert np.abs(q["foot_vel_w"] - env.ee_vel_w.numpy()[:, 2:4]).max() < 1e-4
    assert np.abs(q["base_lin_vel_h"]).max() > 0.1 and np.abs(q["yaw_rate"]).max() > 0.01  # a moving state
    env.reset()


def test_zero_action_falls(zero, model):
    T, E = 150, 3
    r = em.rollout(zero, _command(model, T, E), dt_policy=0.02, seed=0, resets=em.NO_RESET_NOISE)
    fell = r["fell"]
    assert (fell.sum(0) == 1).all()  # each env falls once and is not stepped after
    t_fall = fell.argmax(0)
    assert (t_fall > 50).all()  # it stood for 1 s first
    for e, t in enumerate(t_fall):
        assert np.isfinite(r["base_vel"][t, e]).all() and np.isnan(r["base_vel"][t + 1 :, e]).all()
        assert np.isnan(r["action_rate"][t + 1 :, e]).all()


def test_policy_rollout_is_seeded_and_records_the_trace(policy, model):
    from warploco.rl.gate import compute_table

    T, E = 40, 2
    cmd = _command(model, T, E, vx=0.5)
    a = em.rollout(policy, cmd, dt_policy=0.02, seed=5)
    b = em.rollout(policy, cmd, dt_policy=0.02, seed=5)
    c = em.rollout(policy, cmd, dt_policy=0.02, seed=6)
    for k in a:
        np.testing.assert_array_equal(a[k], b[k])
    assert not np.array_equal(a["base_vel"], c["base_vel"], equal_nan=True)
    assert a["base_vel"].shape == (T, E, 3) and a["hand_pos"].shape == (T, E, 6) and a["fell"].dtype == bool
    assert np.isfinite(a["action_rate"][0]).all() and (a["action_rate"][0] > 0).all()  # against last_action 0
    names = ("walk_0.5",)
    tr = em.trace_from_rollout(
        a, command=cmd, scenario=np.zeros((T, E), int), segment=np.zeros((T, E), int), dt=0.02, names=names
    )
    rows = compute_table(tr)
    assert [r["scenario"] for r in rows] == ["walk_0.5", "all"]
    with pytest.raises(ValueError, match=r"dt_policy 0\.01 differs from the sidecar's policy_dt 0\.02"):
        em.rollout(policy, cmd, dt_policy=0.01, seed=0)
    with pytest.raises(ValueError, match=r"command has shape \(40, 2, 8\), expected \(T, E, 9\)"):
        em.rollout(policy, cmd[..., :8], dt_policy=0.02, seed=0)


@pytest.mark.parametrize(
    "kw, field",
    [
        ({"friction_scale": 0.0}, "friction_scale"),
        ({"friction_scale": -1.0}, "friction_scale"),
        ({"mass_change": -1.0}, "mass_change"),
        ({"latency_steps": -1}, "latency_steps"),
        ({"latency_steps": 1.5}, "latency_steps"),
        ({"obs_noise": {"joint_vel": -0.1}}, r"obs_noise\['joint_vel'\]"),
        ({"obs_noise": {"command": 0.1}}, r"obs_noise\['command'\]: unknown term"),
        ({"push_duration_s": -0.3}, "push_duration_s"),
        ({"push_force": float("nan")}, "push_force"),
    ],
)
def test_perturbation_validation(kw, field):
    with pytest.raises(ValueError, match=rf"Perturbation\.{field}") as e:
        em.Perturbation(**kw)
    assert "\n" not in str(e.value)


def test_negative_push_is_a_direction():
    assert em.Perturbation(push_force=-200.0).push_force == -200.0


def test_push_of_zero_equals_no_push_and_a_push_moves_the_robot(policy, model):
    T, E = 30, 2
    cmd = _command(model, T, E)
    base = em.rollout(policy, cmd, dt_policy=0.02, seed=1)
    none = em.rollout(policy, cmd, dt_policy=0.02, seed=1, perturb=em.Perturbation(push_force=0.0, push_start_s=0.1))
    for k in base:
        np.testing.assert_array_equal(base[k], none[k])
    pushed = em.rollout(
        policy, cmd, dt_policy=0.02, seed=1, perturb=em.Perturbation(push_force=250.0, push_start_s=0.1)
    )
    push_vy = np.nanmean(pushed["base_vel"][10:25, :, 1] - base["base_vel"][10:25, :, 1])
    assert push_vy > 0.1  # +y of the heading frame: the robot is pushed to its left


def test_model_perturbations(model):
    floor = model.geom(robot.FLOOR_GEOM).id
    foot = model.geom_bodyid == model.body(robot.FOOT_BODIES[0]).id
    f0, m0 = model.geom_friction.copy(), model.body_mass.copy()
    m = em.Perturbation(friction_scale=0.5, mass_change=0.1).apply_to_model(model)
    assert m is not model and np.array_equal(model.geom_friction, f0) and np.array_equal(model.body_mass, m0)
    assert m.geom_friction[floor, 0] == 0.5 * f0[floor, 0] and np.allclose(m.geom_friction[foot, 0], 0.5 * f0[foot, 0])
    assert np.allclose(m.body_mass[1:], 1.1 * m0[1:]) and np.allclose(m.body_inertia[1:], 1.1 * model.body_inertia[1:])
    assert em.Perturbation().apply_to_model(model) is model


class _Constant:
    def __init__(self, spec, value: float):
        self.spec, self.source, self.value = spec, "constant", value

    def act(self, obs):
        return np.full((obs.shape[0], self.spec.action_dim), self.value, np.float32)


def test_latency_and_noise(policy, model):
    T, E = 5, 1
    cmd = _command(model, T, E)
    const = _Constant(policy.spec, 0.2)
    now = em.rollout(const, cmd, dt_policy=0.02, seed=0)
    late = em.rollout(const, cmd, dt_policy=0.02, seed=0, perturb=em.Perturbation(latency_steps=1))
    jump = 0.2 * np.sqrt(robot.NUM_JOINTS)
    assert now["action_rate"][0, 0] == pytest.approx(jump) and now["action_rate"][1, 0] == pytest.approx(0.0)
    assert late["action_rate"][0, 0] == pytest.approx(0.0) and late["action_rate"][1, 0] == pytest.approx(jump)
    noisy = em.rollout(policy, cmd, dt_policy=0.02, seed=0, perturb=em.Perturbation(obs_noise={"joint_vel": 1.5}))
    clean = em.rollout(policy, cmd, dt_policy=0.02, seed=0)
    assert not np.array_equal(noisy["action_rate"], clean["action_rate"])


def test_robustness_rows(policy):
    from warploco.rl.gate import fall_upper_bound

    perts = {"nominal": em.Perturbation(), "push_250N_0.3s": em.Perturbation(push_force=250.0, push_start_s=0.4)}
    rows = em.robustness_rows(policy, num_envs=2, horizon_s=1.0, push_start_s=0.4, settle_s=0.2, perturbations=perts)
    assert [r["name"] for r in rows] == ["nominal", "push_250N_0.3s", "zero_action_baseline"]
    for r in rows:
        assert r["trials"] == 2 and 0.0 <= r["survival"] <= 1.0
        assert r["fall_ub95"] == fall_upper_bound(r["falls"], 2)
    assert "survival" in em.format_robustness(rows)
    names = list(em.robustness_perturbations())
    assert names == [
        "nominal",
        "push_100N_0.3s",
        "push_150N_0.3s",
        "push_200N_0.3s",
        "push_250N_0.3s",
        "friction_x0.5",
        "friction_x1.5",
        "mass_-10%",
        "mass_+10%",
        "latency_20ms",
        "obs_noise",
    ]


def test_version1_sidecar_has_no_sim_settings(policy):
    import dataclasses

    old = dataclasses.replace(policy.spec, format_version=1, sim=None)
    with pytest.raises(ValueError, match=r"x\.json: field 'sim' is missing \(sidecar format_version 1\).*upgrade"):
        em.model_for(old, "x.json")


def test_a_state_mujoco_resets_counts_as_a_fall(zero, model):
    """C MuJoCo resets an MjData whose acceleration blows up (|qacc| > 1e10) to qpos0, upright: the engine must
    read its warning as a non-finite state (the env's termination), not carry on from the reset pose."""
    import copy

    m = copy.copy(model)
    m.opt.gravity[:] = [0.0, 0.0, -1.0e12]
    r = em.rollout(zero, _command(model, 5, 2), dt_policy=0.02, seed=0, model=m)
    assert r["fell"][0].all() and np.isnan(r["base_vel"][1:]).all()
    d = mujoco.MjData(m)
    em.initial_state(m, d, np.random.default_rng(0), {})
    ok = mujoco.MjData(model)
    em.initial_state(model, ok, np.random.default_rng(0), {})
    assert not em.nonfinite_state([d, ok]).any()
    mujoco.mj_step(m, d)  # warns and resets
    d.qpos[:], d.qvel[:] = ok.qpos, ok.qvel  # a standing, finite state: only the warning tells
    assert em.nonfinite_state([d, ok]).tolist() == [True, False]
