"""experiments/fig2.py + plot_fig2.py: the tiny CPU experiment end to end (2 arms x 1 seed, concurrent
workers, periodic evaluation, exact resume, protocol check), and the summary statistics (steps to
thresholds, censoring, t-intervals, the scratch / amass_init ratio) on synthetic runs with known answers."""

import csv
import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from test_rl_init import small_library

EXP = Path(__file__).resolve().parents[1] / "experiments"
sys.path.insert(0, str(EXP))
import fig2  # noqa: E402
import plot_fig2 as P  # noqa: E402

T975 = {2: 4.302653, 4: 2.776445}
"""t(0.975, df) from printed tables."""


def _write_csv(path: Path, rows: list[dict]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=list(rows[0]))
        w.writeheader()
        w.writerows(rows)


def _fig2(out: Path, lib: Path, *extra: str) -> subprocess.CompletedProcess:
    cmd = [sys.executable, str(EXP / "fig2.py"), "--out", str(out), "--tiny", "--device", "cpu", "--seeds", "1",
           "--arms", "amass_init,scratch", "--concurrent", "2", "--motions", str(lib), "--time-limit-s", "150",
           "--keep-checkpoints", *extra]  # fmt: skip
    return subprocess.run(cmd, capture_output=True, text=True, cwd=EXP.parent, timeout=240)


def test_tiny_experiment_end_to_end_resume_and_plot(tmp_path):
    lib = small_library().save(tmp_path / "lib.npz")
    out = tmp_path / "fig2"
    r = _fig2(out, lib)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    assert "all runs finished" in r.stdout
    man = json.loads((out / "fig2.json").read_text())
    assert man["arms"] == {"amass_init": "amass_init", "scratch": "scratch"} and man["seeds"] == [0]
    assert man["eval_iters"] == 2 and man["budget"] == 192 and man["jobs"][0]["env_steps_gained"] == 2 * 192
    for arm in ("amass_init", "scratch"):
        for s in (0,):
            run = out / "runs" / arm / f"s{s}"
            rows = list(csv.DictReader(open(run / "train.csv")))
            assert [int(x["env_steps"]) for x in rows] == [64, 128, 192]
            evals = list(csv.DictReader(open(run / "eval" / "evals.csv")))
            assert [int(e["updates"]) for e in evals] == [2, 3]  # every 2 updates and the last
            assert (run / "eval" / "eval_3.csv").exists() and (run / "eval" / "rollout_3.npz").exists()
            assert not (run / "eval" / "rollout_2.npz").exists()  # only the last checkpoint's evaluation
            assert all(0 <= float(e["gate_pass_frac"]) <= 1 for e in evals)
            spec = json.loads((run / "fig2_run.json").read_text())
            assert (spec["init"] is not None) == (arm == "amass_init") and spec["seed"] == s
    # a job that died after update 2: the next job resumes from model_2.pt and reproduces update 3
    run = out / "runs" / "scratch" / "s0"
    before = list(csv.DictReader(open(run / "train.csv")))[-1]
    (run / "model_3.pt").unlink()
    evals = list(csv.DictReader(open(run / "eval" / "evals.csv")))
    _write_csv(run / "eval" / "evals.csv", evals[:1])
    r = _fig2(out, lib)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    after = list(csv.DictReader(open(run / "train.csv")))
    assert len(after) == 3 and float(after[-1]["mean_return"]) == pytest.approx(float(before["mean_return"]), rel=1e-5)
    assert [int(e["updates"]) for e in csv.DictReader(open(run / "eval" / "evals.csv"))] == [2, 3]
    assert json.loads((out / "fig2.json").read_text())["jobs"][1]["env_steps_gained"] == 64
    # another protocol in the same folder is refused, naming the field
    r = _fig2(out, lib, "--budget", "1000")
    assert r.returncode != 0 and "budget" in r.stderr
    # the plot and summary of the real runs
    P.main([str(out), "--out", str(tmp_path / "plot")])
    assert (tmp_path / "plot" / "fig2.png").stat().st_size > 10_000
    summary = list(csv.DictReader(open(tmp_path / "plot" / "fig2_summary.csv")))
    assert [s["arm"] for s in summary] == ["amass_init", "scratch"] and all(s["runs"] == "1" for s in summary)
    scratch = summary[1]
    assert scratch["c_walks_on_command_text"].startswith("> 192") or scratch["c_walks_on_command_reached"] == "1/1"
    # the gait table over the folder: one row per arm (seeds pooled), the humans and the baseline
    import gait_table

    gait_table.main(["--fig2", str(out), "--motions", str(lib), "--out", str(tmp_path / "gait.json")])
    res = json.loads((tmp_path / "gait.json").read_text())
    assert len(res["rollouts"]["amass_init"]) == 1 and res["series"]["scratch"] >= 2
    assert {r["row"] for r in res["rows"]} == {"amass_init", "scratch", "human_clips", "default_pose"}


