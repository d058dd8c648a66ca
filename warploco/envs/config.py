"""Re-export of :mod:`warploco.config` (the env's typed configuration lives below ``kernels/`` and
``envs/`` so that kernel launchers can take config types without importing ``envs``)."""

from warploco.config import *  # noqa: F403
from warploco.config import __all__  # noqa: F401
