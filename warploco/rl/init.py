"""Start PPO from a pretrained actor (``actor.pt`` written by :func:`warploco.actor.save_actor`).

Call :func:`apply_pretrained_actor` right after building the ``OnPolicyRunner`` and before any
``learn``::

    runner = OnPolicyRunner(RslRlVecEnv(env), to_rsl_rl(runner_cfg), device=device)
    apply_pretrained_actor(runner, "actor.pt", init_std=0.3, freeze_normalizer=True)

What it does:

1. **Checks** that the checkpoint fits the runner, raising ``ValueError`` that names the file, the
   field and the mismatch: format tag and version; observation layout (``POLICY_SLICES``, 72 entries)
   and observation config (scales, clip) against the env's; joint names and order; action count and
   action scale; every actor tensor's name and shape against ``runner.alg.actor`` (so hidden sizes
   that differ from the runner config are refused, naming the first layer that differs).
2. **Loads** the MLP weights into ``runner.alg.actor``.
3. **Action std**: sets the Gaussian's initial standard deviation to ``init_std`` (lower than
   the from-scratch 1.0, so that PPO's first rollouts stay near the pretrained motion).
4. **Observation normaliser** (the pretrained actor only makes sense with the statistics it was
   trained with; rsl-rl's ``EmpiricalNormalization`` would otherwise keep averaging the RL
   observations into them and the actor's inputs would drift after the first PPO update):

   * runner actor with ``obs_normalization=True`` (our default): the normaliser starts from the
     checkpoint's mean/std/count. With ``freeze_normalizer=True`` (default) it is frozen by setting
     its ``until`` to its current count (rsl-rl's ``update`` returns early once ``count >= until``),
     so ``update_normalization`` during PPO leaves it unchanged. ``until`` is not saved in rsl-rl
     checkpoints: after ``runner.load`` on resume, call :func:`freeze_actor_normalizer` again. With
     ``freeze_normalizer=False`` it keeps updating from the pretraining statistics (count included).
   * runner actor with ``obs_normalization=False`` (identity): the statistics are **folded into the
     first linear layer** (``W' = W / (std + eps)``, ``b' = b - W' mean``), which gives the same
     function with nothing left to drift.

The critic is not touched (its own normaliser learns as usual).
"""

from __future__ import annotations

import logging
import os

import torch

from warploco import robot
from warploco.actor import load_actor_checkpoint
from warploco.config import to_dict
from warploco.kernels import observations as k_obs

log = logging.getLogger(__name__)


def freeze_actor_normalizer(runner) -> bool:
    """Freeze ``runner``'s actor normaliser at its current statistics; False if it has none."""
    norm = runner.alg.get_policy().obs_normalizer
    if not hasattr(norm, "until"):
        return False
    norm.until = int(norm.count)
    return True


def check_compatible(ckpt: dict, runner, *, source: str | os.PathLike = "<checkpoint>") -> None:
    """Raise ``ValueError`` (naming ``source``, the field and the mismatch) unless the checkpoint fits."""
    layout = ckpt["obs_layout"]
    want = {k: [s.start, s.stop] for k, s in k_obs.POLICY_SLICES.items()}
    got = {k: list(v) for k, v in layout.get("policy_slices", {}).items()}
    if layout.get("policy_obs_dim") != k_obs.POLICY_OBS_DIM or got != want:
        raise ValueError(
            f"{source}: field 'obs_layout': checkpoint {layout.get('policy_obs_dim')} entries {got}, "
            f"this build {k_obs.POLICY_OBS_DIM} entries {want}"
        )
    if list(ckpt["joint_names"]) != list(robot.JOINT_NAMES):
        raise ValueError(f"{source}: field 'joint_names': {ckpt['joint_names']} != robot {list(robot.JOINT_NAMES)}")
    env_cfg = getattr(runner.env, "cfg", None)
    if env_cfg is not None:
        obs_cfg = to_dict(env_cfg.observations)
        if ckpt["observation_cfg"] != obs_cfg:
            theirs = ckpt["observation_cfg"]
            diff = [f"{k} {theirs.get(k)} vs env {v}" for k, v in sorted(obs_cfg.items()) if theirs.get(k) != v]
            raise ValueError(f"{source}: field 'observation_cfg': {', '.join(diff)}")
        if abs(float(ckpt["action_scale"]) - env_cfg.control.action_scale) > 1e-9:
            raise ValueError(
                f"{source}: field 'action_scale': {ckpt['action_scale']} vs env control.action_scale "
                f"{env_cfg.control.action_scale}"
            )
    actor = runner.alg.get_policy()
    if ckpt["num_actions"] != runner.env.num_actions:
        raise ValueError(f"{source}: field 'num_actions': {ckpt['num_actions']} vs env {runner.env.num_actions}")
    if getattr(actor, "obs_dim", k_obs.POLICY_OBS_DIM) != k_obs.POLICY_OBS_DIM:
        raise ValueError(f"{source}: field 'obs_layout': runner actor reads {actor.obs_dim} observations, expected 72")
    mine = {k: tuple(v.shape) for k, v in ckpt["actor_state_dict"].items() if not k.startswith("obs_normalizer.")}
    theirs = {k: tuple(v.shape) for k, v in actor.state_dict().items() if not k.startswith("obs_normalizer.")}
    for k in sorted(set(mine) | set(theirs)):
        if mine.get(k) != theirs.get(k):
            raise ValueError(
                f"{source}: field 'actor_state_dict': tensor {k!r} is {mine.get(k)} in the checkpoint, "
                f"{theirs.get(k)} in the runner's actor (policy_cfg {ckpt['policy_cfg']})"
            )


