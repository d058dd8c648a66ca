"""The sampling-MPC expert's own closed-loop row (issue 17): one expert, or the mean of K independent ones.

A student fitted by MSE learns the *mean* label of a state. When the expert is random (sampled plans, its own
warm start), that mean is a different controller from the expert. This script measures it: the row of
``mpc_dagger.mpc_rows`` (``closed_loop.measure``'s starts, start noise and held errors, C MuJoCo) for
``--experts 1`` (the expert) and ``--experts K`` (the mean target of K independent experts, ``MpcEnsemble``:
what an MSE fit converges to with unlimited labels of those states), with the parameter-free rows of the same
starts (zero action, replay, extrapolate) beside it.

    python experiments/mpc_expert_row.py --motions lib.npz --clips cmu_02_01_walk --experts 4 --out row.json
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--motions", type=Path, required=True)
    p.add_argument("--clips", nargs="+", required=True, help="clip names (e.g. the held-out clips)")
    p.add_argument("--out", type=Path, required=True, help="a .json file")
    p.add_argument("--experts", type=int, default=1)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--horizon", type=int, default=20)
    p.add_argument("--temperature", type=float, default=0.1)
    p.add_argument("--no-warm-start", action="store_true", help="plans around zero, not the previous best plan")
    p.add_argument("--frame-noise", action="store_true", help="plan noise seeded by the reference frame")
    p.add_argument("--iterations", type=int, default=1, help="planning rounds per step")
    p.add_argument("--w-v", type=float, default=0.0, help="root horizontal velocity weight")
    p.add_argument("--envs", type=int, default=8, help="envs per clip kind")
    p.add_argument(
        "--backend",
        choices=["mujoco", "warp"],
        default="mujoco",
        help="the expert's rollouts (the closed loop is C MuJoCo either way)",
    )
    p.add_argument("--device", default="cpu", help="Warp device of --backend warp (cuda:0 on a GPU)")
    p.add_argument("--horizon-s", type=float, default=4.0)
    p.add_argument("--blend-actor", type=Path, help="an actor file: its own row (actor) and rows mpc_blend_<α> that "
                   "execute (1-α)·expert + α·actor")  # fmt: skip
    p.add_argument("--blend", type=float, nargs="+", default=[], help="the α of those rows (0 < α <= 1)")
    p.add_argument("--seed", type=int, default=0, help="as mpc_dagger.py's --seed (experts seed + 99, starts + 1000)")
    args = p.parse_args(argv)
    if args.experts < 1 or args.out.suffix != ".json":
        raise SystemExit(f"--experts >= 1 and a .json --out expected, got {args.experts}, {args.out}")
    if bool(args.blend) != (args.blend_actor is not None) or not all(0 < a <= 1 for a in args.blend):
        raise SystemExit(
            f"--blend-actor and --blend (each in (0, 1]) go together, got {args.blend_actor}, {args.blend}"
        )

    from mpc_dagger import mpc_rows

    from warploco.atomic import write_text_atomic
    from warploco.config import EnvCfg
    from warploco.imitation import closed_loop as CL
    from warploco.imitation import pretrain as P

    t0 = time.perf_counter()
    lib = P.load_library(args.motions)
    unknown = sorted(set(args.clips) - set(lib.clip_names))
    if unknown:
        raise SystemExit(f"--clips: unknown clips {unknown}")
    ns = argparse.Namespace(samples=args.samples, horizon=args.horizon, temperature=args.temperature,
                            backend=args.backend, device=args.device, seed=args.seed, experts=args.experts,
                            no_warm_start=args.no_warm_start, frame_noise=args.frame_noise,
                            iterations=args.iterations, w_v=args.w_v)  # fmt: skip
    cfg = CL.ClosedLoopCfg(num_envs=args.envs, horizon_s=args.horizon_s, seed=args.seed + 1000)
    blend_actor = None
    if args.blend_actor is not None:
        from warploco.actor import load_actor

        blend_actor, _ = load_actor(args.blend_actor)
    rows = mpc_rows(lib, list(args.clips), cfg, EnvCfg(), ns, baselines=True, blend_actor=blend_actor,
                    blends=tuple(args.blend))  # + zero_action, replay, extrapolate  # fmt: skip
    report = {
        "rows": rows,
        "wall_s": time.perf_counter() - t0,
        "meta": {"script": "experiments/mpc_expert_row.py", "args": {k: str(v) for k, v in vars(args).items()}},
    }
    write_text_atomic(args.out, json.dumps(report, indent=1, default=float))
    print(f"{'kind':<10} {'policy':<16} {'survival mean / median [s]':>27} {'finished':>9} {'joint err':>10}")
    for r in rows:
        print(f"{r['kind']:<10} {r['policy']:<16} {r['survival_mean_s']:>15.2f} / {r['survival_median_s']:<9.2f} "
              f"{r['finished_frac']:>9.2f} {r['joint_err']:>10.3f}")  # fmt: skip


if __name__ == "__main__":
    main()
