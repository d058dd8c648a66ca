"""`warploco` Imitation-stage subcommands (pretrain, ...). Each is a typed function; tyro builds its parser."""

from __future__ import annotations

import logging
import math
from pathlib import Path

log = logging.getLogger("warploco")


def pretrain(
    motions: Path,
    out: Path,
    dagger: int = 0,
    device: str | None = None,
    epochs: int = 60,
    batch_size: int = 512,
    learning_rate: float = 1.0e-4,
    holdout: list[str] = [],  # noqa: B006 (tyro default)
    dagger_envs: int = 64,
    dagger_epochs: int = 20,
    dagger_horizon: float = 2.0,
    closed_loop_envs: int = 0,
    closed_loop_horizon: float = 4.0,
    seed: int = 0,
    progress: bool = True,
    preset: str = "paper",
    noise_copies: int = 0,
) -> None:
    """Pretrain the actor on a motion library with eq. 1 on the state the action produces (the policy step
    differentiated through C MuJoCo, linearised around dynamics labels), optionally with DAgger rounds
    (corrective expert) in the batched env; write OUT (actor.pt) and OUT's .report.json, print the losses.

    Args:
        motions: Motion library (.npz, `warploco retarget`).
        out: Actor checkpoint to write (.pt); with --dagger, the pre-DAgger actor goes to OUT_reference.pt.
        dagger: DAgger rounds (closed-loop rollouts from reference states, corrective labels, aggregated).
        device: `cpu`, `cuda:0`, ... (default: CUDA when present, else CPU).
        epochs: Epochs over the reference pairs.
        batch_size: Pairs per optimiser step.
        learning_rate: Peak Adam learning rate (cosine schedule; the actor starts as q_t + dt qd_t).
        holdout: Clip names kept out of training (default: a seeded 20 % of the clips).
        dagger_envs: Parallel envs per DAgger round.
        dagger_epochs: Retraining epochs after each DAgger round.
        dagger_horizon: Rollout length of a DAgger round [s].
        closed_loop_envs: If > 0, measure the closed-loop table (`warploco track`'s) on held-out clips.
        closed_loop_horizon: Closed-loop horizon per env [s].
        seed: Random seed (split, initialisation, batches, start frames).
        progress: Show progress bars.
        preset: Training preset whose actor network and observation/action settings the actor must
            match (`warploco train --preset P --init actor.pt`).
        noise_copies: Perturbed copies of every training reference state, labelled by the corrective expert
            (default 0: they raise the held-out eq. 1 loss, experiments/results/issue17_heldout_cpu.json).
    """
    from warploco.imitation import closed_loop
    from warploco.imitation import dagger as _dagger
    from warploco.imitation import pretrain as _pre
    from warploco.warp_setup import resolve_device

    if Path(out).suffix != ".pt":
        raise ValueError(f"--out {out}: the actor checkpoint must be a .pt file")
    from warploco.rl.resources import check_output_file

    check_output_file(out)  # before the pretraining, not after it (issue 22)
    for name, v in (("epochs", epochs), ("batch-size", batch_size), ("dagger-envs", dagger_envs)):
        if v < 1:
            raise ValueError(f"--{name} must be >= 1, got {v}")
    if dagger < 0 or closed_loop_envs < 0 or noise_copies < 0:
        raise ValueError("--dagger, --closed-loop-envs and --noise-copies must be >= 0")
    device = resolve_device(device)
    cfg = _pre.PretrainCfg(
        epochs=epochs,
        batch_size=batch_size,
        learning_rate=learning_rate,
        holdout_clips=tuple(holdout),
        seed=seed,
        noise_copies=noise_copies,
    )
    dcfg = _dagger.DaggerCfg(
        rounds=dagger, num_envs=dagger_envs, epochs=dagger_epochs, horizon_s=dagger_horizon, seed=seed
    )
    ccfg = None
    if closed_loop_envs > 0:
        ccfg = closed_loop.ClosedLoopCfg(num_envs=closed_loop_envs, horizon_s=closed_loop_horizon, seed=seed)
    res, report = _dagger.run(
        motions, out, cfg, dcfg, preset=preset, device=device, closed_loop_cfg=ccfg, progress=progress
    )
    hist = res.log.history
    first, last_ref = hist[0], [h for h in hist if h["stage"] == "reference"][-1]
    print(_loss_table(first, last_ref, hist[-1] if dagger > 0 else None))
    print(_pre.format_loss_table(res.loss_table))
    if "closed_loop" in report:
        title = f"closed loop on held-out clips {res.heldout_clips} ({device})"
        print(closed_loop.format_table(report["closed_loop"], title=title))


