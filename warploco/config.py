"""Typed configuration of the H1 goal-following environment (``EnvCfg`` and its parts).

It sits below both ``warploco.kernels`` (whose launchers take these types) and ``warploco.envs``.

Plain ``@dataclass(kw_only=True)`` trees with a docstring under each field. ``from_dict``
builds a config from nested dicts (JSON/YAML/CLI overrides) and rejects unknown keys with a
``ValueError`` that names the key. Units are SI; angles in radians.
"""

from __future__ import annotations

import dataclasses
import enum
import math
import types
import typing
from dataclasses import dataclass, field
from typing import Any, TypeVar

EQ4_TERMS: tuple[str, ...] = (
    "lin_vel",
    "yaw_rate",
    "hand_pos",
    "action",
    "action_rate",
    "prior",
    "alive",
    "termination",
)
"""Eq. 4 (and its alive/termination options): the first reward columns, written by
``kernels.rewards.compute_rewards``."""
SHAPING_TERMS: tuple[str, ...] = (
    "upright",
    "base_height",
    "lin_vel_z",
    "ang_vel_xy",
    "feet_air_time",
    "foot_slip",
    "joint_limits",
    "torque",
    "joint_deviation",
)
"""Shaping options: the columns after ``EQ4_TERMS``, written by ``kernels.rewards.shaping_terms``."""
SMOOTH_TERMS: tuple[str, ...] = ("action_accel",)
"""Smoothness options: the columns after ``SHAPING_TERMS``, written by ``kernels.rewards.smoothness_terms``."""


T = TypeVar("T")

__all__ = [
    "RewardKind",
    "SimCfg",
    "ControlCfg",
    "CommandCfg",
    "ObservationCfg",
    "RewardTermCfg",
    "RewardCfg",
    "PriorCfg",
    "TerminationCfg",
    "ResetCfg",
    "DomainRandCfg",
    "EnvCfg",
    "from_dict",
    "to_dict",
    "apply_override",
]


class RewardKind(enum.Enum):
    """How a tracking error e >= 0 becomes a reward term."""

    L2 = "l2"
    """``-weight * e`` (e is the squared error): eq. 4 as written."""
    EXP = "exp"
    """``weight * exp(-e / sigma^2)`` (DeepMimic style)."""


@dataclass(kw_only=True)
class SimCfg:
    """Physics settings applied to the MuJoCo model before it goes to MuJoCo Warp."""

    dt: float = 0.005
    """Physics step [s]."""
    decimation: int = 4
    """Physics steps per policy step (policy at 1 / (dt * decimation) Hz)."""
    solver_iterations: int = 10
    """Most constraint-solver (Newton) iterations; the solver stops early once converged."""
    ls_iterations: int = 20
    """Most line-search iterations of the constraint solver."""
    self_collisions: bool = False
    """Robot geoms collide with each other (robot-floor contacts are always on)."""
    leg_collisions: bool = False
    """With ``self_collisions`` off: the shins and feet of one leg still collide with the other leg's."""
    nconmax: int = 24
    """Contacts allocated per world."""
    njmax: int = 80
    """Constraint rows allocated per world (contacts x 4 for pyramidal cones, + joint limits)."""
    refresh_kinematics: bool = True
    """Recompute positions and velocities (``kinematics``, ``com_pos``, ``com_vel``) after the
    substeps so that end effectors and velocities belong to the final state, not the state one
    substep earlier (MuJoCo computes them before integrating)."""


@dataclass(kw_only=True)
class ControlCfg:
    """Action -> PD target -> torque (DESIGN.md: Action)."""

    action_scale: float = 0.25
    """q* = q_default + action_scale * a [rad per unit action]."""
    action_clip: float = 10.0
    """Actions are clipped to [-action_clip, action_clip] before use."""
    nonfinite_action: str = "zero"
    """What a NaN/Inf action entry becomes: ``"zero"`` (replaced by 0 and counted in the logs) or
    ``"error"`` (``step`` raises ``ValueError``; costs a device-to-host sync per step)."""


