"""A run's starting point as a checkpoint: the preset's runner at PPO update 0, with a pretrained actor
applied as ``warploco train --init`` applies it (or the random actor of a run from scratch), so that the
strict evaluation can measure where an arm of Fig. 2 starts.

    python experiments/start_checkpoint.py --init actor.pt --motions lib.npz --out /tmp/start_init
    python experiments/start_checkpoint.py --motions lib.npz --out /tmp/start_scratch        # from scratch
    warploco eval --checkpoint /tmp/start_init/model_0.pt --engine warp --motions lib.npz --num-envs 64

Writes ``OUT/model_0.pt`` (the runner names checkpoints by PPO updates done).
"""

from __future__ import annotations

import argparse
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--init", type=Path, default=None, help="pretrained actor (default: none, a random actor)")
    p.add_argument("--motions", type=Path, required=True, help="motion library of the preset's prior")
    p.add_argument("--preset", default="paper")
    p.add_argument("--out", type=Path, required=True, help="folder of model_0.pt")
    p.add_argument("--device", default="cpu")
    a = p.parse_args()
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.rl import presets
    from warploco.rl import train as tr
    from warploco.rl.init import apply_pretrained_actor

    cfg = presets.get_preset(a.preset)
    cfg.num_envs = 8  # the checkpoint holds networks and settings; the eval builds its own envs
    if a.init is not None:
        tr.check_init_file(a.init, cfg)
    env = tr.build_env(cfg, device=a.device, motion_lib=MotionLibrary.load(a.motions))
    runner = tr.build_runner(cfg, env, log_dir=None, motions=a.motions, init=a.init)
    if a.init is not None:
        apply_pretrained_actor(runner, a.init, init_std=cfg.init_std)
    a.out.mkdir(parents=True, exist_ok=True)
    runner.save(str(a.out / "model_0.pt"))
    print(f"wrote {a.out / 'model_0.pt'} (preset {a.preset}, init {a.init or 'none: random actor'})")


if __name__ == "__main__":
    main()
