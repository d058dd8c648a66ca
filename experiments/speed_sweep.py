"""Steady-state velocity of a policy under constant commands in C MuJoCo (undershoot: a ratio or an offset?).

    python experiments/speed_sweep.py --policy checkpoint.pt --axis vx --commands -0.5,-0.4,-0.2,0.5,1.0 \
        [--envs-per-command 8] [--horizon-s 8] [--settle-s 3] [--seed 5] --out DIR

Each command holds for the whole horizon (hands at the default pose) in ``--envs-per-command`` envs with
seeded initial states; the steady state is the mean heading-frame velocity on the chosen axis after
``--settle-s``. Writes ``DIR/speed_sweep_<axis>.json`` and prints a table last. The parameter-free row:
the zero action (``--baseline``), which stands until it falls.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from warploco.atomic import write_text_atomic  # noqa: E402

AXES = {"vx": 0, "vy": 1, "yaw": 2}


def sweep(pol, axis: int, commands: list[float], per: int, horizon_s: float, settle_s: float, seed: int) -> list[dict]:
    from warploco.kernels.commands import default_hand_positions
    from warploco.rl import engine_mujoco as em

    dt = pol.spec.policy_dt
    T, settle = int(round(horizon_s / dt)), int(round(settle_s / dt))
    E = per * len(commands)
    cmd = np.zeros((T, E, 9), np.float32)
    cmd[..., 3:] = default_hand_positions().reshape(6)
    for i, v in enumerate(commands):
        cmd[:, i * per : (i + 1) * per, axis] = v
    r = em.rollout(pol, cmd, dt_policy=dt, seed=seed)
    rows = []
    for i, v in enumerate(commands):
        sl = slice(i * per, (i + 1) * per)
        ss = (
            float(np.nanmean(r["base_vel"][settle:, sl, axis]))
            if np.isfinite(r["base_vel"][settle:, sl, axis]).any()
            else None
        )
        rows.append({"command": v, "steady_state": ss, "ratio": ss / v if ss is not None and v != 0 else None,
                     "offset": ss - v if ss is not None else None, "falls": int(r["fell"][:, sl].any(0).sum()),
                     "envs": per})  # fmt: skip
    return rows


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", type=Path, required=True, help="training checkpoint (.pt) or exported .onnx")
    p.add_argument("--axis", choices=tuple(AXES), default="vx")
    p.add_argument("--commands", required=True, help="comma-separated constant commands (m/s or rad/s)")
    p.add_argument("--envs-per-command", type=int, default=8)
    p.add_argument("--horizon-s", type=float, default=8.0)
    p.add_argument("--settle-s", type=float, default=3.0)
    p.add_argument("--seed", type=int, default=5)
    p.add_argument("--baseline", action="store_true", help="also the zero action's row")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    try:
        commands = [float(x) for x in a.commands.split(",") if x.strip()]
    except ValueError:
        print(f"speed_sweep: --commands {a.commands!r}: expected comma-separated numbers", file=sys.stderr)
        return 2
    if not commands or not 0 <= a.settle_s < a.horizon_s or a.envs_per_command < 1:
        print(
            "speed_sweep: need >= 1 command, 0 <= --settle-s < --horizon-s and --envs-per-command >= 1", file=sys.stderr
        )
        return 2
    if not a.policy.is_file():
        print(f"speed_sweep: --policy {a.policy}: no such file", file=sys.stderr)
        return 2
    from warploco.export.deployed import DeployedPolicy

    pol = DeployedPolicy.from_checkpoint(a.policy) if a.policy.suffix == ".pt" else DeployedPolicy.from_onnx(a.policy)
    t0 = time.perf_counter()
    axis = AXES[a.axis]
    args = (axis, commands, a.envs_per_command, a.horizon_s, a.settle_s, a.seed)
    result = {"policy": str(a.policy), "axis": a.axis, "horizon_s": a.horizon_s, "settle_s": a.settle_s,
              "seed": a.seed, "engine": "mujoco", "rows": sweep(pol, *args)}  # fmt: skip
    if a.baseline:
        from warploco.rl.engine_mujoco import ZeroActionPolicy

        result["zero_action"] = sweep(ZeroActionPolicy(pol.spec), *args)
    result["wall_s"] = time.perf_counter() - t0
    a.out.mkdir(parents=True, exist_ok=True)
    write_text_atomic(a.out / f"speed_sweep_{a.axis}.json", json.dumps(result, indent=1) + "\n")
    n = a.envs_per_command
    print(f"\n=== speed_sweep ({a.axis}, C MuJoCo, {n} envs per command, steady state after {a.settle_s} s) ===")
    print(f"{'policy':<12} {'command':>8} {'steady':>8} {'ratio':>6} {'offset':>7} {'falls':>6}")
    for name in ("rows", "zero_action"):
        for r in result.get(name, []):
            f = lambda x, s="{:+.3f}": s.format(x) if x is not None else "-"  # noqa: E731
            label = "policy" if name == "rows" else "zero action"
            print(f"{label:<12} {r['command']:+8.2f} {f(r['steady_state']):>8} {f(r['ratio'], '{:.2f}'):>6} "
                  f"{f(r['offset']):>7} {r['falls']:>3}/{r['envs']}")  # fmt: skip
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
