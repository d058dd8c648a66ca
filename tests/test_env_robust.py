"""H1GoalEnv with domain randomisation (issue 19, the ``robust`` preset): all ranges at their nominal
values reproduce the nominal env exactly; pushes move the robot; the full preset's draws are in range
and logged; the paper2 hand set starts at the default-pose hands."""

import numpy as np
import pytest
import torch

from warploco.config import DomainRandCfg, EnvCfg
from warploco.kernels import commands as kc
from warploco.rl import presets

N = 4
STEPS = 12


def small(cfg: EnvCfg) -> EnvCfg:
    cfg.prior.reference = "standing_pose"
    cfg.terminations.episode_length_s = 2.0
    return cfg


def rollout(env, steps=STEPS, seed=0):
    g = torch.Generator().manual_seed(seed)
    out = []
    for _ in range(steps):
        obs, rew, term, tout = env.step(0.3 * torch.randn(env.num_envs, env.layout.num_actions, generator=g))
        out.append((obs["policy"].clone(), obs["critic"].clone(), rew.clone(), env.qpos.clone()))
    return out


@pytest.fixture(scope="module")
def nominal():
    from warploco.envs.h1_goal import H1GoalEnv

    env = H1GoalEnv(small(EnvCfg()), num_envs=N, device="cpu")
    return env, rollout(env)


def test_zero_width_ranges_reproduce_the_nominal_env_exactly(nominal):
    from warploco.envs.h1_goal import H1GoalEnv

    cfg = small(EnvCfg())
    cfg.domain_rand = DomainRandCfg(enabled=True)  # every range at its nominal value
    env = H1GoalEnv(cfg, num_envs=N, device="cpu")
    assert env.model.geom_friction.shape[0] == N  # batched per world, yet nominal
    got = rollout(env)
    for t, (a, b) in enumerate(zip(nominal[1], got, strict=True)):
        for x, y, name in zip(a, b, ("obs", "critic", "reward", "qpos"), strict=True):
            assert torch.equal(x, y), f"step {t}: {name} differs"


def test_pushes_move_the_pelvis_along_the_force(nominal):
    from warploco.envs.h1_goal import H1GoalEnv

    cfg = small(EnvCfg())
    cfg.domain_rand = DomainRandCfg(
        enabled=True, push_force=(200.0, 200.0), push_duration_s=0.2, push_interval_s=(10.0, 10.0)
    )
    env = H1GoalEnv(cfg, num_envs=N, device="cpu")
    got = rollout(env, steps=10)
    # Same goals and initial states as the nominal env (separate random streams); the push started in
    # the warm-up pass was cleared by the reset, the first push starts at 10 s: none here.
    for a, b in zip(nominal[1][:10], got, strict=True):
        assert torch.equal(a[3], b[3])
    env.push_timer.fill_(1)  # next step starts a push
    v0 = env.qvel[:, :2].clone()
    steps = int(round(0.2 / cfg.policy_dt))
    forces = []
    for _ in range(steps + 2):
        env.step(torch.zeros(N, env.layout.num_actions))
        forces.append(torch.as_tensor(env.data.xfrc_applied.numpy()[:, env.root_body, :3]).clone())
    f = torch.stack(forces)
    on = f.norm(dim=-1) > 0
    assert on[:steps].all() and not on[steps:].any()  # exactly the stated duration
    np.testing.assert_allclose(f[0].norm(dim=-1).numpy(), 200.0, rtol=1e-5)
    direction = f[0, :, :2] / f[0, :, :2].norm(dim=-1, keepdim=True)
    dv = ((env.qvel[:, :2] - v0) * direction).sum(dim=-1)
    # Impulse 200 N x 0.2 s on ~51 kg: ~0.8 m/s if free; the legs resist, but the pelvis moves with it.
    assert (dv > 0.2).all(), dv


def test_robust_preset_draws_in_range_and_logs():
    from warploco.envs.h1_goal import H1GoalEnv

    cfg = small(presets.env_preset("robust"))
    cfg.rewards.prior.weight = 0.0
    cfg.commands.workspace_hand_targets = 256
    r = cfg.domain_rand
    env = H1GoalEnv(cfg, num_envs=N, device="cpu")
    out = rollout(env, steps=8)
    assert all(torch.isfinite(x).all() for step in out for x in step)
    mu = env.model.geom_friction.numpy()[:, :, 0]
    assert np.all((mu >= r.friction[0]) & (mu <= r.friction[1])) and np.unique(mu[:, 0]).size == N
    kp = env.kp_scale.numpy()
    assert kp.min() >= r.kp_scale[0] and kp.max() <= r.kp_scale[1] and kp.std() > 0
    assert set(env.latency.numpy().tolist()) <= {0, 1, 2}
    log = env.log_metrics()
    for key in ("DR/friction_mean", "DR/robot_mass_mean_kg", "DR/latency_steps_mean", "Reward/action_accel"):
        assert key in log and np.isfinite(log[key]), key
    assert log["Reward/action_accel"] < 0  # random actions jitter: the second-difference penalty pays
    live = ~env.reset_buf.numpy()
    rate = np.linalg.norm(env.last_action.numpy() - env.last_last_action.numpy(), axis=1)[live].mean()
    np.testing.assert_allclose(log["Metrics/action_rate"], rate, rtol=1e-5)
    assert rate > 0.5  # 0.3 x N(0, 1) actions over 19 joints: ~0.3 sqrt(2 x 19) = 1.8
    # paper2's hand set: the default-pose pair first (the curriculum's start), then the workspace.
    default = kc.default_hand_positions(env.mj_model)
    np.testing.assert_allclose(env.hand_targets.numpy()[0], default, atol=1e-6)
    assert env.hand_targets.shape[0] == 1 + 256
    state = env.state_dict()
    assert "env.kp_scale" in state and "env.last_last_action" in state
    env.load_state_dict(state)


def test_eval_env_scores_the_nominal_robot():
    from warploco.rl import evaluate

    cfg = small(presets.env_preset("robust"))
    cfg.rewards.prior.weight = 0.0
    cfg.commands.workspace_hand_targets = 16
    env = evaluate.make_eval_env(cfg, num_envs=2, horizon=10, seed=3, device="cpu")
    assert not env.domain_rand and env.model.geom_friction.shape[0] == 1  # no per-world fields
    assert cfg.domain_rand.enabled  # the caller's config is not changed
