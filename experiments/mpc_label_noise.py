"""Why the distilled MPC actor does not balance (issue 17): how noisy are the sampling expert's labels, and
how well does the actor fit them on trajectories it has not seen?

1. **Label noise.** ``--envs`` C MuJoCo envs on training-clip frames are driven by one expert (seed s); a
   second, independent expert (seed s + 1, its own warm start) labels the same states. Half the mean squared
   difference of the two labels estimates the label noise per action element (what no actor can fit);
   beside it, the labels' variance across states (what a constant action leaves).
2. **Fit.** An ``mpc_dagger.py`` run's labels (``--run DIR``: ``labels.npz``) are split by env (the
   trajectories of ``--val-envs`` envs of every round held out); the initial actor (``--init``) is fitted by
   ``mpc_dagger.fit`` on the rest; train and validation MSE every ``--report-every`` epochs, with the rows that
   have no parameters: zero action, the labels' mean action, and the initial actor.

    python experiments/mpc_label_noise.py --motions lib.npz --init actor0.pt --run RUN --holdout NAME ... --out DIR
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import sys
import time
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger("mpc_label_noise")


def label_noise(lib, train_clips, env_cfg, args) -> dict:
    """Two independent experts on the states one of them visits: label noise and label spread."""
    from mpc_dagger import Collector, make_mpc

    from warploco import robot

    q0, scale = robot.H1.default_joint_pos, env_cfg.control.action_scale
    col = Collector(lib, train_clips, args.envs, env_cfg, seed=args.seed)
    drive = make_mpc(lib, args.envs, env_cfg, args, seed=args.seed)
    shadow = make_mpc(lib, args.envs, env_cfg, args, seed=args.seed + 1)
    r = col.roll
    col.start_all(min_remaining=50)
    drive.reset(np.arange(r.num_envs))
    shadow.reset(np.arange(r.num_envs))
    a_d, a_s = [], []
    for _ in range(args.steps):
        frames = r._frame.numpy().copy()
        a = (drive(frames, r.qpos, r.qvel) - q0) / scale
        b = (shadow(frames, r.qpos, r.qvel) - q0) / scale
        a_d.append(a)
        a_s.append(b)
        _, envs = col.step(frames, a, min_remaining=50)
        drive.reset(envs)
        shadow.reset(envs)
    a_d, a_s = np.concatenate(a_d), np.concatenate(a_s)
    d2 = float(np.mean((a_d - a_s) ** 2))
    return {"labels": len(a_d), "noise_mse": 0.5 * d2, "spread_mse": float(np.mean(a_d.var(axis=0))),
            "two_expert_mse": d2}  # fmt: skip


def fit_split(args, obs: np.ndarray, target: np.ndarray, env: np.ndarray, envs: int) -> dict:
    """Train / validation MSE of the actor fitted on the run's labels (``mpc_dagger.load_run``), split by env."""
    from mpc_dagger import fit

    from warploco.actor import act, load_actor

    val = env >= envs - args.val_envs
    actor0, _ = load_actor(args.init)
    o_val, o_tr = torch.as_tensor(obs[val]), torch.as_tensor(obs[~val])

    def mse(pred, t):
        return float(np.mean((np.asarray(pred) - t) ** 2))

    with torch.no_grad():
        init_val, init_tr = act(actor0, o_val).numpy(), act(actor0, o_tr).numpy()
    mean = target[~val].mean(axis=0)
    rows = {"zero_action": (mse(0.0, target[~val]), mse(0.0, target[val])),
            "mean_action": (mse(mean, target[~val]), mse(mean, target[val])),
            "init_actor": (mse(init_tr, target[~val]), mse(init_val, target[val]))}  # fmt: skip
    actor = copy.deepcopy(actor0)
    curve = []
    for k in range(0, args.epochs, args.report_every):
        hist = fit(actor, obs[~val], target[~val], epochs=args.report_every, lr=args.lr, batch=512,
                   seed=args.seed + k)["train"]  # fmt: skip
        with torch.no_grad():
            v = mse(act(actor, o_val).numpy(), target[val])
        curve.append({"epochs": k + args.report_every, "train_mse": hist[-1], "val_mse": v})
        log.info("fit %d epochs: train %.4f, val %.4f", k + args.report_every, hist[-1], v)
    rows["fitted_actor"] = (curve[-1]["train_mse"], curve[-1]["val_mse"])
    return {"train_labels": int((~val).sum()), "val_labels": int(val.sum()), "val_envs": args.val_envs,
            "rows": {k: {"train_mse": a, "val_mse": b} for k, (a, b) in rows.items()}, "curve": curve}  # fmt: skip


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--motions", type=Path, required=True)
    p.add_argument("--init", type=Path, required=True, help="the initial actor.pt of the run")
    p.add_argument("--run", type=Path, required=True, help="an mpc_dagger.py --out (labels.npz, rounds.json)")
    p.add_argument("--holdout", nargs="+", required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--envs", type=int, default=16)
    p.add_argument("--steps", type=int, default=40)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--horizon", type=int, default=20)
    p.add_argument("--temperature", type=float, default=0.1)
    p.add_argument("--backend", choices=["mujoco", "warp"], default="mujoco")
    p.add_argument("--device", default="cpu")
    p.add_argument("--epochs", type=int, default=120)
    p.add_argument("--report-every", type=int, default=20)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--val-envs", type=int, default=2)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    sys.path.insert(0, str(Path(__file__).resolve().parent))

    from mpc_dagger import load_run

    from warploco.atomic import write_text_atomic
    from warploco.config import EnvCfg
    from warploco.imitation import pretrain as P

    t0 = time.perf_counter()
    lib = P.load_library(args.motions)
    obs, target, env, _ = load_run(args.run, lib, args.holdout)  # this library and held-out set
    envs = int(env.max()) + 1  # the run's --envs
    train_clips = [c for c, n in enumerate(lib.clip_names) if n not in args.holdout]
    fit_res = fit_split(args, obs, target, env, envs)
    noise = label_noise(lib, train_clips, EnvCfg(), args)
    report = {"label_noise": noise, "fit": fit_res, "args": {k: str(v) for k, v in vars(args).items()},
              "wall_s": time.perf_counter() - t0}  # fmt: skip
    write_text_atomic(args.out / "label_noise.json", json.dumps(report, indent=1))
    print(f"label noise (two independent experts on {noise['labels']} states): {noise['noise_mse']:.4f} "
          f"per element; label spread across states {noise['spread_mse']:.4f}")  # fmt: skip
    n_tr, n_val = fit_res["train_labels"], fit_res["val_labels"]
    print(f"{'predictor':<14} {'train MSE':>10} {'val MSE':>9}   ({n_tr} / {n_val} labels)")
    for name, r in fit_res["rows"].items():
        print(f"{name:<14} {r['train_mse']:>10.4f} {r['val_mse']:>9.4f}")


if __name__ == "__main__":
    main()
