"""Device memory per env of the H1 env (and of a short PPO run), to check the estimate that
``warploco train`` refuses an env count with (``warploco.rl.resources``: ENV_BYTES_PER_ENV is measured
on the CPU).

    python experiments/measure_env_memory.py --device cuda:0 --out results/env_memory     # on a GPU
    python experiments/measure_env_memory.py --device cpu --smoke --out /tmp/env_memory    # CPU smoke

Per size: a ``paper`` env (standing-pose prior, leg collisions) is built and stepped once, then a
``paper``-preset runner is built on it and one PPO update runs; the memory in use is read after each
(CUDA: ``torch.cuda.mem_get_info`` free-memory drop, which counts Warp's and torch's allocations;
CPU: the process's resident set). The slope between the two sizes is the per-env cost, printed next
to ``resources.estimate_bytes`` for the same sizes. Writes ``OUT/env_memory.json``; prints a table last.
"""

from __future__ import annotations

import argparse
import gc
import json
from pathlib import Path


def _used(device: str) -> int:
    import torch

    if device.startswith("cuda"):
        torch.cuda.synchronize(device)
        free, total = torch.cuda.mem_get_info(torch.device(device))
        return total - free
    from warploco.rl.resources import _rss_bytes

    return _rss_bytes()


_KEEP: list = []  # every env and runner stays alive: freed memory reused by the next size would hide it


def measure(n: int, device: str) -> dict:
    import torch

    from warploco.envs.h1_goal import H1GoalEnv
    from warploco.envs.rsl_rl import RslRlVecEnv
    from warploco.rl import presets
    from warploco.rl import train as tr

    gc.collect()
    base = _used(device)
    cfg = presets.get_preset("paper")
    cfg.env.prior.reference = "standing_pose"
    cfg.num_envs = n
    env = H1GoalEnv(cfg.env, num_envs=n, device=device)
    env.step(torch.zeros(n, 19, device=env.torch_device))
    after_env = _used(device)
    runner = tr.WarplocoRunner(RslRlVecEnv(env), cfg, None, str(env.torch_device), meta={})
    runner.learn(1)
    after_ppo = _used(device)
    _KEEP.append(runner)
    return {"num_envs": n, "env_bytes": after_env - base, "env_plus_ppo_bytes": after_ppo - base}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--sizes", type=int, nargs=2, default=(1024, 8192))
    p.add_argument("--smoke", action="store_true", help="tiny sizes (CPU smoke test)")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    sizes = (32, 256) if a.smoke else tuple(a.sizes)
    from warploco.rl import presets, resources
    from warploco.warp_setup import resolve_device

    device = resolve_device(a.device)
    measure(1, device)  # kernels compiled and loaded, model built: not counted
    rows = [measure(n, device) for n in sizes]
    d = sizes[1] - sizes[0]
    slope_env = (rows[1]["env_bytes"] - rows[0]["env_bytes"]) / d
    slope_all = (rows[1]["env_plus_ppo_bytes"] - rows[0]["env_plus_ppo_bytes"]) / d
    cfg = presets.get_preset("paper")
    est = resources.bytes_per_env(cfg)
    card = device
    if device.startswith("cuda"):
        import torch

        card = f"{device} ({torch.cuda.get_device_name(torch.device(device))})"
    result = {
        "device": card,
        "rows": rows,
        "env_bytes_per_env": slope_env,
        "env_plus_ppo_bytes_per_env": slope_all,
        "estimate_bytes_per_env": est,
        "estimate_over_measured": est / slope_all if slope_all > 0 else None,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    (a.out / "env_memory.json").write_text(json.dumps(result, indent=2) + "\n")
    print(f"\n{card}: memory per env (paper env, standing-pose prior), sizes {sizes[0]} -> {sizes[1]}")
    print(f"{'env only':<28}{slope_env / 1024:10.1f} KiB")
    print(f"{'env + PPO (1 update)':<28}{slope_all / 1024:10.1f} KiB")
    print(f"{'train estimate (resources)':<28}{est / 1024:10.1f} KiB")


if __name__ == "__main__":
    main()