@dataclass(kw_only=True)
class CommandCfg:
    """Goal sampling, eq. 2: g = (vx*, vy*, yaw_rate*, p_L*, p_R*)."""

    resample_interval: tuple[float, float] = (1.0, 2.0)
    """Each env draws its next goal after an interval uniform in this range [s]."""
    lin_vel_x: tuple[float, float] = (-0.5, 1.0)
    """Forward velocity goal range, heading frame [m/s]."""
    lin_vel_y: tuple[float, float] = (-0.4, 0.4)
    """Lateral velocity goal range, heading frame [m/s]."""
    yaw_rate: tuple[float, float] = (-0.8, 0.8)
    """Turning rate goal range [rad/s]."""
    standing_prob: float = 0.1
    """Probability that a new goal has zero velocity and yaw rate."""
    num_hand_targets: int = 4096
    """Size of the default reachable set of hand targets (used when no motion library gives one)."""
    hand_target_seed: int = 12345
    """Seed of the default reachable set."""
    hand_joint_radius: float = 0.8
    """Default reachable set: each arm joint is its default angle + U(-radius, radius) [rad] (clipped
    to its range), so targets stay near the default hand positions (per-hand median ~0.26 m away)."""
    hand_curriculum_start: float = 0.2
    """Fraction of the reachable set (sorted by distance from the default hand positions, nearest
    first) that goals are drawn from at the start of training."""
    hand_curriculum_steps: int = 10_000
    """Policy steps (``step`` calls) over which that fraction grows linearly to 1; 0: the whole set
    from the start."""
    hand_curriculum_interval: int = 24
    """The fraction is updated on the device every this many policy steps (no host sync)."""
    pure_yaw_prob: float = 0.0
    """Probability that a (non-standing) goal turns on the spot: vx* = vy* = 0, yaw* uniform in
    ``yaw_rate`` with |yaw*| >= ``min_pure_yaw``. 0 (the ``paper`` preset): goals are drawn as before,
    with the same random draws (bitwise the old streams)."""
    pure_backward_prob: float = 0.0
    """Probability that a (non-standing, non-turning) goal walks straight backwards: vx* uniform in
    ``[lin_vel_x[0], -min_backward]``, vy* = yaw* = 0."""
    min_pure_yaw: float = 0.2
    """Smallest |yaw*| of a pure-yaw goal [rad/s]."""
    min_backward: float = 0.1
    """Slowest backward speed of a pure-backward goal [m/s]."""
    default_hands_prob: float = 0.0
    """Probability that a goal's hand targets are the default-pose hands (the strict gate's target of
    every non-reach scenario), drawn independently of the velocity goal."""
    workspace_hand_targets: int = 0
    """> 0: the hand-target set is the motion library's hands (if any) + this many targets of the
    documented reachable workspace (:func:`warploco.kernels.commands.default_hand_targets` with
    ``hand_joint_radius``, seed ``hand_target_seed``) + the default-pose pair, ordered by distance from
    the default-pose hands (the curriculum starts at the default hands, not the library's median)."""


@dataclass(kw_only=True)
class ObservationCfg:
    """Observation layout of DESIGN.md; scales multiply each group."""

    ang_vel_scale: float = 0.25
    joint_pos_scale: float = 1.0
    joint_vel_scale: float = 0.05
    lin_vel_scale: float = 2.0
    """Critic: base linear velocity."""
    command_scale: tuple[float, float, float, float] = (2.0, 2.0, 0.25, 1.0)
    """Scales of (vx*, vy*, yaw_rate*, hand targets)."""
    clip: float = 100.0
    """Observations are clipped to [-clip, clip]."""


@dataclass(kw_only=True)
class RewardTermCfg:
    """One term of eq. 4."""

    weight: float
    """lambda of the term (>= 0; the sign comes from the term's kind)."""
    kind: RewardKind = RewardKind.L2
    sigma: float = 0.25
    """Width of the exp kernel (``kind == EXP``), in the error's units."""


