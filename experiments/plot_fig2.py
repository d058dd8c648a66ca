"""Fig. 2 and its summary from an experiment folder of ``experiments/fig2.py``.

    python experiments/plot_fig2.py runs/fig2 [--out experiments/results/<date>-<card>] [--arms amass_init,scratch]

Writes under ``--out`` (default: the experiment folder)::

    fig2.png           top: training mean return and mean episode length vs env steps, one line per arm:
                       the mean over seeds and its 95 % t-interval (shaded), the 90 %-of-max-length line;
                       bottom: the evaluated checkpoints (held-out seed): episode length [s] and the
                       strict gate (fraction of gate rows passing, mean +- CI over seeds; markers: the
                       fraction of seeds that walk on command)
    fig2_summary.csv   one row per arm (:data:`SUMMARY_FIELDS`)
    fig2_eval.csv      the evaluation table per arm and scenario: mean and 95 % CI over seeds of the
                       newest evaluated checkpoint of each run

How the numbers are computed:

* Curves: each run's ``train.csv`` (one row per PPO iteration); the runs of one arm share the
  protocol, so their rows sit at the same env steps; the arm's curve stops at its shortest run.
* 95 % CI of a mean over n seeds: ``mean +- t(0.975, n - 1) * s / sqrt(n)`` (s: sample standard
  deviation; n = 1 gives no interval, NaN).
* Steps to (a) ``mean_episode_length >= 0.9 * max`` (max = episode_length_s / policy step), (b)
  ``lin_vel_error < 0.25`` m/s (both the first ``train.csv`` row that meets it), (c) "walks on command"
  (the first evaluated checkpoint whose table passes the strict gate (``rl.gate.check_gate``)). A run that
  never meets it is *censored* at its last env steps: it is counted (``reached`` = k/n), and the arm's
  mean is then a lower bound, written ``> mean`` with no interval.
* Ratio scratch / amass_init of steps to a threshold: the ratio of geometric means,
  ``exp(mean(log s_scratch) - mean(log s_amass))``, with a Welch t-interval on the difference of the
  log means (Welch-Satterthwaite degrees of freedom), exponentiated. Censored scratch runs make it a
  lower bound (``> r``), censored amass_init runs an upper bound (``< r``), both: not estimable;
  bounds carry no interval.
"""

from __future__ import annotations

import argparse
import csv
import json
import logging
import math
from pathlib import Path

import numpy as np

from warploco.atomic import atomic_path
from warploco.rl.evaluate import CURVE_THRESHOLDS

log = logging.getLogger("plot_fig2")

THRESHOLDS = ("a_episode_length", "b_vel_error", "c_walks_on_command")
"""The three steps-to-threshold measures (see the module docstring)."""
EPISODE_FRACTION = CURVE_THRESHOLDS["episode_fraction"]
VEL_ERROR = CURVE_THRESHOLDS["vel_error"]
EVAL_METRICS = ("vel_error", "yaw_error", "hand_error", "fall_rate", "episode_length_s", "foot_slip", "action_rate")
SUMMARY_FIELDS = (
    ["arm", "runs", "seeds", "budget_env_steps", "min_env_steps_done"]
    + [f"{t}_{k}" for t in THRESHOLDS for k in ("mean", "ci95", "reached", "text", "ratio_scratch_over_amass")]
    + [f"final_{m}_{k}" for m in ("return", "episode_length") for k in ("mean", "ci95")]
    + [f"eval_{m}_{k}" for m in EVAL_METRICS for k in ("mean", "ci95")]
)
"""Columns of ``fig2_summary.csv``."""


# ------------------------------------------------------------------------------------------------
# Statistics


def t_cdf(x: float, df: float) -> float:
    """Student-t CDF (numerical integration of the density; df may be fractional)."""
    if x < 0:
        return 1.0 - t_cdf(-x, df)
    c = math.exp(math.lgamma((df + 1) / 2) - math.lgamma(df / 2)) / math.sqrt(df * math.pi)
    u = np.linspace(0.0, math.atan(x), 4001)  # x = tan(u) tames the heavy tail
    t = np.tan(u)
    f = c * (1 + t**2 / df) ** (-(df + 1) / 2) / np.cos(u) ** 2
    h = u[1] - u[0]
    simpson = h / 3 * (f[0] + f[-1] + 4 * f[1:-1:2].sum() + 2 * f[2:-1:2].sum())
    return 0.5 + float(simpson)


