"""PPO (rsl-rl OnPolicyRunner) on H1GoalEnv from scratch for a few iterations: training throughput.

    python experiments/ppo_throughput.py --device cuda:0 --num-envs 4096 --iterations 30 --out $OUT

Reports env steps per second of collection and of whole iterations (collection + PPO update), and
the mean reward / episode length per iteration (a throughput probe, not a training result).
"""

from __future__ import annotations

import argparse
import json
import logging
import time
from pathlib import Path

import torch


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None)
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--iterations", type=int, default=30)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("runs/ppo_throughput"))
    a = p.parse_args()
    logging.basicConfig(level=logging.WARNING)
    from rsl_rl.runners import OnPolicyRunner

    from warploco.envs.bench import device_name
    from warploco.envs.config import EnvCfg
    from warploco.envs.h1_goal import H1GoalEnv
    from warploco.envs.rsl_rl import RslRlVecEnv
    from warploco.rl.config import RunnerCfg, to_rsl_rl
    from warploco.warp_setup import resolve_device

    device = resolve_device(a.device)
    torch.manual_seed(a.seed)
    env_cfg = EnvCfg(seed=a.seed)
    env_cfg.prior.reference = "standing_pose"  # no motion library here
    env = RslRlVecEnv(H1GoalEnv(env_cfg, num_envs=a.num_envs, device=device), log_interval=24)
    cfg = RunnerCfg()
    a.out.mkdir(parents=True, exist_ok=True)
    runner = OnPolicyRunner(env, to_rsl_rl(cfg), log_dir=str(a.out / "tb"), device=str(env.device))
    t0 = time.perf_counter()
    runner.learn(num_learning_iterations=a.iterations, init_at_random_ep_len=True)
    wall = time.perf_counter() - t0
    steps = a.iterations * cfg.num_steps_per_env * a.num_envs
    result = {
        "device": device,
        "device_name": device_name(device),
        "num_envs": a.num_envs,
        "iterations": a.iterations,
        "env_steps": steps,
        "wall_s": wall,
        "env_steps_per_s_incl_update": steps / wall,
        "mean_reward_last": float(torch.tensor(list(runner.logger.rewbuffer)).mean())
        if runner.logger.rewbuffer
        else None,
        "mean_episode_length_last": float(torch.tensor(list(runner.logger.lenbuffer)).mean())
        if runner.logger.lenbuffer
        else None,
    }
    (a.out / "ppo_throughput.json").write_text(json.dumps(result, indent=2))
    print(f"\n=== PPO throughput on {result['device_name']} ===")
    for k, v in result.items():
        print(f"  {k:<30} {v}")


if __name__ == "__main__":
    main()
