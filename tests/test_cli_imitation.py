"""`warploco synth` and `warploco retarget` smoke tests: files written, bad clips skipped or fatal."""

import json

import pytest

from warploco import cli
from warploco.imitation.motion_lib import MotionLibrary


@pytest.fixture(scope="module")
def amass_root(tmp_path_factory):
    root = tmp_path_factory.mktemp("cli") / "amass"
    cli.main(["synth", "--out", str(root), "--seed", "1"])
    return root


def test_synth_writes_the_clip_set(amass_root):
    files = sorted((amass_root / "Synthetic").glob("*_poses.npz"))
    assert len(files) == 12 and not list((amass_root / "Synthetic").glob("*.tmp"))


def test_retarget_skips_a_bad_clip(amass_root, tmp_path, capsys):
    broken = tmp_path / "amass"
    (broken / "Synthetic").mkdir(parents=True)
    for name in ("walk_1p0_poses.npz", "stand_poses.npz"):
        (broken / "Synthetic" / name).write_bytes((amass_root / "Synthetic" / name).read_bytes())
    (broken / "Synthetic" / "broken_poses.npz").write_bytes(
        (amass_root / "Synthetic" / "stand_poses.npz").read_bytes()[:200]
    )
    clips = tmp_path / "clips.txt"
    clips.write_text(
        "# selection\nSynthetic/walk_1p0_poses.npz\nSynthetic/stand_poses.npz\nSynthetic/broken_poses.npz\n"
    )
    out = tmp_path / "out" / "lib.npz"
    with pytest.raises(SystemExit) as failed:  # some clips failed: exit 2, the good ones written
        cli.main(["retarget", "--amass-root", str(broken), "--clips", str(clips), "--out", str(out), "--device", "cpu"])
    assert failed.value.code == 2
    lib = MotionLibrary.load(out)
    assert lib.clip_names == ("Synthetic/walk_1p0_poses", "Synthetic/stand_poses")
    report = json.loads(out.with_suffix(".report.json").read_text())
    assert [c["name"] for c in report["clips"]] == list(lib.clip_names)
    assert report["skipped"][0]["source"].endswith("broken_poses.npz")
    assert "field '<file>'" in report["skipped"][0]["error"]
    printed = capsys.readouterr().out
    assert "Synthetic/walk_1p0_poses" in printed and "skipped" in printed and "frames/s" in printed

    strict = tmp_path / "strict" / "lib.npz"
    args = ["retarget", "--amass-root", str(broken), "--clips", str(clips), "--out", str(strict), "--device", "cpu"]
    with pytest.raises(SystemExit) as exc:
        cli.main([*args, "--strict"])
    assert exc.value.code == 2  # bad input, like the rest of the CLI
    assert not strict.exists() and not strict.with_suffix(".report.json").exists()


@pytest.mark.parametrize(
    "extra",
    [
        ["--clips", "Nothing/*.npz"],  # empty selection
        ["--clips", "Synthetic/walk_1p0_poses.npz", "--body-model", "/nonexistent/model.npz"],
    ],
)
def test_retarget_bad_inputs_write_nothing(amass_root, tmp_path, extra):
    out = tmp_path / "lib.npz"
    with pytest.raises(SystemExit) as exc:
        cli.main(["retarget", "--amass-root", str(amass_root), "--out", str(out), "--device", "cpu", *extra])
    assert exc.value.code == 2
    assert list(tmp_path.iterdir()) == []
