"""Robustness table of a deployed policy in C MuJoCo on the CPU (reported, not gated; issue 16).

    python experiments/robustness_mujoco.py --policy policy.onnx [--sidecar policy.json] \
        [--num-envs 16] [--horizon-s 6] [--seed 1] --out DIR

Runs :func:`warploco.rl.engine_mujoco.robustness_rows` (standing / walking at 0.5 m/s; pushes of
100-250 N for 0.3 s at 3 s, friction x0.5 / x1.5, masses -10 % / +10 %, 20 ms latency, observation
noise, the unperturbed policy and the zero-action baseline), writes ``DIR/robustness.json`` (strict JSON:
rows, settings, wall time, host) and prints the table last. ``--smoke``: 2 envs, 1 s.
"""

from __future__ import annotations

import argparse
import logging
import platform
import subprocess
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from warploco.atomic import atomic_path  # noqa: E402
from warploco.export.deployed import DeployedPolicy  # noqa: E402
from warploco.export.policy import strict_json  # noqa: E402
from warploco.rl import engine_mujoco as em  # noqa: E402


def table_arguments(p: argparse.ArgumentParser) -> None:
    """The options both engines' robustness scripts share (this one and robustness_warp.py)."""
    p.add_argument("--num-envs", type=int, default=16)
    p.add_argument("--horizon-s", type=float, default=6.0)
    p.add_argument("--push-start-s", type=float, default=3.0)
    p.add_argument("--seed", type=int, default=1, help="initial states (not the training seed)")
    p.add_argument("--smoke", action="store_true", help="2 envs, 1 s (a check that it runs)")
    p.add_argument("--out", type=Path, required=True)


def parse(p: argparse.ArgumentParser, argv: list[str] | None) -> argparse.Namespace:
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if a.smoke:
        a.num_envs, a.horizon_s, a.push_start_s = 2, 1.0, 0.4
    return a


def head_commit() -> str | None:
    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        return None


def settings(a: argparse.Namespace) -> dict:
    """The table's settings as recorded in its JSON (both engines)."""
    return {"commit": head_commit(), "num_envs": a.num_envs, "horizon_s": a.horizon_s, "push_start_s": a.push_start_s,
            "seed": a.seed, "schedule": "even envs stand, odd envs walk forward at 0.5 m/s; hands at the default pose",
            "obs_noise_std": em.DEFAULT_OBS_NOISE}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", type=Path, required=True, help="exported .onnx (or a checkpoint .pt)")
    p.add_argument("--sidecar", type=Path, default=None, help="the .onnx's sidecar (default: next to it)")
    table_arguments(p)
    a = parse(p, argv)
    if a.policy.suffix == ".onnx":
        pol = DeployedPolicy.from_onnx(a.policy, a.sidecar)
    else:
        pol = DeployedPolicy.from_checkpoint(a.policy)
    t0 = time.perf_counter()
    rows = em.robustness_rows(
        pol,
        num_envs=a.num_envs,
        horizon_s=a.horizon_s,
        push_start_s=a.push_start_s,
        settle_s=min(1.0, a.push_start_s / 2),
        seed=a.seed,
    )
    wall = time.perf_counter() - t0
    out = {
        "policy": str(a.policy),
        "sidecar": str(a.sidecar) if a.sidecar else None,
        "engine": "C MuJoCo (CPU, one core), warploco.rl.engine_mujoco",
        "host": platform.processor() or platform.machine(),
        **settings(a),
        "wall_s": wall,
        "rows": rows,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(a.out / "robustness.json") as tmp:
        tmp.write_text(strict_json(out), encoding="utf-8")
    print(f"\nrobustness in C MuJoCo ({a.num_envs} envs x {a.horizon_s} s, {wall:.0f} s wall): {a.policy}")
    print(em.format_robustness(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