def t_ppf(p: float, df: float) -> float:
    """Student-t quantile by bisection on :func:`t_cdf` (0.5 < p < 1)."""
    if not 0.5 < p < 1 or not df > 0:
        raise ValueError(f"t_ppf: need 0.5 < p < 1 and df > 0, got p={p}, df={df}")
    lo, hi = 0.0, 1.0
    while t_cdf(hi, df) < p:
        lo, hi = hi, hi * 2
    for _ in range(60):
        mid = (lo + hi) / 2
        lo, hi = (mid, hi) if t_cdf(mid, df) < p else (lo, mid)
    return (lo + hi) / 2


def mean_ci(values) -> tuple[float, float]:
    """(mean, half-width of the 95 % t-interval) over the finite values; half-width NaN for n < 2."""
    v = np.asarray([x for x in values if x is not None and np.isfinite(x)], dtype=float)
    if v.size == 0:
        return math.nan, math.nan
    if v.size < 2:
        return float(v.mean()), math.nan
    return float(v.mean()), t_ppf(0.975, v.size - 1) * float(v.std(ddof=1)) / math.sqrt(v.size)


def steps_to(steps, ok) -> float | None:
    """The first env steps at which ``ok`` holds (None: never, censored)."""
    hit = np.flatnonzero(np.asarray(ok, dtype=bool))
    return float(np.asarray(steps)[hit[0]]) if hit.size else None


def held_from(ok) -> int | None:
    """Index of the first entry from which ``ok`` holds at every later one (None: not at the end)."""
    ok = np.asarray(ok, dtype=bool)
    bad = np.flatnonzero(~ok)
    i = 0 if bad.size == 0 else int(bad[-1]) + 1
    return i if i < ok.size else None


def censored_mean(reached: list[float | None], censor_at: list[float]) -> dict:
    """Arm statistic of steps to a threshold: mean, ci95 (NaN if any run is censored), reached k/n and a
    text (``mean +- ci`` or ``> mean`` with censored runs at their censoring value)."""
    n, k = len(reached), sum(r is not None for r in reached)
    vals = [r if r is not None else c for r, c in zip(reached, censor_at, strict=True)]
    m, ci = mean_ci(vals)
    if k < n:
        return {"mean": m, "ci95": math.nan, "reached": f"{k}/{n}", "text": f"> {m:.4g} ({k}/{n} reached)"}
    text = f"{m:.4g}" + ("" if math.isnan(ci) else f" +- {ci:.3g}")
    return {"mean": m, "ci95": ci, "reached": f"{k}/{n}", "text": text}


def ratio_ci(num: list[float | None], den: list[float | None], num_cens: list[float], den_cens: list[float]) -> str:
    """``num / den`` as a ratio of geometric means with a Welch 95 % interval on the log scale (see the
    module docstring), as text; censored values make it a bound."""
    if not num or not den:
        return ""
    cn, cd = any(x is None for x in num), any(x is None for x in den)
    if cn and cd:
        return "not estimable (both censored)"
    a = np.log([x if x is not None else c for x, c in zip(num, num_cens, strict=True)])
    b = np.log([x if x is not None else c for x, c in zip(den, den_cens, strict=True)])
    r = math.exp(a.mean() - b.mean())
    if cn or cd:
        return f"{'>' if cn else '<'} {r:.3g}"
    if len(a) < 2 or len(b) < 2:
        return f"{r:.3g}"
    va, vb = a.var(ddof=1) / len(a), b.var(ddof=1) / len(b)
    se = math.sqrt(va + vb)
    if se == 0:
        return f"{r:.3g} [{r:.3g}, {r:.3g}]"
    df = (va + vb) ** 2 / (va**2 / (len(a) - 1) + vb**2 / (len(b) - 1))
    h = t_ppf(0.975, df) * se
    return f"{r:.3g} [{math.exp(math.log(r) - h):.3g}, {math.exp(math.log(r) + h):.3g}]"


