"""`warploco demo`: the whole pipeline on the embedded default motion set, at CPU smoke size.

Stages (a progress line each; everything lands in ``out``, ``summary.json`` last, atomically):

1. assets     the committed H1 assets match the parameter table
2. motions    synthetic AMASS-format clips + the committed CMU BVH clips -> retargeted motion
              library (per-clip quality table)
3. pretrain   eq. 1 pretraining on the library (+ DAgger rounds) -> ``actor.pt``
4. train      PPO (``tiny`` preset, motion prior from the library) from scratch and from ``actor.pt``
5. eval       both checkpoints on the seeded goal schedule (metrics tables); a rollout is recorded
6. plot       training curves of both runs (``curves.png``)
7. usd        the rollout as a time-sampled USD stage
8. video      the rollout as an MP4 (offscreen MuJoCo; skipped with the reason when no GL backend)
9. policy     ONNX + TorchScript + JSON sidecar of the from-``actor.pt`` policy

The sizes are small enough for 2 CPU cores; nothing here is a training result (the policies of a
few PPO iterations do not walk): GPU training is ``warploco train --preset paper``.
"""

from __future__ import annotations

import json
import logging
import time
from dataclasses import dataclass
from pathlib import Path

log = logging.getLogger(__name__)

STAGES = ("assets", "motions", "pretrain", "train", "eval", "plot", "usd", "video", "policy")
OPEN_BY_NAME = {
    "motion_lib.npz": "warploco.imitation.motion_lib.MotionLibrary.load (warploco train --motions)",
    "rollout.npz": "warploco.export.rollout.load_rollout (warploco video / export-usd)",
    "actor.pt": "torch.load(path, weights_only=True): a pretrained actor (warploco train --init)",
    "policy.pt": "torch.jit.load (TorchScript; observation normalisation inside)",
}
"""How to open a file, by name (before :data:`OPEN_WITH`, by suffix)."""
OPEN_WITH = {
    ".npz": "numpy.load",
    ".pt": "warploco.rl.checkpoint.load_checkpoint (warploco eval --checkpoint, --resume its folder)",
    ".csv": "any spreadsheet / pandas",
    ".png": "an image viewer",
    ".usda": "usdview (or pxr.Usd.Stage.Open)",
    ".mp4": "a video player",
    ".onnx": "onnxruntime (policy.json: layout and scales)",
    ".json": "a text editor",
}


@dataclass(kw_only=True)
class DemoCfg:
    """Sizes of the demo (the defaults fit in a few minutes on 2 CPU cores)."""

    num_envs: int = 32
    """Training envs."""
    train_iterations: int = 30
    """PPO iterations per run."""
    pretrain_epochs: int = 60
    pretrain_relinearise_rounds: int = 2
    """``PretrainCfg.relinearise_rounds``."""
    pretrain_pairs_per_clip: int | None = None
    """``PretrainCfg.max_pairs_per_clip`` (None: every pair of every clip)."""
    dagger_rounds: int = 1
    dagger_envs: int = 16
    eval_envs: int = 9
    eval_horizon_s: float = 4.0
    video: bool = True


