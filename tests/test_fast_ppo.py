"""rl/fast_ppo.py: one FastPPO update equals rsl-rl's stock PPO update on the same batch and seed (CPU).

Both algorithms are built by rsl-rl's ``PPO.construct_algorithm`` from the same config (only
``algorithm.fast`` differs), fill their storage with the same rollout (same seed: same actions), and
update from the same RNG state. Compared: every actor/critic tensor (normaliser included), Adam's
moments and step counters, the learning rate after the adaptive schedule, the loss dict, and the
torch RNG state afterwards. A changed hyper-parameter must make the comparison fail.
"""

from __future__ import annotations

import contextlib
import copy
import math

import pytest
import torch
from rsl_rl.algorithms import PPO
from tensordict import TensorDict

from warploco.rl.config import PolicyCfg, PPOCfg, RunnerCfg, to_rsl_rl
from warploco.rl.fast_ppo import FastPPO

N_ENVS, N_STEPS, D_POLICY, D_CRITIC, N_ACT = 10, 6, 7, 9, 3


@pytest.fixture(autouse=True)
def _one_thread():
    """Tiny tensors: one intra-op thread (two threads on a busy 2-core machine spin for ~0.1 s per op)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


class _Env:
    num_envs, num_actions = N_ENVS, N_ACT


def _obs(gen: torch.Generator) -> TensorDict:
    return TensorDict(
        {
            "policy": torch.randn(N_ENVS, D_POLICY, generator=gen),
            "critic": torch.randn(N_ENVS, D_CRITIC, generator=gen),
        },
        batch_size=[N_ENVS],
    )


def _build(fast: bool, **ppo) -> PPO:
    torch.manual_seed(0)
    cfg = to_rsl_rl(
        RunnerCfg(
            num_steps_per_env=N_STEPS,
            policy=PolicyCfg(actor_hidden_dims=(16, 16), critic_hidden_dims=(16, 16)),
            algorithm=PPOCfg(fast=fast, **ppo),
        )
    )
    cfg["multi_gpu"] = None
    return PPO.construct_algorithm(_obs(torch.Generator().manual_seed(5)), _Env(), cfg, "cpu")


def _rollout(alg: PPO, seed: int = 1) -> None:
    """A rollout of random observations, rewards, dones and time-outs; actions from ``alg.act``."""
    torch.manual_seed(seed)
    gen = torch.Generator().manual_seed(seed)
    obs = _obs(gen)
    with torch.inference_mode():
        for _ in range(N_STEPS):
            alg.act(obs)
            obs = _obs(gen)
            rewards = torch.randn(N_ENVS, generator=gen)
            dones = (torch.rand(N_ENVS, generator=gen) < 0.2).long()
            extras = {"time_outs": torch.rand(N_ENVS, generator=gen) < 0.1}
            alg.process_env_step(obs, rewards, dones, extras)
        alg.compute_returns(obs)


def _update(alg: PPO, seed: int = 7) -> dict:
    torch.manual_seed(seed)
    return alg.update()


def _assert_same(a: PPO, b: PPO, loss_a: dict, loss_b: dict) -> None:
    for name, ma, mb in (("actor", a.actor, b.actor), ("critic", a.critic, b.critic)):
        sa, sb = ma.state_dict(), mb.state_dict()
        assert sa.keys() == sb.keys()
        for k in sa:
            torch.testing.assert_close(sa[k], sb[k], rtol=1e-5, atol=1e-6, msg=f"{name}.{k}")
    oa, ob = a.optimizer.state_dict()["state"], b.optimizer.state_dict()["state"]
    assert oa.keys() == ob.keys() and len(oa) == len(list(a.actor.parameters())) + len(list(a.critic.parameters()))
    for i in oa:
        for k in ("exp_avg", "exp_avg_sq"):
            torch.testing.assert_close(oa[i][k], ob[i][k], rtol=1e-5, atol=1e-7, msg=f"adam state {i}.{k}")
        assert float(oa[i]["step"]) == float(ob[i]["step"])
    assert math.isclose(a.learning_rate, b.learning_rate, rel_tol=1e-12), (a.learning_rate, b.learning_rate)
    assert loss_a.keys() == loss_b.keys()
    for k in loss_a:
        assert math.isclose(loss_a[k], loss_b[k], rel_tol=1e-5, abs_tol=1e-7), (k, loss_a[k], loss_b[k])


def _pair(fast_overrides: dict | None = None, **ppo):
    stock, fast = _build(False, **ppo), _build(True, **{**ppo, **(fast_overrides or {})})
    assert isinstance(fast, FastPPO) and not isinstance(stock, FastPPO)
    for p, q in zip(stock.actor.parameters(), fast.actor.parameters(), strict=True):
        assert torch.equal(p, q)  # same construction, same initial weights
    _rollout(stock), _rollout(fast)
    torch.testing.assert_close(stock.storage.actions, fast.storage.actions, rtol=0, atol=0)
    return stock, fast


@pytest.mark.parametrize(
    ("epochs", "minibatches", "desired_kl", "lr_moves"),
    [
        (1, 1, 0.01, "same"),  # one gradient step: the first KL is 0, the lr stays
        (5, 4, 1.0, "up"),  # the paper's 5 x 4 steps, KL below desired_kl / 2: the lr grows
        (3, 4, 1e-6, "down"),  # 60 samples / 4 = 15 per minibatch; large KL: the lr shrinks
    ],
)
def test_fast_update_equals_stock_update(epochs, minibatches, desired_kl, lr_moves):
    ppo = dict(num_learning_epochs=epochs, num_mini_batches=minibatches, desired_kl=desired_kl, learning_rate=1e-3)
    stock, fast = _pair(**ppo)
    before = [p.detach().clone() for p in fast.actor.parameters()]
    loss_s = _update(stock)
    rng_s = torch.get_rng_state()
    loss_f = _update(fast)
    # the same RNG draws (one permutation, the discarded samples of the actor's stochastic forward)
    assert torch.equal(rng_s, torch.get_rng_state())
    _assert_same(stock, fast, loss_s, loss_f)
    assert any(not torch.equal(p, q) for p, q in zip(before, fast.actor.parameters(), strict=True))
    lr = fast.learning_rate
    assert {"same": lr == 1e-3, "up": lr > 1e-3, "down": lr < 1e-3}[lr_moves], lr
    assert isinstance(lr, float) and float(fast._lr64) == lr


def test_bf16_autocast_update_equals_stock():
    ppo = dict(num_learning_epochs=2, num_mini_batches=2, use_mixed_precision=True)
    stock, fast = _pair(**ppo)
    _assert_same(stock, fast, _update(stock), _update(fast))


def test_fixed_schedule_and_unclipped_value_loss_equal_stock():
    ppo = dict(num_learning_epochs=2, num_mini_batches=3, schedule="fixed", use_clipped_value_loss=False)
    stock, fast = _pair(**ppo)
    _assert_same(stock, fast, _update(stock), _update(fast))
    assert fast.learning_rate == 1e-3


@pytest.mark.parametrize("changed", [{"clip_param": 0.01}, {"entropy_coef": 0.5}, {"desired_kl": 1e-6}])
def test_comparison_fails_when_a_hyperparameter_differs(changed):
    stock, fast = _pair(fast_overrides=changed, num_learning_epochs=4, num_mini_batches=2, learning_rate=1e-2)
    loss_s, loss_f = _update(stock), _update(fast)
    with pytest.raises(AssertionError):
        _assert_same(stock, fast, loss_s, loss_f)


def test_checkpoints_are_stock_format_both_ways():
    ppo = dict(num_learning_epochs=2, num_mini_batches=2)
    stock, fast = _pair(**ppo)
    _update(stock), _update(fast)
    saved = copy.deepcopy(fast.save())  # (a checkpoint read from disk shares no tensor with the optimizer)
    group = saved["optimizer_state_dict"]["param_groups"][0]
    assert isinstance(group["lr"], float) and group["fused"] is None and group["capturable"] is False
    other = _build(False, **ppo)
    other.load(saved, None, True)
    assert other.learning_rate == fast.learning_rate
    # a stock checkpoint into FastPPO: its lr on the device, and the next update still matches stock
    fresh = _build(True, **ppo)
    fresh.load(copy.deepcopy(stock.save()), None, True)
    assert float(fresh._lr64) == fresh.learning_rate == stock.learning_rate
    _rollout(stock, seed=3), _rollout(fresh, seed=3)
    _assert_same(stock, fresh, _update(stock, 9), _update(fresh, 9))


def test_unsupported_options_are_refused():
    stock = _build(False)
    with pytest.raises(ValueError, match="symmetry_cfg"):
        FastPPO(stock.actor, stock.critic, stock.storage, symmetry_cfg={"use_data_augmentation": True})
    with pytest.raises(ValueError, match="optimizer must be 'adam'"):
        FastPPO(stock.actor, stock.critic, stock.storage, optimizer="sgd")
    with pytest.raises(ValueError, match="tf32_matmul needs algorithm.fast"):
        to_rsl_rl(RunnerCfg(algorithm=PPOCfg(fast=False, tf32_matmul=True)))
    assert to_rsl_rl(RunnerCfg(algorithm=PPOCfg(fast=False)))["algorithm"]["class_name"] == "PPO"


def test_training_runner_with_fast_ppo_follows_the_stock_run(tmp_path):
    """Two PPO iterations of the training runner on the env from the same seed and env state: the same actor."""
    from warploco.rl import presets
    from warploco.rl import train as tr

    cfg = presets.get_preset("tiny")
    cfg.env.seed = 3
    env = tr.build_env(cfg, device="cpu")
    start = env.env.state_dict()  # one env for both runs, restored exactly (the exact-resume state)
    actors = {}
    for fast in (False, True):
        cfg.runner.algorithm.fast = fast
        env.env.load_state_dict(start)
        env._steps = 0
        torch.manual_seed(3)
        runner = tr.build_runner(cfg, env, log_dir=tmp_path / str(fast))
        assert isinstance(runner.alg, FastPPO) == fast
        runner.learn(2, init_at_random_ep_len=True)
        assert runner.updates == 2
        actors[fast] = {k: v.detach().clone() for k, v in runner.alg.get_policy().state_dict().items()}
    for k, v in actors[False].items():
        torch.testing.assert_close(actors[True][k], v, rtol=1e-4, atol=1e-5, msg=k)


def test_a_failed_capture_falls_back_only_while_the_rng_works(monkeypatch):
    """A refused capture goes on eagerly (graphs off) when torch's generator still works; when the failed capture
    broke it (what an H100 run showed: "Offset increment outside graph capture"), one clear error names the way
    out instead of a crash at the next sample. An unknown capture mode is refused."""
    fast = _build(True)

    def refuse(_):
        raise RuntimeError("capture invalidated")

    fast._use_graph = True
    assert fast._try_capture(refuse, None) is False and fast._use_graph is False
    fast._use_graph = True
    real = torch.randn

    def broken_rng(*a, **k):
        raise RuntimeError("Offset increment outside graph capture encountered unexpectedly.")

    monkeypatch.setattr(torch, "randn", broken_rng)
    with pytest.raises(RuntimeError, match="cuda_graph = False"):
        fast._try_capture(refuse, None)
    monkeypatch.setattr(torch, "randn", real)
    stock = _build(False)
    with pytest.raises(ValueError, match="cuda_graph_capture_mode"):
        FastPPO(stock.actor, stock.critic, stock.storage, cuda_graph_capture_mode="sometimes")
    assert _build(True, cuda_graph_capture_mode="thread_local")._capture_mode == "thread_local"
    assert "cuda_graph_capture_mode" not in to_rsl_rl(RunnerCfg(algorithm=PPOCfg(fast=False)))["algorithm"]


def test_the_generator_recovery_runs_one_trivial_capture_and_reports_what_still_fails(monkeypatch):
    """recover_cuda_generator: a generator that draws needs nothing; one stuck in capture state is freed by one
    successful capture (CUDA's semantics are checked on the GPU by experiments/capture_probe.py --stages recover;
    here the logic, with torch.cuda faked); a recovery that does not help is reported, not hidden."""
    from warploco.rl import fast_ppo

    state = {"stuck": True, "captures": 0, "capture_ok": True}
    real = torch.randn

    def randn(*a, **k):
        if state["stuck"]:
            raise RuntimeError("Offset increment outside graph capture encountered unexpectedly.")
        return real(*a, **{**k, "device": "cpu"})

    class Graph:
        pass

    @contextlib.contextmanager
    def graph(g, stream=None):
        state["captures"] += 1
        if not state["capture_ok"]:
            raise RuntimeError("cudaErrorStreamCaptureInvalidated")
        yield
        state["stuck"] = False  # capture_end ran the generator's epilogue

    monkeypatch.setattr(torch, "randn", randn)
    monkeypatch.setattr(torch, "ones", lambda *a, **k: real(1).abs())
    monkeypatch.setattr(torch.cuda, "synchronize", lambda *a, **k: None)
    monkeypatch.setattr(torch.cuda, "CUDAGraph", Graph)
    monkeypatch.setattr(torch.cuda, "graph", graph)
    monkeypatch.setattr(torch.cuda, "Stream", lambda *a, **k: None)
    assert fast_ppo.recover_cuda_generator("cuda:0") is None and state["captures"] == 1
    assert fast_ppo.recover_cuda_generator("cuda:0") is None and state["captures"] == 1  # nothing to recover
    state.update(stuck=True, capture_ok=False)
    why = fast_ppo.recover_cuda_generator("cuda:0")
    assert why is not None and "recovery capture failed" in why and "Offset increment" in why
    state.update(stuck=True, capture_ok=True)
    monkeypatch.setattr(fast_ppo.torch.cuda, "graph", contextlib.contextmanager(lambda g, stream=None: (yield)))
    why = fast_ppo.recover_cuda_generator("cuda:0")
    assert why is not None and "still after a recovery capture" in why
    assert fast_ppo.recover_cuda_generator("cpu") is not None  # the CPU: no recovery, the failure as it is