def window_rate(runs: list[tuple[list[dict], float]], warmup: int) -> tuple[float, float]:
    """Aggregate env steps/s of runs over the window in which all of them trained, past ``warmup``
    iterations each: ``(steps/s, window [s])``. ``runs``: (train.csv rows, unix time training ended);
    a row's time is ``t_end - (wall_s of the last row - wall_s of the row)``."""
    curves = []
    for rows, t_end in runs:
        wall = np.array([float(r["wall_s"]) for r in rows])
        curves.append((t_end - (wall[-1] - wall), np.array([float(r["env_steps"]) for r in rows])))
    w0 = max(t[min(warmup, len(t) - 1)] for t, _ in curves)
    w1 = min(t[-1] for t, _ in curves)
    if w1 <= w0:
        return math.nan, 0.0
    steps = sum(np.interp(w1, t, s) - np.interp(w0, t, s) for t, s in curves)
    return float(steps / (w1 - w0)), float(w1 - w0)


def stops_rising(rates: list[tuple[int, float]], gain: float = 0.05) -> int | None:
    """The concurrency after which aggregate throughput stops rising: walking up ``(runs, env steps/s)``
    (ascending runs), the last count before the first one that gains less than ``gain`` (None: no rates)."""
    best = rates[0] if rates else None
    for r in rates[1:]:
        if not r[1] > (1 + gain) * best[1]:
            break
        best = r
    return best[0] if best else None


# ------------------------------------------------------------------------------------------------
# Reading runs


def read_csv(path: Path) -> list[dict]:
    if not path.exists():
        return []
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _num(v) -> float:
    """A CSV cell as a float; an empty cell (a metric that does not apply, e.g. a scenario row's
    ``episode_length_s`` in the strict table) or a missing column is NaN."""
    return float(v) if v not in ("", None) else math.nan


def column(rows: list[dict], key: str) -> np.ndarray:
    return np.array([_num(r.get(key)) for r in rows])


def max_episode_steps(run: Path) -> float:
    """Episode length limit of a run [policy steps], from its ``config.json``."""
    path = run / "config.json"
    try:
        env = json.loads(path.read_text())["train"]["env"]
        return env["terminations"]["episode_length_s"] / (env["sim"]["dt"] * env["sim"]["decimation"])
    except (OSError, KeyError, ValueError) as exc:
        raise ValueError(f"{path}: field 'train.env.terminations/sim': cannot read the episode length ({exc})") from exc


def load_run(run: Path, budget: float) -> dict | None:
    """One run's curves and thresholds (None: no ``train.csv`` row yet)."""
    rows = read_csv(run / "train.csv")
    if not rows:
        return None
    missing = {"env_steps", "mean_return", "mean_episode_length", "lin_vel_error"} - set(rows[0])
    if missing:
        raise ValueError(f"{run / 'train.csv'}: missing column(s) {sorted(missing)}")
    steps = column(rows, "env_steps")
    length = column(rows, "mean_episode_length")
    evals = read_csv(run / "eval" / "evals.csv")
    ev_steps = column(evals, "env_steps") if evals else np.zeros(0)
    walks = column(evals, "walks_on_command") > 0.5 if evals else np.zeros(0, bool)
    last_eval = int(evals[-1]["updates"]) if evals else None
    return {
        "steps": steps,
        "return": column(rows, "mean_return"),
        "length": length,
        "done": float(steps[-1]),
        "censor": {
            "a_episode_length": float(steps[-1]),
            "b_vel_error": float(steps[-1]),
            "c_walks_on_command": float(ev_steps[-1]) if len(ev_steps) else float(steps[-1]),
        },
        "reach": {
            "a_episode_length": steps_to(steps, length >= EPISODE_FRACTION * max_episode_steps(run)),
            "b_vel_error": steps_to(steps, column(rows, "lin_vel_error") < VEL_ERROR),
            "c_walks_on_command": steps_to(ev_steps, walks),
        },
        "eval_table": read_csv(run / "eval" / f"eval_{last_eval}.csv") if last_eval is not None else [],
        "eval_steps": ev_steps,
        "eval_length": column(evals, "episode_length_s") if evals else np.zeros(0),
        "gate_frac": column(evals, "gate_pass_frac") if evals else np.zeros(0),
        "walks": walks.astype(float),
        "budget": budget,
    }