def track(
    actor: Path,
    motions: Path,
    out: Path,
    engine: str = "warp",
    num_envs: int = 64,
    horizon: float = 10.0,
    device: str | None = None,
    seed: int = 0,
    start_noise: float = 0.02,
    clips: list[str] = [],  # noqa: B006 (tyro default)
) -> None:
    """Closed-loop tracking table of an actor on a motion library, per clip kind (CMU BVH, AMASS,
    synthetic): rows zero_action, replay (PD to the reference), extrapolate (q + dt qd as an actor) and
    the actor; survival (mean, median, fraction that finishes, up to --horizon s) and joint / end-effector /
    root errors over all steps with the state at a fall held. Prints the table, writes OUT (.json).

    Args:
        actor: Actor file (`warploco pretrain --out actor.pt`; any file `warploco train --init` accepts).
        motions: Motion library (.npz); every clip is used.
        out: Table to write (.json, rows under `rows`).
        engine: `warp` (the MuJoCo Warp env) or `mujoco` (C MuJoCo on the CPU, same model and PD).
        num_envs: Envs per clip kind.
        horizon: Longest stretch measured per env [s] (shorter where the clip ends).
        device: Warp device of the `warp` engine (default: CUDA when present, else CPU).
        seed: Seed of the start frames and start offsets.
        start_noise: Std [rad] of a seeded Gaussian offset of the start joint angles (the same for every row),
            so that envs on one start frame (a clip shorter than --horizon starts at its first frame) are
            distinct trials; 0: the exact reference states.
        clips: Measure only these clips of the library (names as in the library; default: every clip).
    """
    from warploco.imitation import closed_loop
    from warploco.warp_setup import resolve_device

    if num_envs < 1 or not horizon > 0:
        raise ValueError(f"--num-envs must be >= 1 and --horizon > 0, got {num_envs}, {horizon}")
    if not (start_noise >= 0 and math.isfinite(start_noise)):
        raise ValueError(f"--start-noise: expected a finite std >= 0 [rad], got {start_noise}")
    device = resolve_device(device) if engine == "warp" else "cpu"
    cfg = closed_loop.ClosedLoopCfg(num_envs=num_envs, horizon_s=horizon, seed=seed, start_noise=start_noise)
    report = closed_loop.track(actor, motions, out, cfg, engine=engine, device=device, clips=list(clips) or None)
    print(closed_loop.format_table(report["rows"], title=f"closed loop, {motions} ({engine}, {device})"))
    log.info("wrote %s", out)


def _loss_table(first: dict, last: dict, dagger_last: dict | None) -> str:
    """Eq. 1 terms before and after training, train and held-out clips."""
    cols = [("before", first), ("after reference pairs", last)]
    if dagger_last is not None:
        cols.append(("after DAgger", dagger_last))
    head = f"{'L_imit':<16}" + "".join(f"{name:>24}" for name, _ in cols) + f"{'before/after ref':>18}"
    lines = [head, "-" * len(head)]
    for split in ("train", "heldout"):
        for term in ("total", "q", "e", "r"):
            vals = [c[split].get(term) for _, c in cols]
            if any(v is None for v in vals):
                continue
            red = vals[0] / vals[1] if vals[1] > 0 else float("inf")
            label = f"{split} {term}"
            lines.append(
                f"{label:<16}" + "".join(f"{v:>24.5f}" for v in vals) + (f"{red:>17.1f}x" if term != "r" else "")
            )
    if dagger_last is not None:
        lines.append("(train after DAgger: over the aggregated reference + closed-loop pairs)")
    return "\n".join(lines)


