"""Retargeting at scale in one command (issue 21): >= 200 clips retargeted in one run, throughput, peak
memory, and the per-clip quality summary.

The clip set: the real clips (the committed CMU BVH clips, and ../shared/data's CMU and AMASS samples
when that folder is present) plus synthetic AMASS-format clips (``warploco.imitation.synthetic``: the
12 default specs, a stooped walk with the trunk pitched 45 deg, a fast walk, with the seed varied) up
to ``--clips``. Everything is retargeted by one :func:`warploco.imitation.retarget.retarget_stream`
run (the `warploco retarget` code path: streamed in batches, shards + manifest under OUT). Printed
last: a per-clip table of the real clips and the non-default synthetic ones, the summary over all
clips, and one line with frames/s, peak RSS and peak GPU memory. ``OUT/bench.json`` holds it all.

    python experiments/retarget_bench.py --device cuda:0 --clips 400 --out runs/retarget_bench   # GPU
    python experiments/retarget_bench.py --device cpu --clips 6 --out /tmp/rb --smoke            # smoke

The quality columns are recomputed here from the written motion library (H1 forward kinematics of
its q / root pose), independent of the retargeter: joint jerk at the output rate and at 30 Hz
(linear resampling), the near-floor foot skate (mean, share of near-floor foot frames above 0.5
and 1.0 m/s), limit violations; key-point error and penetration come from the report.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import resource
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"


def real_clips() -> list[Path]:
    """The real clips: committed CMU BVH + ../shared/data (CMU duplicates of the committed ones skipped)."""
    paths = sorted((REPO / "assets" / "motions" / "cmu").glob("*.bvh"))
    names = {p.name for p in paths}
    paths += [p for p in sorted((SHARED / "cmu").glob("*.bvh")) if p.name not in names]
    paths += sorted((SHARED / "amass").glob("*_poses.npz"))
    return paths


def synthetic_specs(n: int):
    """``n`` (spec, seed) pairs: the default specs, the stooped walk and a fast walk, seeds 0, 1, ..."""
    from warploco.imitation import synthetic

    extra = (
        synthetic.ClipSpec("stooped_walk", 6.0, speed=0.8, trunk_pitch=math.pi / 4),
        synthetic.ClipSpec("walk_1p8", 5.0, speed=1.8),
    )
    specs = (*extra, *synthetic.CLIP_SPECS)
    return [(specs[i % len(specs)], i // len(specs)) for i in range(n)]


def make_synthetic(root: Path, n: int) -> list[Path]:
    from warploco.imitation import synthetic

    out = []
    for spec, seed in synthetic_specs(n):
        path = root / "Synthetic" / f"{spec.name}_s{seed}_poses.npz"
        if not path.exists():
            poses, trans = synthetic.synthesize(spec, seed=seed)
            synthetic.write_clip(path, poses, trans)
        out.append(path)
    return out


def library_metrics(lib) -> list[dict]:
    """Per clip, from the library alone: joint jerk (output rate, 30 Hz), near-floor skate, limits."""
    from warploco import robot
    from warploco.imitation import quality, retarget
    from warploco.kernels import fk

    model = retarget.ik_model(device="cpu")
    feet = [model.point_names.index(n) for foot in quality.ROBOT_FOOT_POINTS for n in foot]
    lo, hi = robot.H1.joint_array("range").T
    rows = []
    for c in range(lib.num_clips):
        s = lib.clip_slice(c)
        q = lib.q[s]
        pts = fk.fk_numpy(model, np.concatenate([lib.root_pos[s], lib.root_quat[s], q], axis=1))[2]
        rows.append(
            {
                "name": lib.clip_names[c],
                "jerk": quality.joint_jerk(q, lib.fps),
                "jerk_30hz": quality.joint_jerk(q, lib.fps, rate=quality.JERK_RATE),
                **quality.near_floor_skate(pts[:, feet], lib.fps),
                "limit_violations_lib": int(((q < lo - 1e-6) | (q > hi + 1e-6)).sum()),
            }
        )
    return rows


def cpu_seconds() -> float:
    """User + system CPU seconds of this process and its finished children (loader workers)."""
    me, kids = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return me.ru_utime + me.ru_stime + kids.ru_utime + kids.ru_stime


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0  # Linux: kB


COLUMNS = (
    ("clip", "name", "{}"),
    ("frames", "frames", "{:d}"),
    ("kp err [cm]", "kp_err_mean", "{:.2f}", 100.0),
    ("kp max [cm]", "kp_err_max", "{:.1f}", 100.0),
    ("jerk@out", "jerk", "{:.0f}"),
    ("jerk@30Hz", "jerk_30hz", "{:.0f}"),
    ("skate mean", "skate_floor_mean", "{:.3f}"),
    (">0.5 m/s", "skate_share_0p5", "{:.1%}"),
    (">1 m/s", "skate_share_1p0", "{:.1%}"),
    ("src-st skate", "foot_skate", "{:.3f}"),
    ("limits", "limit_violations", "{:d}"),
    ("pen [cm]", "penetration", "{:.2f}", 100.0),
)


def table(rows: list[dict]) -> str:
    head = [c[0] for c in COLUMNS]
    body = []
    for r in rows:
        line = []
        for col in COLUMNS:
            v = r.get(col[1])
            if v is None:
                line.append("")
                continue
            line.append(col[2].format(v * col[3] if len(col) > 3 else v))
        body.append(line)
    w = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    fmt = lambda r: "  ".join(x.ljust(w[0]) if i == 0 else x.rjust(w[i]) for i, x in enumerate(r))  # noqa: E731
    return "\n".join([fmt(head), "-" * (sum(w) + 2 * len(w)), *map(fmt, body)])


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--device", default=None, help="cpu, cuda:0 (default: CUDA when present)")
    ap.add_argument("--clips", type=int, default=240, help="clips in the run (real ones included; >= 200 for the gate)")
    ap.add_argument("--out", type=Path, required=True, help="output folder (clips, library, report, bench.json)")
    ap.add_argument("--smoke", action="store_true", help="CPU smoke size: do not insist on >= 200 clips")
    ap.add_argument("--no-real", action="store_true", help="synthetic clips only")
    ap.add_argument("--batch-frames", type=int, default=None, help="frames solved together (default: the config's)")
    ap.add_argument("--fps", type=float, default=50.0, help="output frame rate [Hz]")
    ap.add_argument("--workers", type=int, default=None, help="loader processes (default: by device)")
    ap.add_argument(
        "--no-loader-thread", action="store_true", help="load between batches, not in a thread beside the solver"
    )
    args = ap.parse_args(argv)

    import logging

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from warploco.warp_setup import init_warp, resolve_device

    wp = init_warp()
    device = resolve_device(args.device)
    from warploco.imitation import retarget

    real = [] if args.no_real else real_clips()
    n_syn = max(args.clips - len(real), 0)
    if not args.smoke and len(real) + n_syn < 200:
        ap.error("--clips must be >= 200 (or pass --smoke)")
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.perf_counter()
    syn = make_synthetic(args.out / "clips", n_syn)
    gen_s = time.perf_counter() - t0
    paths = real + syn
    cfg = retarget.RetargetConfig()
    import dataclasses

    if args.batch_frames:
        cfg = dataclasses.replace(cfg, max_batch_frames=args.batch_frames, cpu_stream_batch_frames=args.batch_frames)
    if args.no_loader_thread:
        cfg = dataclasses.replace(cfg, loader_thread=False)
    lib_path = args.out / "lib.npz"
    for p in (lib_path, lib_path.with_suffix(".report.json")):
        p.unlink(missing_ok=True)
    work = args.out / "lib.parts"
    if work.exists():
        import shutil

        shutil.rmtree(work)
    if str(device).startswith("cuda"):
        wp.synchronize_device(device)
    retarget._solver_model(cfg.keypoints, str(device))  # compile / load the kernels outside the clock
    rss0 = peak_rss_mb()
    cpu0 = cpu_seconds()
    t1 = time.perf_counter()
    run = retarget.retarget_stream(
        paths,
        out=lib_path,
        amass_root=args.out / "clips",
        config=cfg,
        device=device,
        fps=args.fps,
        progress=True,
        workers=args.workers,
    )
    wall = time.perf_counter() - t1
    cpu_s = cpu_seconds() - cpu0
    report = run.report
    gpu_peak = None
    if str(device).startswith("cuda"):
        try:
            gpu_peak = wp.get_mempool_used_mem_high(device) / 2**20
        except Exception:  # noqa: BLE001 (mempool off: report what the driver says instead)
            gpu_peak = None
    from warploco.imitation.motion_lib import MotionLibrary

    lib = MotionLibrary.load(lib_path)
    extra = {r["name"]: r for r in library_metrics(lib)}
    rows = [{**c, **extra.get(c["name"], {})} for c in report["clips"]]
    frames = sum(r["frames"] for r in rows)
    src_frames = report["timing"].get("source_frames")
    cards = ""
    if str(device).startswith("cuda"):
        cards = wp.get_device(device).name
    summary = {
        "device": str(device),
        "card": cards,
        "clips": len(rows),
        "skipped": report.get("skipped", []),
        "frames": frames,
        "source_frames": src_frames,
        "wall_s": wall,
        "frames_per_s": frames / wall,
        "cpu_s": cpu_s,
        "frames_per_cpu_s": frames / max(cpu_s, 1e-9),
        "timing": report["timing"],
        "generate_s": gen_s,
        "peak_rss_mb": peak_rss_mb(),
        "peak_rss_before_mb": rss0,
        "peak_gpu_mempool_mb": gpu_peak,
        "load": os.getloadavg(),
        "loader_workers": retarget.loader_workers(cfg, str(device)) if args.workers is None else args.workers,
        "loader_thread": cfg.loader_thread,
        "cpus": os.cpu_count(),
    }
    keys = ("kp_err_mean", "jerk", "jerk_30hz", "skate_floor_mean", "skate_share_0p5", "skate_share_1p0")
    w = np.array([r["frames"] for r in rows], dtype=np.float64)
    agg = {k: float(np.average([r[k] for r in rows], weights=w)) for k in keys}
    agg["kp_err_max_clip_mean"] = max(r["kp_err_mean"] for r in rows)
    agg["limit_violations"] = sum(r["limit_violations"] for r in rows)
    agg["penetration_max"] = max(r["penetration"] for r in rows)
    agg["clips_over_2cm"] = sum(r["kp_err_mean"] >= 0.02 for r in rows)
    summary["quality"] = agg
    (args.out / "bench.json").write_text(json.dumps({"summary": summary, "clips": rows}, indent=2) + "\n")
    shown = [r for r in rows if not r["name"].startswith("Synthetic/")] + [
        r for r in rows if r["name"].startswith("Synthetic/") and r["name"].endswith("_s0_poses")
    ]
    print(table(shown))
    print(
        f"ALL {len(rows)} clips ({frames} frames at {args.fps:g} Hz): kp err mean {100 * agg['kp_err_mean']:.2f} cm"
        f" (worst clip {100 * agg['kp_err_max_clip_mean']:.2f} cm, {agg['clips_over_2cm']} clips >= 2 cm), jerk"
        f" {agg['jerk']:.0f} rad/s^3 ({agg['jerk_30hz']:.0f} at 30 Hz), near-floor skate {agg['skate_floor_mean']:.3f}"
        f" m/s ({agg['skate_share_0p5']:.1%} > 0.5, {agg['skate_share_1p0']:.1%} > 1 m/s), limit violations"
        f" {agg['limit_violations']}, max penetration {100 * agg['penetration_max']:.2f} cm"
    )
    for sk in summary["skipped"]:
        print(f"skipped {sk['source']}: {sk['error']}")
    gpu = f", peak GPU mempool {gpu_peak:.0f} MiB" if gpu_peak is not None else ""
    print(
        f"{device} {cards}: {frames} frames / {wall:.2f} s = {frames / wall:,.0f} frames/s in one run"
        f" (loading, targets, IK, shards and merge; compile excluded; IK {report['timing']['ik_s']:.2f} s),"
        f" peak RSS {summary['peak_rss_mb']:.0f} MiB{gpu}, load avg {summary['load'][0]:.2f} on {summary['cpus']} CPUs;"
        f" {cpu_s:.1f} CPU s = {frames / max(cpu_s, 1e-9):,.0f} frames per CPU second"
    )
    return 0 if not summary["skipped"] else 2


if __name__ == "__main__":
    sys.exit(main())
