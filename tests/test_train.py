"""rl/train.py, rl/checkpoint.py, rl/distribution.py: PPO learns, checkpoints round-trip, resume is exact, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from warploco.rl import checkpoint as ck
from warploco.rl import presets
from warploco.rl import train as tr
from warploco.rl.distribution import SafeGaussianDistribution


def _tiny(iterations: int = 3):
    cfg = presets.get_preset("tiny")
    cfg.max_env_steps = iterations * cfg.num_envs * cfg.runner.num_steps_per_env
    return cfg


def _params(module) -> dict:
    return {k: v.detach().clone() for k, v in module.state_dict().items()}


def test_three_iterations_change_the_actor(tmp_path):
    cfg = _tiny()
    torch.manual_seed(0)
    env = tr.build_env(cfg, device="cpu")
    runner = tr.build_runner(cfg, env, log_dir=tmp_path)
    before = _params(runner.alg.get_policy())
    runner.learn(3)
    after = _params(runner.alg.get_policy())
    changed = [k for k in before if not torch.equal(before[k], after[k])]
    assert any(k.startswith("mlp.") for k in changed), changed
    assert runner.updates == 3
    rows = (tmp_path / "train.csv").read_text().splitlines()
    assert rows[0].split(",") == list(tr.CSV_COLUMNS) and len(rows) == 4
    assert [int(r.split(",")[1]) for r in rows[1:]] == [64, 128, 192]  # env steps: 8 envs x 8 steps per update


def test_checkpoint_round_trip(tmp_path):
    cfg = _tiny()
    torch.manual_seed(1)
    env = tr.build_env(cfg, device="cpu")
    runner = tr.build_runner(cfg, env, log_dir=tmp_path / "a")
    runner.learn(2)
    path = tmp_path / "ckpt.pt"
    runner.save(str(path))
    saved = path.with_name("model_2.pt")  # named by PPO updates
    assert saved.is_file() and not list(tmp_path.glob(".*tmp"))
    rng_at_save = torch.get_rng_state()
    torch.manual_seed(123)  # scramble
    c = ck.load_checkpoint(saved)
    assert c.state["updates"] == 2 and c.env_steps == 2 * 8 * 8
    env2 = tr.build_env(cfg, device="cpu")
    r2 = tr.build_runner(cfg, env2, log_dir=None)
    r2.load(str(saved))
    r2.load_training_state(c.state)
    for a, b in ((runner.alg.get_policy(), r2.alg.get_policy()), (runner.alg.critic, r2.alg.critic)):
        for k, v in a.state_dict().items():
            assert torch.equal(v, b.state_dict()[k]), k
    norm = r2.alg.get_policy().obs_normalizer
    assert torch.equal(norm._mean, runner.alg.get_policy().obs_normalizer._mean) and float(norm.count) > 0
    o1, o2 = runner.alg.optimizer.state_dict(), r2.alg.optimizer.state_dict()
    assert o1["param_groups"][0]["lr"] == o2["param_groups"][0]["lr"]
    for k, s in o1["state"].items():
        for name, v in s.items():
            assert torch.equal(torch.as_tensor(v), torch.as_tensor(o2["state"][k][name])), (k, name)
    assert r2.current_learning_iteration == runner.current_learning_iteration and r2.updates == 2
    assert torch.equal(torch.get_rng_state(), rng_at_save)
    for key, v in env.env.state_dict().items():
        np.testing.assert_array_equal(np.asarray(env2.env.state_dict()[key]), np.asarray(v), err_msg=key)


def test_resumed_run_equals_uninterrupted_run_bitwise(tmp_path):
    full = tr.train(_tiny(4), run_dir=tmp_path / "full", device="cpu", seed=3)
    part = tr.train(_tiny(1), run_dir=tmp_path / "split", device="cpu", seed=3)
    assert part.iterations == 1
    for n in (2, 3, 4):  # stopped three times, resumed three times (the budget extended each time)
        rest = tr.train(_tiny(n), run_dir=tmp_path / "split", resume=True, device="cpu", seed=3)
        assert rest.iterations == n
    assert full.iterations == rest.iterations == 4
    a, b = ck.load_checkpoint(full.checkpoint), ck.load_checkpoint(rest.checkpoint)
    for part_name in ("actor_state_dict", "critic_state_dict"):
        for k, v in a.data[part_name].items():
            assert torch.equal(v, b.data[part_name][k]), (part_name, k)
    for key, v in a.state["env"].items():
        np.testing.assert_array_equal(np.asarray(b.state["env"][key]), np.asarray(v), err_msg=key)
    rows = lambda p: (p / "train.csv").read_text().splitlines()  # noqa: E731
    full_rows, split_rows = rows(tmp_path / "full"), rows(tmp_path / "split")
    assert len(full_rows) == len(split_rows) == 5
    strip = lambda r: r.split(",")[:2] + r.split(",")[3:10]  # drop the wall-clock columns  # noqa: E731
    assert [strip(r) for r in full_rows] == [strip(r) for r in split_rows]


def test_action_std_guard():
    d = SafeGaussianDistribution(19, init_std=0.5, std_range=(1e-3, 10.0))
    with torch.no_grad():
        d.log_std_param[:3] = torch.tensor([math.nan, -math.inf, math.inf])
        d.log_std_param[3] = -100.0  # far below the range
    d.update(torch.zeros(4, 19))
    std = d.std.detach()
    assert torch.isfinite(std).all() and (std >= 1e-3 - 1e-9).all() and (std <= 10.0 + 1e-6).all()
    assert std[0, 0] == pytest.approx(0.5) and std[0, 1] == pytest.approx(1e-3) and std[0, 2] == pytest.approx(10.0)
    assert torch.isfinite(d.log_std_param).all()  # repaired in place
    with pytest.raises(ValueError, match="std_type"):
        SafeGaussianDistribution(3, std_type="scalar")
    with pytest.raises(ValueError, match="init_std"):
        SafeGaussianDistribution(3, init_std=0.0)


def test_std_stays_valid_when_training_drives_it_to_nan(tmp_path):
    cfg = _tiny()
    env = tr.build_env(cfg, device="cpu")
    runner = tr.build_runner(cfg, env, log_dir=tmp_path)
    with torch.no_grad():
        runner.alg.get_policy().distribution.log_std_param.fill_(math.nan)
    runner.learn(1)
    std = runner.alg.get_policy().distribution.log_std_param.exp()
    assert torch.isfinite(std).all() and (std > 0).all()


def test_refuses_checkpoint_of_another_layout_or_robot(tmp_path):
    cfg = _tiny(1)
    r = tr.train(cfg, run_dir=tmp_path / "run", device="cpu")
    data = torch.load(r.checkpoint, weights_only=False)
    meta = data["infos"]["warploco"]
    meta["obs"]["policy_dim"] = 71
    bad = tmp_path / "bad_layout.pt"
    torch.save(data, bad)
    with pytest.raises(ValueError, match="policy_dim"):
        ck.build_actor(ck.load_checkpoint(bad))
    meta["obs"]["policy_dim"] = 72
    meta["robot"] = "g1"
    torch.save(data, bad)
    with pytest.raises(ValueError, match="robot 'g1'"):
        ck.check_compatible(ck.load_checkpoint(bad))
    meta["robot"] = "h1"
    meta["joint_names"] = meta["joint_names"][::-1]
    torch.save(data, bad)
    with pytest.raises(ValueError, match="joint_names"):
        ck.check_compatible(ck.load_checkpoint(bad))
    torch.save({"model": 1}, bad)
    with pytest.raises(ValueError, match="not a warploco policy checkpoint"):
        ck.load_checkpoint(bad)
    bad.write_text("not a checkpoint")
    with pytest.raises(ValueError, match="not a torch checkpoint"):
        ck.load_checkpoint(bad)


def test_bad_training_input_writes_nothing(tmp_path):
    with pytest.raises(ValueError, match="unknown preset 'walk'"):
        presets.get_preset("walk")
    cfg = presets.get_preset("paper")
    out = tmp_path / "paper"
    with pytest.raises(ValueError, match="needs a motion library"):
        tr.train(cfg, run_dir=out, device="cpu")
    assert not out.exists()
    with pytest.raises(FileNotFoundError, match="no such file"):
        tr.train(cfg, run_dir=out, motions=tmp_path / "missing.npz", device="cpu")
    with pytest.raises(FileNotFoundError, match="no checkpoint"):
        tr.train(_tiny(1), run_dir=out, resume=True, device="cpu")
    assert not out.exists()


def test_init_with_wrong_actor_shape_is_refused(tmp_path):
    """`--init` with an actor of other sizes: a clear error naming the tensor, nothing written."""
    torch.save({"format": "not-an-actor"}, tmp_path / "actor.pt")
    out = tmp_path / "run"
    with pytest.raises(ValueError, match="actor.pt"):
        tr.train(_tiny(1), run_dir=out, init=tmp_path / "actor.pt", device="cpu")
    assert not any(out.glob("model_*.pt"))
