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
    pretrain_epochs: int = 60,
    pretrain_relinearise_rounds: int = 2,
    pretrain_pairs_per_clip: int | None = None,
    dagger_rounds: int = 1,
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
        pretrain_epochs: Epochs of eq. 1 pretraining over the reference pairs.
        pretrain_relinearise_rounds: Times the pairs are relinearised at the actor's targets (MuJoCo's next
            state and Jacobian there), each followed by more epochs (0: the linearisation at the reference's).
        pretrain_pairs_per_clip: Pretrain on the first N frame pairs of each clip only (default: all; the
            dynamics labels are most of the demo's time on a CPU).
        dagger_rounds: Corrective-DAgger rounds after the reference pairs (0: none).
        video: Render the MP4 (needs an offscreen GL backend).
    """
    from warploco import demo as _demo

    cfg = _demo.DemoCfg(
        num_envs=num_envs,
        train_iterations=train_iterations,
        eval_horizon_s=eval_horizon_s,
        pretrain_epochs=pretrain_epochs,
        pretrain_relinearise_rounds=pretrain_relinearise_rounds,
        pretrain_pairs_per_clip=pretrain_pairs_per_clip,
        dagger_rounds=dagger_rounds,
        video=video,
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

    cmds = {"assets": assets, "synth": synth, "bench": bench, "demo": demo}
    for mod in (cli_imitation, cli_rl, cli_export):
        for name, fn in mod.COMMANDS.items():
            if name in cmds:
                raise RuntimeError(f"duplicate warploco subcommand {name!r} in {mod.__name__}")
            cmds[name] = fn
    return cmds


USER_ERRORS = (
    ValueError,
    FileNotFoundError,
    FileExistsError,
    NotADirectoryError,
    IsADirectoryError,
    PermissionError,
    MemoryError,
)
"""Exceptions that mean bad input (a file, a field, an argument, a size the device cannot hold):
reported in one line, exit 2."""


def _os_error_line(exc: OSError) -> str:
    """One line for an ``OSError`` (read-only or full file system, ...): the path and the cause."""
    cause = exc.strerror or str(exc)
    if exc.filename is not None:
        return f"{exc.filename}: {cause}"
    return cause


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
        if isinstance(exc, OSError) and exc.filename is not None and str(exc).startswith("[Errno"):
            log.error("%s", _os_error_line(exc))  # a raw OSError: path and cause, not "[Errno 13] ..."
        else:
            log.error("%s", exc)
        sys.exit(2)
    except OSError as exc:  # a read-only or full file system, a vanished folder, ...
        if os.environ.get("WARPLOCO_DEBUG"):
            raise
        log.error("%s", _os_error_line(exc))
        sys.exit(2)
    except KeyboardInterrupt:
        if os.environ.get("WARPLOCO_DEBUG"):
            raise
        log.error("interrupted (Ctrl-C)")
        sys.exit(130)


if __name__ == "__main__":
    main()
