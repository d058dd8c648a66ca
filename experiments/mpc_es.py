"""Does learning from the student's own closed-loop outcome lift the MPC students' plateau? (issue 17, CPU probe)

Every MSE distillation of the sampling-MPC expert tried so far (``mpc_dagger.py``, ``mpc_privileged.py``,
``mpc_recurrent.py``) gives students that fall at 0.7-1.5 s, although the expert keeps the same clips up. The
untried route is to optimise what the gate measures, closed-loop survival and tracking, on the student's own
rollouts. This probe does that with the cheapest outcome-based optimiser that needs no value function:
antithetic evolution strategies (Salimans et al. 2017) on the last layer of the reference-observing student.

1. fit ``student_reference`` of ``mpc_privileged.py`` to a run's labels (the same fit, the same early stopping);
2. ``--iterations`` ES steps: ``--pairs`` antithetic perturbations ``+-sigma * eps`` of the last linear layer,
   each rolled out in C MuJoCo from the same ``--envs`` starts on the **training** clips (common random numbers;
   new starts every iteration), fitness = mean survival [s] - ``--joint-weight`` x joint error [rad] over the
   clip kinds (errors with the state at a fall held, as ``warploco track``); centred-rank weights, a
   ``torch.optim.Adam`` step;
3. the closed-loop table on the held-out clips (64 envs, the same starts as ``mpc_privileged.py``'s table): the
   parameter-free rows, the student before and after ES.

    python experiments/mpc_es.py --motions lib.npz --run RUN --holdout NAME ... --out DIR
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

sys.path.insert(0, str(Path(__file__).resolve().parent))

log = logging.getLogger("mpc_es")


def centred_ranks(f: np.ndarray) -> np.ndarray:
    """Fitness shaping of Salimans et al.: ranks mapped to [-0.5, 0.5] (ties keep their order)."""
    r = np.empty(len(f))
    r[np.argsort(f, kind="stable")] = np.arange(len(f))
    return r / max(len(f) - 1, 1) - 0.5


def es_gradient(eps: np.ndarray, f_plus: np.ndarray, f_minus: np.ndarray, sigma: float) -> np.ndarray:
    """The antithetic ES estimate of the fitness gradient, ``(pairs, dim)`` noise, centred-rank weights."""
    w = centred_ranks(np.concatenate([f_plus, f_minus]))
    n = len(f_plus)
    return (w[:n] - w[n:]) @ eps / (2 * n * sigma)


def fitness(rows: list[dict], joint_weight: float) -> float:
    """Mean over the clip kinds' rows of survival [s] - ``joint_weight`` x joint error [rad]."""
    return float(np.mean([r["survival_mean_s"] - joint_weight * r["joint_err"] for r in rows]))


class Evaluator:
    """Closed-loop rollouts of one policy from fixed starts per clip kind (C MuJoCo)."""

    def __init__(self, lib, clips: list[str], envs: int, horizon_s: float, env_cfg, start_noise: float = 0.02):
        from warploco import robot
        from warploco.imitation import closed_loop as CL

        self.CL, self.lib, self.env_cfg, self.num_joints = CL, lib, env_cfg, robot.NUM_JOINTS
        self.roll = CL.MjReferenceRollout(lib, envs, env_cfg=env_cfg, goal_lookahead=5)
        self.steps = max(1, int(round(horizon_s / env_cfg.policy_dt)))
        self.by_kind = CL.clips_by_kind(lib, clips)
        self.envs, self.start_noise = envs, start_noise

    def draw(self, seed: int) -> dict:
        rng = np.random.default_rng(seed)
        out = {}
        for kind, cl in self.by_kind.items():
            starts = self.roll.sample_starts(cl, rng, min_remaining=self.steps)
            out[kind] = (starts, self.start_noise * rng.standard_normal((self.envs, self.num_joints)))
        return out

    def rows(self, make_policy, starts: dict) -> list[dict]:
        return [self.CL.policy_row(self.roll, "es", kind, make_policy(self.roll), s, offset, self.steps,
                                   self.env_cfg.policy_dt, [self.lib.clip_names[c] for c in self.by_kind[kind]])
                for kind, (s, offset) in starts.items()]  # fmt: skip


def add_table_arguments(p: argparse.ArgumentParser) -> None:
    """The closed-loop table's arguments of the student-tuning probes (this script's and ``mpc_ppo.py``'s)."""
    p.add_argument("--eval-envs", type=int, default=64)
    p.add_argument("--eval-horizon-s", type=float, default=4.0)
    p.add_argument("--eval-engine", choices=("mujoco", "warp"), default="mujoco", help="the closed-loop table's engine")
    p.add_argument("--eval-device", default="cpu", help="the warp engine's device for the table (cuda:0)")
    p.add_argument("--seed", type=int, default=0)


def start_logging() -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")
    logging.getLogger("warploco.imitation.closed_loop").setLevel(logging.WARNING)


def split_tables(lib, args, train_clips: list[str], env_cfg, experts: dict) -> dict:
    """``closed_loop.measure`` tables (``add_table_arguments``' engine, envs, horizon and seed + 1000, the starts
    of ``mpc_privileged.py``'s table) of ``experts`` on ``args.holdout`` (``heldout``) and ``train_clips``
    (``train``), each printed."""
    from warploco.imitation import closed_loop as CL

    cfg = CL.ClosedLoopCfg(num_envs=args.eval_envs, horizon_s=args.eval_horizon_s, seed=args.seed + 1000)
    engine = args.eval_engine
    device = args.eval_device if engine == "warp" else "cpu"
    title = "C MuJoCo" if engine == "mujoco" else f"MuJoCo Warp ({device})"
    tables = {}
    for split, clips in (("heldout", list(args.holdout)), ("train", train_clips)):
        tables[split] = CL.measure(lib, {}, cfg, clips=clips, engine=engine, env_cfg=env_cfg, device=device,
                                   experts=experts)  # fmt: skip
        print(CL.format_table(tables[split], title=f"{title}, {split} clips"))
    return tables


