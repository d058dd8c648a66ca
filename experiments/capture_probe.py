"""Why FastPPO's CUDA-graph capture fails on the GPU (issue 18): each capture alone, in its own process.

    python experiments/capture_probe.py --out $OUT/capture_probe             # every stage x mode, a table
    python experiments/capture_probe.py --stage update --mode global          # one child, its JSON line
    python experiments/capture_probe.py --device cpu --out /tmp/cp            # CPU: the same code, no graphs

No env: synthetic observations of the ``paper`` env's shapes (policy 72, critic 88, 19 actions) and the
``paper`` preset's networks and PPO settings, built by rsl-rl's ``PPO.construct_algorithm`` exactly as
training does. Stages (each a fresh process, because a failed capture leaves torch's CUDA generator in
capture state):

    mlp      the actor's MLP forward alone (no random numbers), warmed up and captured on a side stream
    randn    ``torch.randn`` alone (the CUDA generator inside a graph)
    recover  a capture made to fail (a host copy inside it, after a random draw), then
             ``fast_ppo.recover_cuda_generator``: can the process draw random numbers eagerly again?
    act      a 24-step rollout through ``FastPPO.act`` (its inference graph)
    update   the rollout, then two ``FastPPO.update`` calls (the minibatch-step graph)
    warp     ``update`` with Warp beside it as the env runs it: a Warp kernel on Warp's own (blocking)
             stream between the policy steps, reading the actions through ``wp.from_torch``, and garbage
             cycles holding Warp arrays that Python's collector frees at arbitrary points

Each child prints one JSON line: whether each graph was captured, the exception (type, message,
the innermost frames) when one was raised, and the capture warnings FastPPO logged. The parent
prints a table and writes ``capture_probe.json`` under ``--out``.
"""

from __future__ import annotations

import argparse
import json
import logging
import subprocess
import sys
import time
import traceback
from pathlib import Path

STAGES = ("mlp", "randn", "recover", "act", "update", "warp")
MODES = ("global", "thread_local", "relaxed")
D_POLICY, D_CRITIC, N_ACT, N_STEPS = 72, 88, 19, 24


class _Env:
    def __init__(self, n: int) -> None:
        self.num_envs, self.num_actions = n, N_ACT


def _obs(n: int, device: str):
    import torch
    from tensordict import TensorDict

    return TensorDict(
        {"policy": torch.randn(n, D_POLICY, device=device), "critic": torch.randn(n, D_CRITIC, device=device)},
        batch_size=[n],
    )


def _build(n: int, device: str, mode: str):
    import torch
    from rsl_rl.algorithms import PPO

    from warploco.rl import presets
    from warploco.rl.config import to_rsl_rl

    cfg = presets.get_preset("paper").runner
    cfg.algorithm.cuda_graph_capture_mode = mode
    d = to_rsl_rl(cfg)
    d["multi_gpu"] = None
    torch.manual_seed(0)
    return PPO.construct_algorithm(_obs(n, device), _Env(n), d, device)


class _Captures(logging.Handler):
    def __init__(self) -> None:
        super().__init__(logging.INFO)
        self.lines: list[str] = []

    def emit(self, record: logging.LogRecord) -> None:
        msg = record.getMessage()
        if record.exc_info and record.exc_info[2] is not None:  # where the capture failed
            frames = traceback.extract_tb(record.exc_info[2])[-4:]
            msg += " | " + " | ".join(f"{Path(f.filename).name}:{f.lineno} {f.name}" for f in frames)
        self.lines.append(msg)


def _side_capture(fn, x, mode: str) -> None:
    import torch

    s = torch.cuda.Stream()
    s.wait_stream(torch.cuda.current_stream())
    with torch.cuda.stream(s):
        for _ in range(2):
            fn(x)
    torch.cuda.current_stream().wait_stream(s)
    g = torch.cuda.CUDAGraph()
    with torch.cuda.graph(g, stream=s, capture_error_mode=mode):
        y = fn(x)
    g.replay()
    torch.cuda.synchronize()
    _ = y