@dataclass(kw_only=True)
class RewardCfg:
    """Eq. 4: r = -lv|v - v*|^2 - lh|p_h - p_h*|^2 - ls|a|^2 + lprior phi(s, s_ref) (+ options).

    Every term is multiplied by the policy step (dt * decimation) so that weights are per second.
    """

    lin_vel: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=1.0, kind=RewardKind.EXP, sigma=0.5))
    """Planar root velocity tracking, heading frame: e = |v_xy - v*_xy|^2."""
    yaw_rate: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.5, kind=RewardKind.EXP, sigma=0.5))
    """Turning-rate tracking: e = (yaw_rate - yaw_rate*)^2."""
    hand_pos: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.5, kind=RewardKind.EXP, sigma=0.3))
    """Hand position tracking relative to the pelvis, heading frame: e = sum over hands |p - p*|^2."""
    action: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.01))
    """Action magnitude: e = |a|^2 (always L2)."""
    action_rate: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """Optional smoothness: e = |a - a_prev|^2 (always L2)."""
    prior: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.5))
    """Motion prior: + weight * phi(s, s_ref) (phi in [0, 1], see ``PriorCfg``)."""
    alive: float = 0.5
    """Bonus per second alive."""
    termination: float = 10.0
    """Penalty (subtracted once) when an episode ends by a fall or a non-finite state, not a time-out."""

    # Shaping options (SHAPING_TERMS above); all L2-type penalties except feet_air_time.
    # Weight 0 (the default) turns a term off; the ``paper`` preset (warploco/rl/presets.py) sets them.
    upright: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """Flat orientation: -w |g_xy|^2, g the projected gravity (Isaac Lab flat_orientation_l2)."""
    base_height: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """-w (z - base_height_target)^2, z the pelvis height [m]."""
    lin_vel_z: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """-w v_z^2, the vertical pelvis velocity [m/s]."""
    ang_vel_xy: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """-w |omega_xy|^2, the pelvis roll/pitch rate [rad/s]."""
    feet_air_time: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """+w min(single-stance phase time, air_time_threshold), only while the goal asks to move."""
    foot_slip: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """-w sum over feet in contact of their horizontal speed [m/s]."""
    joint_limits: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """-w sum over joints of the distance beyond the soft limits [rad] (``soft_limit_factor``)."""
    torque: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """-w sum over joints of tau^2 [N^2 m^2]."""
    joint_deviation: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """-w sum_j k_j |q_j - q_default_j| with k_j from ``deviation_hip/torso/arms`` (legs' pitch/knee/ankle: 0)."""
    action_accel: RewardTermCfg = field(default_factory=lambda: RewardTermCfg(weight=0.0))
    """Smoothness (SMOOTH_TERMS): -w |a - 2 a_prev + a_prev2|^2, the action's second difference."""
    base_height_target: float = 1.0
    """Target pelvis height [m] (the default pose stands at 1.034 m; gait bends the knees a little)."""
    air_time_threshold: float = 0.5
    """Cap of the feet-air-time term [s]."""
    moving_threshold: float = 0.1
    """The goal asks to move when |v*_xy| [m/s] or |yaw*| [rad/s] exceeds this (gates feet_air_time)."""
    contact_max_dist: float = 0.0
    """A foot touches the floor when one of its contacts has a distance below this [m]."""
    soft_limit_factor: float = 0.9
    """Soft joint limits: this fraction of each joint's range, centred (joint_limits term)."""
    deviation_hip: float = 1.0
    """Joint-deviation weight k_j of the hip yaw and roll joints."""
    deviation_torso: float = 0.5
    """Joint-deviation weight k_j of the torso joint."""
    deviation_arms: float = 0.25
    """Joint-deviation weight k_j of the 8 arm joints."""


@dataclass(kw_only=True)
class PriorCfg:
    """Motion prior phi(s, s_ref) = exp(-min_j d(s, s_ref_j) / sigma) over library frames."""

    sigma: float = 1.0
    """Scale of the distance [rad^2-equivalent]."""
    joint_weight: float = 1.0
    """Weight of the squared joint-angle distance (19 joints)."""
    ee_weight: float = 0.0
    """Weight of the squared end-effector position distance (heading frame, relative to the pelvis)."""
    max_frames: int = 2048
    """At most this many library frames (evenly subsampled) are compared with each state."""
    reference: str = "library"
    """What the prior compares the robot's pose with: ``"library"`` (the motion library's frames;
    the env refuses to start without a library when ``rewards.prior.weight > 0``) or
    ``"standing_pose"`` (the default standing pose alone: "stay near the standing pose")."""


@dataclass(kw_only=True)
class TerminationCfg:
    """When an episode ends."""

    min_base_height: float = 0.55
    """Fall: pelvis below this height [m]."""
    max_tilt: float = 1.0
    """Fall: angle between the pelvis z axis and world z above this [rad]."""
    episode_length_s: float = 20.0
    """Time-out [s]."""


