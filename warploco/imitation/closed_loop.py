"""Closed-loop measurement of pretrained actors (no RL): from reference states of held-out clips, with
goals from those clips, how long does the H1 stay up and how closely does it track the reference?

Every policy starts from the same frames (:class:`~warploco.imitation.dagger.ReferenceRollout`):
rows (a) the pretrained actor (reference pairs only), (b) after DAgger, (c) zero action (PD holding the
default pose), (d) a randomly initialised actor (rsl-rl's initialisation, the same normaliser
statistics as (a)). Columns: mean episode length [s] over the horizon (an episode ends at the first
fall; envs that stay up count the whole horizon), fall fraction, and the joint-angle RMS error [rad]
and mean hand/foot position error [m] (pelvis-relative, heading frame) over the first
``track_s`` seconds, averaged over alive in-clip steps.
"""

from __future__ import annotations

import logging
import math
from dataclasses import dataclass

import numpy as np
import torch

from warploco.config import EnvCfg
from warploco.imitation import pretrain as P
from warploco.imitation.dagger import Policy, ReferenceRollout, actor_policy
from warploco.imitation.motion_lib import MotionLibrary
from warploco.rl.config import PolicyCfg

log = logging.getLogger(__name__)


@dataclass(kw_only=True)
class ClosedLoopCfg:
    """The measurement's size."""

    num_envs: int = 64
    """Parallel envs (each starts at a random frame of a held-out clip)."""
    horizon_s: float = 4.0
    """Rollout length [s] (the episode-length cap)."""
    track_s: float = 1.0
    """Tracking errors are averaged over this first part of each rollout [s]."""
    goal_lookahead: int = 5
    seed: int = 0


def zero_policy(obs: torch.Tensor) -> torch.Tensor:
    """Zero action: the PD targets hold the default pose."""
    return torch.zeros(obs.shape[0], 19, device=obs.device)


def random_actor(like, *, policy_cfg: PolicyCfg | None = None, seed: int = 0):
    """A freshly initialised actor (rsl-rl's init, seeded) with ``like``'s normaliser statistics."""
    torch.manual_seed(seed)
    actor = P.build_actor(policy_cfg, device=like.obs_normalizer._mean.device)
    actor.obs_normalizer.load_state_dict(like.obs_normalizer.state_dict())
    return actor.eval()


def measure(
    lib: MotionLibrary,
    policies: dict[str, Policy],
    clips: list[str],
    cfg: ClosedLoopCfg | None = None,
    *,
    env_cfg: EnvCfg | None = None,
    device: str = "cpu",
) -> list[dict]:
    """One row per policy (same start frames for all). ``clips``: clip names to start from."""
    cfg = cfg or ClosedLoopCfg()
    env_cfg = env_cfg or EnvCfg()
    if not clips:
        raise ValueError("closed-loop measurement: no clips to start from (hold out at least one clip)")
    unknown = sorted(set(clips) - set(lib.clip_names))
    if unknown:
        raise ValueError(f"closed-loop measurement: unknown clips {unknown}")
    idx = [lib.clip_names.index(c) for c in clips]
    roll = ReferenceRollout(lib, cfg.num_envs, device, env_cfg=env_cfg, goal_lookahead=cfg.goal_lookahead)
    dt = env_cfg.policy_dt
    steps = max(1, int(round(cfg.horizon_s / dt)))
    track = max(1, min(steps, int(round(cfg.track_s / dt))))
    starts = roll.sample_starts(idx, np.random.default_rng(cfg.seed), min_remaining=track)
    rows = []
    for name, policy in policies.items():
        roll.start(starts)
        res = roll.run(policy, steps)
        row = {
            "policy": name,
            "num_envs": roll.num_envs,
            "horizon_s": steps * dt,
            "track_s": track * dt,
            "mean_episode_s": float(res.episode_steps.float().mean()) * dt,
            "fall_fraction": float(res.fell.float().mean()),
            "joint_err_rad": _nanmean(res.joint_err[:track]),
            "ee_err_m": _nanmean(res.ee_err[:track]),
            "tracked_steps": int(torch.isfinite(res.joint_err[:track]).sum()),
        }
        rows.append(row)
        log.info("closed loop %-28s %s", name, ", ".join(f"{k} {v:.4g}" for k, v in row.items() if k != "policy"))
    return rows


def _nanmean(x: torch.Tensor) -> float:
    ok = torch.isfinite(x)
    return float(x[ok].mean()) if bool(ok.any()) else math.nan


def standard_policies(actor_reference, actor_dagger=None, *, policy_cfg: PolicyCfg | None = None, seed: int = 0):
    """The (a)-(d) rows: {name: policy}; (b) is left out when ``actor_dagger`` is None."""
    out = {"(a) pretrained": actor_policy(actor_reference)}
    if actor_dagger is not None:
        out["(b) pretrained + DAgger"] = actor_policy(actor_dagger)
    out["(c) zero action"] = zero_policy
    out["(d) random-init actor"] = actor_policy(random_actor(actor_reference, policy_cfg=policy_cfg, seed=seed))
    return out


def format_table(rows: list[dict], *, title: str = "") -> str:
    """The measurement as a fixed-width text table."""
    head = f"{'policy':<26} {'envs':>5} {'ep len [s]':>10} {'falls':>6} {'joint err [rad]':>15} {'ee err [m]':>10}"
    lines = [title] if title else []
    lines += [head, "-" * len(head)]
    for r in rows:
        lines.append(
            f"{r['policy']:<26} {r['num_envs']:>5d} {r['mean_episode_s']:>10.2f} {r['fall_fraction']:>6.2f} "
            f"{r['joint_err_rad']:>15.4f} {r['ee_err_m']:>10.4f}"
        )
    if rows:
        r = rows[0]
        lines.append(f"(episode length capped at {r['horizon_s']:.2f} s; errors over the first {r['track_s']:.2f} s)")
    return "\n".join(lines)
