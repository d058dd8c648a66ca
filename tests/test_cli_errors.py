"""Every `warploco` command reports a user error in one line, without a traceback, and exits 2 (run in a child
process, so what the user sees is what is checked: one case through ``python -m warploco.cli`` exactly as the
console script runs, the others through ``warploco.cli.main`` in one child, each with fresh logging and its own
captured stdout/stderr, which saves a torch + warp import per case)."""

from __future__ import annotations

import json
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


# One child process runs every case: fresh root logging per case (so `main`'s basicConfig writes to that case's
# captured stderr), SystemExit -> its code, any other exception -> rc 1 with its traceback, as the interpreter would.
_DRIVER = r"""
import contextlib, io, json, logging, sys, traceback
from warploco.cli import main
results = []
for argv in json.loads(sys.argv[1]):
    root = logging.getLogger()
    for h in list(root.handlers):
        root.removeHandler(h)
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf), contextlib.redirect_stderr(buf):
        try:
            main(argv)
            rc = 0
        except SystemExit as e:
            rc = e.code if isinstance(e.code, int) else 1
        except BaseException:
            traceback.print_exc()
            rc = 1
    results.append({"rc": rc, "text": buf.getvalue()})
print("RESULTS" + json.dumps(results))
"""


def _check(argv, expected, rc, text):
    errors = [ln for ln in text.splitlines() if " ERROR " in ln]
    if rc == 2 and "Traceback" not in text and len(errors) == 1 and expected in errors[0]:
        return None
    return f"warploco {' '.join(argv)}: rc={rc}\n{text[-1500:]}"


def test_user_errors_are_one_line_and_exit_2(files):
    env = {k: v for k, v in os.environ.items() if k != "WARPLOCO_DEBUG"}
    cases = _cases(files)
    # the first case exactly as the console script runs it
    argv, expected = cases[0]
    proc = subprocess.run(
        [sys.executable, "-m", "warploco.cli", *argv], capture_output=True, text=True, env=env, check=False
    )
    failures = [_check(argv, expected, proc.returncode, proc.stdout + proc.stderr)]
    # the rest in one child
    proc = subprocess.run(
        [sys.executable, "-c", _DRIVER, json.dumps([a for a, _ in cases[1:]])],
        capture_output=True, text=True, env=env, check=False,
    )  # fmt: skip
    line = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULTS")]
    assert proc.returncode == 0 and line, proc.stdout[-3000:] + proc.stderr[-3000:]
    results = json.loads(line[-1][len("RESULTS") :])
    assert len(results) == len(cases) - 1
    for (argv, expected), r in zip(cases[1:], results, strict=True):
        failures.append(_check(argv, expected, r["rc"], r["text"]))
    failures = [f for f in failures if f]
    assert not failures, "\n\n".join(failures)
    assert sorted(p.name for p in files.iterdir()) == ["good.npz", "junk.pt", "plain_file", "v2.npz", "zero.npz"]


def test_the_driver_sees_a_traceback_and_a_wrong_code():
    """The in-process driver is not more lenient than a child per case: a case that does not fail, or fails
    with a traceback, is reported."""
    env = {k: v for k, v in os.environ.items() if k != "WARPLOCO_DEBUG"}
    argvs = [["assets", "--check"], ["bench", "--nonexistent-flag"], ["bench", "--num-envs", "-3"]]
    proc = subprocess.run(
        [sys.executable, "-c", _DRIVER, json.dumps(argvs)],
        capture_output=True, text=True, env={**env, "WARPLOCO_DEBUG": "1"}, check=False,
    )  # fmt: skip
    results = json.loads([ln for ln in proc.stdout.splitlines() if ln.startswith("RESULTS")][-1][len("RESULTS") :])
    assert results[0]["rc"] == 0 and _check(["assets", "--check"], "x", **results[0]) is not None
    assert results[1]["rc"] == 2 and _check(["bench"], "num_envs", **results[1]) is not None
    # WARPLOCO_DEBUG=1 re-raises the user error: the driver reports the traceback and rc 1
    assert results[2]["rc"] == 1 and "Traceback" in results[2]["text"]
    assert _check(["bench"], "num_envs", **results[2]) is not None