@dataclass(kw_only=True)
class ResetCfg:
    """Initial states of new episodes."""

    joint_pos_noise: float = 0.1
    """Uniform noise added to the default joint angles [rad] (clipped to the joint range)."""
    joint_vel_noise: float = 0.1
    """Uniform joint velocity noise [rad/s]."""
    root_vel_noise: float = 0.1
    """Uniform root linear and angular velocity noise [m/s, rad/s]."""
    random_yaw: bool = True
    """Draw the initial heading uniformly in [-pi, pi)."""
    reference_prob: float = 0.0
    """Probability of starting from a motion-library state (reference-state initialisation) when a
    library is given."""
    ground_clearance: float = 0.001
    """After the noise, every reset state's root is moved up or down so that its lowest geom point
    sits this high above the floor [m]."""


@dataclass(kw_only=True)
class DomainRandCfg:
    """Domain randomisation, pushes, latency and observation noise (the ``robust`` preset;
    ``warploco/kernels/randomize.py``). Off by default: with ``enabled = False`` nothing here is read.

    Model fields (per MuJoCo Warp world, drawn once when the env is built; MuJoCo Warp batches them
    through ``put_model(batch_sizes=...)``): ``geom_friction`` (sliding, every geom: floor and robot
    get the same value, so the contact's friction, the max of the two, is the drawn value),
    ``body_mass`` and ``body_inertia`` (scaled together; plus ``base_added_mass`` on the pelvis),
    ``body_ipos`` (pelvis centre of mass), ``dof_damping`` and ``dof_armature`` (actuated joints).
    Per episode (drawn at every reset): PD gains, motor strength, action latency. Every range is
    ``(min, max)`` with ``min <= max``; a zero-width range gives that value exactly.
    """

    enabled: bool = False
    """Turn everything below on."""
    friction: tuple[float, float] = (1.0, 1.0)
    """Sliding friction coefficient of every geom [-] (absolute, > 0)."""
    mass_scale: tuple[float, float] = (1.0, 1.0)
    """Factor on every link's mass and inertia [-] (> 0)."""
    base_added_mass: tuple[float, float] = (0.0, 0.0)
    """Mass added to the pelvis [kg] (its inertia scaled with it); pelvis mass stays > 0."""
    com_offset: tuple[float, float] = (0.0, 0.0)
    """Offset of the pelvis centre of mass, each axis uniform in this range [m]."""
    damping_scale: tuple[float, float] = (1.0, 1.0)
    """Factor on the actuated joints' damping [-] (>= 0)."""
    armature_scale: tuple[float, float] = (1.0, 1.0)
    """Factor on the actuated joints' armature [-] (>= 0)."""
    kp_scale: tuple[float, float] = (1.0, 1.0)
    """Factor on each joint's PD stiffness, per episode and joint [-] (>= 0)."""
    kd_scale: tuple[float, float] = (1.0, 1.0)
    """Factor on each joint's PD damping, per episode and joint [-] (>= 0)."""
    motor_strength: tuple[float, float] = (1.0, 1.0)
    """Factor on each joint's PD torque (before the torque limit), per episode and joint [-] (>= 0)."""
    latency_steps: tuple[int, int] = (0, 0)
    """Action latency [policy steps], per episode: the PD controller acts on the action of k steps ago."""
    noise_ang_vel: float = 0.0
    """Observation noise, uniform +-this, on the base angular velocity [rad/s] (before its scale)."""
    noise_gravity: float = 0.0
    """... on the projected gravity [-]."""
    noise_joint_pos: float = 0.0
    """... on the joint angles [rad]."""
    noise_joint_vel: float = 0.0
    """... on the joint velocities [rad/s]."""
    push_interval_s: tuple[float, float] = (1.0e9, 1.0e9)
    """Time between the starts of two pushes on the pelvis, uniform in this range [s] (> 0)."""
    push_force: tuple[float, float] = (0.0, 0.0)
    """Push force magnitude [N] (>= 0), horizontal, direction uniform."""
    push_duration_s: float = 0.0
    """How long a push lasts [s] (>= 0; rounded to whole policy steps)."""
    push_heading_angle: float | None = None
    """Direction of every push in the pelvis's heading frame at the push's start [rad] (pi / 2: to the
    robot's left, -pi / 2: its right); None (training): uniform. The robustness table's lateral pushes."""

    def validate(self) -> None:
        """``ValueError`` naming the first bad field (checked whether or not ``enabled``)."""
        lows = {
            "friction": (0.0, False),
            "mass_scale": (0.0, False),
            "damping_scale": (0.0, True),
            "armature_scale": (0.0, True),
            "kp_scale": (0.0, True),
            "kd_scale": (0.0, True),
            "motor_strength": (0.0, True),
            "push_force": (0.0, True),
            "push_interval_s": (0.0, False),
            "latency_steps": (0, True),
            "base_added_mass": (None, True),
            "com_offset": (None, True),
        }
        for name, (low, closed) in lows.items():
            lo, hi = getattr(self, name)
            if not lo <= hi:
                raise ValueError(f"domain_rand.{name}: empty range, min {lo} > max {hi}")
            if low is not None and not (lo >= low if closed else lo > low):
                raise ValueError(f"domain_rand.{name}: min {lo} must be {'>=' if closed else '>'} {low}")
        for name in ("noise_ang_vel", "noise_gravity", "noise_joint_pos", "noise_joint_vel", "push_duration_s"):
            if not getattr(self, name) >= 0.0:
                raise ValueError(f"domain_rand.{name} must be >= 0, got {getattr(self, name)}")
        a = self.push_heading_angle
        if a is not None and (isinstance(a, bool) or not isinstance(a, (int, float)) or not math.isfinite(a)):
            raise ValueError(f"domain_rand.push_heading_angle must be None or a finite angle [rad], got {a!r}")