def main(argv=None) -> None:
    from mpc_dagger import print_short_tables
    from mpc_privileged import add_run_arguments, fit_student, load_split, reference_features, student_policy

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_run_arguments(p)
    p.add_argument("--iterations", type=int, default=40)
    p.add_argument("--pairs", type=int, default=8, help="antithetic perturbation pairs per iteration")
    p.add_argument("--sigma", type=float, default=0.02, help="perturbation scale of the last layer's parameters")
    p.add_argument("--es-lr", type=float, default=0.01, help="Adam step of the ES update")
    p.add_argument("--envs", type=int, default=16, help="envs per clip kind of one fitness rollout")
    p.add_argument("--horizon-s", type=float, default=3.0, help="horizon of one fitness rollout")
    p.add_argument("--joint-weight", type=float, default=1.0, help="fitness: survival [s] - this x joint err")
    add_table_arguments(p)
    args = p.parse_args(argv)
    if args.iterations < 0 or args.pairs < 1 or args.sigma <= 0:
        raise SystemExit(f"--iterations >= 0, --pairs >= 1, --sigma > 0 expected, got {args.iterations}, "
                         f"{args.pairs}, {args.sigma}")  # fmt: skip
    start_logging()

    from warploco.atomic import write_text_atomic
    from warploco.config import EnvCfg

    t0 = time.perf_counter()
    env_cfg = EnvCfg()
    lib, obs, act, env, frames, rounds, val = load_split(args)
    x = np.concatenate([obs, reference_features(lib, frames)], 1).astype(np.float32)
    student, fit = fit_student(x, act.astype(np.float32), val, epochs=args.epochs, lr=args.lr, batch=512,
                               seed=args.seed)  # fmt: skip
    log.info("student_reference: train MSE %.4f, val MSE %.4f (epoch %d)", fit["train_mse"], fit["val_mse"],
             fit["best_epoch"])  # fmt: skip
    before = copy.deepcopy(student)
    last = student.net[-1]
    theta0 = torch.cat([last.weight.detach().flatten(), last.bias.detach()]).double().numpy()

    def set_theta(model, theta):
        lw = model.net[-1]
        n = lw.weight.numel()
        with torch.no_grad():
            lw.weight.copy_(torch.as_tensor(theta[:n]).view_as(lw.weight))
            lw.bias.copy_(torch.as_tensor(theta[n:]))

    train_clips = [n for n in lib.clip_names if n not in args.holdout]
    ev = Evaluator(lib, train_clips, args.envs, args.horizon_s, env_cfg)
    rng = np.random.default_rng(args.seed + 31)
    theta_t = torch.tensor(theta0, requires_grad=True)  # float64; Adam ascends the ES estimate
    opt = torch.optim.Adam([theta_t], lr=args.es_lr, maximize=True)
    theta = theta0.copy()
    probe = copy.deepcopy(student)
    history = []
    for it in range(args.iterations):
        ti = time.perf_counter()
        starts = ev.draw(args.seed + 5000 + it)
        eps = rng.standard_normal((args.pairs, len(theta)))
        f = np.zeros((2, args.pairs))
        for i in range(args.pairs):
            for s, sign in enumerate((1.0, -1.0)):
                set_theta(probe, theta + sign * args.sigma * eps[i])
                f[s, i] = fitness(ev.rows(student_policy(probe, lib, reference=True), starts), args.joint_weight)
        set_theta(probe, theta)
        centre = ev.rows(student_policy(probe, lib, reference=True), starts)
        theta_t.grad = torch.as_tensor(es_gradient(eps, f[0], f[1], args.sigma))
        opt.step()
        step = theta_t.detach().numpy() - theta
        theta = theta_t.detach().numpy().copy()
        h = {"iteration": it, "fitness_centre": fitness(centre, args.joint_weight),
             "survival_centre": float(np.mean([r["survival_mean_s"] for r in centre])),
             "joint_err_centre": float(np.mean([r["joint_err"] for r in centre])),
             "fitness_mean": float(f.mean()), "fitness_max": float(f.max()),
             "step_norm": float(np.linalg.norm(step)), "drift": float(np.linalg.norm(theta - theta0)),
             "wall_s": time.perf_counter() - ti}  # fmt: skip
        history.append(h)
        log.info("it %2d: centre fitness %.3f (survival %.2f s, joint %.3f), perturbed mean %.3f max %.3f, "
                 "|step| %.3f, drift %.3f, %.0f s", it, h["fitness_centre"], h["survival_centre"],
                 h["joint_err_centre"], h["fitness_mean"], h["fitness_max"], h["step_norm"], h["drift"],
                 h["wall_s"])  # fmt: skip
    set_theta(student, theta)

    experts = {"student_reference": student_policy(before, lib, reference=True),
               "student_reference_es": student_policy(student, lib, reference=True)}  # fmt: skip
    tables = split_tables(lib, args, train_clips, env_cfg, experts)
    report = {
        "fit": fit,
        "history": history,
        "tables": tables,
        "labels": len(obs),
        "wall_s": time.perf_counter() - t0,
        "meta": {"script": "experiments/mpc_es.py", "args": {k: str(v) for k, v in vars(args).items()}},
    }
    args.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(args.out / "mpc_es.json", json.dumps(report, indent=1, default=float))
    print_short_tables(tables, policy_width=22)


if __name__ == "__main__":
    main()