def _synthetic_experiment(root: Path) -> None:
    """Runs with known crossings: 10 rows at 100..1000 env steps; max episode length 50 steps."""
    reach = {  # arm -> per seed: (a) length >= 45, (b) vel error < 0.25, (c) first walking eval, final return
        "amass_init": [(300, 100, 500, 3.0), (400, 200, 500, 4.0), (500, 300, 1000, 5.0)],
        "scratch": [(700, 300, None, 1.0), (900, 600, None, 1.0), (None, 900, None, 1.0)],
    }
    man = {"budget": 1000, "seeds": [0, 1, 2], "arms": {"amass_init": "amass_init", "scratch": "scratch"}, "jobs": []}
    (root / "fig2.json").parent.mkdir(parents=True, exist_ok=True)
    (root / "fig2.json").write_text(json.dumps(man))
    env = {"terminations": {"episode_length_s": 1.0}, "sim": {"dt": 0.005, "decimation": 4}}
    for arm, seeds in reach.items():
        for s, (ca, cb, cc, final) in enumerate(seeds):
            run = root / "runs" / arm / f"s{s}"
            run.mkdir(parents=True)
            (run / "config.json").write_text(json.dumps({"train": {"env": env}}))
            rows = []
            for k in range(1, 11):
                st = 100 * k
                rows.append({"iteration": k, "env_steps": st, "mean_return": final * st / 1000,
                             "mean_episode_length": 50.0 if ca is not None and st >= ca else 10.0,
                             "lin_vel_error": 0.1 if st >= cb else 0.5})  # fmt: skip
            _write_csv(run / "train.csv", rows)
            evals = [{"updates": u, "env_steps": 100 * u, "walks_on_command": int(cc is not None and 100 * u >= cc),
                      "gate_pass_frac": 0.1 * u + 0.1 * s, "episode_length_s": u + s} for u in (5, 10)]  # fmt: skip
            _write_csv(run / "eval" / "evals.csv", evals)
            table = [{"scenario": sc, **{m: 0.1 * (s + 1) for m in P.EVAL_METRICS}} for sc in ("walk_0.5", "all")]
            table[0]["episode_length_s"] = None  # as in the strict table: a scenario row has no episode length
            _write_csv(run / "eval" / "eval_10.csv", table)