@dataclass(kw_only=True)
class EnvCfg:
    """The whole H1 goal-following environment."""

    sim: SimCfg = field(default_factory=SimCfg)
    control: ControlCfg = field(default_factory=ControlCfg)
    commands: CommandCfg = field(default_factory=CommandCfg)
    observations: ObservationCfg = field(default_factory=ObservationCfg)
    rewards: RewardCfg = field(default_factory=RewardCfg)
    prior: PriorCfg = field(default_factory=PriorCfg)
    terminations: TerminationCfg = field(default_factory=TerminationCfg)
    resets: ResetCfg = field(default_factory=ResetCfg)
    domain_rand: DomainRandCfg = field(default_factory=DomainRandCfg)
    seed: int = 0
    """Seed of every random draw in the environment (bitwise repeatable on the CPU)."""

    @property
    def policy_dt(self) -> float:
        """Seconds per policy step."""
        return self.sim.dt * self.sim.decimation

    @property
    def max_episode_length(self) -> int:
        """Policy steps per episode before a time-out."""
        return int(round(self.terminations.episode_length_s / self.policy_dt))

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first inconsistent field."""
        s = self.sim
        if not s.dt > 0:
            raise ValueError(f"sim.dt must be > 0 s, got {s.dt}")
        if s.decimation < 1:
            raise ValueError(f"sim.decimation must be >= 1, got {s.decimation}")
        for name in ("solver_iterations", "ls_iterations", "nconmax", "njmax"):
            if getattr(s, name) < 1:
                raise ValueError(f"sim.{name} must be >= 1, got {getattr(s, name)}")
        lo, hi = self.commands.resample_interval
        if not 0 < lo <= hi:
            raise ValueError(f"commands.resample_interval must satisfy 0 < min <= max, got {(lo, hi)}")
        for name in ("lin_vel_x", "lin_vel_y", "yaw_rate"):
            lo, hi = getattr(self.commands, name)
            if lo > hi:
                raise ValueError(f"commands.{name}: min {lo} > max {hi}")
        if not 0.0 <= self.commands.standing_prob <= 1.0:
            raise ValueError(f"commands.standing_prob must be in [0, 1], got {self.commands.standing_prob}")
        if self.commands.num_hand_targets < 1:
            raise ValueError("commands.num_hand_targets must be >= 1")
        if self.control.nonfinite_action not in ("zero", "error"):
            raise ValueError(
                f"control.nonfinite_action must be 'zero' or 'error', got {self.control.nonfinite_action!r}"
            )
        if not self.control.action_clip > 0:
            raise ValueError("control.action_clip must be > 0")
        shaping = SHAPING_TERMS + SMOOTH_TERMS
        for name in ("lin_vel", "yaw_rate", "hand_pos", "action", "action_rate", "prior", *shaping):
            t: RewardTermCfg = getattr(self.rewards, name)
            if t.weight < 0:
                raise ValueError(f"rewards.{name}.weight must be >= 0 (the term's kind gives its sign), got {t.weight}")
            if t.kind == RewardKind.EXP and not t.sigma > 0:
                raise ValueError(f"rewards.{name}.sigma must be > 0 for an exp term, got {t.sigma}")
        for name in ("action", "action_rate", *shaping):
            if getattr(self.rewards, name).kind != RewardKind.L2:
                raise ValueError(f"rewards.{name}.kind must be l2")
        r = self.rewards
        if not r.air_time_threshold > 0:
            raise ValueError(f"rewards.air_time_threshold must be > 0 s, got {r.air_time_threshold}")
        if not 0.0 < r.soft_limit_factor <= 1.0:
            raise ValueError(f"rewards.soft_limit_factor must be in (0, 1], got {r.soft_limit_factor}")
        for name in ("moving_threshold", "deviation_hip", "deviation_torso", "deviation_arms"):
            if not getattr(r, name) >= 0:
                raise ValueError(f"rewards.{name} must be >= 0, got {getattr(r, name)}")
        if not self.prior.sigma > 0:
            raise ValueError("prior.sigma must be > 0")
        if self.prior.max_frames < 1:
            raise ValueError("prior.max_frames must be >= 1")
        if self.max_episode_length < 1:
            raise ValueError("terminations.episode_length_s is shorter than one policy step")
        if not 0.0 <= self.resets.reference_prob <= 1.0:
            raise ValueError("resets.reference_prob must be in [0, 1]")
        if not 0.0 <= self.resets.ground_clearance < 0.5:
            raise ValueError(f"resets.ground_clearance must be in [0, 0.5) m, got {self.resets.ground_clearance}")
        if self.prior.reference not in ("library", "standing_pose"):
            raise ValueError(f"prior.reference must be 'library' or 'standing_pose', got {self.prior.reference!r}")
        c = self.commands
        for name in ("pure_yaw_prob", "pure_backward_prob", "default_hands_prob"):
            if not 0.0 <= getattr(c, name) <= 1.0:
                raise ValueError(f"commands.{name} must be in [0, 1], got {getattr(c, name)}")
        if c.pure_yaw_prob + c.pure_backward_prob > 1.0:
            raise ValueError(
                "commands.pure_yaw_prob + commands.pure_backward_prob must be <= 1, got "
                f"{c.pure_yaw_prob + c.pure_backward_prob}"
            )
        if not (c.min_pure_yaw >= 0.0 and c.min_backward >= 0.0):
            raise ValueError(
                f"commands.min_pure_yaw and min_backward must be >= 0, got {c.min_pure_yaw}, {c.min_backward}"
            )
        if c.pure_yaw_prob > 0 and c.min_pure_yaw > max(abs(c.yaw_rate[0]), abs(c.yaw_rate[1])):
            raise ValueError(f"commands.min_pure_yaw {c.min_pure_yaw} exceeds the yaw_rate range {c.yaw_rate}")
        if c.pure_backward_prob > 0 and not c.lin_vel_x[0] <= -c.min_backward:
            raise ValueError(
                "commands.pure_backward_prob > 0 needs lin_vel_x[0] <= -min_backward, got "
                f"{c.lin_vel_x[0]}, {c.min_backward}"
            )
        if c.workspace_hand_targets < 0:
            raise ValueError(f"commands.workspace_hand_targets must be >= 0, got {c.workspace_hand_targets}")
        self.domain_rand.validate()
        if not c.hand_joint_radius > 0:
            raise ValueError(f"commands.hand_joint_radius must be > 0 rad, got {c.hand_joint_radius}")
        if not 0.0 < c.hand_curriculum_start <= 1.0:
            raise ValueError(f"commands.hand_curriculum_start must be in (0, 1], got {c.hand_curriculum_start}")
        if c.hand_curriculum_steps < 0 or c.hand_curriculum_interval < 1:
            raise ValueError(
                "commands.hand_curriculum_steps must be >= 0 and commands.hand_curriculum_interval >= 1, got "
                f"{c.hand_curriculum_steps}, {c.hand_curriculum_interval}"
            )


def from_dict(cls: type[T], data: dict[str, Any], *, _path: str = "") -> T:
    """Build dataclass ``cls`` from nested dicts; unknown keys raise ``ValueError`` naming them.

    Enum fields accept their value strings; tuple fields accept lists.
    """
    if not isinstance(data, dict):
        raise ValueError(f"config {_path or cls.__name__}: expected a mapping, got {type(data).__name__}")
    hints = typing.get_type_hints(cls)
    fields = {f.name: f for f in dataclasses.fields(cls)}
    unknown = sorted(set(data) - set(fields))
    if unknown:
        key = f"{_path}.{unknown[0]}" if _path else unknown[0]
        raise ValueError(f"unknown config key {key!r} in {cls.__name__} (known: {', '.join(fields)})")
    kwargs = {}
    for name, value in data.items():
        kwargs[name] = _convert(hints[name], value, f"{_path}.{name}" if _path else name)
    return cls(**kwargs)


def apply_override(cfg, assignment: str) -> tuple[str, Any]:
    """Set one field of a dataclass tree from ``"a.b.c=VALUE"`` (VALUE as JSON: ``0.3``, ``[0.5, 1.0]``,
    ``"exp"``, ``null``; a bare word counts as a string), converted like :func:`from_dict` converts it.
    Returns ``(path, value)``; ``ValueError`` names the path when a name is unknown, a step is not a
    dataclass, or the value does not fit the field. The tree is not validated here (call its ``validate``)."""
    import json

    path, sep, raw = assignment.partition("=")
    path = path.strip()
    if not sep or not path:
        raise ValueError(f"override {assignment!r}: expected PATH=VALUE, e.g. env.commands.pure_backward_prob=0.3")
    try:
        value = json.loads(raw)
    except json.JSONDecodeError:
        value = raw
    names = path.split(".")
    node = cfg
    for i, name in enumerate(names):
        if not dataclasses.is_dataclass(node):
            raise ValueError(f"override {path}: {'.'.join(names[:i])} is not a config section")
        fields = {f.name for f in dataclasses.fields(node)}
        if name not in fields:
            where = ".".join(names[:i]) or type(node).__name__
            raise ValueError(f"override {path}: unknown name {name!r} in {where} (known: {', '.join(sorted(fields))})")
        if i < len(names) - 1:
            node = getattr(node, name)
    hint = typing.get_type_hints(type(node))[names[-1]]
    if dataclasses.is_dataclass(hint):
        raise ValueError(f"override {path}: a config section; set one of its fields")
    converted = _convert(hint, value, path)
    setattr(node, names[-1], converted)
    return path, converted


def to_dict(cfg) -> dict[str, Any]:
    """Nested plain dicts (enums as their values), e.g. for logging or JSON."""

    def conv(v):
        if dataclasses.is_dataclass(v):
            return {f.name: conv(getattr(v, f.name)) for f in dataclasses.fields(v)}
        if isinstance(v, enum.Enum):
            return v.value
        if isinstance(v, tuple):
            return [conv(x) for x in v]
        return v

    return conv(cfg)


def _convert(tp, value, path: str):
    origin = typing.get_origin(tp)
    if dataclasses.is_dataclass(tp):
        return from_dict(tp, value, _path=path)
    if isinstance(tp, type) and issubclass(tp, enum.Enum):
        try:
            return tp(value) if not isinstance(value, tp) else value
        except ValueError:
            raise ValueError(f"config {path}: {value!r} is not one of {[e.value for e in tp]}") from None
    if origin is tuple:
        if not isinstance(value, (list, tuple)):
            raise ValueError(f"config {path}: expected a list, got {value!r}")
        args = typing.get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:  # tuple[X, ...]: any length
            return tuple(_convert(args[0], v, path) for v in value)
        if len(args) != len(value):
            raise ValueError(f"config {path}: expected {len(args)} values, got {len(value)}")
        return tuple(_convert(a, v, path) for a, v in zip(args, value, strict=True))
    if origin in (typing.Union, types.UnionType):
        return value
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise ValueError(f"config {path}: expected a number, got {value!r}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise ValueError(f"config {path}: expected an integer, got {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise ValueError(f"config {path}: expected true/false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise ValueError(f"config {path}: expected a string, got {value!r}")
        return value
    return value
