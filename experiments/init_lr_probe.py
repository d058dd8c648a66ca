"""Does PPO's first actor update undo a pretrained actor? Episode lengths around it, per initial learning rate.

    python experiments/init_lr_probe.py --actor actor_ppo.pt --motions lib.npz --out DIR \
        [--lrs 1e-3 1e-5] [--num-envs 256] [--iterations 6] [--critic-warmup 2] [--device cpu]

For each initial learning rate: the ``paper`` preset from ``--actor`` (the ``amass_init`` arm of
``experiments/fig2.py``: init std 0.3, the actor normaliser frozen), ``--critic-warmup`` critic-only
iterations, then PPO with rsl-rl's adaptive KL schedule (which adapts the rate after every minibatch
step), ``--iterations`` PPO iterations in all, the same seed. Writes ``DIR/init_lr_probe.json``
(per iteration: mean episode length of the episodes that ended, fall fraction, learning rate, action
std) and prints a table last. The parameter-free row ``frozen``: the pretrained actor itself, never
updated (the critic trained for all ``--iterations``).
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import platform
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from warploco.atomic import write_text_atomic  # noqa: E402


def probe(lr: float, a: argparse.Namespace, work: Path, *, frozen: bool = False) -> dict:
    from warploco.rl import presets
    from warploco.rl import train as tr

    cfg = presets.get_preset("paper")
    cfg.num_envs = a.num_envs
    cfg.max_env_steps = a.num_envs * cfg.runner.num_steps_per_env * a.iterations
    cfg.critic_warmup_iterations = a.iterations if frozen else a.critic_warmup
    cfg.runner.algorithm.learning_rate = lr
    run = work / ("frozen" if frozen else f"lr_{lr:g}")
    t0 = time.perf_counter()
    tr.train(cfg, run_dir=run, motions=a.motions, init=a.actor, device=a.device, seed=a.seed)
    with open(run / "train.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    keep = ("iteration", "env_steps", "mean_episode_length", "fall_rate", "learning_rate", "action_std")
    return {"label": "frozen" if frozen else f"lr0={lr:g}", "learning_rate_0": lr, "wall_s": time.perf_counter() - t0,
            "iterations": [{k: float(r[k]) for k in keep} for r in rows]}  # fmt: skip


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--actor", type=Path, required=True, help="pretrained actor (warploco pretrain's actor.pt)")
    p.add_argument("--motions", type=Path, required=True, help="motion library (.npz)")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--lrs", type=float, nargs="+", default=[1e-3, 1e-5])
    p.add_argument("--num-envs", type=int, default=256)
    p.add_argument("--iterations", type=int, default=6)
    p.add_argument("--critic-warmup", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--device", default="cpu")
    a = p.parse_args(argv)
    for f, what in ((a.actor, "--actor"), (a.motions, "--motions")):
        if not f.is_file():
            print(f"init_lr_probe: {what} {f}: no such file", file=sys.stderr)
            return 2
    if not 0 <= a.critic_warmup < a.iterations:
        print(f"init_lr_probe: --critic-warmup must be in [0, --iterations), got {a.critic_warmup}", file=sys.stderr)
        return 2
    logging.basicConfig(level=logging.WARNING)
    with tempfile.TemporaryDirectory(prefix="init_lr_probe_") as tmp:
        runs = [probe(a.lrs[0], a, Path(tmp), frozen=True)] + [probe(lr, a, Path(tmp)) for lr in a.lrs]
    from warploco.envs.bench import device_name

    result = {"actor": str(a.actor), "motions": str(a.motions), "device": device_name(a.device),
              "host": platform.node(), "num_envs": a.num_envs, "critic_warmup": a.critic_warmup,
              "seed": a.seed, "runs": runs}  # fmt: skip
    a.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(a.out / "init_lr_probe.json", json.dumps(result, indent=1) + "\n")
    print(
        f"\n=== init_lr_probe on {result['device']}: paper preset from {a.actor.name}, {a.num_envs} envs, "
        f"critic-only iterations 1..{a.critic_warmup} ==="
    )
    print("iteration " + "".join(f"  {r['label']:<12} len / fall / lr    " for r in runs))
    for i in range(a.iterations):
        cells = []
        for r in runs:
            it = r["iterations"][i] if i < len(r["iterations"]) else None
            cells.append(
                f"  {it['mean_episode_length']:8.1f} / {it['fall_rate']:.2f} / {it['learning_rate']:.1e}    "
                if it
                else "  " + "-" * 30
            )
        print(f"{i + 1:>9} " + "".join(cells))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
