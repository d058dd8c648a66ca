"""Issue 18 in one job: PPO env steps/s, rsl-rl's stock update vs FastPPO, the env alone, a profile.

    python experiments/ppo_fast.py --device cuda:0 --num-envs 4096 8192 16384 --iters 5 --out $OUT/ppo_fast
    python experiments/ppo_fast.py --device cpu --smoke --out /tmp/ppo_fast_smoke      # CPU check, < 2 min

The ``paper`` preset (its env, PPO and network settings; the repo's motion library, built here unless
``--motions`` or ``--no-library``). For each ``--num-envs``, on one env:

1. the env alone vs raw ``mujoco_warp.step`` on the same worlds (``warploco.envs.bench.bench_one``);
2. PPO iterations of the training runner (``warploco.rl.train.WarplocoRunner``) for each path:
   ``stock`` (rsl-rl's PPO), ``fast_eager`` (FastPPO, no CUDA graphs), ``fast`` (FastPPO with CUDA
   graphs), ``fast_tf32`` (the same with TF32 matmuls), ``fast_bf16`` (with rsl-rl's bf16 autocast,
   ``use_mixed_precision``): ``--warmup`` iterations (graph capture,
   cuBLAS set-up), then ``--iters`` timed ones. Reported: env steps/s over collection + update
   (train.py's training wall time), collection and update seconds per iteration (rsl-rl's own
   timers; collection ends with the env's log sync, so its GPU work is inside), the update's share,
   and env steps/s over the outer wall clock (logging and the end-of-call checkpoint included);
3. at ``--profile-envs`` (default 8192 if listed, else the largest): two more PPO iterations per
   path under ``torch.profiler``: the whole iteration (ranges ``ppo_act`` / ``env_step`` /
   ``ppo_update``, top ops by CUDA time, the env's kernels included; torch's host syncs counted per
   phase with ``torch.cuda.set_sync_debug_mode("warn")``, Warp's own syncs not counted) in
   ``profile_<path>_<n>_iteration.txt``, and the update alone (top ops of one PPO update by CUDA
   time) in ``profile_<path>_<n>_update.txt``.

``ppo_fast.json`` under ``--out`` is rewritten after every measurement (a job cut short keeps what it
measured); the table is printed last.
"""

from __future__ import annotations

import argparse
import collections
import copy
import gc
import json
import logging
import shutil
import tempfile
import time
import warnings
from dataclasses import asdict
from pathlib import Path

import torch

from warploco.rl.fast_ppo import CAPTURE_MODES

PATHS = {
    "stock": {"fast": False},
    "fast_eager": {"fast": True, "cuda_graph": False},
    "fast": {"fast": True, "cuda_graph": True},
    "fast_tf32": {"fast": True, "cuda_graph": True, "tf32_matmul": True},
    "fast_bf16": {"fast": True, "cuda_graph": True, "use_mixed_precision": True},
}
"""The update paths compared (``PPOCfg`` fields set on the paper preset)."""

log = logging.getLogger("ppo_fast")


def _sync(device: str) -> None:
    if device.startswith("cuda"):
        torch.cuda.synchronize(torch.device(device))


def _runner(cfg, vec_env, path: str, log_dir: Path):
    from warploco.rl import train as tr

    c = copy.deepcopy(cfg)
    for k, v in PATHS[path].items():
        setattr(c.runner.algorithm, k, v)
    torch.manual_seed(0)
    runner = tr.build_runner(c, vec_env, log_dir=log_dir)
    if hasattr(runner, "save_every"):
        runner.save_every = 10**9  # no periodic checkpoints (one at the end of each learn call)
    return runner


def _release(runner) -> None:
    if runner.logger.writer is not None:
        runner.logger.writer.close()
        runner.logger.writer = None
    torch.set_float32_matmul_precision("highest")  # fast_tf32 sets it process-wide
    del runner
    gc.collect()
    if torch.cuda.is_available():
        torch.cuda.empty_cache()


def measure(runner, *, warmup: int, iters: int, device: str) -> dict:
    """Warm-up iterations, then ``iters`` timed PPO iterations of ``runner``."""
    runner.learn(warmup, init_at_random_ep_len=True)
    _sync(device)
    c0, l0 = runner.collect_s, runner.learn_s
    t0 = time.perf_counter()
    runner.learn(iters)
    _sync(device)
    wall = time.perf_counter() - t0
    collect, learn = runner.collect_s - c0, runner.learn_s - l0
    steps = iters * runner.env.num_envs * runner.cfg["num_steps_per_env"]
    return {
        "iterations": iters,
        "env_steps": steps,
        "env_steps_per_s": steps / (collect + learn),
        "collect_s_per_it": collect / iters,
        "update_s_per_it": learn / iters,
        "update_share": learn / (collect + learn),
        "outer_wall_s": wall,
        "outer_env_steps_per_s": steps / wall,
        "learning_rate": float(runner.alg.learning_rate),
    }