def test_summary_steps_to_thresholds_censoring_and_intervals(tmp_path):
    _synthetic_experiment(tmp_path)
    man, arms = P.load_experiment(tmp_path, None)
    rows, eval_rows = P.summarize(man, arms)
    a, s = rows
    # (a) amass_init: 300, 400, 500 -> 400 +- t(0.975, 2) * 100 / sqrt(3)
    assert a["a_episode_length_mean"] == pytest.approx(400)
    assert a["a_episode_length_ci95"] == pytest.approx(T975[2] * 100 / math.sqrt(3), rel=1e-5)
    assert a["a_episode_length_reached"] == "3/3"
    # (a) scratch: 700, 900, never -> censored at its last row (1000): a lower bound, no interval
    assert s["a_episode_length_reached"] == "2/3" and math.isnan(s["a_episode_length_ci95"])
    assert s["a_episode_length_mean"] == pytest.approx((700 + 900 + 1000) / 3)
    assert s["a_episode_length_text"] == "> 866.7 (2/3 reached)"
    r = math.exp(np.mean(np.log([700, 900, 1000])) - np.mean(np.log([300, 400, 500])))
    assert s["a_episode_length_ratio_scratch_over_amass"] == f"> {r:.3g}"
    # (b): scratch = 3 x amass_init per seed -> ratio 3; equal log variances, n = 3 each: Welch df = 4
    assert a["b_vel_error_mean"] == pytest.approx(200) and s["b_vel_error_mean"] == pytest.approx(600)
    assert s["b_vel_error_reached"] == "3/3"  # reached on the last row (900) counts as reached
    logs = np.log([1.0, 2.0, 3.0])
    se = math.sqrt(2 * logs.var(ddof=1) / 3)
    lo, hi = 3 * math.exp(-T975[4] * se), 3 * math.exp(T975[4] * se)
    assert s["b_vel_error_ratio_scratch_over_amass"] == f"{3:.3g} [{lo:.3g}, {hi:.3g}]"
    assert (lo, hi) == pytest.approx((0.8515, 10.569), rel=1e-3)
    # (c) from the evaluated checkpoints: amass_init 500, 500, 1000; scratch never walks -> > 1000
    assert a["c_walks_on_command_mean"] == pytest.approx(2000 / 3)
    assert s["c_walks_on_command_text"] == "> 1000 (0/3 reached)"
    assert s["c_walks_on_command_ratio_scratch_over_amass"].startswith("> ")
    # final return 3, 4, 5 -> 4 +- t * 1 / sqrt(3); the eval table's overall row per arm
    assert a["final_return_mean"] == pytest.approx(4) and a["final_episode_length_mean"] == pytest.approx(50)
    assert a["final_return_ci95"] == pytest.approx(T975[2] / math.sqrt(3), rel=1e-5)
    assert a["eval_vel_error_mean"] == pytest.approx(0.2)
    assert a["eval_vel_error_ci95"] == pytest.approx(T975[2] * 0.1 / math.sqrt(3), rel=1e-5)
    assert [(e["arm"], e["scenario"]) for e in eval_rows][:2] == [("amass_init", "walk_0.5"), ("amass_init", "all")]
    assert math.isnan(eval_rows[0]["episode_length_s_mean"]) and eval_rows[1]["episode_length_s_mean"] == pytest.approx(
        0.2
    )
    # evaluated-checkpoint curves: mean over seeds (0.5, 0.6, 0.7 at 500 env steps; walking seeds 2/3 at 500)
    x, m, ci = P.arm_eval_curve(arms["amass_init"], "gate_frac")
    assert list(x) == [500, 1000] and m == pytest.approx([0.6, 1.1]) and ci[0] == pytest.approx(T975[2] * 0.1 / 3**0.5)
    assert P.arm_eval_curve(arms["amass_init"], "walks")[1] == pytest.approx([2 / 3, 1.0])
    assert P.arm_eval_curve(arms["scratch"], "eval_length")[1] == pytest.approx([6.0, 11.0])
    # curves: mean over seeds per row; the PNG and CSVs are written
    x, m, ci = P.arm_curve(arms["amass_init"], "return")
    assert x[-1] == 1000 and m[-1] == pytest.approx(4) and ci[-1] == pytest.approx(a["final_return_ci95"])
    P.main([str(tmp_path)])
    assert (tmp_path / "fig2.png").exists() and (tmp_path / "fig2_summary.csv").exists()


def test_t_quantiles_and_small_samples():
    for df, want in ((1, 12.7062), (2, 4.3027), (4, 2.7764), (10, 2.2281), (30, 2.0423)):
        assert P.t_ppf(0.975, df) == pytest.approx(want, abs=2e-4)
    m, ci = P.mean_ci([5.0])
    assert m == 5.0 and math.isnan(ci)  # one seed: no interval
    assert P.steps_to([1, 2, 3], [False, False, False]) is None
    with pytest.raises(ValueError, match="t_ppf"):
        P.t_ppf(0.3, 2)


