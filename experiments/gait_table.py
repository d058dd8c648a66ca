"""How human-like each gait is: one table of rollouts against the retargeted human clips at matched speeds.

    python experiments/gait_table.py --rollout scratch=runs/r_scratch.npz --rollout amass_init=runs/r_amass.npz \\
        --motions runs/lib/default.npz --out gait.json --plot gait.png
    python experiments/gait_table.py --fig2 runs/fig2 --motions runs/fig2/motions.npz --out gait.json --plot

Rows: each ``--rollout`` (``NAME=PATH``, ``NAME=PATH1,PATH2,...`` pooled into one row, or ``PATH``;
``warploco eval --record``); with ``--fig2 FOLDER`` also one row per arm of an ``experiments/fig2.py``
folder, its seeds pooled (each run's newest ``eval/rollout_<updates>.npz``); the human clips of
``--motions`` (every clip of the library; forward-walking strides only, as for the rollouts) and the
parameter-free baseline ``default_pose`` (the H1's standing pose held still: no strides, its joint-angle
distance to the humans and its prior score). Columns per forward-speed bin (``--speed-bins``): strides,
mean speed [m/s], step frequency [Hz], stride length [m], foot clearance [m], double support [-],
arm-swing amplitude [deg], arm phase to the opposite leg [deg] (0: left arm with right leg, as humans),
mean per-joint Wasserstein-1 distance of the joint angles to the human clips' frames of the same bin
[rad] (for the human row: each clip against the other clips, the humans' own spread) and the motion
prior phi (the human clips' frames are in the prior's library: about 1 for them; the env's formula,
``--policy-json``'s prior settings, else the ``paper`` preset's). Definitions: :mod:`warploco.rl.gait`.
The JSON (strict: no NaN) has the rows and every stride; ``--plot`` draws step frequency and stride
length against speed per row.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import sys
from pathlib import Path

log = logging.getLogger("gait_table")

COLUMNS = (
    ("strides", "n", "d"),
    ("speed", "v m/s", ".2f"),
    ("step_freq", "f_step Hz", ".2f"),
    ("stride_len", "stride m", ".3f"),
    ("clearance", "clear m", ".3f"),
    ("double_support", "dbl sup", ".2f"),
    ("arm_amp_deg", "arm amp°", ".1f"),
    ("arm_phase", "arm ph°", "+.0f"),
    ("joint_w1", "W1 rad", ".3f"),
    ("prior_phi", "phi", ".3f"),
)
"""(key, header, format) of the printed table."""


def prior_cfg_of(policy_json: Path | None):
    """The prior settings: a policy sidecar's ``env_cfg.prior``, else the ``paper`` preset's."""
    from warploco.config import PriorCfg
    from warploco.rl import presets

    if policy_json is None:
        return presets.env_preset("paper").prior, "paper preset"
    try:
        d = json.loads(policy_json.read_text())["env_cfg"]["prior"]
        return PriorCfg(**{k: d[k] for k in ("sigma", "joint_weight", "ee_weight", "max_frames")}), str(policy_json)
    except (OSError, KeyError, TypeError, ValueError) as exc:
        raise ValueError(f"{policy_json}: field 'env_cfg.prior': cannot read the prior settings ({exc})") from None


def default_pose_ee():
    """Joint angles (19,) and end effectors (4, 3) (pelvis-relative, heading frame) of the standing pose."""
    from warploco import robot
    from warploco.export.rollout import default_model
    from warploco.rl.gait import _sites_and_contacts

    qpos = robot.standing_qpos()
    sites, _ = _sites_and_contacts(default_model(), qpos[None], 0.0)
    return qpos[7:], sites[0] - qpos[None, 0:3]  # identity root orientation: heading frame = world


def parse_rollouts(items: list[str]) -> list[tuple[str, list[Path]]]:
    """``NAME=PATH[,PATH...]`` or ``PATH`` -> (row name, rollout files)."""
    out = []
    for i, s in enumerate(items):
        name, _, paths = s.partition("=") if "=" in s else (f"rollout{i + 1}", "", s)
        out.append((name, [Path(p) for p in paths.split(",") if p]))
    return out


def fig2_rollouts(folder: Path) -> list[tuple[str, list[Path]]]:
    """(arm, the newest ``eval/rollout_<updates>.npz`` of each of its seeds) of an experiments/fig2.py folder."""
    import re

    path = folder / "fig2.json"
    if not path.is_file():
        raise FileNotFoundError(f"--fig2 {folder}: not an experiments/fig2.py folder (no fig2.json)")
    man = json.loads(path.read_text())
    out = []
    for arm, group in man.get("arms", {}).items():
        files = []
        for s in man.get("seeds", []):
            have = {int(m.group(1)): p for p in (folder / "runs" / group / f"s{s}" / "eval").glob("rollout_*.npz")
                    if (m := re.fullmatch(r"rollout_(\d+)\.npz", p.name))}  # fmt: skip
            if have:
                files.append(have[max(have)])
        if files:
            out.append((arm, files))
        else:
            log.warning("%s: arm %s has no evaluation rollout yet (eval/rollout_<updates>.npz)", folder, arm)
    return out


def fmt(v, spec: str) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "-"
    return format(v, spec)


def format_table(rows: list[dict]) -> str:
    heads = ["row", "bin m/s"] + [h for _, h, _ in COLUMNS]
    w = [max(14, max((len(r["row"]) for r in rows), default=0)), 9] + [max(len(h), 7) for h in heads[2:]]
    lines = ["  ".join(f"{h:<{w[i]}}" if i < 2 else f"{h:>{w[i]}}" for i, h in enumerate(heads))]
    for r in rows:
        cells = [r["row"], f"{r['speed_lo']:.1f}-{r['speed_hi']:.1f}"] + [fmt(r.get(k), f) for k, _, f in COLUMNS]
        lines.append("  ".join(f"{c:<{w[i]}}" if i < 2 else f"{c:>{w[i]}}" for i, c in enumerate(cells)))
    return "\n".join(lines)


def plot(strides_by_row: dict[str, list[dict]], rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from warploco.atomic import atomic_path

    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for (name, sts), color in zip(strides_by_row.items(), colors * 3, strict=False):
        binned = [r for r in rows if r["row"] == name and r["strides"]]
        for ax, key in zip(axes, ("step_freq", "stride_len"), strict=True):
            ax.scatter([s["speed"] for s in sts], [s[key] for s in sts], s=8, alpha=0.35, color=color)
            ax.plot([r["speed"] for r in binned], [r[key] for r in binned], "o-", color=color,
                    label=f"{name} ({len(sts)} strides)")  # fmt: skip
    for ax, lab in zip(axes, ("step frequency [Hz]", "stride length [m]"), strict=True):
        ax.set_xlabel("forward speed [m/s]")
        ax.set_ylabel(lab)
        ax.grid(alpha=0.3)
    axes[0].legend(fontsize=8)
    fig.suptitle("gait vs speed: strides (dots) and speed-bin means (lines)")
    fig.tight_layout()
    with atomic_path(path) as tmp:
        fig.savefig(tmp, dpi=120, format="png")
    plt.close(fig)


def run(a) -> dict:
    from warploco.atomic import write_text_atomic
    from warploco.export.rollout import load_rollout
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.kernels.prior import prior_library
    from warploco.rl import gait as G

    edges = [float(x) for x in a.speed_bins.split(",") if x]
    rollouts = parse_rollouts(a.rollout) + (fig2_rollouts(a.fig2) if a.fig2 is not None else [])
    names = [n for n, _ in rollouts]
    if len(set(names)) != len(names) or "human_clips" in names or "default_pose" in names:
        raise ValueError(f"--rollout/--fig2: row names must differ and not be human_clips/default_pose, got {names}")
    if not rollouts:
        raise ValueError("no rollout: pass --rollout NAME=PATH or --fig2 FOLDER")
    if not a.motions.is_file():
        raise FileNotFoundError(f"--motions {a.motions}: no such file")
    lib = MotionLibrary.load(a.motions)
    cfg, cfg_source = prior_cfg_of(a.policy_json)
    library = prior_library(lib.q, lib.end_effectors_heading(), cfg)
    human = G.series_from_motion_library(lib)
    sources: dict[str, list] = {}
    for name, paths in rollouts:
        sources[name] = [s for p in paths for s in G.series_from_rollout(load_rollout(p), contacts=a.contacts)]
    sources["human_clips"] = human
    rows, strides_by_row = [], {}
    for name, series in sources.items():
        for r in G.bin_measures(series, edges=edges, reference=human, prior_library=library, prior_cfg=cfg):
            rows.append({"row": name, **r})
        strides_by_row[name] = G.all_strides(series)
    for r, loo in zip([r for r in rows if r["row"] == "human_clips"], G.leave_one_out_w1(human, edges), strict=True):
        r["joint_w1"] = loo  # the humans' own spread (each clip against the others), not 0 against themselves
    q0, ee0 = default_pose_ee()
    for r in G.pose_baseline_rows(q0, ee0, reference=human, edges=edges, prior_library=library, prior_cfg=cfg):
        rows.append({"row": "default_pose", **r})
    for r in rows:
        r["arm_amp_deg"] = math.degrees(r["arm_amp"]) if math.isfinite(r["arm_amp"]) else math.nan
    sj = G.strict_json_value
    result = {
        "rollouts": {n: [str(p) for p in ps] for n, ps in rollouts},
        "motions": str(a.motions),
        "human_clips": list(lib.clip_names),
        "speed_bins": edges,
        "contacts": {"rollouts": a.contacts, "human_clips": "kinematic"},
        "prior_cfg": {
            "source": cfg_source,
            "sigma": cfg.sigma,
            "joint_weight": cfg.joint_weight,
            "ee_weight": cfg.ee_weight,
            "max_frames": cfg.max_frames,
        },  # fmt: skip
        "series": {n: len(s) for n, s in sources.items()},
        "rows": [{k: sj(v) for k, v in r.items()} for r in rows],
        "strides": {n: [{k: sj(v) for k, v in s.items()} for s in sts] for n, sts in strides_by_row.items()},
    }
    write_text_atomic(a.out, json.dumps(result, indent=1, allow_nan=False) + "\n")
    if a.plot is not None:
        plot(strides_by_row, rows, a.plot)
    print(f"\n=== gait at matched speeds (contacts: rollouts {a.contacts}, humans kinematic; prior: {cfg_source}) ===")
    print(format_table(rows))
    print(f"wrote {a.out}" + (f" and {a.plot}" if a.plot is not None else ""))
    return result


def main(argv: list[str] | None = None) -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--rollout", action="append", default=[], help="NAME=PATH or PATH of a rollout .npz (repeat)")
    p.add_argument("--rollout2", action="append", default=[], help="a second rollout (same as another --rollout)")
    p.add_argument("--fig2", type=Path, default=None, help="experiments/fig2.py folder: one row per arm")
    p.add_argument("--motions", type=Path, required=True, help="motion library .npz (the human clips)")
    p.add_argument("--out", type=Path, required=True, help="JSON output")
    p.add_argument("--plot", type=Path, nargs="?", const=True, default=None, help="PNG (default: --out with .png)")
    p.add_argument("--speed-bins", default=",".join(str(x) for x in (0.3, 0.7, 1.2, 1.7)), help="bin edges [m/s]")
    p.add_argument("--contacts", choices=("kinematic", "mujoco"), default="kinematic",
                   help="rollout foot contacts: the humans' kinematic rule (default) or C MuJoCo's")  # fmt: skip
    p.add_argument("--policy-json", type=Path, default=None, help="policy sidecar whose prior settings to use")
    a = p.parse_args(argv)
    a.rollout = a.rollout + a.rollout2
    if a.plot is True:
        a.plot = a.out.with_suffix(".png")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        run(a)
    except (ValueError, FileNotFoundError) as exc:  # bad input: one line, exit 2
        log.error("%s", exc)
        sys.exit(2)


if __name__ == "__main__":
    main()
