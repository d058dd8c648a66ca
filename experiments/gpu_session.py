"""Everything a GPU lease measures, in one run (issues 3 and 4), with the card's name.

    python experiments/gpu_session.py --out $OUT            # on the GPU machine
    python experiments/gpu_session.py --device cpu --quick  # same code path, small, on a CPU

1. Env benchmark: full env step vs raw ``mujoco_warp.step`` on the same worlds, 4096/8192/16384 envs.
2. Env sanity at 8192 envs: 200 steps of random actions; no NaN; resets happen.
3. Retargeting throughput: the synthetic clip set (several seeds) retargeted in one batch, frames/s.

Prints a short table last; writes ``gpu_session.json`` (and the logs) under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import logging
import tempfile
import time
import traceback
from dataclasses import asdict
from pathlib import Path

import torch

log = logging.getLogger("gpu_session")


def env_sanity(device: str, num_envs: int, steps: int) -> dict:
    from warploco.envs.h1_goal import H1GoalEnv

    env = H1GoalEnv({"prior": {"reference": "standing_pose"}}, num_envs=num_envs, device=device)  # no library
    g = torch.Generator(device="cpu").manual_seed(0)
    done = 0
    finite = True
    t0 = time.perf_counter()
    for _ in range(steps):
        a = torch.randn(num_envs, 19, generator=g).to(env.torch_device)
        obs, rew, term, tout = env.step(a)
        done += int((term | tout).sum())
        finite &= bool(torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all())
    torch.cuda.synchronize() if env.torch_device.type == "cuda" else None
    wall = time.perf_counter() - t0
    m = env.log_metrics()
    return {
        "num_envs": num_envs,
        "steps": steps,
        "finite": finite,
        "episodes_ended": done,
        "nonfinite_states": m["Env/nonfinite_states"],
        "solver_iterations_max": m["Sim/solver_iterations_max"],
        "wall_s_incl_host_rng": wall,
    }


def retarget_throughput(device: str, seeds: list[int]) -> list[dict]:
    from warploco.imitation import amass, retarget, smpl, synthetic

    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        motions = []
        for s in seeds:
            root = Path(tmp) / f"seed{s}"
            for p in synthetic.generate_clips(root, seed=s):
                motions.append(smpl.motion_from_clip(amass.load_clip(p, fps=50.0, root=root)))
        for reps in (1, len(seeds)):
            sub = motions[: 12 * reps]
            res = retarget.retarget_motions(sub, device=device)
            t = res.report["timing"]
            rows.append(
                {
                    "clips": len(sub),
                    "frames": t["frames"],
                    "frames_per_s": t["frames_per_s"],
                    "ik_s": t["ik_s"],
                    "total_s": t["total_s"],
                    "summary": res.report.get("summary", {}),
                }
            )
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None)
    p.add_argument("--out", type=Path, default=Path("runs/gpu_session"))
    p.add_argument("--quick", action="store_true", help="small sizes (a CPU check of the script)")
    a = p.parse_args()
    a.out.mkdir(parents=True, exist_ok=True)
    logging.basicConfig(
        level=logging.INFO,
        format="%(asctime)s %(name)s: %(message)s",
        handlers=[logging.StreamHandler(), logging.FileHandler(a.out / "gpu_session.log")],
    )
    from warploco.envs import bench
    from warploco.warp_setup import resolve_device

    device = resolve_device(a.device)
    name = bench.device_name(device)
    log.info("device %s: %s", device, name)
    result: dict = {"device": device, "device_name": name, "torch": torch.__version__}
    sizes = [16, 32] if a.quick else bench.DEFAULT_SIZES["cuda"]

    def stage(key, fn):
        t0 = time.perf_counter()
        try:
            result[key] = fn()
        except Exception as exc:  # keep the other measurements; the error goes in the results
            log.error("%s failed: %s", key, exc)
            result[key] = {"error": repr(exc), "traceback": traceback.format_exc()}
        log.info("%s took %.1f s", key, time.perf_counter() - t0)
        (a.out / "gpu_session.json").write_text(json.dumps(result, indent=2, default=float))

    stage("bench", lambda: [asdict(r) for r in bench.run(sizes, device, a.out / "bench_env.json", reps=20, blocks=5)])
    stage("sanity", lambda: env_sanity(device, 32 if a.quick else 8192, 20 if a.quick else 200))
    stage("retarget", lambda: retarget_throughput(device, [0, 1] if a.quick else [0, 1, 2, 3, 4, 5, 6, 7]))

    print(f"\n=== {name} ({device}) ===")
    if isinstance(result.get("bench"), list):
        print(f"{'num_envs':>9} {'env steps/s':>13} {'physics steps/s':>16} {'overhead %':>11}")
        for r in result["bench"]:
            print(
                f"{r['num_envs']:>9} {r['env_steps_per_s']:>13,.0f} {r['physics_steps_per_s']:>16,.0f} "
                f"{r['overhead_pct']:>11.1f}"
            )
    s = result.get("sanity", {})
    if "finite" in s:
        print(f"sanity {s['num_envs']} envs x {s['steps']} steps: finite={s['finite']} ended={s['episodes_ended']}")
    for r in result.get("retarget", []) if isinstance(result.get("retarget"), list) else []:
        sm = r["summary"]
        print(
            f"retarget {r['frames']:>7} frames: {r['frames_per_s']:>9,.0f} frames/s (IK {r['ik_s']:.2f} s); "
            f"kp err {sm.get('kp_err_mean', float('nan')):.4f} m, viol {sm.get('limit_violations')}"
        )
    for k in ("bench", "sanity", "retarget"):
        if isinstance(result.get(k), dict) and "error" in result[k]:
            print(f"{k}: ERROR {result[k]['error']}")


if __name__ == "__main__":
    main()