def retarget(
    amass_root: Path,
    out: Path,
    clips: list[str] = ["**/*_poses.npz", "**/*_stageii.npz", "**/*.bvh"],  # noqa: B006 (tyro default)
    device: str | None = None,
    strict: bool = False,
    body_model: Path | None = None,
    rig: str | None = None,
    fps: float = 50.0,
    resume: bool = True,
    progress: bool = True,
    batch_frames: int | None = None,
) -> None:
    """Retarget AMASS clips and BVH files to the H1: write the motion library OUT (.npz) and OUT's
    .report.json, and print the per-clip quality table. Streams (batches of --batch-frames frames,
    each written as a shard under OUT's .parts folder, so thousands of clips run in bounded memory),
    resumes an interrupted run from that folder, and skips bad clips (each named with its reason in
    the report). Exit status: 0 all clips retargeted, 2 some failed (the good ones are written),
    1 none could be retargeted or the inputs are unusable (nothing written).

    Args:
        amass_root: Root folder of the clips (AMASS root; absolute globs may point elsewhere).
        out: Motion library file to write (.npz); the report goes next to it (lib.report.json).
        clips: Clip files relative to the root: globs and/or list files (one path or glob per line);
            AMASS .npz and .bvh are told apart by extension and may be mixed.
        device: `cpu`, `cuda:0`, ... (default: CUDA when present, else CPU).
        strict: Fail on the first bad clip instead of skipping it.
        body_model: SMPL-H / SMPL-X body-model .npz (J_regressor, v_template, shapedirs) for each
            AMASS clip's exact skeleton (default: the neutral mean-shape skeleton).
        rig: BVH rig for every .bvh: `cmu_cgspeed`, `cmu_3dsmax`, `lafan1` or a JSON / TOML mapping
            file (unit, up, [joints] SMPL joint -> BVH joint); default: detected from the joint names.
        fps: Output frame rate [Hz].
        resume: Continue an interrupted run from OUT's .parts folder (--no-resume starts afresh).
        progress: Show the progress bar (clips, frames/s).
        batch_frames: Frames solved together (default: the retarget config's, 262144).
    """
    import dataclasses
    import sys

    from warploco.imitation import amass, quality
    from warploco.imitation import retarget as _retarget

    out = Path(out)
    if out.suffix != ".npz":
        log.error("--out %s: the motion library must be an .npz file", out)
        sys.exit(2)
    config = _retarget.RetargetConfig()
    if batch_frames is not None:
        if batch_frames < 1:
            log.error("--batch-frames must be >= 1, got %d", batch_frames)
            sys.exit(2)
        config = dataclasses.replace(config, max_batch_frames=batch_frames)
    try:
        paths = amass.select_clips(amass_root, clips)
        result = _retarget.retarget_stream(
            paths, out=out, amass_root=amass_root, config=config, device=device, strict=strict,
            body_model=body_model, rig=rig, fps=fps, resume=resume, progress=progress,
        )  # fmt: skip
    except (ValueError, RuntimeError) as exc:  # bad inputs (ClipError, BodyModelError are ValueErrors)
        log.error("%s", exc)
        sys.exit(2)
    print(quality.format_table(result.report))
    if result.library is None:
        log.error("no clip could be retargeted; nothing written")
        sys.exit(2)
    n = len(result.report["clips"])
    log.info("wrote %s (%d clips, %d frames) and %s", out, n, result.report["timing"]["frames"],
             out.with_suffix(".report.json"))  # fmt: skip
    if result.failed:
        log.error("%d of %d clips failed (named in %s)", len(result.failed), n + len(result.failed),
                  out.with_suffix(".report.json"))  # fmt: skip
        sys.exit(2)


COMMANDS: dict = {"pretrain": pretrain, "retarget": retarget, "track": track}
"""Subcommand name -> function, merged into ``warploco.cli``."""
