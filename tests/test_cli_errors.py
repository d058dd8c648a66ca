"""Every `warploco` command reports a user error in one line, without a traceback, and exits 2 (run as the
console script would be, in a child process, so what the user sees is what is checked)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from test_export_rollout import stepped_rollout

from warploco.assets import ASSET_DIR
from warploco.export import rollout as ro


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("cli_errors")
    good = ro.write_rollout(d / "good.npz", **stepped_rollout(3, 1))
    with np.load(good) as z:
        data = {k: z[k] for k in z.files}
    np.savez(d / "v2.npz", **dict(data, format_version=np.int64(2)))
    zero = {k: (v[:0] if v.ndim >= 2 else v) for k, v in data.items()}
    np.savez(d / "zero.npz", **zero)
    (d / "plain_file").write_text("x")
    (d / "junk.pt").write_bytes(b"\x00junk")
    return d


def _cases(d):
    f = str(d / "plain_file")
    return [
        (["bench", "--num-envs", "-3"], "num_envs"),
        (["bench", "--reps", "0", "--num-envs", "2"], "--reps and --blocks must be >= 1"),
        (["bench", "--device", "foo", "--num-envs", "2"], "device 'foo'"),
        (["synth", "--out", f], "Not a directory"),
        (["assets", "--out", f], "File exists"),
        (["demo", "--num-envs", "0", "--out", str(d / "demo")], "num_envs must be > 0"),
        (["demo", "--device", "foo", "--out", str(d / "demo")], "device 'foo'"),
        (["export-usd", str(d / "missing.npz"), "--out", str(d / "o.usda")], "missing.npz does not exist"),
        (["export-usd", str(d / "v2.npz"), "--out", str(d / "o.usda")], "field 'format_version': expected 1, got 2"),
        (["export-usd", str(d / "good.npz"), "--out", str(d / "o.txt")], "expected a .usd, .usda or .usdc file"),
        (["video", str(d / "zero.npz"), "--out", str(d / "o.mp4")], "zero.npz: field 'qpos': zero frames"),
        (["video", str(d / "good.npz"), "--out", str(d / "o.mp4"), "--width", "15"], "video width 15"),
        (["export-policy", "--checkpoint", str(d / "junk.pt"), "--out", str(d / "p.onnx")], "not a torch checkpoint"),
        (["export-policy", "--checkpoint", str(d / "none.pt"), "--out", str(d / "p.onnx")], "none.pt: no such"),
        # output paths are checked before the work (issue 22)
        (["export-usd", str(d / "good.npz"), "--out", str(ASSET_DIR / "h1.usda")], "inside the committed assets"),
        (["video", str(d / "good.npz"), "--out", str(d)], "is a folder, expected a file"),
        (["pretrain", "--motions", str(d / "good.npz"), "--out", f"{f}/actor.pt"], "plain_file is not a folder"),
        (["train", "--num-envs", "100000000", "--out", str(d / "huge")], "--num-envs 100000000: needs about"),
    ]


def test_user_errors_are_one_line_and_exit_2(files):
    env = {k: v for k, v in os.environ.items() if k != "WARPLOCO_DEBUG"}
    failures = []
    for argv, expected in _cases(files):
        proc = subprocess.run(
            [sys.executable, "-m", "warploco.cli", *argv], capture_output=True, text=True, env=env, check=False
        )
        text = proc.stdout + proc.stderr
        errors = [ln for ln in text.splitlines() if " ERROR " in ln]
        ok = proc.returncode == 2 and "Traceback" not in text and len(errors) == 1 and expected in errors[0]
        if not ok:
            failures.append(f"warploco {' '.join(argv)}: rc={proc.returncode}\n{text[-1500:]}")
    assert not failures, "\n\n".join(failures)
    assert sorted(p.name for p in files.iterdir()) == ["good.npz", "junk.pt", "plain_file", "v2.npz", "zero.npz"]
