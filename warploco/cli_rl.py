"""`warploco` RL-stage subcommands: train, eval. Typed functions; tyro builds the parsers."""

from __future__ import annotations

import logging
from pathlib import Path

log = logging.getLogger("warploco")


def train(
    preset: str | None = None,
    out: Path | None = None,
    motions: Path | None = None,
    init: Path | None = None,
    resume: Path | None = None,
    seed: int | None = None,
    num_envs: int | None = None,
    max_steps: int | None = None,
    device: str | None = None,
    time_limit_s: float | None = None,
    nproc: int = 1,
    eval_every: float | None = None,
    eval_envs: int = 1152,
) -> None:
    """Train a policy with PPO (rsl-rl) on the batched H1 env; writes checkpoints, train.csv, TensorBoard logs.

    Args:
        preset: `tiny` (CPU smoke size), `paper` (eq. 4 + shaping, motion prior; one GPU) or `eq4`
            (default: the run's with --resume, the one whose network --init's actor has, else `tiny`).
        out: Run folder (default runs/train/<preset>-s<seed>).
        motions: Motion library .npz (`warploco retarget`); `paper`/`eq4` need one for the prior
            (default with --resume: the run's, checked against its recorded sha256).
        init: Pretrained actor (`warploco pretrain --out actor.pt`, same --preset) to start from.
        resume: Run folder to continue exactly as recorded in its run.json (preset, seed, envs, motions,
            budget): from its newest checkpoint, or from the start if it has none yet. A flag that
            contradicts the run is an error.
        seed: Seed of torch and of the env (default: the run's with --resume, else 0).
        num_envs: Override the preset's number of envs.
        max_steps: Override the preset's total env-step budget (with --resume: extend the run's).
        device: `cpu`, `cuda:0`, ... (default: CUDA when present).
        time_limit_s: Stop with a checkpoint once this much wall time has passed (a job of a chain).
        nproc: Processes to train on (data-parallel PPO): spawns `torchrun --standalone --nproc_per_node=NPROC`;
            each rank steps num_envs / nproc envs on its own GPU (cuda:LOCAL_RANK), or the CPU with `--device cpu`.
        eval_every: Evaluate the policy on the strict gate (held-out seed) every this many env steps and
            at the end: RUN/eval_periodic.csv; steps-to-gate = the first pass confirmed by the next one.
        eval_envs: Envs of the periodic evaluation (>= 240 for the fall bound to be able to pass).
    """
    from warploco.rl import presets

    if time_limit_s is not None and not time_limit_s > 0:
        raise ValueError(f"--time-limit-s must be > 0 s, got {time_limit_s}")
    if resume is not None:
        from warploco.rl import run_folder

        if out is not None:
            raise ValueError("--out and --resume exclude each other (--resume names the run folder)")
        run = run_folder.read_manifest(resume)
        if run is not None:  # what the run recorded, unless a flag says otherwise (then checked)
            preset = preset or run["preset"]
            seed = run["seed"] if seed is None else seed
            num_envs = num_envs or run["num_envs"]
            max_steps = max_steps or run["max_env_steps"]
            if motions is None and run["motions"] is not None:
                motions = Path(run["motions"]["path"])
    if preset is None and init is not None:  # the network the actor was pretrained for
        from warploco.rl import train as _train

        preset = _train.preset_for_init(init)
        if preset is not None:
            log.info("--init %s: an actor of the %s preset's network; training --preset %s", init, preset, preset)
    preset = preset or "tiny"
    seed = 0 if seed is None else seed
    cfg = presets.get_preset(preset)
    if num_envs is not None:
        if num_envs < 1:
            raise ValueError(f"--num-envs must be >= 1, got {num_envs}")
        cfg.num_envs = num_envs
    if max_steps is not None:
        if max_steps < 1:
            raise ValueError(f"--max-steps must be >= 1, got {max_steps}")
        cfg.max_env_steps = max_steps
    run_dir = resume or out or Path("runs/train") / f"{preset}-s{seed}"
    # fail fast, before torch, rsl-rl and MuJoCo Warp are imported (tens of seconds on a busy machine):
    # the memory the env count needs on one device (train() checks it again, per rank)
    import os

    from warploco.rl.resources import check_memory
    from warploco.warp_setup import resolve_device

    world = nproc if nproc > 1 else max(1, int(os.environ.get("WORLD_SIZE", "1")))
    check_memory(cfg, -(-cfg.num_envs // world), resolve_device(device))  # per rank (its device alike)
    from warploco.rl import distributed as wl_dist
    from warploco.rl import train as _train

    rank = wl_dist.from_env()
    if nproc != 1:
        if nproc < 1 or rank is not None:
            raise ValueError(f"--nproc {nproc}: expected >= 1, and no --nproc inside torchrun (it sets the ranks)")
        wl_dist.split_envs(cfg.num_envs, nproc)  # the error before any process starts
        if eval_every is not None:
            raise ValueError("--eval-every with --nproc: periodic evaluation runs in one process only (for now)")
        args = dict(preset=preset, out=run_dir if resume is None else None, motions=motions, init=init, resume=resume)
        args.update(seed=seed, num_envs=num_envs, max_steps=max_steps, device=device, time_limit_s=time_limit_s)
        wl_dist.spawn_train(nproc, args)
        return
    dev = wl_dist.rank_device(device, rank) if rank is not None else resolve_device(device)
    on_update = []
    if eval_every is not None and (rank is None or rank.is_main):
        from warploco.imitation.motion_lib import MotionLibrary
        from warploco.rl.periodic_eval import PeriodicEval

        on_update.append(
            PeriodicEval(
                every=int(eval_every),
                env_cfg=cfg.env,
                runner_cfg=cfg.runner,
                train_seed=seed,
                out_csv=Path(run_dir) / "eval_periodic.csv",
                num_envs=eval_envs,
                horizon_s=cfg.env.terminations.episode_length_s,
                device=dev,
                motion_lib=MotionLibrary.load(motions) if motions is not None else None,
            )
        )
    log.info(
        "train: preset %s, %d envs, budget %d env steps, device %s, run %s",
        preset,
        cfg.num_envs,
        cfg.max_env_steps,
        dev,
        run_dir,
    )
    r = _train.train(
        cfg,
        run_dir=run_dir,
        motions=motions,
        init=init,
        resume=resume is not None,
        device=dev,
        seed=seed,
        time_limit_s=time_limit_s,
        progress=_train.ProgressLine(total=cfg.iterations_for_budget) if rank is None or rank.is_main else None,
        on_update=on_update,
    )
    wl_dist.destroy_process_group()
    if rank is not None and not rank.is_main:
        return
    print(
        f"trained {r.iterations} PPO iterations = {r.env_steps} env steps ({r.wall_s:.1f} s training, "
        f"{r.steps_per_s:,.0f} env steps/s this call: collection {r.collect_s:.1f} s, update {r.learn_s:.1f} s)\n"
        f"checkpoint: {r.checkpoint}"
    )
    if on_update:
        from warploco.rl.periodic_eval import steps_to_gate

        print(f"periodic eval ({len(on_update[0].rows)} evaluations, {on_update[0].eval_s:.1f} s): ", end="")
        print(f"steps to gate {steps_to_gate(on_update[0].rows)}")
    if r.stopped:
        print(f"stopped early: {r.stopped}; continue with `warploco train --resume {run_dir}`")
        if r.stopped.startswith("interrupted"):
            raise SystemExit(130)


def eval(  # noqa: A001 (the subcommand's name)
    checkpoint: Path | None = None,
    policy: Path | None = None,
    engine: str = "warp",
    motions: Path | None = None,
    num_envs: int = 256,
    horizon_s: float | None = None,
    seed: int | None = None,
    device: str | None = None,
    out: Path | None = None,
    record: Path | None = None,
    record_envs: int = 4,
    workers: int = 1,
) -> None:
    """Evaluate a policy on the seeded goal schedule; print the per-scenario table and the strict gate.

    "Walks on command" means the strict gate holds in both engines (run it with --engine warp and
    --engine mujoco). Exit status 0 either way: a failing gate is a result, not an error.

    Args:
        checkpoint: A training checkpoint (model_<it>.pt), or
        policy: an exported policy.onnx (its sidecar policy.json must sit beside it).
        engine: `warp` (the batched MuJoCo Warp env on --device) or `mujoco` (C MuJoCo on the CPU).
        motions: Motion library .npz, when the policy's prior reads one (warp engine).
        num_envs: Envs running the schedule (the fall bound needs >= 300 segments per scenario to
            pass: about 240 envs at 20 s).
        horizon_s: Episode horizon [s] (default: the training episode length).
        seed: Eval seed (schedule, initial states, reach targets); default: held out, derived from the
            training seed; the training seed itself is refused.
        device: `cpu`, `cuda:0`, ... (warp engine; default: CUDA when present).
        out: CSV of the table (default: eval_<engine>.csv next to the checkpoint / policy); the whole
            result goes beside it as strict JSON (.json).
        record: Also write a rollout .npz (qpos, body poses, goals, actions at 50 Hz) of the first envs (warp).
        record_envs: Envs in the rollout.
        workers: Processes of the mujoco engine (the envs split among them; same result for any number).
    """
    from warploco.rl import evaluate as _eval
    from warploco.warp_setup import resolve_device

    if (checkpoint is None) == (policy is None):
        raise ValueError("eval: give exactly one of --checkpoint model.pt or --policy policy.onnx")
    if num_envs < 1:
        raise ValueError(f"--num-envs must be >= 1, got {num_envs}")
    if record is not None and Path(record).suffix != ".npz":
        raise ValueError(f"--record {record}: a rollout is an .npz file")
    if record is not None and record_envs > num_envs:
        raise ValueError(f"--record-envs {record_envs}: more than --num-envs {num_envs}")
    from warploco.rl.resources import check_output_file

    src = Path(checkpoint if checkpoint is not None else policy)
    out = Path(out) if out is not None else src.with_name(f"eval_{engine}.csv")
    check_output_file(out, suffixes=(".csv",))  # before the work: a folder, the committed assets, unwritable
    if record is not None:
        check_output_file(record, what="--record", suffixes=(".npz",))
    r = _eval.evaluate(
        checkpoint,
        policy_file=policy,
        engine=engine,
        num_envs=num_envs,
        horizon_s=horizon_s,
        seed=seed,
        device=resolve_device(device) if engine == "warp" else "cpu",
        motions=motions,
        out_csv=out,
        out_json=out.with_suffix(".json"),
        record=record,
        record_envs=record_envs,
        workers=workers,
    )
    print(f"engine {r.engine}, {r.num_envs} envs x {r.horizon_s:g} s, ", end="")
    print(f"eval seed {r.seed} (training seed {r.train_seed})")
    print(_eval.format_table(r.table))
    for note in r.outside_training:
        print(f"note: {note}")
    print(r.gate.summary())
    log.info("wrote %s and %s%s", r.csv_path, r.json_path, f" and {r.rollout_path}" if r.rollout_path else "")


COMMANDS: dict = {"train": train, "eval": eval}
"""Subcommand name -> function, merged into ``warploco.cli``."""
