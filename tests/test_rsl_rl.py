"""rsl-rl adapter: the VecEnv contract, no aliasing of observations, and OnPolicyRunner.learn(2)."""

from __future__ import annotations

import torch
from rsl_rl.runners import OnPolicyRunner

from warploco.envs.config import EnvCfg
from warploco.envs.h1_goal import H1GoalEnv
from warploco.envs.rsl_rl import RslRlVecEnv
from warploco.rl.config import PolicyCfg, RunnerCfg, to_rsl_rl


def _vec_env(n: int = 8) -> RslRlVecEnv:
    cfg = EnvCfg(seed=2)
    cfg.prior.reference = "standing_pose"  # no motion library here
    return RslRlVecEnv(H1GoalEnv(cfg, num_envs=n, device="cpu"))


def test_step_contract_and_observations_do_not_alias():
    venv = _vec_env()
    obs0 = venv.get_observations()
    assert set(obs0.keys()) == {"policy", "critic"}
    assert obs0["policy"].shape == (8, 72) and obs0["critic"].shape == (8, 88)
    keep = obs0["policy"].clone()
    with torch.inference_mode():  # rsl-rl steps like this
        obs1, rew, dones, extras = venv.step(torch.randn(8, 19))
    # PPO stores obs0 after the step: it must still hold the observation it acted on.
    assert torch.equal(obs0["policy"], keep)
    assert not torch.equal(obs1["policy"], keep)
    assert rew.shape == (8,) and dones.shape == (8,) and dones.dtype == torch.long
    assert extras["time_outs"].shape == (8,)
    assert "Reward/lin_vel" in extras["log"] and "Env/nonfinite_states" in extras["log"]


def test_episode_length_assignment_writes_in_place():
    venv = _vec_env()
    buf = venv.env.episode_length_t
    venv.episode_length_buf = torch.randint_like(venv.episode_length_buf, high=int(venv.max_episode_length))
    assert venv.episode_length_buf.data_ptr() == buf.data_ptr()
    assert int(buf.max()) > 0


def test_on_policy_runner_learns_two_iterations(tmp_path):
    venv = _vec_env(8)
    cfg = RunnerCfg(num_steps_per_env=8, policy=PolicyCfg(actor_hidden_dims=(32, 32), critic_hidden_dims=(32, 32)))
    train_cfg = to_rsl_rl(cfg)
    train_cfg["algorithm"]["num_mini_batches"] = 2
    runner = OnPolicyRunner(venv, train_cfg, log_dir=str(tmp_path), device="cpu")
    before = [p.detach().clone() for p in runner.alg.actor.parameters()]
    runner.learn(num_learning_iterations=2, init_at_random_ep_len=True)
    after = list(runner.alg.actor.parameters())
    assert runner.current_learning_iteration == 1
    assert any(not torch.equal(a, b) for a, b in zip(before, after, strict=True))
    path = tmp_path / "model.pt"
    runner.save(str(path))
    assert path.stat().st_size > 0
