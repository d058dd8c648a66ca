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
    num_envs: int = 16,
    steps: int = 100,
    seed: int = 0,
) -> None:
    """Run what exists of the pipeline on an embedded default: assets check, synthetic AMASS
    clips, retargeting to a motion library, and a rollout of the batched H1 environment.

    Args:
        device: `cpu`, `cuda:0`, ... (default: CUDA when present, else CPU).
        out: Output folder.
        num_envs: Parallel environments in the rollout.
        steps: Policy steps (50 Hz) of the rollout.
        seed: Random seed.
    """
    from warploco import demo as _demo

    _demo.run(device=device, out=out, num_envs=num_envs, steps=steps, seed=seed)


def _commands() -> dict:
    return {"assets": assets, "demo": demo}


def main(argv: Annotated[list[str] | None, tyro.conf.Suppress] = None) -> None:
    """Entry point of the `warploco` console script."""
    _setup_logging()
    tyro.extras.subcommand_cli_from_dict(_commands(), prog="warploco", args=argv, description=__doc__)


if __name__ == "__main__":
    main()
