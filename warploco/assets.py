"""The committed H1 assets in ``assets/h1_usd/``, generated from the parameter table in
:mod:`warploco.robot` (``warploco assets`` writes them, ``warploco assets --check`` compares).

- ``h1.xml``: the robot alone (MJCF, root at the standing height, keyframe ``stand``);
- ``h1_scene.xml``: the same robot with a floor, lights and a sky (the simulation scene);
- ``h1.usda``: the physics USD (:mod:`warploco.robot_usd`).

Every file is a pure function of the table, so writing twice gives byte-identical files.
"""

from __future__ import annotations

import os
from pathlib import Path

from warploco.atomic import write_text_atomic
from warploco.robot import H1, RobotDescription, SpecOptions, build_spec

ASSET_DIR = Path(__file__).resolve().parents[1] / "assets" / "h1_usd"
"""The repository's asset folder."""
MJCF_FILE = "h1.xml"
SCENE_FILE = "h1_scene.xml"
USD_FILE = "h1.usda"
ASSET_FILES: tuple[str, str, str] = (MJCF_FILE, SCENE_FILE, USD_FILE)


def mjcf_text(desc: RobotDescription = H1, options: SpecOptions = SpecOptions()) -> str:
    """``build_spec(desc, options).to_xml()``. MuJoCo writes 6 significant digits; every number of
    the table has at most 6 (quaternions are given as in the fact sheet, MuJoCo normalises them; the
    standing height is rounded to 10 um), so compiling the text gives the same model as the spec."""
    return build_spec(desc, options).to_xml()


def asset_texts(desc: RobotDescription = H1) -> dict[str, str]:
    """File name -> text of every asset of ``desc``, in :data:`ASSET_FILES` order."""
    from warploco.robot_usd import usd_text

    return {
        MJCF_FILE: mjcf_text(desc, SpecOptions()),
        SCENE_FILE: mjcf_text(desc, SpecOptions(scene=True)),
        USD_FILE: usd_text(desc),
    }


def write_assets(out: str | os.PathLike = ASSET_DIR, desc: RobotDescription = H1) -> list[Path]:
    """Write every asset into ``out`` (created if missing), each through a temporary file and a
    rename; returns the written paths."""
    out = Path(out)
    paths = []
    for name, text in asset_texts(desc).items():
        path = out / name
        write_text_atomic(path, text)
        paths.append(path)
    return paths


def stale_assets(out: str | os.PathLike = ASSET_DIR, desc: RobotDescription = H1) -> list[Path]:
    """The asset paths in ``out`` that are missing or differ from what :func:`write_assets` writes."""
    out = Path(out)
    stale = []
    for name, text in asset_texts(desc).items():
        path = out / name
        if not path.is_file() or path.read_bytes() != text.encode("utf-8"):
            stale.append(path)
    return stale
