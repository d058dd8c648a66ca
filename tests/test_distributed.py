"""rl/distributed.py: data-parallel PPO over torch.distributed, 2 CPU ranks with gloo under torchrun.

What "the same total batch" means here: the 2 ranks step envs [0, 4) and [4, 8) of an 8-env run
(:func:`restream_env` gives them the per-env random streams of the 8-env run), and the action noise
is made a function of the global env index (a fixed table, the same in both runs) instead of each
process's torch generator; so the rollouts match and what remains is the gradient all-reduce.

Tolerances. One minibatch: the update is the one-process update up to float32 summation order
(a mean over 2 x 16 samples vs 32, the advantage/normaliser statistics as sums); Adam turns those
~1e-7 relative gradient differences into weight differences of at most ~lr * |dg| / (|g| + eps),
and the second iteration acts with those weights: 1e-5 (relative to 1 + |w|) bounds that with
margin (measured: see the test). Two minibatches: the distributed minibatch k is the union of each
rank's k-th shuffled half, not a uniform shuffle of the total batch, a difference of the same
kind as another shuffle seed; the test checks that the distributed run is no farther from the
one-process run than a one-process run with another shuffle seed is (times 3).

The worker (this file run under torchrun) also runs ``train()`` itself: a 3-iteration run, and a
2-iteration run resumed to 3, which must agree bitwise (every rank's env state and RNG restored).
"""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
TOTAL_ENVS = 8
ITERATIONS = 2


def _cfg(minibatches: int):
    from warploco.rl import presets

    cfg = presets.get_preset("tiny")
    cfg.num_envs = TOTAL_ENVS
    cfg.runner.algorithm.num_mini_batches = minibatches
    return cfg


def equivalence_run(minibatches: int, *, shuffle_seed: int | None = None) -> dict:
    """``ITERATIONS`` PPO updates of the tiny preset on ``TOTAL_ENVS`` envs (this rank's share when
    distributed) with table-driven action noise; returns the final networks and learning rate."""
    from warploco.rl import distributed as wl_dist
    from warploco.rl import train as tr

    cfg = _cfg(minibatches)
    info = wl_dist.from_env()
    world, rank = (info.world_size, info.rank) if info else (1, 0)
    n = wl_dist.split_envs(TOTAL_ENVS, world)
    cfg.env.seed = 0
    torch.manual_seed(0 + rank)
    vec_env = tr.build_env(dataclasses.replace(cfg, num_envs=n), device="cpu")
    if info is not None:
        wl_dist.restream_env(vec_env.env, seed=0, first=rank * n, total=TOTAL_ENVS)
    runner = tr.build_runner(cfg, vec_env, log_dir=None, dist=info)
    steps = ITERATIONS * cfg.runner.num_steps_per_env
    noise = torch.randn(steps, TOTAL_ENVS, vec_env.num_actions, generator=torch.Generator().manual_seed(7))
    dist_obj = runner.alg.get_policy().distribution
    original, calls = dist_obj.sample, [0]

    def sample():  # acting (inference mode): the noise of the global envs; the update's forward: as is
        if not torch.is_inference_mode_enabled():
            return original()
        d = dist_obj._distribution
        k, calls[0] = calls[0], calls[0] + 1
        return d.mean + d.stddev * noise[k, rank * n : (rank + 1) * n]

    dist_obj.sample = sample
    start = _nets(runner)
    if shuffle_seed is not None:
        torch.manual_seed(shuffle_seed)  # only the minibatch shuffles differ (the noise is the table's)
    runner.learn(ITERATIONS, init_at_random_ep_len=False)
    assert calls[0] == steps
    return {"nets": _nets(runner), "start": start, "lr": runner.alg.learning_rate, "updates": runner.updates}


def _nets(runner) -> dict:
    nets = {f"actor.{k}": v.clone() for k, v in runner.alg.get_policy().state_dict().items()}
    nets.update({f"critic.{k}": v.clone() for k, v in runner.alg.critic.state_dict().items()})
    return nets


def _train_resume_runs(out: Path) -> None:
    """``train()`` under torchrun: 3 iterations straight; 2, then resumed to 3."""
    from warploco.rl import distributed as wl_dist
    from warploco.rl import presets
    from warploco.rl import train as tr

    rank = wl_dist.from_env().rank

    def cfg(iterations):
        c = presets.get_preset("tiny")
        c.max_env_steps = iterations * c.num_envs * c.runner.num_steps_per_env
        return c

    tr.train(cfg(3), run_dir=out / f"full_rank{rank}", device="cpu", seed=5)  # rank 1 must write nothing
    tr.train(cfg(2), run_dir=out / "split", device="cpu", seed=5)
    tr.train(cfg(3), run_dir=out / "split", resume=True, device="cpu", seed=5)