def run(*, device: str | None, out: Path, seed: int = 0, cfg: DemoCfg | None = None) -> dict:
    """Run the demo; returns the summary that is also written to ``out/summary.json``."""
    from warploco import assets
    from warploco.atomic import write_text_atomic
    from warploco.imitation.default_set import build_default_library
    from warploco.warp_setup import resolve_device

    cfg = cfg or DemoCfg()
    for name in ("num_envs", "train_iterations", "eval_envs", "pretrain_epochs", "dagger_envs"):
        if getattr(cfg, name) <= 0:
            raise ValueError(f"demo: {name} must be > 0, got {getattr(cfg, name)}")
    for name in ("dagger_rounds", "pretrain_relinearise_rounds"):
        if getattr(cfg, name) < 0:
            raise ValueError(f"demo: {name} must be >= 0, got {getattr(cfg, name)}")
    if cfg.pretrain_pairs_per_clip is not None and cfg.pretrain_pairs_per_clip < 1:
        raise ValueError(f"demo: pretrain_pairs_per_clip must be >= 1, got {cfg.pretrain_pairs_per_clip}")
    if not cfg.eval_horizon_s > 0:
        raise ValueError(f"demo: eval_horizon_s must be > 0 s, got {cfg.eval_horizon_s}")
    device = resolve_device(device)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    summary: dict = {"device": device, "stages": {}}
    t0 = time.perf_counter()
    n = len(STAGES)

    kernels = _KernelCache()

    def stage(k: int, msg: str) -> None:
        summary["stages"][STAGES[k]] = round(time.perf_counter() - t0, 1)
        print(f"[{k + 1}/{n}] {STAGES[k]:<9} {msg}  ({time.perf_counter() - t0:.0f} s){kernels.note()}", flush=True)
        if k + 1 < n:
            kernels.announce(STAGES[k + 1])

    kernels.announce(STAGES[0])
    stale = assets.stale_assets()
    summary["assets_up_to_date"] = not stale
    stage(0, "committed H1 assets match robot.py" if not stale else f"OUT OF DATE: {stale}")

    lib_path = build_default_library(out / "motion_lib.npz", device=device, seed=seed)
    report = json.loads(lib_path.with_suffix(".report.json").read_text())
    summary["retarget"] = report.get("summary", {})
    stage(1, f"motion library {lib_path} ({summary['retarget'].get('clips', '?')} clips)")

    actor = _pretrain(lib_path, out / "actor.pt", cfg, device=device, seed=seed)
    summary["pretrain"] = actor
    stage(
        2,
        f"actor.pt: L_imit (train) {actor['loss_first']:.3g} -> {actor['loss_last']:.3g}, held-out clips "
        f"{actor['loss_heldout_last']:.3g}",
    )

    runs = {}
    for name, init in (("scratch", None), ("init", out / "actor.pt")):
        runs[name] = _train(out / f"train_{name}", lib_path, init, cfg, device=device, seed=seed)
    summary["train"] = {k: {"env_steps": r.env_steps, "checkpoint": str(r.checkpoint)} for k, r in runs.items()}
    stage(3, ", ".join(f"{k}: {r.env_steps} env steps" for k, r in runs.items()))

    from warploco.rl import evaluate as ev

    tables = {}
    for name, r in runs.items():
        res = ev.evaluate(
            r.checkpoint,
            num_envs=cfg.eval_envs,
            horizon_s=cfg.eval_horizon_s,
            device=device,  # the eval seed: held out, derived from the training seed
            motions=lib_path,
            out_csv=out / f"eval_{name}.csv",
            record=out / "rollout.npz" if name == "init" else None,
        )
        tables[name] = res.table
        print(f"eval ({name}):\n{ev.format_table(res.table)}")
    summary["eval"] = tables
    stage(4, "eval_scratch.csv, eval_init.csv, rollout.npz")

    _plot({k: r.run_dir / "train.csv" for k, r in runs.items()}, out / "curves.png")
    stage(5, "curves.png")

    from warploco.export.rollout import load_rollout
    from warploco.export.usd import export_usd

    rollout = load_rollout(out / "rollout.npz")
    export_usd(rollout, out / "rollout.usda")
    stage(6, "rollout.usda")

    summary["video"] = _video(out / "rollout.npz", out / "rollout.mp4", enabled=cfg.video)
    stage(7, summary["video"])

    from warploco.export.policy import export_policy

    exp = export_policy(runs["init"].checkpoint, out / "policy.onnx")
    summary["policy"] = [str(p) for p in exp.paths()]
    stage(8, "policy.onnx, policy.pt, policy.json")

    summary["wall_s"] = time.perf_counter() - t0
    summary["artefacts"] = _artefacts(out)
    write_text_atomic(out / "summary.json", json.dumps(summary, indent=2, default=str) + "\n")
    print(f"\ndemo done in {summary['wall_s']:.0f} s on {device}; wrote:")
    for a in summary["artefacts"]:
        print(f"  {a['path']:<48} {a['bytes'] / 1e6:8.2f} MB   open with {a['open_with']}")
    return summary


class _KernelCache:
    """Says when Warp compiles kernels: before a stage that uses Warp while the kernel cache is empty
    (a first run), and after each stage how many kernel modules it compiled into the cache."""

    WARP_STAGES = ("motions", "pretrain", "train", "eval")

    def __init__(self) -> None:
        from warploco.warp_setup import warp_cache_dir

        self.dir = warp_cache_dir()
        self.count = self._modules()

    def _modules(self) -> int:
        return sum(1 for p in self.dir.glob("*/wp_*")) if self.dir.is_dir() else 0

    def announce(self, stage: str) -> None:
        if stage in self.WARP_STAGES and self.count == 0:
            print(f"      (the Warp kernel cache {self.dir} is empty: compiling kernels first, once)", flush=True)

    def note(self) -> str:
        now = self._modules()
        new, self.count = now - self.count, now
        return f"  [compiled {new} Warp kernel modules into {self.dir}]" if new > 0 else ""


