"""warploco/assets.py and `warploco assets`: deterministic output, the committed files up to date,
`--check` failing on a modified file, and the written MJCF compiling to the model of the spec."""

from __future__ import annotations

from pathlib import Path

import mujoco
import numpy as np
import pytest

from warploco import cli
from warploco.assets import (
    ASSET_DIR,
    ASSET_FILES,
    MJCF_FILE,
    SCENE_FILE,
    USD_FILE,
    asset_texts,
    stale_assets,
    write_assets,
)
from warploco.robot import FLOOR_GEOM, H1, SpecOptions, compile_model


@pytest.fixture(scope="module")
def texts() -> dict[str, str]:
    return asset_texts()


def _read_all(folder: Path) -> dict[str, bytes]:
    return {name: (folder / name).read_bytes() for name in ASSET_FILES}


def test_write_twice_is_byte_identical(tmp_path, texts):
    first, second = tmp_path / "a", tmp_path / "b"
    assert write_assets(first) == [first / name for name in ASSET_FILES]
    once = _read_all(first)
    write_assets(first)
    write_assets(second)
    assert _read_all(first) == once
    assert _read_all(second) == once
    assert once == {name: text.encode("utf-8") for name, text in texts.items()}
    assert not list(first.glob(".*.tmp")), "temporary files left behind"


def test_committed_assets_are_up_to_date(texts):
    for name, text in texts.items():
        path = ASSET_DIR / name
        assert path.is_file(), f"{path} missing: run `warploco assets`"
        assert path.read_bytes() == text.encode("utf-8"), f"{path} is stale: run `warploco assets`"
    assert stale_assets(ASSET_DIR) == []


def test_stale_assets_reports_missing_and_modified(tmp_path):
    assert stale_assets(tmp_path) == [tmp_path / name for name in ASSET_FILES]
    write_assets(tmp_path)
    assert stale_assets(tmp_path) == []
    usd = tmp_path / USD_FILE
    usd.write_bytes(usd.read_bytes().replace(b"physics:mass = 5.39", b"physics:mass = 5.4"))
    assert stale_assets(tmp_path) == [usd]


def _exit_code(argv: list[str]) -> int:
    try:
        cli.main(argv)
    except SystemExit as e:
        return 0 if e.code is None else int(e.code)
    return 0


def test_cli_assets_out_and_check(tmp_path, texts):
    """Smoke test of `warploco assets --out DIR` and `--check` (exit 1 once a file is modified)."""
    out = tmp_path / "assets"
    assert _exit_code(["assets", "--out", str(out)]) == 0
    assert _read_all(out) == {name: text.encode("utf-8") for name, text in texts.items()}
    assert _exit_code(["assets", "--out", str(out), "--check"]) == 0
    scene = out / SCENE_FILE
    scene.write_text(scene.read_text(encoding="utf-8").replace('timestep="0.005"', 'timestep="0.002"'))
    assert _exit_code(["assets", "--out", str(out), "--check"]) == 1
    assert _exit_code(["assets", "--out", str(out)]) == 0
    assert _exit_code(["assets", "--out", str(out), "--check"]) == 0


def _arrays(model: mujoco.MjModel) -> dict[str, np.ndarray]:
    out = {}
    for name in dir(model):
        if name.startswith("_"):
            continue
        value = getattr(model, name)
        if isinstance(value, np.ndarray):
            out[name] = value
    return out


@pytest.mark.parametrize("options", [SpecOptions(), SpecOptions(scene=True)], ids=["robot", "scene"])
def test_mjcf_file_compiles_to_the_spec_model(options):
    """Compiling the written file gives the spec's model: integer arrays equal, float arrays to 1e-6
    (MuJoCo writes 6 significant digits; the frames it derives from ``fromto`` are rounded so)."""
    path = ASSET_DIR / (SCENE_FILE if options.scene else MJCF_FILE)
    from_file = mujoco.MjModel.from_xml_path(str(path))
    from_spec = compile_model(H1, options)
    a, b = _arrays(from_file), _arrays(from_spec)
    assert a.keys() == b.keys()
    for name in a:
        if np.issubdtype(a[name].dtype, np.floating):
            np.testing.assert_allclose(a[name], b[name], rtol=0, atol=1e-6, err_msg=name)
        else:
            np.testing.assert_array_equal(a[name], b[name], err_msg=name)


def test_scene_file_loads_with_floor_and_lights():
    model = mujoco.MjModel.from_xml_path(str(ASSET_DIR / SCENE_FILE))
    assert (model.nq, model.nv, model.nu, model.nbody) == (26, 25, 19, 21)
    floor = model.geom(FLOOR_GEOM)
    assert floor.type[0] == mujoco.mjtGeom.mjGEOM_PLANE and floor.bodyid[0] == 0
    assert model.nlight == 2
    data = mujoco.MjData(model)
    mujoco.mj_resetDataKeyframe(model, data, model.key("stand").id)
    mujoco.mj_forward(model, data)
    assert np.isfinite(data.qacc).all()
    robot_only = mujoco.MjModel.from_xml_path(str(ASSET_DIR / MJCF_FILE))
    assert robot_only.nlight == 0 and FLOOR_GEOM not in [robot_only.geom(i).name for i in range(robot_only.ngeom)]
