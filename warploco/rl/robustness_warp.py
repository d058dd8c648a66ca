"""The robustness table in MuJoCo Warp: the rows, schedule and statistics of
:func:`warploco.rl.engine_mujoco.robustness_rows`, each perturbation made by the env's own domain
randomisation with zero-width ranges (``DomainRandCfg``; the ``robust`` preset's kernels).

How each C MuJoCo perturbation maps onto the batched env (what is the same and what is not):

* pushes: ``push_force`` = (F, F) for ``push_duration_s`` on the pelvis, along the heading frame's +y
  (``push_heading_angle`` = +-pi/2 for a positive / negative force), one push starting at step
  ``round(push_start_s / dt)`` (the push timer is set after the env is built; the next push would come
  after 1e6 s). Same as C MuJoCo: a horizontal force at the pelvis, held for whole policy steps. Not the
  same point: MuJoCo Warp's ``xfrc_applied`` acts at the pelvis's centre of mass, as the C harness's does.
* friction: every geom's sliding friction set to the nominal coefficient x ``friction_scale`` (the model's
  geoms share one nominal value; a model where they do not is refused).
* mass: every body's mass and inertia x (1 + ``mass_change``), per world. C MuJoCo's harness also calls
  ``mj_setConst`` (derived constants); MuJoCo Warp keeps the nominal model's derived constants.
* latency: ``latency_steps`` = (k, k).
* observation noise: C MuJoCo adds Gaussian noise of the given std; the env draws uniform noise, here
  with the same std (half width sqrt(3) x std). Same variance, a different distribution.
* initial states: the env's own reset distribution (seeded by ``seed``), not C MuJoCo's draws: the two
  tables are compared as distributions, not env by env.

Every row builds its own env (the model fields are per world, set at construction).
"""

from __future__ import annotations

import logging
import math

import numpy as np

from warploco.config import DomainRandCfg
from warploco.rl import engine_mujoco as em

log = logging.getLogger(__name__)

NOISE_FIELDS = {
    "base_ang_vel": "noise_ang_vel",
    "projected_gravity": "noise_gravity",
    "joint_pos": "noise_joint_pos",
    "joint_vel": "noise_joint_vel",
}
"""Perturbation.obs_noise term -> the DomainRandCfg field of its (uniform) noise."""
NO_PUSH_S = 1.0e6
"""Push interval that keeps a second push out of any robustness episode [s]."""


def domain_rand_for(p: em.Perturbation, *, nominal_friction: float) -> DomainRandCfg:
    """The zero-width ``DomainRandCfg`` that makes perturbation ``p`` in the env (module docstring)."""
    p.validate()
    if not nominal_friction > 0:
        raise ValueError(f"nominal_friction must be > 0, got {nominal_friction}")
    mu = nominal_friction * p.friction_scale
    scale = 1.0 + p.mass_change
    dr = DomainRandCfg(
        enabled=True,
        friction=(mu, mu),
        mass_scale=(scale, scale),
        latency_steps=(int(p.latency_steps), int(p.latency_steps)),
        push_force=(abs(p.push_force), abs(p.push_force)),
        push_duration_s=p.push_duration_s if p.push_force != 0 else 0.0,
        push_interval_s=(NO_PUSH_S, NO_PUSH_S),
        push_heading_angle=math.copysign(math.pi / 2, p.push_force) if p.push_force != 0 else None,
    )
    for term, std in p.obs_noise.items():
        setattr(dr, NOISE_FIELDS[term], math.sqrt(3.0) * float(std))
    dr.validate()
    return dr


def nominal_friction_of(cfg) -> float:
    """The one sliding-friction coefficient of the env model's geoms (``ValueError`` if they differ)."""
    from warploco import robot

    options = robot.SpecOptions(
        scene=True, self_collisions=cfg.sim.self_collisions, leg_collisions=cfg.sim.leg_collisions
    )
    m = robot.compile_model(robot.H1, options)
    mu = np.unique(m.geom_friction[:, 0])
    if len(mu) != 1:
        raise ValueError(f"robustness (warp): the model's geoms have different friction coefficients {mu.tolist()}; "
                         "a friction scale has no single zero-width DomainRandCfg.friction")  # fmt: skip
    return float(mu[0])