def _table(prof, cuda: bool, rows: int) -> str:
    ka = prof.key_averages()
    sort = "cpu_time_total"
    if cuda:
        sort = "device_time_total" if hasattr(ka[0], "device_time_total") else "cuda_time_total"
    return ka.table(sort_by=sort, row_limit=rows)


def _ranges(prof, cuda: bool, names: tuple[str, ...]) -> dict:
    out = {}
    for e in prof.key_averages():
        if e.key in names:
            dev_us = getattr(e, "device_time_total", getattr(e, "cuda_time_total", 0.0)) if cuda else 0.0
            out[e.key] = {"calls": e.count, "cpu_ms": e.cpu_time_total / 1e3, "device_ms": dev_us / 1e3}
    return out


def profile(runner, *, device: str, out_dir: Path, stem: str) -> dict:
    """Two PPO iterations under torch.profiler: the whole iteration (torch host syncs counted per
    phase, ranges ``ppo_act`` / ``env_step`` / ``ppo_update``, top ops: env kernels included), then
    the update alone (top ops of one PPO update by CUDA time)."""
    from torch.profiler import ProfilerActivity, record_function

    from warploco.atomic import write_text_atomic

    cuda = device.startswith("cuda")
    alg, env = runner.alg, runner.env
    acts = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if cuda else [])
    marks: dict[str, int] = collections.Counter()
    caught: list = []
    update_prof: list = []
    orig_update, orig_act, orig_step = alg.update, alg.act, env.step

    def counted(name, fn):
        def wrapper(*a, **kw):
            n0 = len(caught)
            with record_function(name):
                r = fn(*a, **kw)
            marks[name] += len(caught) - n0
            return r

        return wrapper

    def update_alone():
        with torch.profiler.profile(activities=acts) as prof_u:
            with record_function("ppo_update"):
                r = orig_update()
            _sync(device)
        update_prof.append(prof_u)
        return r

    alg.act, env.step = counted("ppo_act", orig_act), counted("env_step", orig_step)
    alg.update = counted("ppo_update", orig_update)
    try:
        with warnings.catch_warnings(record=True) as caught_w:
            warnings.simplefilter("always")
            caught = caught_w
            if cuda:
                torch.cuda.set_sync_debug_mode("warn")
            try:
                with torch.profiler.profile(activities=acts) as prof:
                    t0 = time.perf_counter()
                    runner.learn(1)
                    _sync(device)
                    wall = time.perf_counter() - t0
            finally:
                if cuda:
                    torch.cuda.set_sync_debug_mode(0)
        alg.act, env.step = orig_act, orig_step
        alg.update = update_alone
        runner.learn(1)
    finally:
        del alg.update, alg.act, env.step  # the instance wrappers; the class methods again
    syncs = [w for w in caught if "synchroniz" in str(w.message)]
    sites = collections.Counter(f"{Path(w.filename).name}:{w.lineno}" for w in syncs)
    result = {
        "iteration_wall_s": wall,
        "host_syncs_total": len(syncs) if cuda else None,
        "host_syncs_in_update": marks["ppo_update"] if cuda else None,
        "host_syncs_in_act": marks["ppo_act"] if cuda else None,
        "host_syncs_in_env_step": marks["env_step"] if cuda else None,
        "host_sync_sites": dict(sites.most_common(12)) if cuda else None,
        "ranges": _ranges(prof, cuda, ("ppo_update", "ppo_act", "env_step")),
        "update_alone": _ranges(update_prof[0], cuda, ("ppo_update",)).get("ppo_update", {}),
        "tables": [f"{stem}_iteration.txt", f"{stem}_update.txt"],
    }
    head = [
        f"{stem}: {runner.env.num_envs} envs, {type(alg).__name__}, cuda graphs {getattr(alg, '_use_graph', False)}",
        f"iteration wall {wall:.3f} s; torch host syncs {result['host_syncs_total']} (update "
        f"{result['host_syncs_in_update']}, act {result['host_syncs_in_act']}, env step "
        f"{result['host_syncs_in_env_step']}; CUDA only, Warp's own syncs not counted)",
        f"sync sites: {result['host_sync_sites']}",
        f"ranges: {json.dumps(result['ranges'])}",
        "",
    ]
    write_text_atomic(out_dir / f"{stem}_iteration.txt", "\n".join(head) + _table(prof, cuda, 40) + "\n")
    head_u = [f"{stem}: one PPO update alone, {json.dumps(result['update_alone'])}", ""]
    write_text_atomic(out_dir / f"{stem}_update.txt", "\n".join(head_u) + _table(update_prof[0], cuda, 30) + "\n")
    return result


