"""Training curves of one or more runs (their ``train.csv``) and when each crossed the eval gate's
thresholds on its training curve.

    python experiments/plot_runs.py seed0=results/x/seed0/train.csv seed1=results/x/seed1/train.csv \
        --out results/x/curves.png [--title "paper preset, H100"]

Prints, per run, the env step (and training wall time) from which on the training curve (its
20-iteration rolling mean) kept velocity error < 0.25 m/s, yaw-rate error < 0.3 rad/s, fall rate
< 5 % and mean episode length >= 90 % of the maximum, each on its own and all at once. These are
training-distribution numbers (goals drawn by the env's command sampler); "walks on command" itself is decided by
``warploco eval`` on the fixed schedule.
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path

import numpy as np
from plot_fig2 import held_from

from warploco.rl.evaluate import CURVE_THRESHOLDS

CURVES = (
    ("mean_return", "mean return", None),
    ("mean_episode_length", "mean episode length [steps]", None),
    ("lin_vel_error", "velocity error [m/s]", CURVE_THRESHOLDS["vel_error"]),
    ("yaw_rate_error", "yaw-rate error [rad/s]", CURVE_THRESHOLDS["yaw_error"]),
    ("hand_pos_error", "hand error [m]", None),
    ("fall_rate", "fall rate", CURVE_THRESHOLDS["fall_rate"]),
)


def load(path: Path) -> dict[str, np.ndarray]:
    with open(path, newline="") as f:
        rows = list(csv.DictReader(f))
    if not rows:
        raise ValueError(f"{path}: no rows")
    missing = [k for k, _, _ in CURVES if k not in rows[0]] + [k for k in ("env_steps", "wall_s") if k not in rows[0]]
    if missing:
        raise ValueError(f"{path}: missing columns {missing}")
    keys = ["env_steps", "wall_s"] + [k for k, _, _ in CURVES]
    return {k: np.array([float(r[k]) for r in rows]) for k in keys}


def rolling_mean(x: np.ndarray, window: int) -> np.ndarray:
    """Mean of the last ``window`` values at every index (fewer at the start)."""
    c = np.cumsum(np.insert(x, 0, 0.0))
    i = np.arange(1, x.size + 1)
    lo = np.maximum(i - window, 0)
    return (c[i] - c[lo]) / (i - lo)


def crossings(run: dict[str, np.ndarray], max_len: float, window: int = 20) -> dict[str, tuple[float, float] | None]:
    """(env steps, wall s) from which on each condition held for good, on the ``window``-iteration
    rolling mean of the curve (None: it does not hold at the end of the run)."""
    keys = ("lin_vel_error", "yaw_rate_error", "fall_rate", "mean_episode_length")
    m = {k: rolling_mean(run[k], window) for k in keys}
    g = CURVE_THRESHOLDS
    conds = {
        f"vel < {g['vel_error']:g}": m["lin_vel_error"] < g["vel_error"],
        f"yaw < {g['yaw_error']:g}": m["yaw_rate_error"] < g["yaw_error"],
        f"falls < {g['fall_rate']:.0%}": m["fall_rate"] < g["fall_rate"],
        f"length >= {g['episode_fraction']:.0%}": m["mean_episode_length"] >= g["episode_fraction"] * max_len,
    }
    conds["all"] = np.logical_and.reduce(list(conds.values()))
    out = {}
    for name, ok in conds.items():
        i = held_from(ok)
        out[name] = (float(run["env_steps"][i]), float(run["wall_s"][i])) if i is not None else None
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", help="name=path/to/train.csv")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--title", default="")
    p.add_argument("--max-episode-length", type=float, default=1000.0, help="episode length cap [steps]")
    a = p.parse_args()
    runs = {}
    for spec in a.runs:
        name, sep, path = spec.partition("=")
        if not sep:
            raise SystemExit(f"ERROR: run {spec!r}: expected name=path/to/train.csv")
        runs[name] = load(Path(path))

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warploco.atomic import atomic_path

    fig, axes = plt.subplots(2, 3, figsize=(12, 6))
    for ax, (key, label, thr) in zip(axes.flat, CURVES, strict=True):
        for name, run in runs.items():
            ax.plot(run["env_steps"] / 1e6, run[key], label=name, lw=1)
        if thr is not None:
            ax.axhline(thr, color="k", ls="--", lw=0.8)
        ax.set(xlabel="env steps [M]", ylabel=label)
    axes.flat[0].legend()
    if a.title:
        fig.suptitle(a.title)
    fig.tight_layout()
    with atomic_path(a.out) as tmp:
        fig.savefig(tmp, dpi=90, format="png")
    plt.close(fig)

    print(f"wrote {a.out}")
    print("held from then on, 20-iteration rolling mean of the training curve (env steps [M] / training wall [s]):")
    for name, run in runs.items():
        c = crossings(run, a.max_episode_length)
        cells = "  ".join(
            f"{k}: {'not held' if v is None else f'{v[0] / 1e6:.1f} M / {v[1]:.0f} s'}" for k, v in c.items()
        )
        print(f"  {name}: {cells}")


if __name__ == "__main__":
    main()