def _worker(out: Path) -> None:
    from warploco.rl import distributed as wl_dist

    rank = wl_dist.from_env().rank
    results = {mb: equivalence_run(mb) for mb in (1, 2)}
    torch.save(results, out / f"rank{rank}.pt")
    _train_resume_runs(out)
    wl_dist.destroy_process_group()


def _max_diff(a: dict, b: dict) -> float:
    """Largest difference over the networks' weights and normaliser statistics, relative to 1 + |b|."""
    return max(float(((a[k].double() - b[k].double()).abs() / (1 + b[k].double().abs())).max()) for k in a)


@pytest.fixture(scope="module")
def torchrun_out(tmp_path_factory):
    """Run this file's worker on 2 gloo ranks; meanwhile compute the one-process references here."""
    out = tmp_path_factory.mktemp("dist")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", __file__, str(out)]
    env = {**os.environ, "OMP_NUM_THREADS": "1", "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    refs = {mb: equivalence_run(mb) for mb in (1, 2)}
    refs["shuffled"] = equivalence_run(2, shuffle_seed=99)
    log, _ = proc.communicate(timeout=300)
    assert proc.returncode == 0, log[-4000:]
    return out, refs


def test_ranks_hold_identical_weights(torchrun_out):
    out, _ = torchrun_out
    r0, r1 = torch.load(out / "rank0.pt"), torch.load(out / "rank1.pt")
    for mb in (1, 2):
        assert r0[mb]["updates"] == r1[mb]["updates"] == ITERATIONS
        assert r0[mb]["lr"] == r1[mb]["lr"]
        for k, v in r0[mb]["nets"].items():
            assert torch.equal(v, r1[mb]["nets"][k]), (mb, k)


def test_one_minibatch_equals_the_single_process_run(torchrun_out):
    out, refs = torchrun_out
    dist_run, ref = torch.load(out / "rank0.pt")[1], refs[1]
    diff = _max_diff(dist_run["nets"], ref["nets"])
    mlp = [k for k in ref["nets"] if ".mlp." in k]
    moved = min(_max_diff({k: ref["nets"][k]}, {k: ref["start"][k]}) for k in mlp)  # every layer moved this much
    print(f"one minibatch: max |w_dist - w_single| = {diff:.2e}, min over layers of max |w_single - w_0| = {moved:.2e}")
    assert moved > 1e-3  # 4 Adam steps moved every layer (measured ~5e-3): the comparison is not trivially true
    assert diff < 1e-5  # measured 2.5e-6 (one weight of the middle actor layer; the rest < 3e-7)
    assert dist_run["lr"] == pytest.approx(ref["lr"], rel=1e-6)


def test_two_minibatches_within_a_shuffle_of_the_single_process_run(torchrun_out):
    out, refs = torchrun_out
    diff = _max_diff(torch.load(out / "rank0.pt")[2]["nets"], refs[2]["nets"])
    shuffle = _max_diff(refs["shuffled"]["nets"], refs[2]["nets"])
    print(f"two minibatches: distributed vs single {diff:.2e}, single vs single with another shuffle {shuffle:.2e}")
    assert 0 < diff < 3 * shuffle  # measured 1.4e-2 vs 9.7e-3


def test_rank0_writes_and_resume_across_ranks_is_exact(torchrun_out):
    from warploco.rl import checkpoint as ck

    out, _ = torchrun_out
    assert (out / "full_rank0").is_dir() and not (out / "full_rank1").exists()
    a = ck.load_checkpoint(out / "full_rank0" / "model_3.pt")
    b = ck.load_checkpoint(out / "split" / "model_3.pt")
    assert a.state["world_size"] == 2 and len(a.state["rank_states"]) == 1
    assert a.meta["num_envs"] == 8 and a.env_steps == 3 * 8 * 8  # totals
    for part in ("actor_state_dict", "critic_state_dict"):
        for k, v in a.data[part].items():
            assert torch.equal(v, b.data[part][k]), (part, k)
    for sa, sb in zip([a.state, *a.state["rank_states"]], [b.state, *b.state["rank_states"]], strict=True):
        assert torch.equal(sa["torch_rng"], sb["torch_rng"])
        for key, v in sa["env"].items():
            assert np.array_equal(np.asarray(v), np.asarray(sb["env"][key])), key
    assert not torch.equal(a.state["torch_rng"], a.state["rank_states"][0]["torch_rng"])  # seeds differ by rank
    rows = (out / "full_rank0" / "train.csv").read_text().splitlines()
    assert [int(r.split(",")[1]) for r in rows[1:]] == [64, 128, 192]  # total env steps over both ranks
    report = json.loads((out / "full_rank0" / "report.json").read_text())
    assert report["world_size"] == 2 and report["env_steps"] == 192
    cfg = json.loads((out / "full_rank0" / "config.json").read_text())
    assert cfg["world_size"] == 2 and cfg["num_envs_per_rank"] == 4


def test_cli_nproc_spawns_ranks_and_reports_totals(tmp_path):
    run = tmp_path / "run"
    cmd = [sys.executable, "-m", "warploco.cli", "train", "--nproc", "2", "--device", "cpu", "--max-steps", "64"]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    p = subprocess.run([*cmd, "--out", str(run)], cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert p.returncode == 0, p.stderr[-4000:]
    assert p.stdout.count("checkpoint:") == 1  # rank 0 alone reports
    assert "trained 1 PPO iterations = 64 env steps" in p.stdout
    assert "--nproc_per_node=2" in p.stderr and "rank 1/2 on cpu (gloo)" in p.stderr
    assert sorted(x.name for x in run.glob("model_*.pt")) == ["model_1.pt"]
    assert json.loads((run / "config.json").read_text())["world_size"] == 2


def test_bad_nproc_is_one_line_before_any_process(tmp_path, caplog):
    from warploco import cli

    for argv, msg in (
        (["--nproc", "3"], "must be a positive multiple of --nproc 3"),
        (["--nproc", "0"], "--nproc 0: expected >= 1"),
        (["--nproc", "2", "--num-envs", "9"], "--num-envs 9 (the total over all ranks)"),
    ):
        caplog.clear()
        with pytest.raises(SystemExit) as e:
            cli.main(["train", "--out", str(tmp_path / "x"), *argv])
        assert e.value.code == 2, argv
        assert msg in caplog.text, (argv, caplog.text)
    assert not (tmp_path / "x").exists()


def test_rank_helpers():
    from warploco.rl import distributed as d

    assert d.from_env({}) is None and d.from_env({"WORLD_SIZE": "1"}) is None
    assert d.from_env({"WORLD_SIZE": "4", "RANK": "3", "LOCAL_RANK": "1"}) == d.RankInfo(3, 1, 4)
    for bad, name in (({"WORLD_SIZE": "two"}, "WORLD_SIZE"), ({"WORLD_SIZE": "2", "RANK": "2"}, "RANK")):
        with pytest.raises(ValueError, match=name):
            d.from_env(bad)
    info = d.RankInfo(rank=1, local_rank=1, world_size=2)
    assert d.rank_device("cpu", info) == "cpu"
    assert (
        d.rank_device(None, info, cuda_available=True) == d.rank_device("cuda", info, cuda_available=True) == "cuda:1"
    )
    with pytest.raises(ValueError, match="cuda:1"):
        d.rank_device("cuda:0", info, cuda_available=True)
    assert d.split_envs(8192, 4) == 2048
    assert d.interleave_recent([[1, 2, 3], [10, 20]], keep=4) == [10, 2, 20, 3]
    assert d.torchrun_command(2, ["train"], python="py")[:5] == [
        "py",
        "-m",
        "torch.distributed.run",
        "--standalone",
        "--nproc_per_node=2",
    ]
    full = {"env": {"a": 1}, "world_size": 2, "rank_states": [{"env": {"a": 2}}], "torch_rng": None}
    assert d.state_of_rank(full, info) == {"env": {"a": 2}} and d.state_of_rank(full, d.RankInfo(0, 0, 2)) is full
    with pytest.raises(ValueError, match="--nproc 2"):
        d.state_of_rank(full, None)  # an exact resume needs the same world size
    stripped = {**full, "env": None}
    assert d.state_of_rank(stripped, None) is stripped  # no env state: any world size
    assert torch.equal(d.state_of_rank(stripped, d.RankInfo(1, 1, 4))["torch_rng"], torch.get_rng_state())
    env = d.spawn_env({})
    assert env["NCCL_NVLS_ENABLE"] == "0" and env["TORCH_SYMM_MEM_DISABLE_MULTICAST"] == "1"
    assert env["NVSHMEM_DISABLE_NVLS"] == "1"


if __name__ == "__main__":
    _worker(Path(sys.argv[1]))
