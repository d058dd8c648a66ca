"""Test setup: every Warp kernel runs on the CPU device, with the kernel cache in a fixed folder
(``$WARPLOCO_WARP_CACHE`` or ``~/.cache/warploco/warp``) so repeated runs skip compilation."""

from __future__ import annotations

import numpy as np
import pytest

from warploco.warp_setup import init_warp

wp = init_warp()


@pytest.fixture(scope="session")
def cpu():
    """The CPU Warp device (all kernel tests run there)."""
    return wp.get_device("cpu")


@pytest.fixture
def rng():
    """A seeded NumPy generator (fresh per test)."""
    return np.random.default_rng(0)


@pytest.fixture
def random_qpos():
    """Sampler of H1 MuJoCo qpos rows, ``random_qpos(rng, n, spread=1.0)`` -> (n, 7 + 19): root position
    ~ N(0, 1) [m], a uniformly random unit quaternion, joint angles uniform in the middle ``spread``
    fraction of each joint's range [rad]."""
    from warploco import robot

    lo, hi = robot.H1.joint_array("range").T

    def sample(rng: np.random.Generator, n: int, spread: float = 1.0) -> np.ndarray:
        qpos = np.zeros((n, 7 + lo.size))
        qpos[:, :3] = rng.normal(size=(n, 3))
        quat = rng.normal(size=(n, 4))
        qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
        mid, half = (lo + hi) / 2, (hi - lo) / 2
        qpos[:, 7:] = mid + spread * half * rng.uniform(-1, 1, size=(n, lo.size))
        return qpos

    return sample
