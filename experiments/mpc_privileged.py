"""Is the actor's observation what keeps the distilled MPC from balancing? (issue 17, a diagnostic)

``mpc_dagger.py``'s distilled actor plateaus at 1–1.5 s of survival whatever the label count, and the fit's
validation MSE (whole trajectories held out) stays 3× its training MSE. The MPC's label is a function of the
robot's state *and the reference clip* (its inverse-dynamics targets and the error it corrects); the policy's
observation (72 entries: IMU, goal ``g``, joints, last action) holds no reference pose, only the goal derived
from it. This script fits two students of the same size (the ``paper`` preset's MLP, 512-256-128 ELU, inputs
normalised by the training labels' mean / std) to **the same labels** (a ``mpc_dagger.py --out`` run that saved
each label's reference frame) with the same split (the ``--val-envs`` trajectories held out, early stopping):

* ``student_goal``: the policy observation only (what ``warploco train --init`` can use);
* ``student_reference``: the observation plus the reference's joint angles 1 and 5 frames ahead and its joint
  velocities 1 frame ahead (57 entries; a tracking policy's observation, as in DeepMimic-style trackers),

and measures both in closed loop (``closed_loop.measure``'s starts, start noise and held errors, C MuJoCo,
held-out clips) beside the parameter-free rows and the run's own distilled actor. If ``student_reference``
tracks where ``student_goal`` falls, the observation is the limit, not the label count or the expert.

    python experiments/mpc_privileged.py --motions lib.npz --run RUN --holdout NAME ... --out DIR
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
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))

log = logging.getLogger("mpc_privileged")

LOOKAHEAD = (1, 5)
"""Reference frames ahead whose joint angles ``student_reference`` observes."""


def reference_features(lib, frames: np.ndarray) -> np.ndarray:
    """(N, 57) float32: ``q_ref`` at ``frames + 1`` and ``+ 5`` and ``qd_ref`` at ``+ 1`` (clamped to each clip's
    last frame) for global library ``frames`` (N,)."""
    from warploco.imitation import pretrain as P

    f = np.asarray(frames, dtype=np.int64)
    if f.size and (f.min() < 0 or f.max() >= lib.num_frames):
        raise ValueError(f"reference_features: frames outside 0..{lib.num_frames - 1}")
    last = (lib.clip_start + lib.clip_length - 1)[P.clip_of(lib, f)]
    ahead = [np.minimum(f + k, last) for k in LOOKAHEAD]
    _, qvel = lib.qpos_qvel(ahead[0])
    return np.concatenate([lib.q[a] for a in ahead] + [qvel[:, 6:]], axis=1).astype(np.float32)


class Student(nn.Module):
    """MLP on normalised inputs (mean / std of the training inputs, std floored at ``min_std``)."""

    def __init__(self, x: torch.Tensor, hidden=(512, 256, 128), out: int = 19, min_std: float = 1e-2):
        super().__init__()
        self.register_buffer("mean", x.mean(0))
        self.register_buffer("std", x.std(0, unbiased=False).clamp_min(min_std))
        layers, d = [], x.shape[1]
        for h in hidden:
            layers += [nn.Linear(d, h), nn.ELU()]
            d = h
        self.net = nn.Sequential(*layers, nn.Linear(d, out))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.net((x - self.mean) / self.std)


def fit_student(x: np.ndarray, y: np.ndarray, val: np.ndarray, *, epochs: int, lr: float, batch: int,
                seed: int, device: str = "cpu", hidden=(512, 256, 128), weight_decay: float = 0.0,
                ) -> tuple[Student, dict]:  # fmt: skip
    """A :class:`Student` fitted on the rows ``~val`` by ``mpc_dagger.fit`` (MSE, early stopping on the ``val``
    rows, on ``device``); returned on the CPU with its train / validation MSE at the best epoch."""
    from mpc_dagger import fit

    torch.manual_seed(seed)
    model = Student(torch.as_tensor(x[~val], device=torch.device(device)), hidden=tuple(hidden))
    res = fit(model, x[~val], y[~val], epochs=epochs, lr=lr, batch=batch, seed=seed, device=device,
              val=(x[val], y[val]), predict=lambda m, o: m(o), weight_decay=weight_decay)  # fmt: skip
    k = res["best_epoch"] - 1
    return model.eval(), {"train_mse": res["train"][k], "val_mse": res["val"][k], "best_epoch": k + 1,
                          "epochs": epochs}  # fmt: skip


def student_policy(model: Student, lib, *, reference: bool):
    """An expert factory for ``closed_loop.measure``: the student on the rollout's observation (and, with
    ``reference``, the reference features of the rollout's current frame)."""

    copies = {}  # the model on each device it is asked to act on (the warp engine's tensors may be on CUDA)

    def make(roll):
        def policy(obs: torch.Tensor) -> torch.Tensor:
            x = obs.float()
            if reference:
                feats = reference_features(lib, roll._frame.cpu().numpy())
                x = torch.cat([x, torch.as_tensor(feats, device=x.device).float()], 1)
            if x.device not in copies:  # once per device, not per step
                copies[x.device] = copy.deepcopy(model).to(x.device).eval()
            with torch.no_grad():
                return copies[x.device](x)

        return policy

    return make


