"""Pretraining on the GPU (issue 9): FK bridge under a CUDA graph, training throughput, DAgger and the
closed-loop (a)-(d) table at 4096 envs.

    python experiments/gpu_pretrain.py --out $OUT                       # on the GPU machine
    python experiments/gpu_pretrain.py --device cpu --quick --out /tmp/x  # same code path, small, on a CPU

1. FK bridge: forward + backward of :class:`warploco.imitation.fk_torch.TorchFk` captured in a
   ``torch.cuda.graph`` and replayed; outputs and input gradients compared with an eager call.
2. Training-step throughput (actor forward + FK + backward + Adam), pairs/s, at several batch sizes.
3. :func:`warploco.imitation.dagger.pretrain` on the default motion set (synthetic + CMU, built with
   ``build_default_library`` unless ``--motions`` is given): L_imit before/after, held-out loss,
   DAgger rounds at ``--num-envs``.
4. The closed-loop table (a) pretrained, (b) + DAgger, (c) zero action, (d) random init, on held-out
   clips at ``--num-envs``.

Prints a short table last; writes ``gpu_pretrain.json`` (and ``actor.pt``) under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import logging
import time
import traceback
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger("gpu_pretrain")


def fk_graph_check(device: str, n: int = 4096) -> dict:
    from warploco.imitation.fk_torch import TorchFk

    fk = TorchFk(device=device)
    tdev = fk.torch_device
    g = torch.Generator(device="cpu").manual_seed(0)
    rp = torch.randn(n, 3, generator=g).to(tdev)
    rq = torch.nn.functional.normalize(torch.randn(n, 4, generator=g), dim=1).to(tdev)
    jq = (0.3 * torch.randn(n, 19, generator=g)).to(tdev)
    w = torch.randn(n, 4, 3, generator=g).to(tdev)

    def step(a, b, c):
        a, b, c = (x.detach().requires_grad_(True) for x in (a, b, c))
        out = fk(a, b, c)
        (out * w).sum().backward()
        return out.detach(), a.grad, b.grad, c.grad

    eager = step(rp, rq, jq)
    res = {"n": n, "graph_captured": False}
    if tdev.type == "cuda":
        static = [x.clone() for x in (rp, rq, jq)]
        s = torch.cuda.Stream()
        s.wait_stream(torch.cuda.current_stream())
        with torch.cuda.stream(s):
            for _ in range(2):
                step(*static)  # warm up (workspace allocation) outside the capture
        torch.cuda.current_stream().wait_stream(s)
        graph = torch.cuda.CUDAGraph()
        with torch.cuda.graph(graph):
            outs = step(*static)
        graph.replay()
        torch.cuda.synchronize()
        res["graph_captured"] = True
        res["graph_max_abs_diff"] = max(float((a - b).abs().max()) for a, b in zip(outs, eager, strict=True))
        t0 = time.perf_counter()
        for _ in range(100):
            graph.replay()
        torch.cuda.synchronize()
        res["graph_fwd_bwd_samples_per_s"] = 100 * n / (time.perf_counter() - t0)
    t0 = time.perf_counter()
    for _ in range(20):
        step(rp, rq, jq)
    if tdev.type == "cuda":
        torch.cuda.synchronize()
    res["eager_fwd_bwd_samples_per_s"] = 20 * n / (time.perf_counter() - t0)
    return res


def train_throughput(lib, device: str, batches: list[int], steps: int) -> list[dict]:
    from warploco.config import EnvCfg
    from warploco.imitation import pretrain as P
    from warploco.imitation.fk_torch import TorchFk

    cfg = P.PretrainCfg()
    data = P.reference_samples(lib, list(range(lib.num_clips)), env_cfg=EnvCfg(), goal_lookahead=5, device=device)
    actor = P.build_actor(device=P.torch_device(device))
    P.set_normalizer(actor, data.obs, cfg.normalizer_min_std)
    fk = TorchFk(device=device)
    opt = torch.optim.Adam(actor.parameters(), lr=1e-3)
    rows = []
    for b in batches:
        idx = torch.randint(0, len(data), (steps, b), device=data.obs.device)
        for k in range(steps + 3):
            if k == 3:
                if data.obs.is_cuda:
                    torch.cuda.synchronize()
                t0 = time.perf_counter()
            batch = data.subset(idx[k % steps])
            loss, _ = P.imitation_loss(actor, batch, fk, cfg, 0.25)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
        if data.obs.is_cuda:
            torch.cuda.synchronize()
        rows.append({"batch_size": b, "samples_per_s": steps * b / (time.perf_counter() - t0)})
        log.info("train step, batch %d: %.0f pairs/s", b, rows[-1]["samples_per_s"])
    return rows


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=Path("runs/gpu_pretrain"))
    p.add_argument("--device", default=None)
    p.add_argument("--motions", type=Path, default=None, help="motion library (default: build the default set)")
    p.add_argument("--num-envs", type=int, default=4096)
    p.add_argument("--epochs", type=int, default=60)
    p.add_argument("--dagger", type=int, default=2)
    p.add_argument("--dagger-epochs", type=int, default=5)
    p.add_argument("--dagger-batch", type=int, default=8192)
    p.add_argument("--quick", action="store_true", help="small sizes (CPU smoke run)")
    args = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    from warploco.atomic import write_text_atomic
    from warploco.config import EnvCfg
    from warploco.imitation import closed_loop, dagger, default_set
    from warploco.imitation import pretrain as P
    from warploco.rl.config import PolicyCfg
    from warploco.warp_setup import resolve_device

    device = resolve_device(args.device)
    if args.quick:
        args.num_envs, args.epochs, args.dagger_epochs = min(args.num_envs, 16), min(args.epochs, 3), 1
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
        log.info("%s done in %.1f s", key, time.perf_counter() - t0)
        # after every section, so a job stopped at its time limit keeps what it measured
        write_text_atomic(out / "gpu_pretrain.json", json.dumps(res, indent=2, default=_default) + "\n")

    motions = args.motions or default_set.build_default_library(out / "lib.npz", device=device)
    lib = P.load_library(motions)
    section("fk_graph", lambda: fk_graph_check(device, 256 if args.quick else 4096))
    section("train_throughput", lambda: train_throughput(lib, device, [512, 4096, 16384], 5 if args.quick else 50))

    def run_pretrain():
        cfg = P.PretrainCfg(epochs=args.epochs)
        dcfg = dagger.DaggerCfg(rounds=args.dagger, num_envs=args.num_envs, epochs=args.dagger_epochs,
                                batch_size=args.dagger_batch)  # fmt: skip
        r = dagger.pretrain(lib, cfg, dcfg, device=device, progress=False)
        P.save_actor(out / "actor.pt", r.actor, policy_cfg=PolicyCfg(), env_cfg=EnvCfg(), meta={"rounds": r.rounds})
        ref = [h for h in r.log.history if h["stage"] == "reference"]
        ccfg = closed_loop.ClosedLoopCfg(num_envs=args.num_envs)
        pols = closed_loop.standard_policies(r.actor_reference, r.actor if args.dagger else None)
        t0 = time.perf_counter()
        rows = closed_loop.measure(lib, pols, r.heldout_clips, ccfg, device=device)
        return {
            "heldout_clips": r.heldout_clips,
            "before": ref[0],
            "after_reference": ref[-1],
            "final": r.log.history[-1],
            "reference_stage_samples_per_s": None,  # overwritten by the last stage; see train_throughput
            "dagger_rounds": r.rounds,
            "pretrain_wall_s": r.wall_s,
            "closed_loop": rows,
            "closed_loop_wall_s": time.perf_counter() - t0,
        }

    section("pretrain", run_pretrain)

    print(f"\n== gpu_pretrain on {name} ({device}) ==")
    fkg = res.get("fk_graph", {})
    rate = fkg.get("graph_fwd_bwd_samples_per_s", fkg.get("eager_fwd_bwd_samples_per_s", 0.0))
    print(f"FK bridge: graph captured {fkg.get('graph_captured')}, max |graph - eager| "
          f"{fkg.get('graph_max_abs_diff')}, fwd+bwd {rate:.3g} samples/s")  # fmt: skip
    for row in res.get("train_throughput", []) if isinstance(res.get("train_throughput"), list) else []:
        print(f"train step batch {row['batch_size']:>6}: {row['samples_per_s']:>12.0f} pairs/s")
    pre = res.get("pretrain", {})
    if "closed_loop" in pre:
        b, a = pre["before"], pre["after_reference"]
        bt, at = b["train"]["total"], a["train"]["total"]
        bh, ah = b["heldout"].get("total", float("nan")), a["heldout"].get("total", float("nan"))
        print(f"L_imit train {bt:.4f} -> {at:.5f} ({bt / at:.0f}x); held-out {bh:.4f} -> {ah:.5f}")
        print(closed_loop.format_table(pre["closed_loop"], title=f"closed loop, {args.num_envs} envs"))
    elif "error" in pre:
        print("pretrain failed:", pre["error"])


def _default(x):
    if isinstance(x, (np.integer, np.floating)):
        return x.item()
    return str(x)


if __name__ == "__main__":
    main()
