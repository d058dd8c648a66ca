"""Throughput of the full env step versus raw ``mujoco_warp.step`` on the same worlds, in one run.

For each ``num_envs``: build an :class:`H1GoalEnv`, capture its step graph, and capture a second
graph holding only ``decimation`` x ``mujoco_warp.step`` on the env's own Model/Data (the same
worlds and contacts). The two graphs are replayed in alternating blocks; the median block time of
each gives env steps/s, physics steps/s and the env's overhead over raw physics.
"""

from __future__ import annotations

import json
import logging
import os
import platform
import statistics
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import torch

log = logging.getLogger(__name__)


@dataclass
class BenchRow:
    num_envs: int
    device: str
    env_steps_per_s: float
    """Policy steps (50 Hz) of all envs per wall-clock second, full env step."""
    physics_steps_per_s: float
    """MuJoCo Warp steps of all worlds per second, raw ``mujoco_warp.step`` graph."""
    env_physics_steps_per_s: float
    """Physics steps per second inside the full env step (env_steps_per_s x decimation)."""
    overhead_pct: float
    """(t_env - t_raw) / t_raw x 100 for the same number of physics steps."""
    env_ms_per_step: float
    raw_ms_per_step: float


def _time_block(fn, reps: int, sync) -> float:
    sync()
    t0 = time.perf_counter()
    for _ in range(reps):
        fn()
    sync()
    return (time.perf_counter() - t0) / reps


def bench_one(
    num_envs: int, device: str | None, *, reps: int = 20, blocks: int = 5, seed: int = 0, cfg=None, env=None
) -> BenchRow:
    """Measure one size. ``reps`` policy steps per block, ``blocks`` alternating blocks. ``cfg``: the
    env config (default: ``EnvCfg()`` with the standing-pose prior, no library). ``env``: an
    :class:`H1GoalEnv` to measure instead of building one (its state is reset between blocks)."""
    from warploco.envs.h1_goal import H1GoalEnv, mjw, wp

    if env is None:
        cfg = cfg if cfg is not None else {"prior": {"reference": "standing_pose"}}
        env = H1GoalEnv(cfg, num_envs=num_envs, device=device)  # no library
    elif env.num_envs != num_envs:
        raise ValueError(f"env has {env.num_envs} envs, num_envs is {num_envs}")
    gen = torch.Generator(device="cpu").manual_seed(seed)
    action = (0.3 * torch.randn(env.num_envs, env.layout.num_actions, generator=gen)).to(env.torch_device)
    env.capture()
    with wp.ScopedDevice(env.device):
        with wp.ScopedCapture(device=env.device) as cap:
            for _ in range(env.cfg.sim.decimation):
                mjw.step(env.model, env.data)
    raw_graph = cap.graph

    def sync():
        wp.synchronize_device(env.device)

    def env_step():
        env.step(action)

    def raw_step():
        with wp.ScopedDevice(env.device):
            wp.capture_launch(raw_graph)

    for fn in (env_step, raw_step):  # warm-up
        _time_block(fn, 3, sync)
    t_env, t_raw = [], []
    for _ in range(blocks):
        t_env.append(_time_block(env_step, reps, sync))
        t_raw.append(_time_block(raw_step, reps, sync))
        env.reset()
    te, tr = statistics.median(t_env), statistics.median(t_raw)
    dec = env.cfg.sim.decimation
    return BenchRow(
        num_envs=num_envs,
        device=env.device,
        env_steps_per_s=num_envs / te,
        physics_steps_per_s=num_envs * dec / tr,
        env_physics_steps_per_s=num_envs * dec / te,
        overhead_pct=100.0 * (te - tr) / tr,
        env_ms_per_step=1e3 * te,
        raw_ms_per_step=1e3 * tr,
    )


def device_name(device: str) -> str:
    """Human-readable name of the device (GPU model, or the CPU)."""
    if device.startswith("cuda") and torch.cuda.is_available():
        return torch.cuda.get_device_name(torch.device(device))
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return f"{line.split(':', 1)[1].strip()} ({os.cpu_count()} cores)"
    except OSError:
        pass
    return platform.processor() or platform.machine()


def format_table(rows: list[BenchRow], name: str) -> str:
    head = f"{'num_envs':>9} {'env steps/s':>13} {'physics steps/s':>16} {'env phys steps/s':>17} {'overhead %':>11}"
    lines = [f"device: {name}", head]
    for r in rows:
        lines.append(
            f"{r.num_envs:>9} {r.env_steps_per_s:>13,.0f} {r.physics_steps_per_s:>16,.0f} "
            f"{r.env_physics_steps_per_s:>17,.0f} {r.overhead_pct:>11.1f}"
        )
    return "\n".join(lines)


def run(
    num_envs: list[int], device: str | None, out: Path | None, *, reps: int = 20, blocks: int = 5
) -> list[BenchRow]:
    """Benchmark every size, print the table, write JSON to ``out`` (atomically) if given."""
    from warploco.atomic import write_text_atomic
    from warploco.warp_setup import resolve_device

    device = resolve_device(device)
    rows = []
    for n in num_envs:
        if n <= 0:
            raise ValueError(f"num_envs must be > 0, got {n}")
        row = bench_one(n, device, reps=reps, blocks=blocks)
        log.info("num_envs %d: %.0f env steps/s, overhead %.1f %%", n, row.env_steps_per_s, row.overhead_pct)
        rows.append(row)
    name = device_name(device)
    print(format_table(rows, name))
    if out is not None:
        payload = {"device": device, "device_name": name, "rows": [asdict(r) for r in rows]}
        write_text_atomic(out, json.dumps(payload, indent=2) + "\n")
    return rows
