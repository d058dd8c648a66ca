"""Curves of the periodic strict evaluation of one or more training runs (their ``eval_periodic.csv``).

    python experiments/plot_periodic.py paper2_s0=DIR/eval_periodic.csv robust_s0=... --out curves_eval.png

Four panels against env steps: failing gate checks, the worst scenario's tracking error (gate 0.15), the
worst reach hand error (gate 0.05 m) and the largest standing drift (m/s and rad/s, gate 0.05), each
gate drawn as a dashed line. Prints per run the first env step at which each check family passes and
whether the run passes the whole gate at its last evaluation.
"""

from __future__ import annotations

import argparse
import csv
import sys
from pathlib import Path

import numpy as np
from plot_fig2 import column, held_from

PANELS = (
    ("num_failures", "failing gate checks", None),
    ("worst_track_rel_err", "worst tracking error (rel.)", 0.15),
    ("max_hand_err_ss", "worst reach hand error [m]", 0.05),
    ("max_drift", "largest standing drift (m/s, rad/s)", 0.05),
)
NEEDED = (
    "env_steps",
    "passed",
    "num_failures",
    "worst_track_rel_err",
    "max_hand_err_ss",
    "max_drift_lin",
    "max_drift_yaw",
)


def read_periodic(path: Path) -> dict[str, np.ndarray]:
    """Columns of an ``eval_periodic.csv`` as float arrays (``ValueError`` naming the file and column)."""
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no evaluations")
    missing = [k for k in NEEDED if k not in rows[0]]
    if missing:
        raise ValueError(f"{path}: not an eval_periodic.csv (missing columns {missing})")
    out = {k: column(rows, k) for k in NEEDED}
    out["max_drift"] = np.fmax(out["max_drift_lin"], out["max_drift_yaw"])
    return out


def first_below(steps: np.ndarray, values: np.ndarray, gate: float) -> float | None:
    """First env step from which ``values <= gate`` at this and every later evaluation (None: never)."""
    i = held_from(values <= gate)
    return float(steps[i]) if i is not None else None


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("runs", nargs="+", help="LABEL=eval_periodic.csv")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--title", default="")
    a = p.parse_args(argv)
    runs = {}
    for spec in a.runs:
        label, sep, path = spec.partition("=")
        if not sep or not label or not path:
            print(f"plot_periodic: expected LABEL=PATH, got {spec!r}", file=sys.stderr)
            return 2
        try:
            runs[label] = read_periodic(Path(path))
        except (OSError, ValueError) as e:
            print(f"plot_periodic: {e}", file=sys.stderr)
            return 2
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(PANELS), figsize=(4.2 * len(PANELS), 3.4))
    for ax, (key, name, gate) in zip(axes, PANELS, strict=True):
        for label, d in runs.items():
            ax.plot(d["env_steps"] / 1e6, d[key], marker="o", ms=3, label=label)
        if gate is not None:
            ax.axhline(gate, ls="--", c="k", lw=1)
        ax.set_xlabel("env steps [M]")
        ax.set_title(name, fontsize=10)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    if a.title:
        fig.suptitle(a.title, fontsize=10)
    fig.tight_layout()
    a.out.parent.mkdir(parents=True, exist_ok=True)
    tmp = a.out.with_name(a.out.stem + ".tmp" + a.out.suffix)
    fig.savefig(tmp, dpi=110)
    tmp.replace(a.out)
    print(f"wrote {a.out}")
    heads = ("track<=0.15 from M", "hand<=0.05 from M", "drift<=0.05 from M")
    print(f"{'run':<12} {'last M':>7} {'pass':>5} " + " ".join(f"{h:>19}" for h in heads))
    for label, d in runs.items():
        s = d["env_steps"]
        cells = [
            first_below(s, d[k], g)
            for k, g in (("worst_track_rel_err", 0.15), ("max_hand_err_ss", 0.05), ("max_drift", 0.05))
        ]
        fmt = [f"{c / 1e6:.1f}" if c is not None else "never" for c in cells]
        passed = "yes" if d["passed"][-1] else "no"
        print(f"{label:<12} {s[-1] / 1e6:7.1f} {passed:>5} " + " ".join(f"{c:>19}" for c in fmt))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
