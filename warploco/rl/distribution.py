"""A Gaussian action distribution whose standard deviation can never be non-positive or NaN.

rsl-rl's ``GaussianDistribution`` clamps the std, but a NaN parameter (a NaN gradient step) stays
NaN through the clamp and poisons every sample. :class:`SafeGaussianDistribution` keeps the std in
log space (so it is positive by construction), repairs non-finite log-std entries in place (NaN ->
the initial std, +-inf -> the range ends) before every use, and clamps to ``std_range``. The repair
runs on the device, without a host sync.
"""

from __future__ import annotations

import math

import torch
from rsl_rl.modules.distribution import GaussianDistribution, Normal

CLASS_NAME = "warploco.rl.distribution:SafeGaussianDistribution"
"""What ``distribution_cfg["class_name"]`` names to get this class from rsl-rl."""


class SafeGaussianDistribution(GaussianDistribution):
    """Diagonal Gaussian with a learned log std clamped to ``std_range`` and repaired when non-finite."""

    def __init__(
        self,
        output_dim: int,
        init_std: float = 1.0,
        std_range: tuple[float, float] = (1e-3, 10.0),
        std_type: str = "log",
        learn_std: bool = True,
    ) -> None:
        if std_type != "log":
            raise ValueError(
                f"SafeGaussianDistribution keeps the std in log space; std_type must be 'log', got {std_type!r}"
            )
        lo, hi = std_range
        if not (0.0 < lo <= init_std <= hi and math.isfinite(hi)):
            raise ValueError(f"need 0 < std_range[0] <= init_std <= std_range[1] < inf, got {init_std} and {std_range}")
        super().__init__(output_dim, init_std=init_std, std_range=std_range, std_type="log", learn_std=learn_std)
        self._log_init = math.log(init_std)

    @torch.no_grad()
    def repair_(self) -> None:
        """Replace non-finite log-std entries in place: NaN -> log(init_std), +-inf -> the range ends."""
        lo, hi = self.log_std_range
        self.log_std_param.nan_to_num_(nan=self._log_init, posinf=hi, neginf=lo)

    def update(self, mlp_output: torch.Tensor) -> None:
        """Distribution for this batch of MLP outputs (means). Shape: (batch, output_dim)."""
        self.repair_()
        lo, hi = self.log_std_range
        self._distribution = Normal(mlp_output, torch.exp(self.log_std_param.clamp(lo, hi)))

    def sample(self) -> torch.Tensor:
        """A draw ``mean + std * N(0, 1)``: what ``torch.normal(mean, std)`` computes (ATen draws
        ``normal_(0, 1)`` and scales it, same generator offsets), without its host-synchronising check
        that every std is >= 0 (positive here by construction), which also makes the draw impossible
        to capture in a CUDA graph (issue 18)."""
        d = self._distribution
        with torch.no_grad():
            return torch.randn_like(d.loc).mul_(d.scale).add_(d.loc)

    def set_std_(self, std: float) -> None:
        """Set every std entry to ``std`` (e.g. the lower initial std of a pretrained actor)."""
        lo, hi = self.std_range
        if not lo <= std <= hi:
            raise ValueError(f"std {std} outside the distribution's range {tuple(self.std_range)}")
        with torch.no_grad():
            self.log_std_param.fill_(math.log(std))
