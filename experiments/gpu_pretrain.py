"""Pretraining through the dynamics on the GPU (issue 17): training-step throughput and CUDA-graph status,
dynamics-label throughput, the pretraining + corrective DAgger at ``--num-envs``, and the closed-loop
table (``warploco track``'s rows) at ``--num-envs`` on the held-out clips and per clip kind.

    python experiments/gpu_pretrain.py --out $OUT                              # on the GPU machine
    python experiments/gpu_pretrain.py --device cpu --smoke --out /tmp/x        # same code path, tiny, on a CPU

1. Training step (actor forward + linearised MuJoCo step + FK + eq. 1 + backward + Adam), pairs/s at
   batch 4096 and 16,384, eager and captured in a ``torch.cuda.graph`` (the graph's status and its
   max difference from eager are reported).
2. Dynamics labels (C MuJoCo rollouts on the host's cores): pairs/s.
3. :func:`warploco.imitation.dagger.run` (the one pretraining driver) on the default motion set
   (synthetic + CMU BVH + the AMASS samples when present; ``--motions`` overrides): the exact eq. 1 loss
   table with its parameter-free rows, DAgger rounds at ``--num-envs``, actor.pt under ``--out``.
4. Closed-loop table (:func:`warploco.imitation.closed_loop.measure`) at ``--num-envs``: held-out clips,
   then every clip per kind, rows zero_action / replay / extrapolate / actor (reference pairs) / actor
   (+ corrective DAgger).

Prints a short table last; writes ``gpu_pretrain.json`` under ``--out`` after every section.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import time
import traceback
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger("gpu_pretrain")

SECTIONS = ("train_throughput", "label_throughput", "pretrain", "closed_loop")
"""What one job measures (``--sections``), in this order; ``closed_loop`` measures ``pretrain``'s actors."""


def _synthetic_samples(n: int, device: str):
    """``n`` training pairs with random values of the right shapes (throughput only)."""
    from warploco import robot
    from warploco.imitation import pretrain as P

    g = np.random.default_rng(0)
    na = robot.NUM_JOINTS
    quat = np.tile([1.0, 0.0, 0.0, 0.0], (n, 1)) + g.normal(0, 0.05, (n, 4))
    quat /= np.linalg.norm(quat, axis=1, keepdims=True)
    q = robot.H1.default_joint_pos + g.normal(0, 0.2, (n, na))
    return P.Samples.from_numpy(
        P.torch_device(device), obs=g.normal(0, 1, (n, 72)), qpos=np.zeros((n, na + 7)), qvel=np.zeros((n, na + 6)),
        q_ref=q, ee_ref=g.normal(0, 0.3, (n, 4, 3)), root_ref=quat, target0=q, q_bar=q, root_bar=quat,
        jac=g.normal(0, 0.3, (n, 22, na)), clip=np.zeros(n), frame=np.zeros(n),
    )  # fmt: skip


def train_throughput(device: str, batches: list[int], steps: int) -> list[dict]:
    from warploco.imitation import pretrain as P
    from warploco.imitation.fk_torch import TorchFk

    cfg = P.PretrainCfg()
    fk = TorchFk(device=device)
    rows = []
    for b in batches:
        data = _synthetic_samples(b, device)
        actor = P.build_actor(device=P.torch_device(device))
        opt = torch.optim.Adam(actor.parameters(), lr=1e-4, capturable=data.obs.is_cuda)

        def step(actor=actor, data=data, opt=opt):
            loss, _ = P.imitation_loss(actor, data, fk, cfg, 0.25)
            opt.zero_grad(set_to_none=False)
            loss.backward()
            opt.step()
            return loss

        sync = (lambda: torch.cuda.synchronize()) if data.obs.is_cuda else (lambda: None)  # noqa: E731
        for _ in range(3):
            step()
        sync()
        t0 = time.perf_counter()
        for _ in range(steps):
            step()
        sync()
        row = {"batch_size": b, "eager_pairs_per_s": steps * b / (time.perf_counter() - t0), "graph_captured": False}
        if data.obs.is_cuda:
            try:
                s = torch.cuda.Stream()
                s.wait_stream(torch.cuda.current_stream())
                with torch.cuda.stream(s):
                    for _ in range(3):
                        step()
                torch.cuda.current_stream().wait_stream(s)
                graph = torch.cuda.CUDAGraph()
                with torch.cuda.graph(graph):
                    static_loss = step()
                graph.replay()
                sync()
                t0 = time.perf_counter()
                for _ in range(steps):
                    graph.replay()
                sync()
                row.update(graph_captured=True, graph_pairs_per_s=steps * b / (time.perf_counter() - t0),
                           graph_loss_finite=bool(torch.isfinite(static_loss)))  # fmt: skip
            except Exception as exc:  # report the status, keep measuring
                row["graph_error"] = f"{type(exc).__name__}: {exc}"
        rows.append(row)
        log.info("train step %s", row)
    return rows


