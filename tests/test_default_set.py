"""imitation/default_set.py: the embedded default motion set (synthetic + committed CMU clips) in one library."""

import json

import pytest

from warploco.imitation import default_set, motion_lib, synthetic


def test_build_default_library(tmp_path, cpu):
    out = default_set.build_default_library(tmp_path / "lib.npz", device=cpu)
    assert out == tmp_path / "lib.npz"
    lib = motion_lib.MotionLibrary.load(out)
    names = set(lib.clip_names)
    assert {"cmu_02_01_walk", "cmu_131_01_start_walk_stop_3dsmax"} <= names
    assert len(names) == len(synthetic.CLIP_SPECS) + 2
    report = json.loads((tmp_path / "lib.report.json").read_text())
    assert not report["skipped"]
    formats = {c["name"]: (c["format"], c["rig"]) for c in report["clips"]}
    assert formats["cmu_131_01_start_walk_stop_3dsmax"] == ("bvh", "cmu_3dsmax")
    assert formats["Synthetic/walk_1p0_poses"] == ("smplh", "smpl")
    in_lib = dict(zip(lib.clip_names, zip(lib.clip_formats, lib.clip_rigs, strict=True), strict=True))
    assert in_lib == formats  # the motion library records each clip's source format and rig too
    import dataclasses

    with pytest.raises(ValueError, match="clip_rigs"):
        dataclasses.replace(lib, clip_rigs=lib.clip_rigs[:1])
    assert report["summary"]["limit_violations"] == 0 and report["summary"]["penetration"] <= 0.01
    with pytest.raises(ValueError, match="must be an .npz"):
        default_set.build_default_library(tmp_path / "lib.txt", device=cpu)
