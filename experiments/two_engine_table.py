"""Markdown table of one policy's strict-gate evaluation in both engines (MuJoCo Warp / C MuJoCo).

    python experiments/two_engine_table.py eval_warp.csv eval_mujoco.csv

Reads two ``warploco eval`` tables (``write_table_csv``) of the same policy and eval seed and prints one
row per scenario: the steady-state velocities of each engine, then ``warp / mujoco`` for the gated
quantities (tracking error, standing drift, reach hand error, falls with their 95 % bound, action rate)
and the verdict of each engine. A scenario missing from either table is an error.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path


def read_table(path: Path) -> dict[str, dict[str, str]]:
    """Rows of an eval CSV by scenario (``ValueError`` naming the file when it is not one)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    need = {"scenario", "ss_vx", "ss_vy", "ss_yaw", "track_rel_err", "fall_rate", "fall_ub95", "trials", "pass"}
    if not rows or not need <= set(rows[0]):
        missing = sorted(need - set(rows[0])) if rows else sorted(need)
        raise ValueError(f"{path}: not a warploco eval table (missing columns {missing})")
    return {r["scenario"]: r for r in rows}


def _f(x: str, fmt: str = "{:.3f}") -> str:
    return fmt.format(float(x)) if x not in ("", None) else "–"


def _pair(a: dict, b: dict, key: str, fmt: str = "{:.3f}") -> str:
    va, vb = _f(a.get(key, ""), fmt), _f(b.get(key, ""), fmt)
    return "–" if va == vb == "–" else f"{va} / {vb}"


def markdown(warp: dict[str, dict], mujoco: dict[str, dict]) -> str:
    missing = sorted(set(warp) ^ set(mujoco))
    if missing:
        raise ValueError(f"scenarios in only one of the two tables: {missing}")
    head = (
        "| scenario | cmd vx, vy, yaw | ss vx / vy / yaw (MuJoCo Warp) | (C MuJoCo) | track err (≤ 0.15) | "
        "drift m/s, rad/s (≤ 0.05) | reach hand err m (≤ 0.05) | falls / trials (95 % bound) | action rate | "
        "verdict |"
    )
    lines = [head, "|" + "---|" * (head.count("|") - 1)]
    for name, a in warp.items():
        b = mujoco[name]
        ss = lambda r: "/".join(_f(r[k], "{:+.3f}") for k in ("ss_vx", "ss_vy", "ss_yaw"))  # noqa: E731
        cmd = ", ".join(_f(a.get(k, ""), "{:+.1f}") for k in ("cmd_vx", "cmd_vy", "cmd_yaw")) if a.get("cmd_vx") else ""
        drift = "–"
        if a.get("drift_lin"):
            drift = f"{_f(a['drift_lin'])}, {_f(a['drift_yaw'])} / {_f(b['drift_lin'])}, {_f(b['drift_yaw'])}"
        falls = (
            f"{int(float(a['fall_rate']) * int(a['trials']) + 0.5)}/{a['trials']} ({_f(a['fall_ub95'], '{:.4f}')}) / "
            f"{int(float(b['fall_rate']) * int(b['trials']) + 0.5)}/{b['trials']} ({_f(b['fall_ub95'], '{:.4f}')})"
        )
        verdict = "/".join("PASS" if r["pass"] == "True" else "FAIL" for r in (a, b))
        lines.append(
            f"| {name} | {cmd} | {ss(a)} | {ss(b)} | {_pair(a, b, 'track_rel_err')} | {drift} | "
            f"{_pair(a, b, 'hand_err_ss')} | {falls} | {_pair(a, b, 'action_rate', '{:.2f}')} | {verdict} |"
        )
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("warp", type=Path, help="eval table of the MuJoCo Warp engine")
    p.add_argument("mujoco", type=Path, help="eval table of the C MuJoCo engine")
    a = p.parse_args(argv)
    try:
        print(markdown(read_table(a.warp), read_table(a.mujoco)))
    except (OSError, ValueError) as e:
        print(f"two_engine_table: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
