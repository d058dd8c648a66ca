"""Robustness table of a training checkpoint in MuJoCo Warp (reported, not gated; issue 19).

    python experiments/robustness_warp.py --checkpoint checkpoint.pt [--motions lib.npz] [--device cuda:0] \
        [--num-envs 64] [--horizon-s 6] [--seed 1] --out DIR

The rows, schedule and statistics of ``experiments/robustness_mujoco.py`` (standing / walking at 0.5 m/s;
lateral pushes of 100-250 N for 0.3 s at 3 s, friction x0.5 / x1.5, masses -10 % / +10 %, 20 ms latency,
observation noise, the unperturbed policy and the zero-action baseline), made by the env's domain
randomisation with zero-width ranges (:mod:`warploco.rl.robustness_warp` says what maps exactly and what
does not). Writes ``DIR/robustness_warp.json`` (strict JSON: rows, settings, wall time, device) and prints
the table last. ``--smoke``: 2 envs, 1 s.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from robustness_mujoco import parse, settings, table_arguments  # noqa: E402

from warploco.atomic import atomic_path  # noqa: E402
from warploco.export.policy import strict_json  # noqa: E402
from warploco.rl import engine_mujoco as em  # noqa: E402


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--checkpoint", type=Path, required=True, help="training checkpoint (.pt)")
    p.add_argument("--motions", type=Path, default=None, help="motion library its prior reads (.npz)")
    p.add_argument("--device", default="cpu")
    table_arguments(p)
    a = parse(p, argv)
    for f, what in ((a.checkpoint, "--checkpoint"), (a.motions, "--motions")):
        if f is not None and not f.is_file():
            print(f"robustness_warp: {what} {f}: no such file", file=sys.stderr)
            return 2
    from warploco.envs.bench import device_name
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.rl.checkpoint import build_actor, load_checkpoint
    from warploco.rl.robustness_warp import robustness_rows_warp
    from warploco.warp_setup import init_warp

    init_warp()
    ckpt = load_checkpoint(a.checkpoint, device="cpu")
    lib = MotionLibrary.load(a.motions) if a.motions is not None else None
    t0 = time.perf_counter()
    try:
        rows = robustness_rows_warp(
            build_actor(ckpt, device=a.device),
            ckpt.env_cfg,
            num_envs=a.num_envs,
            horizon_s=a.horizon_s,
            push_start_s=a.push_start_s,
            settle_s=min(1.0, a.push_start_s / 2),
            seed=a.seed,
            device=a.device,
            motion_lib=lib,
        )
    except ValueError as e:
        print(f"robustness_warp: {a.checkpoint}: {e}", file=sys.stderr)
        return 2
    wall = time.perf_counter() - t0
    out = {
        "checkpoint": str(a.checkpoint),
        "engine": "MuJoCo Warp, warploco.rl.robustness_warp (zero-width domain randomisation)",
        "device": device_name(a.device),
        **settings(a),
        "obs_noise_distribution": "uniform, half width sqrt(3) x std",
        "wall_s": wall,
        "rows": rows,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(a.out / "robustness_warp.json") as tmp:
        tmp.write_text(strict_json(out), encoding="utf-8")
    print(f"\nrobustness in MuJoCo Warp ({a.num_envs} envs x {a.horizon_s} s, {wall:.0f} s wall, {out['device']}): "
          f"{a.checkpoint}")  # fmt: skip
    print(em.format_robustness(rows))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
