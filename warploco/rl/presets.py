"""Named training presets: the env config, the PPO/runner config and the run size, in one place.

``tiny``   CPU smoke size (seconds): the whole chain train -> checkpoint -> eval runs in the tests.
``paper``  eq. 4 with exp-kernel tracking terms + what an H1 needs to walk (shaping terms whose
           default weights come from the well-known public H1/G1 velocity tasks, see below), the
           motion prior from the motion library, leg self-collisions; 8192 envs on one GPU.
``eq4``    eq. 4 alone, as written (quadratic tracking penalties, action penalty, prior), with the
           same alive/termination terms: the ablation of Fig. 2's protocol.

Shaping weights of ``paper`` (per second; our terms are multiplied by the policy step, as Isaac
Lab's reward manager does): flat orientation 1.0, joint deviation of hip yaw/roll 0.2 / torso 0.1
(Isaac Lab H1 flat; arms 0.05 here because the arms also follow hand goals), feet air time 1.0 for
biped single stance capped at 0.5 s and gated on a moving goal (Isaac Lab: 1.0 at 0.6 s), foot slip
0.25 (Isaac Lab feet_slide), action rate 0.01 (Isaac Lab 0.005, mjlab 0.1), joint-limit
proximity 1.0 (mjlab), vertical velocity 2.0 and roll/pitch rate 0.05 (legged_gym), base height
10 around 1.0 m (unitree_rl_gym uses 10 around its 1.05 m), torque 2e-6 (H1 torques are ~10x
those of the quadrupeds that 1e-5 was tuned for).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from warploco.config import EnvCfg, RewardCfg, RewardKind, RewardTermCfg
from warploco.rl.config import PolicyCfg, PPOCfg, RunnerCfg

PRESETS = ("tiny", "paper", "eq4")
"""Names accepted by :func:`get_preset`."""


@dataclass(kw_only=True)
class TrainCfg:
    """Everything ``warploco train`` needs besides the command-line overrides."""

    preset: str
    """Name of the preset this came from."""
    env: EnvCfg = field(default_factory=EnvCfg)
    runner: RunnerCfg = field(default_factory=RunnerCfg)
    num_envs: int = 4096
    """Parallel environments."""
    max_env_steps: int = 100_000_000
    """Training budget in env steps (iterations = ceil(budget / (num_envs * num_steps_per_env)))."""
    needs_motion_lib: bool = False
    """The preset's prior (and hand goals) read a motion library: training refuses to start without one."""
    log_interval: int = 24
    """Env steps between the env's log extras (each costs one device-to-host sync)."""
    init_std: float = 0.3
    """Initial action std when the actor comes from pretraining (``--init``)."""
    critic_warmup_iterations: int = 0
    """With ``--init``: PPO iterations that train the critic alone, the actor frozen."""

    @property
    def iterations_for_budget(self) -> int:
        per_it = self.num_envs * self.runner.num_steps_per_env
        return max(1, -(-self.max_env_steps // per_it))


def _paper_rewards() -> RewardCfg:
    exp = RewardKind.EXP
    return RewardCfg(
        lin_vel=RewardTermCfg(weight=1.5, kind=exp, sigma=0.5),
        yaw_rate=RewardTermCfg(weight=1.0, kind=exp, sigma=0.5),
        hand_pos=RewardTermCfg(weight=0.5, kind=exp, sigma=RewardCfg().hand_pos.sigma),
        action=RewardTermCfg(weight=0.002),
        action_rate=RewardTermCfg(weight=0.01),
        prior=RewardTermCfg(weight=0.5),
        alive=0.5,
        termination=10.0,
        upright=RewardTermCfg(weight=1.0),
        base_height=RewardTermCfg(weight=10.0),
        lin_vel_z=RewardTermCfg(weight=2.0),
        ang_vel_xy=RewardTermCfg(weight=0.05),
        feet_air_time=RewardTermCfg(weight=1.0),
        foot_slip=RewardTermCfg(weight=0.25),
        joint_limits=RewardTermCfg(weight=1.0),
        torque=RewardTermCfg(weight=2e-6),
        joint_deviation=RewardTermCfg(weight=0.2),
        base_height_target=1.0,
        air_time_threshold=0.5,
        deviation_hip=1.0,
        deviation_torso=0.5,
        deviation_arms=0.25,
    )


def _eq4_rewards() -> RewardCfg:
    """Eq. 4 as written: -lv|v - v*|^2 (planar velocity and yaw rate) - lh|p_h - p_h*|^2 - ls|a|^2 + lprior phi."""
    l2 = RewardKind.L2
    return RewardCfg(
        lin_vel=RewardTermCfg(weight=2.0, kind=l2),
        yaw_rate=RewardTermCfg(weight=1.0, kind=l2),
        hand_pos=RewardTermCfg(weight=2.0, kind=l2),
        action=RewardTermCfg(weight=0.002),
        action_rate=RewardTermCfg(weight=0.0),
        prior=RewardTermCfg(weight=0.5),
        alive=2.0,
        termination=10.0,
    )


def env_preset(name: str) -> EnvCfg:
    """The env config of preset ``name`` (a fresh copy)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
    cfg = EnvCfg()
    if name in ("paper", "eq4"):
        cfg.rewards = _paper_rewards() if name == "paper" else _eq4_rewards()
        cfg.sim.leg_collisions = True
        cfg.terminations.min_base_height = 0.6
        cfg.terminations.max_tilt = 0.8
        cfg.prior.reference = "library"
    else:  # tiny: the paper's terms, no library needed
        cfg.rewards = _paper_rewards()
        cfg.prior.reference = "standing_pose"
        cfg.terminations.episode_length_s = 2.0
    return cfg


def get_preset(name: str) -> TrainCfg:
    """The :class:`TrainCfg` of preset ``name`` (a fresh copy); ``ValueError`` for an unknown name."""
    env = env_preset(name)
    if name == "tiny":
        runner = RunnerCfg(
            num_steps_per_env=8,
            save_interval=2,
            logger="tensorboard",
            policy=PolicyCfg(actor_hidden_dims=(64, 64), critic_hidden_dims=(64, 64)),
            algorithm=PPOCfg(num_learning_epochs=2, num_mini_batches=2, fast=False),
        )
        return TrainCfg(preset=name, env=env, runner=runner, num_envs=8, max_env_steps=3 * 8 * 8, log_interval=8)
    runner = RunnerCfg(
        num_steps_per_env=24,
        save_interval=50,
        policy=PolicyCfg(actor_hidden_dims=(512, 256, 128), critic_hidden_dims=(512, 256, 128)),
        algorithm=PPOCfg(entropy_coef=0.01, fast=True),
    )
    return TrainCfg(
        preset=name, env=env, runner=runner, num_envs=8192, max_env_steps=200_000_000, needs_motion_lib=True
    )