def child(stage: str, mode: str, n: int, device: str) -> dict:
    import torch

    out: dict = {"stage": stage, "mode": mode, "num_envs": n, "device": device, "torch": torch.__version__}
    cap = _Captures()
    logging.getLogger("warploco.rl.fast_ppo").addHandler(cap)
    logging.getLogger("warploco.rl.fast_ppo").setLevel(logging.INFO)
    t0 = time.perf_counter()
    try:
        alg = _build(n, device, mode)
        if stage == "mlp":
            x = torch.randn(n, D_POLICY, device=device)
            with torch.no_grad():
                _side_capture(alg.actor.mlp, x, mode)
            out["captured"] = {"mlp": True}
        elif stage == "randn":
            z = torch.zeros(n, 1, device=device)
            _side_capture(lambda x: torch.randn(x.shape[0], N_ACT, device=device), z, mode)
            out["captured"] = {"randn": True}
        elif stage == "recover":
            from warploco.rl.fast_ppo import recover_cuda_generator

            g = torch.cuda.CUDAGraph()
            try:
                with torch.cuda.graph(g, stream=torch.cuda.Stream(), capture_error_mode=mode):
                    y = torch.randn(8, device=device)
                    y.cpu()  # a synchronous copy: refused during capture
                out["induced_failure"] = "none (the capture went through)"
            except Exception as e:  # noqa: BLE001 - the failure is the point
                out["induced_failure"] = f"{type(e).__name__}: {e}"[:300]
            del g
            try:
                torch.randn(1, device=device)
                out["eager_draw_after_failure"] = "ok"
            except RuntimeError as e:
                out["eager_draw_after_failure"] = f"{type(e).__name__}: {e}"[:200]
            why = recover_cuda_generator(device)
            out["recovered"] = why is None
            out["captured"] = {"recovered": why is None}
            if why is not None:
                out["error"] = why[:600]
        else:
            warp_side = _warp_side(n, device) if stage == "warp" else None
            with torch.inference_mode():
                obs = _obs(n, device)
                for _ in range(N_STEPS):
                    actions = alg.act(obs)
                    if warp_side is not None:
                        warp_side(actions)
                    obs = _obs(n, device)
                    rewards = torch.randn(n, device=device)
                    dones = (torch.rand(n, device=device) < 0.02).long()
                    alg.process_env_step(obs, rewards, dones, {"time_outs": torch.rand(n, device=device) < 0.01})
                alg.compute_returns(obs)
            if stage != "act":
                for _ in range(2):
                    loss = alg.update()
                    with torch.inference_mode():  # the next rollout (the update's graph is replayed)
                        for _ in range(2):
                            alg.act(obs)
                            alg.process_env_step(obs, rewards, dones, {"time_outs": dones.bool()})
                out["loss"] = loss
            out["captured"] = {
                "act": getattr(alg, "_act_graph", None) is not None,
                "step": getattr(alg, "_train_graph", None) is not None,
            }
        if device.startswith("cuda"):
            torch.cuda.synchronize()
        out["ok"] = True
    except BaseException as e:  # noqa: BLE001 - the probe reports whatever was raised
        out["ok"] = False
        out["error"] = f"{type(e).__name__}: {e}"[:600]
        frames = traceback.extract_tb(e.__traceback__)[-6:]
        out["frames"] = [f"{Path(f.filename).name}:{f.lineno} {f.name}: {f.line}" for f in frames]
        cause = e.__cause__ or e.__context__
        if cause is not None:
            out["cause"] = f"{type(cause).__name__}: {cause}"[:400]
    out["fast_ppo_log"] = cap.lines[-6:]
    out["seconds"] = round(time.perf_counter() - t0, 2)
    return out


def _warp_side(n: int, device: str):
    """What the env does beside the policy: a Warp kernel on Warp's stream reading the actions, and
    cyclic garbage holding Warp arrays (freed whenever Python's collector runs)."""
    import warp as wp

    wp.init()

    @wp.kernel
    def _scale(a: wp.array2d(dtype=wp.float32), out: wp.array2d(dtype=wp.float32)):
        i, j = wp.tid()
        out[i, j] = 0.5 * a[i, j]

    buf = wp.zeros((n, N_ACT), dtype=wp.float32, device=device)

    def step(actions) -> None:
        a = wp.from_torch(actions.contiguous())
        wp.launch(_scale, dim=(n, N_ACT), inputs=[a, buf], device=device)
        for _ in range(4):  # cycles: only the collector frees them
            x = {"arr": wp.zeros(1024, dtype=wp.float32, device=device)}
            x["self"] = x

    return step


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, default=None)
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--num-envs", type=int, default=8192)
    p.add_argument("--stage", choices=STAGES, default=None, help="one child (prints its JSON line)")
    p.add_argument("--mode", choices=MODES, default="global")
    p.add_argument("--stages", default=",".join(STAGES))
    p.add_argument("--modes", default=",".join(MODES))
    p.add_argument("--timeout-s", type=float, default=120.0, help="per child")
    a = p.parse_args()
    if a.stage is not None:
        print("PROBE " + json.dumps(child(a.stage, a.mode, a.num_envs, a.device)), flush=True)
        return
    if a.out is None:
        raise SystemExit("--out is needed (or --stage for one child)")
    a.out.mkdir(parents=True, exist_ok=True)
    rows = []
    for stage in a.stages.split(","):
        if stage not in STAGES:
            raise SystemExit(f"--stages: unknown stage {stage!r} (known: {', '.join(STAGES)})")
        for mode in a.modes.split(","):
            cmd = [sys.executable, __file__, "--stage", stage, "--mode", mode, "--num-envs", str(a.num_envs),
                   "--device", a.device]  # fmt: skip
            try:
                r = subprocess.run(cmd, capture_output=True, text=True, timeout=a.timeout_s)
                lines = [ln for ln in r.stdout.splitlines() if ln.startswith("PROBE ")]
                row = json.loads(lines[-1][6:]) if lines else {"stage": stage, "mode": mode, "ok": False}
                row["rc"] = r.returncode
                if not lines:
                    row["error"] = "no result line; stderr tail: " + r.stderr[-800:]
            except subprocess.TimeoutExpired:
                row = {"stage": stage, "mode": mode, "ok": False, "rc": None, "error": f"timeout {a.timeout_s} s"}
            rows.append(row)
            (a.out / "capture_probe.json").write_text(json.dumps(rows, indent=1))
    print(f"{'stage':8s} {'mode':13s} {'ok':5s} {'captured':28s} error")
    for r in rows:
        cap = ",".join(f"{k}={'y' if v else 'n'}" for k, v in r.get("captured", {}).items())
        print(f"{r['stage']:8s} {r['mode']:13s} {str(r.get('ok')):5s} {cap:28s} {r.get('error', '')[:150]}")


if __name__ == "__main__":
    main()
