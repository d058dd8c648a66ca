"""experiments/two_engine_table.py and plot_periodic.py: the numbers they print come from the tables they read,
a scripted periodic-evaluation curve gives the known first-held crossings, and bad input is named."""

import csv
import sys
from pathlib import Path

import numpy as np
import pytest

EXP = Path(__file__).resolve().parents[1] / "experiments"
sys.path.insert(0, str(EXP))
import plot_periodic  # noqa: E402
import two_engine_table  # noqa: E402

EVAL_COLS = ["scenario", "cmd_vx", "cmd_vy", "cmd_yaw", "ss_vx", "ss_vy", "ss_yaw", "track_rel_err", "drift_lin",
             "drift_yaw", "hand_err_ss", "fall_rate", "fall_ub95", "trials", "action_rate", "pass"]  # fmt: skip


def _eval_csv(path: Path, ss_vx: float, passed: bool) -> Path:
    rows = [
        ["stand", 0, 0, 0, 0.01, 0.0, 0.02, "", 0.01, 0.02, "", 0.0, 0.002, 1600, 0.4, True],
        ["backward", -0.4, 0, 0, ss_vx, 0.0, 0.0, abs(ss_vx + 0.4) / 0.4, "", "", "", 0.25, 0.3, 4, 0.6, passed],
    ]
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(EVAL_COLS)
        w.writerows(rows)
    return path


def test_two_engine_table_rows_from_both_tables(tmp_path):
    w = two_engine_table.read_table(_eval_csv(tmp_path / "w.csv", -0.30, False))
    m = two_engine_table.read_table(_eval_csv(tmp_path / "m.csv", -0.38, True))
    md = two_engine_table.markdown(w, m).splitlines()
    assert len(md) == 4 and md[1].startswith("|---")
    back = md[3]
    assert "-0.300/" in back and "-0.380/" in back  # each engine's own steady state
    assert "0.250 / 0.050" in back  # tracking error warp / mujoco
    assert "1/4 (0.3000) / 1/4 (0.3000)" in back  # falls = rate x trials, with the bound
    assert back.endswith("| FAIL/PASS |")
    assert "0.010, 0.020 / 0.010, 0.020" in md[2]  # standing drift of both engines


def test_two_engine_table_errors(tmp_path, capsys):
    bad = tmp_path / "bad.csv"
    bad.write_text("scenario,foo\nstand,1\n")
    with pytest.raises(ValueError, match=r"bad\.csv: not a warploco eval table.*ss_vx"):
        two_engine_table.read_table(bad)
    w = two_engine_table.read_table(_eval_csv(tmp_path / "w.csv", -0.3, False))
    m = dict(w)
    m.pop("stand")
    with pytest.raises(ValueError, match="only one of the two tables.*stand"):
        two_engine_table.markdown(w, m)
    assert two_engine_table.main([str(bad), str(tmp_path / "w.csv")]) == 2
    assert "not a warploco eval table" in capsys.readouterr().err


def _periodic_csv(path: Path) -> Path:
    steps = np.arange(1, 9) * 10_000_000
    track = [1.0, 0.5, 0.14, 0.2, 0.12, 0.1, 0.1, 0.09]  # first below 0.15 at 30 M, held only from 50 M
    hand = [0.2, 0.04, 0.04, 0.04, 0.04, 0.04, 0.04, 0.04]  # held from 20 M
    drift = [0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3, 0.3]  # never
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["updates", "env_steps", "passed", "num_failures", "worst_track_rel_err", "max_hand_err_ss",
                    "max_drift_lin", "max_drift_yaw"])  # fmt: skip
        for i, s in enumerate(steps):
            w.writerow([i + 1, s, 0, 3, track[i], hand[i], drift[i] / 2, drift[i]])
    return path


def test_plot_periodic_first_held_crossings_and_figure(tmp_path, capsys):
    p = _periodic_csv(tmp_path / "eval_periodic.csv")
    d = plot_periodic.read_periodic(p)
    assert plot_periodic.first_below(d["env_steps"], d["worst_track_rel_err"], 0.15) == 50e6
    assert plot_periodic.first_below(d["env_steps"], d["max_hand_err_ss"], 0.05) == 20e6
    assert plot_periodic.first_below(d["env_steps"], d["max_drift"], 0.05) is None  # max of lin and yaw
    out = tmp_path / "c.png"
    assert plot_periodic.main([f"run={p}", "--out", str(out)]) == 0
    assert out.stat().st_size > 10_000
    line = capsys.readouterr().out.splitlines()[-1].split()
    assert line == ["run", "80.0", "no", "50.0", "20.0", "never"]


def test_plot_periodic_bad_input(tmp_path, capsys):
    bad = tmp_path / "x.csv"
    bad.write_text("env_steps,passed\n1,0\n")
    assert plot_periodic.main([f"a={bad}", "--out", str(tmp_path / "o.png")]) == 2
    assert "x.csv: not an eval_periodic.csv" in capsys.readouterr().err
    assert plot_periodic.main([str(bad), "--out", str(tmp_path / "o.png")]) == 2
    assert "LABEL=PATH" in capsys.readouterr().err