def _train_progress(name: str):
    """One line per training run: rewritten after every update on a terminal, printed once otherwise."""
    import sys

    tty = sys.stdout.isatty()

    def show(runner, row) -> None:
        last = runner.updates >= runner._learn_end or runner.stopped is not None
        if not (tty or last):
            return
        line = (
            f"      train {name}: update {runner.updates}/{runner._learn_end}, {row['env_steps']} env steps, "
            f"return {row['mean_return']:.3g}, falls {row['fall_rate']:.2f}"
        )
        print(("\r" if tty else "") + line, end="\n" if last else "", flush=True)

    return show


def _pretrain(lib_path: Path, out: Path, cfg: DemoCfg, *, device: str, seed: int) -> dict:
    from warploco.imitation import dagger as _dagger
    from warploco.imitation import pretrain as _pre

    pcfg = _pre.PretrainCfg(epochs=cfg.pretrain_epochs, relinearise_rounds=cfg.pretrain_relinearise_rounds,
                            max_pairs_per_clip=cfg.pretrain_pairs_per_clip, seed=seed)  # fmt: skip
    dcfg = _dagger.DaggerCfg(rounds=cfg.dagger_rounds, num_envs=cfg.dagger_envs, epochs=5, horizon_s=1.0, seed=seed)
    import logging

    quiet = [logging.getLogger(n) for n in ("warploco.imitation.pretrain", "warploco.imitation.dagger")]
    levels = [lg.level for lg in quiet]
    for lg in quiet:  # one stage line, not a line per epoch
        lg.setLevel(logging.WARNING)
    try:
        res, _ = _dagger.run(lib_path, out, pcfg, dcfg, preset="tiny", device=device, progress=False)
    finally:
        for lg, lv in zip(quiet, levels, strict=True):
            lg.setLevel(lv)
    ref = [h for h in res.log.history if h["stage"] == "reference"]  # eq. 1 on the reference pairs (epoch 0 on)
    first, last = ref[0]["train"]["total"], ref[-1]["train"]["total"]
    held = ref[-1].get("heldout", {}).get("total")
    return {"loss_first": first, "loss_last": last, "loss_heldout_last": held, "path": str(out)}


def _train(run_dir: Path, lib_path: Path, init: Path | None, cfg: DemoCfg, *, device: str, seed: int):
    from warploco.rl import presets
    from warploco.rl import train as tr

    tc = presets.get_preset("tiny")
    tc.num_envs = cfg.num_envs
    tc.max_env_steps = cfg.train_iterations * cfg.num_envs * tc.runner.num_steps_per_env
    tc.runner.save_interval = cfg.train_iterations
    if run_dir.exists():
        import shutil

        shutil.rmtree(run_dir)  # the demo starts afresh each time
    return tr.train(
        tc,
        run_dir=run_dir,
        motions=lib_path,
        init=init,
        device=device,
        seed=seed,
        progress=_train_progress(run_dir.name),
    )


def _plot(csvs: dict[str, Path], out: Path) -> None:
    import csv

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(9, 3.5))
    for name, path in csvs.items():
        rows = list(csv.DictReader(open(path)))
        x = [int(r["env_steps"]) for r in rows]
        axes[0].plot(x, [float(r["mean_return"]) for r in rows], label=name)
        axes[1].plot(x, [float(r["mean_episode_length"]) for r in rows], label=name)
    axes[0].set(xlabel="env steps", ylabel="mean return")
    axes[1].set(xlabel="env steps", ylabel="mean episode length [steps]")
    axes[0].legend()
    fig.suptitle("warploco demo (tiny preset, CPU): not a training result")
    fig.tight_layout()
    from warploco.atomic import atomic_path

    with atomic_path(out) as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _video(rollout: Path, out: Path, *, enabled: bool) -> str:
    if not enabled:
        return "video: skipped (disabled)"
    from warploco.export.video import NoGLBackendError, render_video

    try:
        render_video(rollout, out)
    except NoGLBackendError as exc:
        log.warning("video skipped: %s", exc)
        return f"video: skipped ({exc})"
    return "rollout.mp4"


def _artefacts(out: Path) -> list[dict]:
    rows = []
    for p in sorted(out.rglob("*")):
        if p.is_file() and p.suffix in OPEN_WITH and "events" not in p.name and p.parent.name != "git":
            how = OPEN_BY_NAME.get(p.name, OPEN_WITH[p.suffix])
            rows.append({"path": str(p), "bytes": p.stat().st_size, "open_with": how})
    return rows
