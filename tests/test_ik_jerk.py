"""kernels/ik.py: the jerk-penalised smoother (the retargeter's jerk term) against a dense NumPy solve."""

import numpy as np
import pytest

from warploco.kernels import ik


def _dense(x: np.ndarray, lam: float) -> np.ndarray:
    n = x.shape[0]
    if n < 4:
        return x.copy()
    d = np.zeros((n - 3, n))
    for i in range(n - 3):
        d[i, i : i + 4] = (-1.0, 3.0, -3.0, 1.0)
    return np.linalg.solve(np.eye(n) + lam * d.T @ d, x)


@pytest.mark.parametrize("lam", [0.5, 3.0, 300.0])
def test_jerk_smooth_matches_the_dense_least_squares_solve(cpu, rng, lam):
    lengths = [1, 3, 4, 5, 17, 120]
    x = rng.normal(size=(sum(lengths), 5))
    y = ik.jerk_smooth(x, lengths, lam, device=cpu)
    at = 0
    for n in lengths:
        np.testing.assert_allclose(y[at : at + n], _dense(x[at : at + n], lam), atol=1e-10, rtol=0)
        at += n
    # clips are independent: the first rows alone give the same result
    np.testing.assert_allclose(ik.jerk_smooth(x[:4], [1, 3], lam, device=cpu), x[:4])


def test_jerk_smooth_keeps_quadratics_and_halves_the_cutoff_amplitude(cpu):
    t = np.arange(400, dtype=np.float64)
    quad = (0.3 + 0.02 * t - 1e-4 * t**2)[:, None]
    lam = ik.jerk_lambda(8.0, 50.0)
    np.testing.assert_allclose(ik.jerk_smooth(quad, [400], lam, device=cpu), quad, atol=1e-9)  # no third difference
    # away from the ends a sinusoid at f is scaled by 1 / (1 + lam (2 sin(pi f / fps))^6): 1/2 at the cutoff
    for f in (2.0, 8.0, 20.0):
        s = np.sin(2 * np.pi * f * t / 50.0)[:, None]
        y = ik.jerk_smooth(s, [400], lam, device=cpu)
        gain = float(y[100:300, 0] @ s[100:300, 0] / (s[100:300, 0] @ s[100:300, 0]))
        want = 1.0 / (1.0 + lam * (2.0 * np.sin(np.pi * f / 50.0)) ** 6)
        assert gain == pytest.approx(want, rel=0.01, abs=1e-4), f
        assert (f < 8.0 and gain > 0.99) or (f == 8.0 and abs(gain - 0.5) < 0.01) or (f > 8.0 and gain < 0.02)
    np.testing.assert_array_equal(ik.jerk_smooth(quad, [400], 0.0, device=cpu), quad)


def test_jerk_smooth_rejects_bad_input(cpu):
    with pytest.raises(ValueError, match="sum"):
        ik.jerk_smooth(np.zeros((5, 2)), [2, 2], 1.0, device=cpu)
    with pytest.raises(ValueError, match="lam"):
        ik.jerk_smooth(np.zeros((5, 2)), [5], -1.0, device=cpu)
    with pytest.raises(ValueError, match="cutoff"):
        ik.jerk_lambda(30.0, 50.0)
