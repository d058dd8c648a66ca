"""Typed PPO / runner configuration, converted to rsl-rl's dict at the boundary (:func:`to_rsl_rl`)."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any


@dataclass(kw_only=True)
class PolicyCfg:
    """Actor and critic MLPs (rsl-rl ``MLPModel``)."""

    actor_hidden_dims: tuple[int, ...] = (512, 256, 128)
    critic_hidden_dims: tuple[int, ...] = (512, 256, 128)
    activation: str = "elu"
    init_noise_std: float = 1.0
    """Initial action standard deviation of the Gaussian policy."""
    noise_std_range: tuple[float, float] = (1e-3, 10.0)
    """The action std is kept in log space and clamped to this range (never <= 0 or NaN:
    :class:`warploco.rl.distribution.SafeGaussianDistribution`)."""
    obs_normalization: bool = True
    """Empirical observation normalisation (running mean/std) in both networks."""


@dataclass(kw_only=True)
class PPOCfg:
    """rsl-rl PPO hyper-parameters (names as in ``rsl_rl.algorithms.PPO``)."""

    num_learning_epochs: int = 5
    num_mini_batches: int = 4
    clip_param: float = 0.2
    gamma: float = 0.99
    lam: float = 0.95
    value_loss_coef: float = 1.0
    entropy_coef: float = 0.005
    learning_rate: float = 1.0e-3
    max_grad_norm: float = 1.0
    use_clipped_value_loss: bool = True
    schedule: str = "adaptive"
    desired_kl: float = 0.01
    use_mixed_precision: bool = False
    """rsl-rl's bf16 autocast of the update's forward pass and loss (CUDA; off: float32)."""
    fast: bool = False
    """Update with :class:`warploco.rl.fast_ppo.FastPPO` (rsl-rl's PPO, same algorithm and checkpoints,
    without host syncs in the epoch loop; fused Adam; CUDA graphs on CUDA) instead of rsl-rl's ``PPO``."""
    cuda_graph: bool = True
    """With ``fast`` on CUDA (one process): minibatch step and rollout inference in CUDA graphs."""
    tf32_matmul: bool = False
    """With ``fast`` on CUDA: float32 matmuls on TF32 tensor cores (process-wide; off: full float32)."""
    cuda_graph_capture_mode: str = "global"
    """With ``fast`` and ``cuda_graph``: ``torch.cuda.graph``'s ``capture_error_mode`` (``global``,
    ``thread_local`` or ``relaxed``)."""


@dataclass(kw_only=True)
class RunnerCfg:
    """rsl-rl ``OnPolicyRunner`` settings."""

    num_steps_per_env: int = 24
    """Rollout length per env per iteration (policy steps)."""
    max_iterations: int = 1500
    save_interval: int = 100
    """Iterations between checkpoints."""
    logger: str = "tensorboard"
    policy: PolicyCfg = field(default_factory=PolicyCfg)
    algorithm: PPOCfg = field(default_factory=PPOCfg)
    check_for_nan: bool = False
    """rsl-rl's per-step NaN check of observations/rewards (a host sync every step). Off: the env
    already resets non-finite envs and counts them (``Env/nonfinite_states``)."""


def to_rsl_rl(cfg: RunnerCfg) -> dict[str, Any]:
    """The ``train_cfg`` dict ``rsl_rl.runners.OnPolicyRunner`` expects (rsl-rl 5.x layout)."""
    p = cfg.policy
    from warploco.rl.distribution import CLASS_NAME

    dist = {
        "class_name": CLASS_NAME,
        "init_std": p.init_noise_std,
        "std_type": "log",
        "std_range": list(p.noise_std_range),
    }
    return {
        "num_steps_per_env": cfg.num_steps_per_env,
        "max_iterations": cfg.max_iterations,
        "save_interval": cfg.save_interval,
        "logger": cfg.logger,
        "check_for_nan": cfg.check_for_nan,
        "obs_groups": {"actor": ["policy"], "critic": ["critic"]},
        "actor": {
            "class_name": "MLPModel",
            "hidden_dims": list(p.actor_hidden_dims),
            "activation": p.activation,
            "obs_normalization": p.obs_normalization,
            "distribution_cfg": dist,
        },
        "critic": {
            "class_name": "MLPModel",
            "hidden_dims": list(p.critic_hidden_dims),
            "activation": p.activation,
            "obs_normalization": p.obs_normalization,
        },
        "algorithm": _algorithm(cfg.algorithm),
    }


def _algorithm(a: PPOCfg) -> dict[str, Any]:
    """rsl-rl's ``algorithm`` dict: ``PPO``, or ``FastPPO`` with its two extra arguments."""
    d = dataclasses.asdict(a)
    fast = d.pop("fast")
    if fast:
        from warploco.rl.fast_ppo import CLASS_NAME as FAST_PPO

        return {"class_name": FAST_PPO, **d}
    if a.tf32_matmul:
        raise ValueError("algorithm.tf32_matmul needs algorithm.fast = True (rsl-rl's PPO has no such option)")
    del d["cuda_graph"], d["tf32_matmul"], d["cuda_graph_capture_mode"]
    return {"class_name": "PPO", **d}
