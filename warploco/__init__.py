"""warploco: goal-conditioned whole-body control of the Unitree H1 on MuJoCo Warp.

Importing the package has no side effects; entry points call :func:`warploco.warp_setup.init_warp`.
"""

__version__ = "0.1.0"
