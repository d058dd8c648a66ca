"""H1GoalEnv on the CPU: random rollouts, resets, NaN handling, determinism, graph vs eager, bad input."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from warploco.envs.config import EnvCfg
from warploco.envs.h1_goal import H1GoalEnv, wp

N = 16


def _random_actions(steps: int, n: int = N, scale: float = 1.0, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(steps, n, 19, generator=g)


@pytest.fixture(scope="module")
def env() -> H1GoalEnv:
    return H1GoalEnv(EnvCfg(seed=1), num_envs=N, device="cpu")


def _state(env: H1GoalEnv) -> dict[str, np.ndarray]:
    return {
        "qpos": env.data.qpos.numpy().copy(),
        "qvel": env.data.qvel.numpy().copy(),
        "qacc_warmstart": env.data.qacc_warmstart.numpy().copy(),
        "command": env.command.numpy().copy(),
        "timer": env.command_timer.numpy().copy(),
        "obs_policy": env.obs_policy.numpy().copy(),
        "obs_critic": env.obs_critic.numpy().copy(),
        "reward": env.reward.numpy().copy(),
        "episode_length": env.episode_length.numpy().copy(),
        "rng": env.rng_state.numpy().copy(),
    }


def test_random_rollout_shapes_resets_and_no_nan(env):
    env.reset()
    actions = _random_actions(200, scale=1.5)
    total_done = 0
    for t in range(200):
        prev_len = env.episode_length_t.clone()
        obs, rew, term, tout = env.step(actions[t])
        assert obs["policy"].shape == (N, 72) and obs["critic"].shape == (N, 88)
        assert rew.shape == (N,) and term.shape == (N,) and tout.shape == (N,)
        assert term.dtype == torch.bool and tout.dtype == torch.bool
        for x in (obs["policy"], obs["critic"], rew, env.qpos, env.qvel):
            assert torch.isfinite(x).all(), f"non-finite values at step {t}"
        done = term | tout
        total_done += int(done.sum())
        # Done envs start a new episode (length 0, root back at the origin); the others go on.
        assert (env.episode_length_t[done] == 0).all()
        assert (env.episode_length_t[~done] == prev_len[~done] + 1).all()
        xy = env.qpos[:, :2]
        assert torch.allclose(xy[done], torch.zeros_like(xy[done]))
    # Random actions of this size topple H1s within 4 s: resets did happen.
    assert total_done > 0
    log = env.log_metrics()
    assert log["Env/falls"] >= 1
    for name in env.layout.reward_terms:
        assert np.isfinite(log[f"Reward/{name}"])


def test_injected_nan_resets_only_that_env_and_is_counted(env):
    env.reset()
    zero = torch.zeros(N, 19)
    for _ in range(3):
        env.step(zero)
    before = env.log_metrics()["Env/nonfinite_states"]
    qvel = env.data.qvel.numpy()
    qvel[5, 8] = np.nan
    env.data.qvel.assign(qvel)
    lengths = env.episode_length_t.clone()
    obs, rew, term, tout = env.step(zero)
    assert bool(term[5]) and int(env.episode_length_t[5]) == 0
    others = torch.arange(N) != 5
    assert not term[others].any()
    assert (env.episode_length_t[others] == lengths[others] + 1).all()
    assert torch.isfinite(env.qvel).all() and torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert env.log_metrics()["Env/nonfinite_states"] == before + 1


def test_nonfinite_actions_are_zeroed_and_counted(env):
    env.reset()
    a = torch.zeros(N, 19)
    a[2, 3] = float("nan")
    a[7, 0] = float("inf")
    before = env.log_metrics()["Env/nonfinite_actions"]
    obs, rew, *_ = env.step(a)
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert env.log_metrics()["Env/nonfinite_actions"] == before + 2
    # the processed action (zeroed entries) is what the observation reports as the last action
    assert float(obs["policy"][2, 44 + 3]) == 0.0


def test_seeded_runs_are_bitwise_repeatable_and_graph_equals_eager():
    actions = _random_actions(30, n=8, scale=1.0, seed=3)
    runs = []
    for use_graph in (True, True, False):
        e = H1GoalEnv(EnvCfg(seed=7), num_envs=8, device="cpu", use_graph=use_graph)
        for t in range(30):
            e.step(actions[t])
        runs.append(_state(e))
    for key in runs[0]:
        np.testing.assert_array_equal(runs[0][key], runs[1][key], err_msg=f"graph rerun differs: {key}")
        np.testing.assert_array_equal(runs[0][key], runs[2][key], err_msg=f"graph vs eager differs: {key}")
    other = H1GoalEnv(EnvCfg(seed=8), num_envs=8, device="cpu")
    assert not np.array_equal(other.data.qpos.numpy(), H1GoalEnv(EnvCfg(seed=7), num_envs=8, device="cpu").data.qpos.numpy())


def test_buffers_are_never_rebound(env):
    ptrs = {k: v.data_ptr() for k, v in env.obs.items()}
    qpos_ptr = env.data.qpos.ptr
    env.step(torch.zeros(N, 19))
    env.reset()
    assert {k: v.data_ptr() for k, v in env.obs.items()} == ptrs
    assert env.data.qpos.ptr == qpos_ptr


def test_bad_inputs_raise_clear_errors(env):
    for n in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="num_envs"):
            H1GoalEnv(num_envs=n, device="cpu")
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(N, 18))
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(N + 1, 19))
    with pytest.raises(ValueError, match="torch.Tensor"):
        env.step(np.zeros((N, 19)))
    with pytest.raises(ValueError, match="floating"):
        env.step(torch.zeros(N, 19, dtype=torch.int64))
    with pytest.raises(ValueError, match="unknown config key 'rewards.not_a_term'"):
        H1GoalEnv({"rewards": {"not_a_term": {"weight": 1.0}}}, num_envs=2, device="cpu")
    with pytest.raises(ValueError, match="unknown config key 'bogus'"):
        H1GoalEnv({"bogus": 1}, num_envs=2, device="cpu")
    with pytest.raises(ValueError, match="device"):
        H1GoalEnv(num_envs=2, device="cuda:7")


def test_error_mode_rejects_nonfinite_actions():
    e = H1GoalEnv({"control": {"nonfinite_action": "error"}}, num_envs=2, device="cpu")
    a = torch.zeros(2, 19)
    a[1, 4] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite action entries in envs \[1\]"):
        e.step(a)


def test_action_on_the_wrong_device_is_rejected(env):
    if not torch.cuda.is_available():
        a = torch.zeros(N, 19, device="meta")
    else:
        a = torch.zeros(N, 19, device="cuda")
    with pytest.raises(ValueError, match="is on"):
        env.step(a)


def test_warp_arrays_on_the_env_device(env):
    assert env.data.qpos.device == wp.get_device("cpu")
    assert env.obs["policy"].device == torch.device("cpu")
