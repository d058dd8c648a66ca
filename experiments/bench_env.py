"""Env step vs raw MuJoCo Warp physics throughput (issue 3's benchmark).

    python experiments/bench_env.py --device cuda:0 --num-envs 4096 8192 16384 --out $OUT/bench_env.json
    python experiments/bench_env.py --device cpu --num-envs 16 64 256

Prints a table (env steps/s, physics steps/s, overhead %) and writes JSON.
"""

from __future__ import annotations

import argparse
import logging
from pathlib import Path

from warploco.envs import bench


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None)
    p.add_argument("--num-envs", type=int, nargs="+", default=None)
    p.add_argument("--reps", type=int, default=20)
    p.add_argument("--blocks", type=int, default=5)
    p.add_argument("--out", type=Path, default=None)
    a = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    bench.run(a.num_envs, a.device, a.out, reps=a.reps, blocks=a.blocks)


if __name__ == "__main__":
    main()