def load_experiment(folder: Path, arms: list[str] | None) -> tuple[dict, dict[str, list[dict]]]:
    """(manifest, arm -> its runs) of an experiment folder."""
    path = folder / "fig2.json"
    if not path.exists():
        raise FileNotFoundError(f"{path}: not an experiments/fig2.py folder (no fig2.json)")
    man = json.loads(path.read_text())
    chosen = arms or list(man["arms"])
    unknown = [a for a in chosen if a not in man["arms"]]
    if unknown:
        raise ValueError(f"{path}: field 'arms' has no {unknown} (ran: {', '.join(man['arms'])})")
    out = {}
    for arm in chosen:
        runs = [load_run(folder / "runs" / man["arms"][arm] / f"s{s}", man["budget"]) for s in man["seeds"]]
        out[arm] = [r for r in runs if r is not None]
    return man, out


# ------------------------------------------------------------------------------------------------
# Summary and figure


def arm_curve(runs: list[dict], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean, ci95) of ``key`` over an arm's runs, up to its shortest run."""
    n = min(len(r["steps"]) for r in runs)
    vals = np.stack([r[key][:n] for r in runs])
    stats = [mean_ci(vals[:, i]) for i in range(n)]
    return runs[0]["steps"][:n], np.array([s[0] for s in stats]), np.array([s[1] for s in stats])