def load_split(args):
    """``(lib, obs, act, env, frames, rounds, val)`` of ``add_run_arguments``' run: its library, labels (with
    their frames) and the rows of its last ``--val-envs`` envs (``val``, the trajectories held out of a fit);
    ``SystemExit`` when that leaves no train or no validation rows."""
    from mpc_dagger import load_run_with_frames

    from warploco.imitation import pretrain as P

    lib = P.load_library(args.motions)
    obs, act, env, frames, rounds = load_run_with_frames(args.run, lib, args.holdout)
    n = args.labels
    if n is not None:  # the labels of the run's first rounds (a learning curve over DAgger's own order)
        counts = [int(r["labels"]) for r in rounds]
        if n not in counts:
            raise SystemExit(f"--labels {n}: expected the label count at the end of one of the run's rounds "
                             f"({args.run / 'rounds.json'}: {counts})")  # fmt: skip
        rounds = rounds[: counts.index(n) + 1]
        obs, act, env, frames = obs[:n], act[:n], env[:n], frames[:n]
    envs = int(env.max()) + 1  # the run's --envs
    val = env >= envs - args.val_envs
    if not val.any() or val.all():
        raise SystemExit(f"--val-envs {args.val_envs} of the run's {envs} envs: no train or no validation labels")
    return lib, obs, act, env, frames, rounds, val


def add_run_arguments(p: argparse.ArgumentParser, *, run_required: bool = True) -> None:
    """The arguments of a student fit on an ``mpc_dagger.py`` run (this script's and ``mpc_recurrent.py``'s)."""
    p.add_argument("--motions", type=Path, required=True)
    p.add_argument("--run", type=Path, required=run_required, help="an mpc_dagger.py --out that saved label frames")
    p.add_argument("--holdout", nargs="+", required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--val-envs", type=int, default=2, help="the run's --val-envs (the same trajectories held out)")
    p.add_argument(
        "--labels",
        type=int,
        default=None,
        help="fit only the labels of the run's first rounds (the count at the end of a round; default: all)",
    )
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--lr", type=float, default=1e-3)


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_run_arguments(p)
    p.add_argument("--batch", type=int, default=512)
    p.add_argument("--hidden", type=int, nargs="+", default=[512, 256, 128], help="the students' hidden layers")
    p.add_argument("--weight-decay", type=float, default=0.0, help="AdamW weight decay (0: Adam)")
    p.add_argument("--eval-envs", type=int, default=64, help="envs per clip kind of the table; 0: fits only")
    p.add_argument("--eval-horizon-s", type=float, default=4.0)
    p.add_argument(
        "--eval-clips",
        nargs="+",
        default=None,
        help="clips of the closed-loop table (default: --holdout; training clips test the fit itself)",
    )
    p.add_argument("--device", default="cpu", help="torch device of the fits (cuda:0 on a GPU)")
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")

    from warploco.actor import load_actor
    from warploco.atomic import write_text_atomic
    from warploco.config import EnvCfg
    from warploco.imitation import closed_loop as CL

    t0 = time.perf_counter()
    lib, obs, act, env, frames, rounds, val = load_split(args)
    ref = reference_features(lib, frames)
    fits, students = {}, {}
    for name, x in (("student_goal", obs), ("student_reference", np.concatenate([obs, ref], 1))):
        x, y = x.astype(np.float32), act.astype(np.float32)
        students[name], fits[name] = fit_student(x, y, val, epochs=args.epochs, lr=args.lr, batch=args.batch,
                                                 seed=args.seed, device=args.device, hidden=args.hidden,
                                                 weight_decay=args.weight_decay)  # fmt: skip
        log.info("%s: train MSE %.4f, val MSE %.4f (epoch %d)", name, fits[name]["train_mse"], fits[name]["val_mse"],
                 fits[name]["best_epoch"])  # fmt: skip
    run_actor, _ = load_actor(args.run / "actor_mpc_dagger.pt")
    cfg = CL.ClosedLoopCfg(num_envs=args.eval_envs, horizon_s=args.eval_horizon_s, seed=args.seed + 1000)
    experts = {n: student_policy(m, lib, reference=n == "student_reference") for n, m in students.items()}
    rows = []
    clips = list(args.eval_clips or args.holdout)
    held_out = set(clips) <= set(args.holdout)
    if args.eval_envs > 0:
        rows = CL.measure(lib, {"run_actor": run_actor}, cfg, clips=clips, engine="mujoco", env_cfg=EnvCfg(),
                          experts=experts)  # fmt: skip
        print(CL.format_table(rows, title=f"C MuJoCo, {'held-out' if held_out else 'not held-out'} clips {clips}"))
    report = {"labels": len(obs), "val_labels": int(val.sum()), "rounds": len(rounds), "fits": fits, "rows": rows,
              "eval_clips": clips, "eval_clips_held_out": held_out,
              "wall_s": time.perf_counter() - t0,
              "meta": {"script": "experiments/mpc_privileged.py", "args": {k: str(v) for k, v in vars(args).items()},
                       "lookahead": list(LOOKAHEAD)}}  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "mpc_privileged.json", json.dumps(report, indent=1, default=float))
    print(f"{'fit':<18} {'train MSE':>10} {'val MSE':>9}")
    for n, f in fits.items():
        print(f"{n:<18} {f['train_mse']:>10.4f} {f['val_mse']:>9.4f}")
    print(f"{'kind':<10} {'policy':<18} {'survival [s]':>12} {'finished':>9} {'joint err':>10}")
    for r in rows:
        print(f"{r['kind']:<10} {r['policy']:<18} {r['survival_mean_s']:>12.2f} {r['finished_frac']:>9.2f} "
              f"{r['joint_err']:>10.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