def format_table(res: dict) -> str:
    lines = [
        f"=== PPO ({res['preset']} preset, {res['num_steps_per_env']} steps/iteration) on {res['device_name']} ===",
        f"{'num_envs':>9} {'path':<11} {'graphs':>6} {'env steps/s':>12} {'collect s/it':>13} {'update s/it':>12} "
        f"{'update %':>9} {'outer steps/s':>14}",
    ]
    sizes = sorted(res["sizes"].items(), key=lambda kv: int(kv[0]))
    for n, size in sizes:
        for path, r in size.get("paths", {}).items():
            lines.append(
                f"{n:>9} {path:<11} {'yes' if r['cuda_graphs'] else 'no':>6} {r['env_steps_per_s']:>12,.0f} "
                f"{r['collect_s_per_it']:>13.4f} {r['update_s_per_it']:>12.4f} {100 * r['update_share']:>9.1f} "
                f"{r['outer_env_steps_per_s']:>14,.0f}"
            )
    lines.append("")
    lines.append("env alone vs raw mujoco_warp.step (same env, same worlds):")
    lines.append(f"{'num_envs':>9} {'env steps/s':>12} {'physics steps/s':>16} {'overhead %':>11}")
    for n, size in sizes:
        if "env" in size:
            e = size["env"]
            lines.append(
                f"{n:>9} {e['env_steps_per_s']:>12,.0f} {e['physics_steps_per_s']:>16,.0f} {e['overhead_pct']:>11.1f}"
            )
    if res.get("profile"):
        lines.append("")
        lines.append(
            f"profile at {res['profile_envs']} envs (profile_<path>_<n>_update.txt / _iteration.txt): "
            "one update alone; torch host syncs in one iteration"
        )
        lines.append(
            f"{'path':<11} {'update ms (dev)':>16} {'update ms (cpu)':>16} {'syncs update':>13} "
            f"{'syncs act':>10} {'syncs total':>12}"
        )
        for path, p in res["profile"].items():
            u = p["update_alone"]
            lines.append(
                f"{path:<11} {u.get('device_ms', 0.0):>16.1f} {u.get('cpu_ms', 0.0):>16.1f} "
                f"{str(p['host_syncs_in_update']):>13} {str(p['host_syncs_in_act']):>10} "
                f"{str(p['host_syncs_total']):>12}"
            )
    return "\n".join(lines)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--device", default=None, help="cpu or cuda:N (default: CUDA when present)")
    p.add_argument("--num-envs", type=int, nargs="+", default=[4096, 8192, 16384])
    p.add_argument("--iters", type=int, default=5, help="timed PPO iterations per path and size")
    p.add_argument("--warmup", type=int, default=2, help="PPO iterations before timing (graph capture)")
    p.add_argument("--paths", nargs="+", default=None, choices=list(PATHS), help="default: all (--smoke: 3)")
    p.add_argument("--profile-envs", type=int, default=None, help="size to profile (0: none)")
    p.add_argument("--motions", type=Path, default=None, help="motion library (default: build the repo's set)")
    p.add_argument("--no-library", action="store_true", help="standing-pose prior, no motion library")
    p.add_argument("--bench-reps", type=int, default=20)
    p.add_argument("--bench-blocks", type=int, default=5)
    p.add_argument("--smoke", action="store_true", help="tiny sizes (CPU check): 16 envs, 1+1 iterations, 3 paths")
    p.add_argument(
        "--capture-error-mode",
        default="global",
        choices=CAPTURE_MODES,
        help="the fast paths' torch.cuda.graph capture_error_mode (algorithm.cuda_graph_capture_mode)",
    )
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s: %(message)s")
    if a.smoke:
        a.num_envs, a.iters, a.warmup, a.bench_reps, a.bench_blocks = [16], 1, 1, 2, 2
        a.no_library = a.no_library or a.motions is None
        torch.set_num_threads(1)  # small tensors on a few shared cores: threads only spin
        a.paths = a.paths or ["stock", "fast", "fast_bf16"]  # on the CPU fast_eager and fast_tf32 = fast
    a.paths = a.paths or list(PATHS)
    for name in ("iters", "warmup", "bench_reps", "bench_blocks"):
        if getattr(a, name) < 1:
            raise SystemExit(f"--{name.replace('_', '-')} must be >= 1, got {getattr(a, name)}")
    if any(n < 1 for n in a.num_envs):
        raise SystemExit(f"--num-envs must be > 0, got {a.num_envs}")

    import warp as wp

    from warploco.atomic import write_text_atomic
    from warploco.envs import bench
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.rl import presets
    from warploco.rl import train as tr
    from warploco.warp_setup import resolve_device

    device = resolve_device(a.device)
    a.out.mkdir(parents=True, exist_ok=True)
    work = Path(tempfile.mkdtemp(prefix="ppo_fast_"))  # run folders (checkpoints), library: not results
    cfg = presets.get_preset("paper")
    cfg.runner.algorithm.cuda_graph_capture_mode = a.capture_error_mode
    lib, lib_name = None, None
    if a.no_library:
        cfg.env.prior.reference = "standing_pose"
    else:
        lib_name = str(a.motions) if a.motions is not None else "the repo's default set (built here)"
        if a.motions is None:
            from warploco.imitation.default_set import build_default_library

            a.motions = build_default_library(work / "default_motions.npz", device=device)
        lib = MotionLibrary.load(a.motions)
    profile_envs = a.profile_envs if a.profile_envs is not None else (8192 if 8192 in a.num_envs else max(a.num_envs))
    res = {
        "device": device,
        "device_name": bench.device_name(device),
        "torch": torch.__version__,
        "warp": wp.__version__,
        "preset": cfg.preset,
        "motion_library": lib_name,
        "num_steps_per_env": cfg.runner.num_steps_per_env,
        "ppo": {
            "epochs": cfg.runner.algorithm.num_learning_epochs,
            "minibatches": cfg.runner.algorithm.num_mini_batches,
            "cuda_graph_capture_mode": a.capture_error_mode,
        },
        "warmup": a.warmup,
        "profile_envs": profile_envs,
        "sizes": {},
        "profile": {},
    }
    out_json = a.out / "ppo_fast.json"

    def save() -> None:
        write_text_atomic(out_json, json.dumps(res, indent=2) + "\n")

    # the profiled size last: a profiler failure cannot cost a measurement
    order = sorted(a.num_envs, key=lambda n: (n == profile_envs, a.num_envs.index(n)))
    for n in order:
        size = res["sizes"].setdefault(str(n), {"paths": {}})
        c = copy.deepcopy(cfg)
        c.num_envs = n
        torch.manual_seed(0)
        vec_env = tr.build_env(c, device=device, motion_lib=lib)
        row = bench.bench_one(n, device, reps=a.bench_reps, blocks=a.bench_blocks, env=vec_env.env)
        size["env"] = asdict(row)
        log.info("%d envs: env alone %.0f env steps/s, overhead %.1f %%", n, row.env_steps_per_s, row.overhead_pct)
        save()
        for path in a.paths:
            run_dir = work / f"{path}_{n}"
            runner = _runner(c, vec_env, path, run_dir)
            size["paths"][path] = r = measure(runner, warmup=a.warmup, iters=a.iters, device=device)
            r["algorithm"] = type(runner.alg).__name__
            r["cuda_graphs"] = bool(getattr(runner.alg, "_use_graph", False))  # off on the CPU
            r["tf32"] = torch.get_float32_matmul_precision() != "highest"
            log.info(
                "%d envs %s: %.0f env steps/s (collect %.4f s, update %.4f s per iteration, update %.1f %%)",
                n, path, r["env_steps_per_s"], r["collect_s_per_it"], r["update_s_per_it"], 100 * r["update_share"],
            )  # fmt: skip
            save()
            if n == profile_envs:
                try:
                    res["profile"][path] = profile(runner, device=device, out_dir=a.out, stem=f"profile_{path}_{n}")
                except Exception as e:  # the measurements above are kept; say why the profile is missing
                    log.exception("profile of %s at %d envs failed", path, n)
                    res.setdefault("profile_errors", {})[path] = f"{type(e).__name__}: {e}"
                save()
            _release(runner)
            shutil.rmtree(run_dir, ignore_errors=True)
        del vec_env
        gc.collect()
    shutil.rmtree(work, ignore_errors=True)
    print(format_table(res))


if __name__ == "__main__":
    main()
