"""One GPU job of PPO training (a link of a resumable chain), then the evaluation table.

    python experiments/gpu_train.py --out $OUT --run /tmp/run --preset paper --time-limit-s 400 \
        [--motions lib.npz] [--bench-collisions] [--resume-from ckpt.pt] [--set env.commands.pure_backward_prob=0.3]

1. (``--bench-collisions``) env steps/s of the preset's env with and without leg self-collisions.
2. Train (or resume the run in ``--run``; ``--resume-from`` seeds a fresh ``--run`` with a
   checkpoint carried in from an earlier machine) until the budget or the time limit.
3. Evaluate the newest checkpoint on the seeded goal schedule.
4. Copy train.csv, report.json, the eval table and a portable checkpoint (env state stripped) to
   ``--out``; print a short table last.
"""

from __future__ import annotations

import argparse
import logging
import shutil
import time
from pathlib import Path


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--run", type=Path, default=Path("/tmp/run"))
    p.add_argument("--motions", type=Path, default=None, help="motion library (default: build the repo's set)")
    p.add_argument("--init", type=Path, default=None)
    p.add_argument("--preset", default="paper")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--max-steps", type=int, default=None)
    p.add_argument("--time-limit-s", type=float, default=400.0)
    p.add_argument("--resume-from", type=Path, default=None)
    p.add_argument("--bench-collisions", action="store_true")
    p.add_argument("--stock-ppo", action="store_true", help="rsl-rl's stock PPO update (the preset's fast path off)")
    p.add_argument("--eval-envs", type=int, default=1152)
    p.add_argument("--eval-every", type=float, default=10e6, help="env steps between periodic evaluations (0: none)")
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--set", action="append", default=[], metavar="PATH=VALUE",
                   help="override a TrainCfg field, e.g. env.commands.pure_backward_prob=0.3 (repeatable)")  # fmt: skip
    a = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from warploco.envs.bench import bench_one, device_name
    from warploco.rl import checkpoint as ck
    from warploco.rl import evaluate as ev
    from warploco.rl import presets
    from warploco.rl import train as tr

    a.out.mkdir(parents=True, exist_ok=True)
    card = device_name(a.device)
    summary: dict = {"card": card, "preset": a.preset, "seed": a.seed}
    t0 = time.perf_counter()
    cfg = presets.get_preset(a.preset)
    if a.num_envs:
        cfg.num_envs = a.num_envs
    if a.max_steps:
        cfg.max_env_steps = a.max_steps
    if a.stock_ppo:
        cfg.runner.algorithm.fast = False
    from warploco.config import apply_override

    try:
        summary["overrides"] = dict(apply_override(cfg, x) for x in a.set)
        cfg.env.validate()
    except ValueError as e:
        p.error(str(e))
    summary["ppo_path"] = "fast" if cfg.runner.algorithm.fast else "stock"
    if a.bench_collisions:
        rows = {}
        for legs in (False, True):
            env_cfg = presets.env_preset(a.preset)
            env_cfg.prior.reference = "standing_pose"
            env_cfg.sim.leg_collisions = legs
            r = bench_one(cfg.num_envs, a.device, reps=20, blocks=3, cfg=env_cfg)
            rows[f"leg_collisions={legs}"] = r.env_steps_per_s
        summary["bench_env_steps_per_s"] = rows
        summary["leg_collision_cost_pct"] = 100 * (rows["leg_collisions=False"] / rows["leg_collisions=True"] - 1)
        logging.info("env bench: %s", rows)
    if a.motions is None and cfg.needs_motion_lib:  # the repo's motion set, built here (seconds)
        from warploco.imitation.default_set import build_default_library

        a.motions = build_default_library(a.out.parent / "default_motions.npz", device=a.device)
        summary["motions"] = str(a.motions)
    # a run folder with run.json but no checkpoint yet (killed early) resumes from the start
    resume = (a.run / "run.json").exists() or any(a.run.glob("model_*.pt"))
    if not resume and a.resume_from is not None:
        carried = ck.load_checkpoint(a.resume_from, device="cpu")
        if not carried.state:
            raise ValueError(f"--resume-from {a.resume_from}: the checkpoint holds no training state to resume")
        a.run.mkdir(parents=True, exist_ok=True)
        # named model_<updates>.pt, the name train.latest_checkpoint resumes from
        shutil.copy(a.resume_from, a.run / f"model_{int(carried.state['updates'])}.pt")
        cfg_json = a.resume_from.with_name("config.json")
        if cfg_json.exists():
            shutil.copy(cfg_json, a.run / "config.json")
        csv_src = a.resume_from.with_name("train.csv")
        if csv_src.exists():
            shutil.copy(csv_src, a.run / "train.csv")
        resume = True
    on_update = []
    periodic = None
    if a.eval_every > 0:
        from warploco.imitation.motion_lib import MotionLibrary
        from warploco.rl.periodic_eval import PeriodicEval

        periodic = PeriodicEval(
            every=int(a.eval_every),
            env_cfg=cfg.env,
            runner_cfg=cfg.runner,
            train_seed=a.seed,
            out_csv=a.run / "eval_periodic.csv",
            num_envs=a.eval_envs,
            horizon_s=cfg.env.terminations.episode_length_s,
            device=a.device,
            motion_lib=MotionLibrary.load(a.motions) if a.motions is not None else None,
        )
        on_update.append(periodic)
    remaining = a.time_limit_s - (time.perf_counter() - t0)
    res = tr.train(
        cfg,
        run_dir=a.run,
        motions=a.motions,
        init=None if resume else a.init,
        resume=resume,
        device=a.device,
        seed=a.seed,
        time_limit_s=max(remaining, 1.0),
        on_update=on_update,
    )
    summary["train"] = {
        "iterations": res.iterations,
        "env_steps": res.env_steps,
        "train_wall_s": res.wall_s,
        "steps_per_s_this_job": res.steps_per_s,
        "collect_s": res.collect_s,
        "learn_s": res.learn_s,
    }
    ck.strip_env_state(res.checkpoint, a.out / "checkpoint.pt")
    if periodic is not None:
        from warploco.rl.periodic_eval import steps_to_gate

        summary["periodic_eval"] = {
            "every_env_steps": int(a.eval_every),
            "eval_s_total": periodic.eval_s,
            "steps_to_gate": steps_to_gate(periodic.rows),
        }
    for name in ("train.csv", "config.json", "run.json", "eval_periodic.csv"):
        if (a.run / name).exists():
            shutil.copy(a.run / name, a.out / name)
    e = ev.evaluate(  # the held-out eval seed (derived from the training seed)
        res.checkpoint,
        num_envs=a.eval_envs,
        device=a.device,
        motions=a.motions,
        out_csv=a.out / "eval_warp.csv",
        out_json=a.out / "eval_warp.json",
    )
    summary["eval"] = {"strict_gate": e.gate.summary(), "walks_on_command_warp": e.walks_on_command, "seed": e.seed}
    summary["job_wall_s"] = time.perf_counter() - t0
    from warploco.export.policy import strict_json

    (a.out / "summary.json").write_text(strict_json(summary))
    print(f"\n=== {card}: {a.preset} seed {a.seed} ===")
    if "bench_env_steps_per_s" in summary:
        print(
            f"env steps/s {summary['bench_env_steps_per_s']}  "
            f"leg-collision cost {summary['leg_collision_cost_pct']:.1f} %"
        )
    t = summary["train"]
    print(
        f"updates {t['iterations']}  env steps {t['env_steps']:,}  train wall {t['train_wall_s']:.0f} s  "
        f"this job {t['steps_per_s_this_job']:,.0f} steps/s "
        f"(collect {t['collect_s']:.0f} s, update {t['learn_s']:.0f} s)"
    )
    print(ev.format_table(e.table))
    if periodic is not None:
        print(f"steps to gate: {summary['periodic_eval']['steps_to_gate']}")
    print(f"{e.gate.summary()} (warp engine, eval seed {e.seed})   job {summary['job_wall_s']:.0f} s")


if __name__ == "__main__":
    main()
