"""`warploco <subcommand>`: the command line. Each subcommand is a typed function (tyro builds the
parser from its signature and docstring); implementations are imported lazily so that
`warploco --help` stays fast."""

from __future__ import annotations

import logging
import sys
from pathlib import Path
from typing import Annotated

import tyro

log = logging.getLogger("warploco")


def _setup_logging(verbose: bool = False) -> None:
    logging.basicConfig(
        level=logging.DEBUG if verbose else logging.INFO,
        format="%(asctime)s %(levelname)s %(name)s: %(message)s",
        datefmt="%H:%M:%S",
    )


def assets(out: Path | None = None, check: bool = False) -> None:
    """Regenerate the H1 assets (h1.xml, h1_scene.xml, h1.usda) from warploco/robot.py.

    Args:
        out: Output folder (default: the repository's assets/h1_usd).
        check: Do not write; exit 1 if the files in `out` differ from what would be written.
    """
    from warploco import assets as _assets

    out = out or _assets.ASSET_DIR
    if check:
        stale = _assets.stale_assets(out)
        if stale:
            log.error("out of date: %s (run `warploco assets`)", ", ".join(str(p) for p in stale))
            sys.exit(1)
        log.info("assets in %s are up to date", out)
        return
    for path in _assets.write_assets(out):
        log.info("wrote %s", path)


def demo(
    device: str | None = None,
    out: Path = Path("runs/demo"),
    seed: int = 0,
    num_envs: int = 32,
    train_iterations: int = 30,
    eval_horizon_s: float = 4.0,
    video: bool = True,
) -> None:
    """The whole pipeline at CPU smoke size on the embedded default motion set: assets check, motion
    library (synthetic + CMU clips, retargeted), pretraining (eq. 1 + DAgger), PPO (tiny preset) from
    scratch and from the pretrained actor, evaluation, curves, USD, video and policy export.

    Args:
        device: `cpu`, `cuda:0`, ... (default: CUDA when present, else CPU).
        out: Output folder.
        seed: Random seed.
        num_envs: Training envs per run.
        train_iterations: PPO iterations per run.
        eval_horizon_s: Evaluation episode length [s].
        video: Render the MP4 (needs an offscreen GL backend).
    """
    from warploco import demo as _demo

    cfg = _demo.DemoCfg(
        num_envs=num_envs, train_iterations=train_iterations, eval_horizon_s=eval_horizon_s, video=video
    )
    _demo.run(device=device, out=out, seed=seed, cfg=cfg)


def synth(out: Path, seed: int = 0) -> None:
    """Write the procedural AMASS-format (SMPL-H, 120 Hz) clip set to OUT/Synthetic/.

    Args:
        out: Output folder (an AMASS-like root).
        seed: Random seed (cadence, amplitudes, start heading, gait phase).
    """
    from warploco.imitation import synthetic

    paths = synthetic.generate_clips(out, seed=seed)
    log.info("wrote %d clips to %s", len(paths), Path(out) / "Synthetic")


def retarget(
    amass_root: Path,
    out: Path,
    clips: list[str] = ["**/*_poses.npz", "**/*_stageii.npz", "**/*.bvh"],  # noqa: B006 (tyro default)
    device: str | None = None,
    strict: bool = False,
    body_model: Path | None = None,
    rig: str | None = None,
) -> None:
    """Retarget AMASS clips and BVH files to the H1: write the motion library OUT (.npz) and OUT's
    .report.json, and print the per-clip quality table.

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
    """
    from warploco.imitation import amass, quality
    from warploco.imitation import retarget as _retarget

    out = Path(out)
    if out.suffix != ".npz":
        log.error("--out %s: the motion library must be an .npz file", out)
        sys.exit(2)
    try:
        paths = amass.select_clips(amass_root, clips)
        result = _retarget.retarget_files(
            paths, amass_root=amass_root, device=device, strict=strict, body_model=body_model, rig=rig
        )
    except (ValueError, RuntimeError) as exc:  # bad inputs (ClipError, BodyModelError are ValueErrors)
        log.error("%s", exc)
        sys.exit(1)
    print(quality.format_table(result.report))
    if result.library is None:
        log.error("no clip could be retargeted; nothing written")
        sys.exit(1)
    report = result.save(out)
    log.info("wrote %s (%d clips, %d frames) and %s", out, result.library.num_clips, result.library.num_frames, report)


def bench(
    device: str | None = None,
    num_envs: list[int] | None = None,
    reps: int = 20,
    blocks: int = 5,
    out: Path | None = None,
) -> None:
    """Throughput of the full env step versus raw mujoco_warp.step on the same worlds (table + JSON).

    Args:
        device: `cpu`, `cuda:0`, ... (default: CUDA when present, else CPU).
        num_envs: Sizes to measure (default: 4096 8192 16384 on a GPU, 16 64 256 on the CPU).
        reps: Policy steps per timed block.
        blocks: Alternating env/raw blocks; the median block counts.
        out: JSON file for the full results.
    """
    if reps < 1 or blocks < 1:
        raise ValueError(f"--reps and --blocks must be >= 1, got {reps} and {blocks}")
    if num_envs is not None and any(n < 1 for n in num_envs):
        raise ValueError(f"num_envs (--num-envs) must be > 0, got {num_envs}")
    from warploco.envs import bench as _bench

    _bench.run(num_envs, device, out, reps=reps, blocks=blocks)


def _commands() -> dict:
    """Every subcommand: the ones above plus those of the stage modules (``cli_*.py``), which each
    own a ``COMMANDS`` dict so that stages add commands without touching this file."""
    from warploco import cli_export, cli_imitation, cli_rl

    cmds = {"assets": assets, "synth": synth, "retarget": retarget, "bench": bench, "demo": demo}
    for mod in (cli_imitation, cli_rl, cli_export):
        for name, fn in mod.COMMANDS.items():
            if name in cmds:
                raise RuntimeError(f"duplicate warploco subcommand {name!r} in {mod.__name__}")
            cmds[name] = fn
    return cmds


USER_ERRORS = (ValueError, FileNotFoundError, FileExistsError, NotADirectoryError, IsADirectoryError, PermissionError)
"""Exceptions that mean bad input (a file, a field, an argument): reported in one line, exit 2."""


def main(argv: Annotated[list[str] | None, tyro.conf.Suppress] = None) -> None:
    """Entry point of the `warploco` console script.

    A user error (:data:`USER_ERRORS`) is printed as one line without a traceback and exits 2
    (set ``WARPLOCO_DEBUG=1`` for the traceback).
    """
    import os

    _setup_logging()
    try:
        tyro.extras.subcommand_cli_from_dict(_commands(), prog="warploco", args=argv, description=__doc__)
    except USER_ERRORS as exc:
        if os.environ.get("WARPLOCO_DEBUG"):
            raise
        log.error("%s", exc)
        sys.exit(2)


if __name__ == "__main__":
    main()
