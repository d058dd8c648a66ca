"""experiments/plot_runs.py: the sustained threshold crossings on a scripted training curve, the
figure, and a clear error for a train.csv without the columns it needs."""

import csv
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

EXP = Path(__file__).resolve().parents[1] / "experiments"
sys.path.insert(0, str(EXP))
import plot_runs  # noqa: E402

COLS = ["iteration", "env_steps", "wall_s", "mean_return", "mean_episode_length", "lin_vel_error",
        "yaw_rate_error", "hand_pos_error", "fall_rate"]  # fmt: skip


def _write(path: Path, n: int = 100) -> dict[str, np.ndarray]:
    it = np.arange(1, n + 1)
    run = {
        "iteration": it,
        "env_steps": it * 1000,
        "wall_s": it * 0.5,
        "mean_return": it.astype(float),
        "mean_episode_length": np.where(it >= 30, 1000.0, 100.0),
        "lin_vel_error": np.where(it >= 50, 0.1, 0.5),
        "yaw_rate_error": np.full(n, 0.5),  # never below 0.3
        "hand_pos_error": np.full(n, 0.1),
        "fall_rate": np.where(it >= 10, 0.0, 1.0),
    }
    run["fall_rate"][70] = 1.0  # one bad iteration: the 20-iteration mean stays >= 0.05 until it leaves
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(COLS)
        w.writerows(zip(*(run[c] for c in COLS), strict=True))
    return run


def test_rolling_mean_matches_numpy():
    x = np.random.default_rng(0).normal(size=50)
    m = plot_runs.rolling_mean(x, 7)
    want = [x[max(0, i - 6) : i + 1].mean() for i in range(50)]
    np.testing.assert_allclose(m, want, rtol=1e-12)


def test_crossings_are_sustained(tmp_path):
    _write(tmp_path / "train.csv")
    run = plot_runs.load(tmp_path / "train.csv")
    c = plot_runs.crossings(run, max_len=1000.0, window=20)
    # length: the 20-iteration mean of (100 x 0.1 + 1000 x k) / 20 reaches 900 when k >= 18 of the last
    # 20 are 1000, i.e. at iteration 30 + 17 = 47
    assert c["length >= 90%"] == (47000.0, 23.5)
    # velocity: the mean of 0.5s and 0.1s is < 0.25 when >= 13 of 20 are 0.1: iteration 50 + 12 = 62
    assert c["vel < 0.25"] == (62000.0, 31.0)
    # falls: one 1.0 at index 70 (iteration 71) keeps the mean at 0.05 (not < 0.05) through iteration 90
    assert c["falls < 5%"] == (91000.0, 45.5)
    assert c["yaw < 0.3"] is None and c["all"] is None


def test_cli_writes_figure_and_refuses_bad_csv(tmp_path):
    _write(tmp_path / "a.csv")
    r = subprocess.run([sys.executable, str(EXP / "plot_runs.py"), f"a={tmp_path / 'a.csv'}", "--out",
                        str(tmp_path / "c.png")], capture_output=True, text=True)  # fmt: skip
    assert r.returncode == 0, r.stderr
    assert (tmp_path / "c.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "a: vel < 0.25: 0.1 M / 31 s" in r.stdout and "yaw < 0.3: not held" in r.stdout
    (tmp_path / "bad.csv").write_text("env_steps,wall_s\n1,2\n")
    with pytest.raises(ValueError, match=r"bad\.csv: missing columns \['mean_return'"):
        plot_runs.load(tmp_path / "bad.csv")