def label_throughput(lib, n: int) -> dict:
    from warploco.config import EnvCfg
    from warploco.imitation import pretrain as P

    lab = P.Labeller.make(EnvCfg())
    frames = np.arange(lib.num_frames)
    last = (lib.clip_start + lib.clip_length - 1)[P.clip_of(lib, frames)]
    frames = frames[frames < last][:n]
    qpos, qvel = lib.qpos_qvel(frames)
    t0 = time.perf_counter()
    ex = P.label_states(lib, lab, frames, qpos, qvel, P.PretrainCfg())
    wall = time.perf_counter() - t0
    return {"pairs": len(frames), "threads": lab.dyn.nthread, "cpu_count": os.cpu_count(),
            "pairs_per_s": len(frames) / wall,
            "loss_mean": float(ex.loss.mean()), "loss_median": float(np.median(ex.loss))}  # fmt: skip


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/gpu_pretrain"))
    p.add_argument("--device", default=None)
    p.add_argument("--motions", type=Path, default=None, help="motion library (default: build the default set)")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--dagger", type=int, default=2)
    p.add_argument("--dagger-epochs", type=int, default=10)
    p.add_argument("--dagger-pairs", type=int, default=16384, help="visited states labelled per DAgger round")
    p.add_argument("--horizon", type=float, default=10.0, help="closed-loop horizon [s]")
    p.add_argument("--smoke", action="store_true", help="tiny sizes (CPU smoke run of the same code path)")
    p.add_argument(
        "--sections",
        default=",".join(SECTIONS),
        help=f"comma-separated subset of {','.join(SECTIONS)} (closed_loop needs pretrain)",
    )
    args = p.parse_args()
    sections = [x for x in args.sections.split(",") if x]
    unknown = sorted(set(sections) - set(SECTIONS))
    if unknown or not sections:
        p.error(f"--sections: unknown {unknown} (known: {', '.join(SECTIONS)})" if unknown else "--sections is empty")
    if "closed_loop" in sections and "pretrain" not in sections:
        p.error("--sections: closed_loop needs pretrain (the tables measure the actors it trains)")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from warploco.atomic import write_text_atomic
    from warploco.imitation import closed_loop, dagger, default_set
    from warploco.imitation import pretrain as P
    from warploco.warp_setup import resolve_device

    device = resolve_device(args.device)
    batches, steps, label_n = [4096, 16384], 50, 4096
    if args.smoke:
        args.num_envs, args.epochs, args.dagger_epochs, args.dagger, args.dagger_pairs = 4, 2, 1, 1, 64
        args.horizon, batches, steps, label_n = 0.3, [64, 256], 2, 32
    out = args.out
    out.mkdir(parents=True, exist_ok=True)
    name = torch.cuda.get_device_name(0) if device.startswith("cuda") else "cpu"
    res: dict = {"device": device, "device_name": name, "args": {k: str(v) for k, v in vars(args).items()}}

    def section(key, fn):
        t0 = time.perf_counter()
        try:
            res[key] = fn()
        except Exception as exc:  # keep the other measurements
            log.error("%s failed: %s", key, exc)
            res[key] = {"error": f"{type(exc).__name__}: {exc}", "traceback": traceback.format_exc()}
        res.setdefault("section_wall_s", {})[key] = time.perf_counter() - t0
        # after every section, so a job stopped at its time limit keeps what it measured
        write_text_atomic(out / "gpu_pretrain.json", json.dumps(res, indent=2, default=_default) + "\n")

    motions = args.motions or default_set.build_default_library(out / "lib.npz", device=device)
    lib = P.load_library(motions)
    if args.smoke:  # two short clips of each kind present
        keep = []
        for kind in closed_loop.KINDS:
            keep += [c for c in range(lib.num_clips) if closed_loop.clip_kind(lib, c) == kind][:2]
        lib = _subset(lib, sorted(keep), max_frames=12)
        motions = lib.save(out / "lib_smoke.npz")
    res["clips"] = {n: closed_loop.clip_kind(lib, c) for c, n in enumerate(lib.clip_names)}
    if "train_throughput" in sections:
        section("train_throughput", lambda: train_throughput(device, batches, steps))
    if "label_throughput" in sections:
        section("label_throughput", lambda: label_throughput(lib, label_n))

    def run_pretrain():
        cfg = P.PretrainCfg(epochs=args.epochs)  # noise copies off (PretrainCfg default): they raised the held-out loss
        dcfg = dagger.DaggerCfg(rounds=args.dagger, num_envs=args.num_envs, epochs=args.dagger_epochs,
                                max_pairs=args.dagger_pairs, horizon_s=1.0 if args.smoke else 2.0)  # fmt: skip
        r, report = dagger.run(motions, out / "actor.pt", cfg, dcfg, preset="paper", device=device, progress=False)
        state["result"] = r
        return {"report": report}

    state: dict = {}
    if "pretrain" in sections:
        section("pretrain", run_pretrain)
    ccfg = closed_loop.ClosedLoopCfg(num_envs=args.num_envs, horizon_s=args.horizon)

    def table(clips_of):
        r = state["result"]
        actors = {"actor (reference pairs)": r.actor_reference}
        if args.dagger:
            actors["actor (+ corrective DAgger)"] = r.actor
        clips = clips_of(r)
        return closed_loop.measure(lib, actors, ccfg, clips=clips, device=device) if clips != [] else []

    # separate sections: a job stopped at its limit keeps the tables it finished
    if "result" in state and "closed_loop" in sections:
        section("closed_loop_heldout", lambda: table(lambda r: r.heldout_clips))
        section("closed_loop_all", lambda: table(lambda r: None))

    print(f"\n== gpu_pretrain on {name} ({device}) ==")
    tt = res.get("train_throughput")
    for row in tt if isinstance(tt, list) else []:
        g = f"{row['graph_pairs_per_s']:.0f}" if "graph_pairs_per_s" in row else row.get("graph_error", "n/a")
        print(f"train step batch {row['batch_size']:>6}: eager {row['eager_pairs_per_s']:>10.0f} pairs/s, "
              f"CUDA graph {row['graph_captured']} ({g} pairs/s)")  # fmt: skip
    lt = res.get("label_throughput", {})
    if "pairs_per_s" in lt:
        print(f"dynamics labels: {lt['pairs_per_s']:.0f} pairs/s on {lt['threads']} threads")
    pre = res.get("pretrain", {})
    if "report" in pre:
        print(P.format_loss_table(pre["report"]["loss_table"]))
    elif "error" in pre:
        print("pretrain failed:", pre["error"])
    for key, title in (("closed_loop_heldout", "held-out clips"), ("closed_loop_all", "every clip by kind")):
        rows = res.get(key)
        if isinstance(rows, list) and rows:
            print(closed_loop.format_table(rows, title=f"{title}, {args.num_envs} envs"))
        elif isinstance(rows, dict):
            print(f"{key} failed:", rows.get("error"))


def _subset(lib, clips: list[int], *, max_frames: int):
    """The first ``max_frames`` frames of ``clips`` as a new library (smoke runs)."""
    from warploco.imitation.motion_lib import MotionLibrary

    idx = [np.arange(lib.clip_start[c], lib.clip_start[c] + min(max_frames, lib.clip_length[c])) for c in clips]
    cat = np.concatenate(idx)
    return MotionLibrary.from_trajectories(
        fps=lib.fps, clip_names=[lib.clip_names[c] for c in clips], clip_sources=[lib.clip_sources[c] for c in clips],
        clip_length=[len(i) for i in idx], q=lib.q[cat], root_pos=lib.root_pos[cat], root_quat=lib.root_quat[cat],
        clip_formats=[lib.clip_formats[c] for c in clips] if lib.clip_formats else (),
        clip_rigs=[lib.clip_rigs[c] for c in clips] if lib.clip_rigs else (),
    )  # fmt: skip


def _default(x):
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    return str(x)


if __name__ == "__main__":
    main()
