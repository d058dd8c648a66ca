"""Test helper: a policy checkpoint as OnPolicyRunner.save writes it, without training."""

from __future__ import annotations

from pathlib import Path

import torch

from warploco.rl import checkpoint as ck


def write_untrained_checkpoint(path: Path, cfg, *, iteration: int, meta_extra: dict | None = None) -> Path:
    """``cfg``'s actor with a 'trained' normaliser (random mean/std, seeded by the caller), saved with
    warploco metadata (plus ``meta_extra``) and rsl-rl's ``iter`` = ``iteration``."""
    actor = ck.make_actor(cfg.runner)
    norm = actor.obs_normalizer
    with torch.no_grad():
        norm._mean.copy_(torch.randn_like(norm._mean))
        norm._std.copy_(torch.rand_like(norm._std) * 2 + 0.1)
        norm._var.copy_(norm._std**2)
        norm.count.fill_(1000)
    data = {
        "actor_state_dict": actor.state_dict(),
        "critic_state_dict": {},
        "optimizer_state_dict": {},
        "iter": iteration,
        "infos": {"warploco": {**ck.make_meta(cfg), **(meta_extra or {})}},
    }
    torch.save(data, path)
    return path