def test_arm_groups_and_concurrency_window(tmp_path):
    g = fig2.run_groups(["amass_init", "scratch", "bc_dagger", "eq4"])
    assert g == {"amass_init": "amass_init", "scratch": "scratch", "bc_dagger": "amass_init", "eq4": "eq4"}
    assert fig2.run_groups(["bc_dagger"], {"amass_init": "amass_init"}) == {"bc_dagger": "amass_init"}
    with pytest.raises(ValueError, match="unknown arm"):
        fig2.run_groups(["amass", "scratch"])
    # the init ablations are their own runs and reach the run's TrainCfg; an older manifest (no such keys): preset's
    g = fig2.run_groups(["amass_init", "amass_std1", "amass_warmup"])
    assert g == {"amass_init": "amass_init", "amass_std1": "amass_std1", "amass_warmup": "amass_warmup"}
    spec = {"tiny": True, "preset": "paper", "num_envs": 8, "budget": 64, "prior_weight": None}
    base = fig2.make_cfg(spec)
    assert (base.init_std, base.critic_warmup_iterations) == (0.3, 0)
    std1 = fig2.make_cfg({**spec, "init_std": fig2.ARMS["amass_std1"].init_std, "critic_warmup": None})
    warm = fig2.make_cfg({**spec, "init_std": None, "critic_warmup": fig2.ARMS["amass_warmup"].critic_warmup})
    assert (std1.init_std, std1.critic_warmup_iterations) == (1.0, 0)
    assert (warm.init_std, warm.critic_warmup_iterations) == (0.3, 20)
    assert base.runner.algorithm.learning_rate == 1e-3  # the preset's, also for manifests without the key
    both = fig2.ARMS["amass_warmup_lowlr"]
    low = fig2.make_cfg(
        {**spec, "init_std": None, "critic_warmup": both.critic_warmup, "learning_rate": both.learning_rate}
    )
    assert (low.runner.algorithm.learning_rate, low.critic_warmup_iterations) == (1e-5, 20)
    assert fig2.run_groups(["amass_lowlr"]) == {"amass_lowlr": "amass_lowlr"}  # its own runs
    # two runs at 100 and 300 env steps/s, overlapping on [t = 5, 10]: 400 env steps/s over 5 s
    rows_a = [{"wall_s": w, "env_steps": 100 * w} for w in range(0, 11)]  # ends at t = 10
    rows_b = [{"wall_s": w, "env_steps": 300 * w} for w in range(0, 11)]  # ends at t = 15
    rate, window = P.window_rate([(rows_a, 10.0), (rows_b, 15.0)], warmup=0)
    assert (rate, window) == pytest.approx((400.0, 5.0))
    assert math.isnan(P.window_rate([(rows_a, 10.0), (rows_b, 30.0)], warmup=0)[0])  # no overlap
    with pytest.raises(FileNotFoundError, match="fig2.json"):
        P.load_experiment(tmp_path, None)
    assert P.stops_rising([(1, 100.0), (2, 180.0), (3, 185.0), (4, 300.0)]) == 2  # +3 % at 3 runs: stop
    assert P.stops_rising([(1, 100.0), (2, 90.0)]) == 1 and P.stops_rising([]) is None


def test_tiny_concurrency_probe(tmp_path):
    lib = small_library().save(tmp_path / "lib.npz")
    cmd = [sys.executable, str(EXP / "fig2.py"), "--out", str(tmp_path / "c"), "--tiny", "--device", "cpu",
           "--motions", str(lib), "--measure-concurrency", "1,2", "--probe-iterations", "6"]  # fmt: skip
    r = subprocess.run(cmd, capture_output=True, text=True, cwd=EXP.parent, timeout=180)
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    res = json.loads((tmp_path / "c" / "throughput.json").read_text())
    assert [c["runs"] for c in res["concurrency"]] == [1, 2] and all(c["ok"] for c in res["concurrency"])
    one, two = res["concurrency"]
    assert one["aggregate_env_steps_per_s"] > 0 and one["window_s"] > 0
    # two tiny runs (about a second of training each) may not overlap on 2 shared cores: then no rate
    assert two["aggregate_env_steps_per_s"] > 0 or (
        math.isnan(two["aggregate_env_steps_per_s"]) and not two["window_s"]
    )
    assert res["best_concurrent"] in (1, 2) and "stops rising after" in r.stdout
