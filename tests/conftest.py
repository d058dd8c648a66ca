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