def arm_eval_curve(runs: list[dict], key: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(env steps, mean, ci95) of an evaluated-checkpoint series over an arm's runs, up to its shortest."""
    have = [r for r in runs if len(r["eval_steps"])]
    if not have:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    n = min(len(r["eval_steps"]) for r in have)
    vals = np.stack([r[key][:n] for r in have])
    stats = [mean_ci(vals[:, i]) for i in range(n)]
    return have[0]["eval_steps"][:n], np.array([s[0] for s in stats]), np.array([s[1] for s in stats])


def summarize(man: dict, arms: dict[str, list[dict]]) -> tuple[list[dict], list[dict]]:
    """(summary rows, eval-table rows); see the module docstring."""
    rows, eval_rows = [], []
    for arm, runs in arms.items():
        row = {"arm": arm, "runs": len(runs), "seeds": len(man["seeds"]), "budget_env_steps": man["budget"]}
        row["min_env_steps_done"] = min((r["done"] for r in runs), default=math.nan)
        for t in THRESHOLDS:
            stat = censored_mean([r["reach"][t] for r in runs], [r["censor"][t] for r in runs]) if runs else {}
            row.update({f"{t}_{k}": v for k, v in stat.items()})
            if arm == "scratch" and "amass_init" in arms:
                ref = arms["amass_init"]
                row[f"{t}_ratio_scratch_over_amass"] = ratio_ci(
                    [r["reach"][t] for r in runs], [r["reach"][t] for r in ref],
                    [r["censor"][t] for r in runs], [r["censor"][t] for r in ref],
                )  # fmt: skip
        for m, key in (("return", "return"), ("episode_length", "length")):
            row[f"final_{m}_mean"], row[f"final_{m}_ci95"] = mean_ci([r[key][-1] for r in runs])
        tables = [r["eval_table"] for r in runs if r["eval_table"]]
        for scen in [t["scenario"] for t in tables[0]] if tables else []:
            per = [next((x for x in t if x["scenario"] == scen), None) for t in tables]
            er = {"arm": arm, "scenario": scen, "runs": len(tables)}
            for m in EVAL_METRICS:
                er[f"{m}_mean"], er[f"{m}_ci95"] = mean_ci([_num(p.get(m)) for p in per if p is not None])
                if scen == "all":
                    row[f"eval_{m}_mean"], row[f"eval_{m}_ci95"] = er[f"{m}_mean"], er[f"{m}_ci95"]
            eval_rows.append(er)
        rows.append(row)
    return rows, eval_rows


def plot(arms: dict[str, list[dict]], max_len: float, path: Path, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, grid = plt.subplots(2, 2, figsize=(11, 8))
    axes = grid.ravel()
    for (arm, runs), color in zip(arms.items(), plt.rcParams["axes.prop_cycle"].by_key()["color"] * 3, strict=False):
        if not runs:
            continue
        for ax, key, curve in zip(axes, ("return", "length", "eval_length", "gate_frac"), (arm_curve,) * 2
                                  + (arm_eval_curve,) * 2, strict=True):  # fmt: skip
            x, m, ci = curve(runs, key)
            ax.plot(x / 1e6, m, color=color, marker="." if curve is arm_eval_curve else None,
                    label=f"{arm} (n={len(runs)})")  # fmt: skip
            ax.fill_between(x / 1e6, m - np.nan_to_num(ci), m + np.nan_to_num(ci), color=color, alpha=0.25, lw=0)
        x, walks, _ = arm_eval_curve(runs, "walks")
        axes[3].plot(x / 1e6, walks, color=color, ls="none", marker="s", mfc="none", label=f"{arm}: seeds walking")
    axes[1].axhline(
        EPISODE_FRACTION * max_len, color="k", ls="--", lw=0.8, label=f"{100 * EPISODE_FRACTION:.0f} % of max length"
    )
    labels = ("mean return (training)", "mean episode length [policy steps] (training)",
              "eval episode length [s] (held-out seed)", "strict gate: fraction of rows passing")  # fmt: skip
    for ax, lab in zip(axes, labels, strict=True):
        ax.set_xlabel("env steps [M]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[3].set_ylim(-0.05, 1.05)
    axes[1].legend(fontsize=8)
    axes[3].legend(fontsize=7)
    fig.suptitle(title + "  (mean ± 95 % t-interval over seeds)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120)
    plt.close(fig)


def write_csv(path: Path, rows: list[dict], fields: list[str]) -> None:
    """Atomic CSV write (temp file + rename); creates the folder."""
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=fields, extrasaction="ignore")
        w.writeheader()
        w.writerows(rows)


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", type=Path, help="experiment folder of experiments/fig2.py")
    p.add_argument("--out", type=Path, default=None, help="where the PNG and CSVs go (default: the folder)")
    p.add_argument("--arms", type=lambda s: [x for x in s.split(",") if x], default=None)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    man, arms = load_experiment(a.folder, a.arms)
    if not any(arms.values()):
        raise ValueError(f"{a.folder}: no run has a train.csv row yet; nothing to plot")
    out = a.out or a.folder
    out.mkdir(parents=True, exist_ok=True)
    rows, eval_rows = summarize(man, arms)
    some_run = a.folder / "runs" / next(man["arms"][k] for k, v in arms.items() if v) / f"s{man['seeds'][0]}"
    card = man["jobs"][-1]["card"] if man.get("jobs") else "?"
    plot(arms, max_episode_steps(some_run), out / "fig2.png", f"Fig. 2 on {card}")
    write_csv(out / "fig2_summary.csv", rows, SUMMARY_FIELDS)
    efields = ["arm", "scenario", "runs"] + [f"{m}_{k}" for m in EVAL_METRICS for k in ("mean", "ci95")]
    write_csv(out / "fig2_eval.csv", eval_rows, efields)
    print(f"\n=== Fig. 2 summary ({card}; budget {man['budget']:,} env steps; steps to threshold) ===")
    heads = [f"(a) length >= {100 * EPISODE_FRACTION:.0f} %", f"(b) vel err < {VEL_ERROR:g}", "(c) walks on command"]
    print(f"{'arm':<12} {'runs':>4}  " + " ".join(f"{h:<28}" for h in heads))
    for r in rows:
        cells = [str(r.get(f"{t}_text", "")) for t in THRESHOLDS]
        print(f"{r['arm']:<12} {r['runs']:>4}  " + " ".join(f"{c:<28}" for c in cells))
        ratios = [r.get(f"{t}_ratio_scratch_over_amass") for t in THRESHOLDS]
        if any(ratios):
            print(f"{'  ratio':<12} {'':>4}  " + " ".join(f"{c or '':<28}" for c in ratios))
    print(f"wrote {out / 'fig2.png'}, {out / 'fig2_summary.csv'}, {out / 'fig2_eval.csv'}")


if __name__ == "__main__":
    try:
        main()
    except (ValueError, FileNotFoundError) as exc:  # bad input: one line, exit 2
        log.error("%s", exc)
        raise SystemExit(2) from None