def apply_pretrained_actor(runner, path: str | os.PathLike, *, init_std: float, freeze_normalizer: bool = True) -> dict:
    """Load ``actor.pt`` into ``runner.alg.actor`` (see the module docstring); returns the checkpoint.

    Args:
        runner: an rsl-rl ``OnPolicyRunner`` built on our env (``RslRlVecEnv``) and ``to_rsl_rl`` config.
        path: the pretrained actor checkpoint.
        init_std: initial action standard deviation of PPO's Gaussian (> 0).
        freeze_normalizer: keep the actor's observation normaliser at the pretraining statistics.
    """
    if not init_std > 0:
        raise ValueError(f"init_std must be > 0, got {init_std}")
    ckpt = load_actor_checkpoint(path)
    check_compatible(ckpt, runner, source=path)
    actor = runner.alg.get_policy()
    dev = next(actor.parameters()).device
    state = {k: v for k, v in ckpt["actor_state_dict"].items() if not k.startswith("obs_normalizer.")}
    norm = actor.obs_normalizer
    stats = ckpt["obs_normalizer"]
    with torch.no_grad():
        if hasattr(norm, "_mean"):
            if stats is None:
                raise ValueError(
                    f"{path}: field 'obs_normalizer': the runner normalises observations, "
                    "the checkpoint has no statistics"
                )
            for k in ("_mean", "_var", "_std", "count"):
                getattr(norm, k).copy_(stats[k].to(dev))
            if freeze_normalizer:
                freeze_actor_normalizer(runner)
        elif stats is not None:
            std = stats["_std"].reshape(-1).to(torch.float32) + stats["eps"]
            mean = stats["_mean"].reshape(-1).to(torch.float32)
            w, b = state["mlp.0.weight"].to(torch.float32), state["mlp.0.bias"].to(torch.float32)
            w_new = w / std[None, :]
            state["mlp.0.weight"] = w_new
            state["mlp.0.bias"] = b - w_new @ mean
        missing, unexpected = actor.load_state_dict(state, strict=False)
        bad = [k for k in missing if not k.startswith("obs_normalizer.")] + list(unexpected)
        if bad:
            raise ValueError(f"{path}: field 'actor_state_dict': tensors {bad} do not match the runner's actor")
        dist = actor.distribution
        if hasattr(dist, "set_std_"):  # warploco.rl.distribution.SafeGaussianDistribution (checks its range)
            dist.set_std_(init_std)
        elif hasattr(dist, "std_param"):
            dist.std_param.fill_(init_std)
        elif hasattr(dist, "log_std_param"):
            dist.log_std_param.fill_(float(torch.log(torch.tensor(init_std))))
        else:
            raise ValueError(f"runner actor distribution {type(dist).__name__} has no std parameter to set")
    how = "frozen" if freeze_normalizer else "updating"
    how = how if hasattr(norm, "_mean") else "folded into the first layer"
    log.info("pretrained actor %s loaded (init std %.3g, normaliser %s)", path, init_std, how)
    return ckpt