def robustness_env(cfg, p: em.Perturbation, *, num_envs: int, horizon_steps: int, seed: int, device: str,
                   motion_lib=None, nominal_friction: float):  # fmt: skip
    """The MuJoCo Warp env of one robustness row: the evaluation's env (:func:`evaluate.make_eval_env`: eval
    seed, no goal resampling, no time-out inside the horizon) with ``p`` as domain randomisation, and the push
    timer set so that the push (if any) starts at ``p.push_start_s``. Without a push the force is zero and the
    next push 1e6 s away: the timer is left as the env set it."""
    from warploco.rl.evaluate import make_eval_env

    dr = domain_rand_for(p, nominal_friction=nominal_friction)
    env = make_eval_env(cfg, num_envs, horizon_steps, seed, device, motion_lib, domain_rand=dr)
    if p.push_force != 0:  # pushes() starts a push in the step where the counted-down timer reaches 0
        env.push_timer.fill_(int(round(p.push_start_s / cfg.policy_dt)) + 1)
    return env


def robustness_rows_warp(
    actor,
    cfg,
    *,
    num_envs: int = 16,
    horizon_s: float = 6.0,
    walk_vx: float = 0.5,
    push_start_s: float = 3.0,
    settle_s: float = 1.0,
    seed: int = 1,
    obs_noise: dict[str, float] | None = None,
    baseline: bool = True,
    perturbations: dict[str, em.Perturbation] | None = None,
    device: str = "cpu",
    motion_lib=None,
) -> list[dict]:
    """The robustness table in MuJoCo Warp (:func:`warploco.rl.engine_mujoco.robustness_rows`' rows and
    fields; the mapping of each perturbation: module docstring).

    Args:
        actor: rsl-rl actor of the policy (a checkpoint's, :meth:`evaluate._Loaded.torch_actor`), on ``device``.
        cfg: The policy's env config (its checkpoint's); its own ``domain_rand`` is replaced per row.
        motion_lib: The motion library its prior reads (``cfg.prior.reference == "library"``).
    """
    import torch

    from warploco.rl.evaluate import Schedule, actor_callable, warp_trace

    if cfg.prior.reference == "library" and motion_lib is None:
        raise ValueError("robustness (warp): the policy's prior reads a motion library: pass it (--motions)")
    dt = cfg.policy_dt
    T = int(round(horizon_s / dt))
    cmd, walk, steady = em.robustness_schedule(num_envs, horizon_s, dt, walk_vx, push_start_s, settle_s)
    schedule = Schedule(dt=dt, scenario=np.zeros((T, num_envs), np.int64), segment=np.zeros((T, num_envs), np.int64),
                        command=cmd.astype(np.float32), names=("robustness",))  # fmt: skip
    rows_in = dict(perturbations or em.robustness_perturbations(obs_noise, push_start_s=push_start_s))
    runs = [(name, p, False) for name, p in rows_in.items()]
    if baseline:
        runs.append(("zero_action_baseline", em.Perturbation(), True))
    mu = nominal_friction_of(cfg)
    policy = actor_callable(actor, num_envs)
    rows = []
    for name, p, zero in runs:
        env = robustness_env(cfg, p, num_envs=num_envs, horizon_steps=T, seed=seed, device=device,
                             motion_lib=motion_lib, nominal_friction=mu)  # fmt: skip

        zeros = torch.zeros((num_envs, env.layout.num_actions), device=env.torch_device)

        def act(obs, _zero=zero, _zeros=zeros):
            return _zeros if _zero else policy(obs)

        trace, _ = warp_trace(env, act, schedule)
        rows.append(em.robustness_stats(name, trace.base_vel, trace.fell, cmd, walk, steady))
        log.info("robustness (warp) %s: survival %.3f (%d/%d falls)", name, rows[-1]["survival"],
                 rows[-1]["falls"], num_envs)  # fmt: skip
    return rows
