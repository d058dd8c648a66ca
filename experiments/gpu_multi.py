"""Multi-GPU scaling of PPO training (issue 12): env steps/s at 1, 2, 4 GPUs with the same per-GPU
env count, the scaling efficiency, and the training curves at equal total env steps.

    python experiments/gpu_multi.py --out $OUT --nprocs 1,2,4 --envs-per-rank 4096 --preset paper \
        --motions runs/lib/synthetic.npz --max-steps 20000000 --time-limit-s 150 [--same-total-batch]

    # CPU smoke of the 1-process path (what the tests machine can run):
    python experiments/gpu_multi.py --out /tmp/gm --nprocs 1 --preset tiny --envs-per-rank 8 --device cpu \
        --max-steps 256

Each configuration is one ``warploco train`` (``--nproc N`` spawns torchrun with NVLink multicast
off; N = 1 runs in one process) on ``N * envs_per_rank`` envs with the same total env-step budget.
Throughput: total env steps per PPO iteration / median (collection + update) time of rank 0's
iterations after the first ``--warmup`` ones (the ranks wait on each other in every gradient
all-reduce, so rank 0's iteration time is the run's). Efficiency(N) = steps/s(N) / (N * steps/s(1)).
Curves: each run's mean return (``train.csv``) on a common grid of env steps; the table gives the
return at 25/50/75/100 % of the budget and the RMS difference from the 1-GPU curve.
``--same-total-batch`` adds one GPU with ``max(N) * envs_per_rank`` envs (the batch the largest
run splits; its curve should match that run's up to PPO's minibatch stratification).
Full results: ``OUT/gpu_multi.json`` and each run's folder under ``OUT/runs``.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import os
import statistics
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("gpu_multi")
REPO = Path(__file__).resolve().parents[1]


def run_one(a, nproc: int, num_envs: int, run_dir: Path) -> dict:
    """One ``warploco train`` run; its throughput and curve from rank 0's train.csv / report.json."""
    cmd = [sys.executable, "-m", "warploco.cli", "train", "--preset", a.preset, "--out", str(run_dir)]
    cmd += ["--num-envs", str(num_envs), "--max-steps", str(a.max_steps), "--seed", str(a.seed)]
    cmd += ["--device", a.device, "--time-limit-s", str(a.time_limit_s)]
    if a.motions:
        cmd += ["--motions", str(a.motions)]
    if nproc > 1:
        cmd += ["--nproc", str(nproc)]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    log.info("run: %s", " ".join(cmd))
    t0 = time.perf_counter()
    p = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    (run_dir.parent / f"{run_dir.name}.log").write_text(p.stdout + "\n" + p.stderr)
    if p.returncode != 0:
        raise RuntimeError(f"{' '.join(cmd)} failed ({p.returncode}):\n{p.stderr[-3000:]}")
    rows = list(csv.DictReader(open(run_dir / "train.csv")))
    report = json.loads((run_dir / "report.json").read_text())
    steps_per_it = int(rows[0]["env_steps"])  # total over the ranks
    its = [float(r["collect_s"]) + float(r["learn_s"]) for r in rows[a.warmup :]] or [
        float(r["collect_s"]) + float(r["learn_s"]) for r in rows
    ]
    it_s = statistics.median(its)
    return {
        "nproc": nproc,
        "num_envs": num_envs,
        "envs_per_rank": num_envs // nproc,
        "iterations": len(rows),
        "env_steps": int(rows[-1]["env_steps"]),
        "median_iteration_s": it_s,
        "env_steps_per_s": steps_per_it / it_s,
        "report_steps_per_s": report["steps_per_s"],
        "process_wall_s": wall,
        "curve": [(int(r["env_steps"]), float(r["mean_return"])) for r in rows],
    }


