"""`warploco demo`: the pipeline on an embedded default, as far as it exists.

1. check that the committed H1 assets match the parameter table;
2. write the synthetic AMASS-format clip set (SMPL-H, 120 Hz);
3. retarget it to the H1: motion library + per-clip quality table;
4. roll out the batched H1 goal environment (MuJoCo Warp) with reference-state starts from the
   library and the motion prior over its frames, holding the default pose (zero actions: no
   policy is trained yet), and print reward terms, goal errors and episode statistics.

Everything lands in ``out`` (``summary.json`` last, written atomically).
"""

from __future__ import annotations

import json
import logging
import time
from pathlib import Path

log = logging.getLogger(__name__)


def run(*, device: str | None, out: Path, num_envs: int = 16, steps: int = 100, seed: int = 0) -> dict:
    """Run the demo; returns the summary that is also written to ``out/summary.json``."""
    from warploco import assets
    from warploco.imitation import amass, quality, retarget, synthetic
    from warploco.robot import write_text_atomic
    from warploco.warp_setup import resolve_device

    if num_envs <= 0 or steps <= 0:
        raise ValueError(f"num_envs and steps must be > 0, got {num_envs}, {steps}")
    device = resolve_device(device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"device": device}
    t0 = time.perf_counter()

    stale = assets.stale_assets()
    summary["assets_up_to_date"] = not stale
    if stale:
        log.warning("assets out of date (run `warploco assets`): %s", ", ".join(map(str, stale)))
    else:
        log.info("[1/4] H1 assets in %s match robot.py", assets.ASSET_DIR)

    root = out / "amass"
    clips = synthetic.generate_clips(root, seed=seed)
    log.info("[2/4] wrote %d synthetic AMASS clips to %s", len(clips), root / "Synthetic")

    paths = amass.select_clips(root, ["Synthetic/*_poses.npz"])
    result = retarget.retarget_files(paths, amass_root=root, device=device)
    lib_path = out / "motion_lib.npz"
    result.save(lib_path)
    print(quality.format_table(result.report))
    log.info(
        "[3/4] motion library %s: %d clips, %d frames", lib_path, result.library.num_clips, result.library.num_frames
    )
    summary["retarget"] = result.report.get("summary", {})

    summary["rollout"] = _rollout(result.library, device=device, num_envs=num_envs, steps=steps, seed=seed)
    summary["wall_s"] = time.perf_counter() - t0
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, default=float) + "\n")
    log.info("[4/4] done in %.1f s; summary in %s", summary["wall_s"], out / "summary.json")
    return summary


def _rollout(library, *, device: str, num_envs: int, steps: int, seed: int) -> dict:
    import torch

    from warploco.envs.config import EnvCfg
    from warploco.envs.h1_goal import H1GoalEnv

    cfg = EnvCfg(seed=seed)
    cfg.resets.reference_prob = 0.5
    env = H1GoalEnv(cfg, num_envs=num_envs, device=device, motion_lib=library)
    action = torch.zeros(num_envs, env.layout.num_actions, device=env.torch_device)
    sums: dict[str, float] = {}
    episodes, falls, ep_len = 0, 0, 0.0
    t0 = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, time_out = env.step(action)
        m = env.log_metrics()
        done = int((terminated | time_out).sum())
        if done:
            episodes += done
            falls += int(terminated.sum())
            ep_len += m["Episode/length_s"] * done
        for k, v in m.items():
            if k.startswith(("Reward/", "Metrics/")):
                sums[k] = sums.get(k, 0.0) + v
    wall = time.perf_counter() - t0
    means = {k: v / steps for k, v in sums.items()}
    stats = {
        "num_envs": num_envs,
        "steps": steps,
        "env_steps_per_s": num_envs * steps / wall,
        "episodes_ended": episodes,
        "falls": falls,
        "mean_episode_length_s": ep_len / episodes if episodes else None,
        **means,
    }
    print(f"\nrollout: {num_envs} envs x {steps} steps ({steps * env.cfg.policy_dt:.1f} s simulated), zero actions")
    for k, v in stats.items():
        print(f"  {k:<32} {v if isinstance(v, int) or v is None else f'{v:.4f}'}")
    return stats
