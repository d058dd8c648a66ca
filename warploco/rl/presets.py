"""Named training presets: the env config, the PPO/runner config and the run size, in one place.

``tiny``   CPU smoke size (seconds): the whole chain train -> checkpoint -> eval runs in the tests.
``paper``  eq. 4 with exp-kernel tracking terms + what an H1 needs to walk (shaping terms whose
           default weights come from the well-known public H1/G1 velocity tasks, see below), the
           motion prior from the motion library, leg self-collisions; 8192 envs on one GPU.
``eq4``    eq. 4 alone, as written (quadratic tracking penalties, action penalty, prior), with the
           same alive/termination terms: the ablation of Fig. 2's protocol.
``paper2`` ``paper`` + goals that train what the strict gate asks (issue 19) + smoothness penalties.
``robust`` ``paper2`` + domain randomisation, pushes, action latency and observation noise.

``paper2`` goals: standing 15 % (zero yaw), pure yaw 20 % (|yaw*| >= 0.2 rad/s), pure backward 15 %
(vx* in [-0.5, -0.1] m/s), the rest free in paper's ranges; hand targets over the documented reachable
workspace (4096 forward-kinematics targets with each arm joint within default +- 0.8 rad, the
eval's ``REACH_JOINT_RADIUS``) + the default-pose pair + the library's hands, the curriculum ordered
from the default-pose hands, and 25 % of goals with the default-pose hands themselves (the gate's
non-reach target). Goals last 2-6 s (mjlab's velocity task: 3-8 s; paper: 1-2 s) so that steady
state is reached and rewarded. Reward changes (our choices unless cited): hand_pos weight 1.0 with
sigma 0.2 m (paper 0.5 / 0.3: at the 27 cm the committed policy leaves, 0.3 still pays 20 %; the gate
wants 5 cm), yaw_rate weight 1.5 with sigma 0.35 rad/s (paper 1.0 / 0.5; the standing drift of
0.1 rad/s cost 4 % of the term); action_rate 0.05 (unitree_rl_gym H1 / legged_gym 0.01, mjlab G1
0.1) and the second difference ``action_accel`` 0.02 (our choice: white-noise jitter costs ~3x its
action-rate penalty, a smooth gait almost nothing).

``robust`` ranges (``DomainRandCfg``): friction 0.3-1.5 on every geom (mjlab velocity_env_cfg
foot_friction 0.3-1.2, legged_gym base 0.5-1.25; upper end raised to the robustness table's 1.5);
link masses x0.9-1.1 (legged_gym humanoid configs' link_mass_range 0.9-1.1) and pelvis +-1 kg
(legged_gym base added_mass_range [-1, 1]); pelvis centre of mass +-5 cm per axis (legged_gym humanoid
configs' com_displacement_range +-0.05); PD stiffness and damping x0.8-1.2 (humanoid legged_gym
configs' stiffness/damping_multiplier_range 0.8-1.2); motor strength x0.9-1.1, joint damping x0.5-1.5
and armature x0.8-1.2 (our choices); action latency 0-2 policy steps (0-40 ms; the issue's 20 ms
test is inside); observation noise +-0.2 rad/s angular velocity, +-0.05 gravity, +-0.01 rad joint
angles, +-1.5 rad/s joint velocities (legged_gym/unitree_rl_gym noise_scales, the same in mjlab);
pushes 0-250 N for 0.3 s every 4-8 s (a 200 N x 0.3 s push gives the 51 kg H1 ~1.2 m/s, legged_gym's
max_push_vel_xy 1.0 every 15 s; mjlab pushes every 1-3 s).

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

from warploco.config import DomainRandCfg, EnvCfg, RewardCfg, RewardKind, RewardTermCfg
from warploco.rl.config import PolicyCfg, PPOCfg, RunnerCfg

PRESETS = ("tiny", "paper", "eq4", "paper2", "robust")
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


def _paper2(cfg: EnvCfg) -> EnvCfg:
    """``paper`` -> ``paper2``: the goal modes, the workspace hand set and the reward changes (module docstring)."""
    c = cfg.commands
    c.resample_interval = (2.0, 6.0)
    c.standing_prob = 0.15
    c.pure_yaw_prob = 0.2
    c.pure_backward_prob = 0.15
    c.min_pure_yaw = 0.2
    c.min_backward = 0.1
    c.default_hands_prob = 0.25
    c.workspace_hand_targets = 4096
    c.hand_joint_radius = 0.8
    r = cfg.rewards
    r.hand_pos = RewardTermCfg(weight=1.0, kind=RewardKind.EXP, sigma=0.2)
    r.yaw_rate = RewardTermCfg(weight=1.5, kind=RewardKind.EXP, sigma=0.35)
    r.action_rate = RewardTermCfg(weight=0.05)
    r.action_accel = RewardTermCfg(weight=0.02)
    return cfg


def _robust(cfg: EnvCfg) -> EnvCfg:
    """``paper2`` -> ``robust``: the randomisation ranges of the module docstring."""
    cfg.domain_rand = DomainRandCfg(
        enabled=True,
        friction=(0.3, 1.5),
        mass_scale=(0.9, 1.1),
        base_added_mass=(-1.0, 1.0),
        com_offset=(-0.05, 0.05),
        damping_scale=(0.5, 1.5),
        armature_scale=(0.8, 1.2),
        kp_scale=(0.8, 1.2),
        kd_scale=(0.8, 1.2),
        motor_strength=(0.9, 1.1),
        latency_steps=(0, 2),
        noise_ang_vel=0.2,
        noise_gravity=0.05,
        noise_joint_pos=0.01,
        noise_joint_vel=1.5,
        push_interval_s=(4.0, 8.0),
        push_force=(0.0, 250.0),
        push_duration_s=0.3,
    )
    return cfg


def env_preset(name: str) -> EnvCfg:
    """The env config of preset ``name`` (a fresh copy)."""
    if name not in PRESETS:
        raise ValueError(f"unknown preset {name!r} (known: {', '.join(PRESETS)})")
    if name in ("paper2", "robust"):
        cfg = _paper2(env_preset("paper"))
        return _robust(cfg) if name == "robust" else cfg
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