def curve_on(grid: np.ndarray, curve: list) -> np.ndarray:
    """Mean return interpolated on ``grid`` (env steps); NaN outside the run's range or where NaN."""
    x = np.array([c[0] for c in curve], float)
    y = np.array([c[1] for c in curve], float)
    ok = np.isfinite(y)
    if ok.sum() < 2:
        return np.full(grid.shape, np.nan)
    out = np.interp(grid, x[ok], y[ok])
    out[(grid < x[ok][0]) | (grid > x[ok][-1])] = np.nan
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--nprocs", default="1,2,4", help="comma-separated process (GPU) counts")
    p.add_argument("--envs-per-rank", type=int, default=4096)
    p.add_argument("--preset", default="paper")
    p.add_argument("--motions", type=Path, default=None)
    p.add_argument("--max-steps", type=int, default=20_000_000, help="total env-step budget of every run")
    p.add_argument("--time-limit-s", type=float, default=150.0, help="per run")
    p.add_argument("--warmup", type=int, default=2, help="iterations left out of the throughput")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cuda", help="cuda (each rank on cuda:LOCAL_RANK) or cpu (gloo)")
    p.add_argument("--same-total-batch", action="store_true")
    a = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    nprocs = sorted({int(x) for x in a.nprocs.split(",")})
    if not nprocs or nprocs[0] < 1:
        raise ValueError(f"--nprocs {a.nprocs}: expected positive integers")
    gpus = 0
    if a.device != "cpu":
        import torch

        gpus = torch.cuda.device_count()
        card = torch.cuda.get_device_name(0) if gpus else "none"
    else:
        card = "cpu"
    a.out.mkdir(parents=True, exist_ok=True)
    runs, skipped = {}, []
    for n in nprocs:
        if a.device != "cpu" and n > gpus:
            log.warning("skipping %d processes: %d GPU(s) here", n, gpus)
            skipped.append(n)
            continue
        runs[f"{n}x{a.envs_per_rank}"] = run_one(a, n, n * a.envs_per_rank, a.out / "runs" / f"n{n}")
    done = [runs[k]["nproc"] for k in runs]
    if a.same_total_batch and done and max(done) > 1:
        big = max(done) * a.envs_per_rank
        runs[f"1x{big}"] = run_one(a, 1, big, a.out / "runs" / f"n1_total{big}")
    base = runs.get(f"1x{a.envs_per_rank}")
    grid = np.linspace(0, a.max_steps, 21)[1:]
    base_curve = curve_on(grid, base["curve"]) if base else None
    for r in runs.values():
        r["efficiency"] = r["env_steps_per_s"] / (r["nproc"] * base["env_steps_per_s"]) if base else None
        c = curve_on(grid, r["curve"])
        r["return_at"] = {f"{q}%": float(c[min(len(grid) - 1, round(q / 5) - 1)]) for q in (25, 50, 75, 100)}
        if base_curve is not None:
            both = np.isfinite(c) & np.isfinite(base_curve)
            r["rms_vs_1gpu"] = float(np.sqrt(np.mean((c[both] - base_curve[both]) ** 2))) if both.any() else None
    summary = {"card": card, "gpus": gpus, "preset": a.preset, "max_steps": a.max_steps, "skipped": skipped}
    summary["runs"] = runs
    (a.out / "gpu_multi.json").write_text(json.dumps(summary, indent=2))

    def f(x, spec):
        return "n/a" if x is None or (isinstance(x, float) and not np.isfinite(x)) else format(x, spec)

    print(f"\n=== {card} x{gpus}: {a.preset}, budget {a.max_steps:,} env steps per run, {a.device} ===")
    print(f"{'run':>12} {'steps':>11} {'it s':>7} {'env steps/s':>12} {'eff':>5}  return @25/50/75/100%   rms vs 1")
    for k, r in runs.items():
        ret = " ".join(f(v, ".2f").rjust(5) for v in r["return_at"].values())
        print(
            f"{k:>12} {r['env_steps']:>11,} {r['median_iteration_s']:>7.3f} {r['env_steps_per_s']:>12,.0f} "
            f"{f(r['efficiency'], '.2f'):>5}  {ret}   {f(r.get('rms_vs_1gpu'), '.3f')}"
        )
    if skipped:
        print(f"skipped (not enough GPUs): {skipped}")


if __name__ == "__main__":
    main()
