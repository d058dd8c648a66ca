"""The evaluation schedule in plain C MuJoCo on the CPU (``warploco eval --engine mujoco``).

:func:`rollout` drives a :class:`~warploco.export.deployed.DeployedPolicy` (ONNX + sidecar, or a
checkpoint) through a goal schedule, one ``mujoco.MjData`` per env, the policy batched over the envs,
and returns the per-step arrays of :class:`warploco.rl.gate.Trace` with the same definitions as the
MuJoCo Warp env's kernels:

- step ``t``: the observation is built from the current state with ``command[t]`` (no lag) by the
  deployer's formula (:func:`warploco.export.deployed.observation`), the policy acts (deterministic
  mean), the action is processed (NaN -> 0, clip), then ``decimation`` x (PD torque recomputed from
  that physics step's q, qd, clipped to the torque limits, ``mj_step``); then kinematics of the reached
  state (``mj_kinematics``, ``mj_comPos``, ``mj_comVel``, as the env's ``refresh_kinematics``) and the
  quantities of the reached state are recorded (C MuJoCo resets an MjData whose state went non-finite and
  warns; such a warning counts as a non-finite state, i.e. a fall, as in the env):
  ``base_vel`` (heading-frame vx, vy of the pelvis origin; world-z yaw rate, ``kernels/kinematics.py
  base_state``), ``hand_pos`` (hand sites minus the pelvis origin, heading frame, ``end_effectors``),
  ``foot_slip`` (mean horizontal speed of the foot sites whose foot has a floor contact with distance
  < ``contact_max_dist``, ``kernels/contacts.py``; NaN with no foot down; the contact list is the one
  of the last physics step, as in the env), ``action_rate`` (|a_t - a_{t-1}| of the applied, processed
  actions; the first against 0), ``prior`` (NaN: not computed here) and ``fell`` (pelvis height below
  ``min_base_height``, tilt above ``max_tilt``, or a non-finite state: ``kernels/terminations.py``).
- After its fall an env is not stepped any more: its later values are NaN.

The model is the one the env builds (:func:`build_model`: ``robot.build_spec`` with the scene and the
sim settings' collisions, ``timestep``, ``iterations``, ``ls_iterations``), checked against the
sidecar's ``sim`` entry (damping, armature, friction, solver).

Initial states (:func:`initial_state`) follow ``kernels/resets.py``'s default-pose branch: the standing
keyframe with a uniform random heading, joint angles + U(-joint_pos_noise, joint_pos_noise) clipped to
the joint range, joint / root velocities uniform in +-noise, then the root is moved vertically so that
the lowest geom point is ``ground_clearance`` above the floor. What differs from the env: the random
numbers come from NumPy's PCG64 (``seed``), not the env's per-env Warp PCG streams, so the same seed
does not give the same states; reference-state initialisation (``reference_prob``) is not done; the
physics runs in float64 (MuJoCo Warp: float32) and MuJoCo's C solver (same Newton solver and
iteration limits, different floating-point order).

Perturbations (:class:`Perturbation`, for the robustness table, reported not gated): a lateral push on
the pelvis, a contact friction scale, link masses and inertias, action latency, observation noise.
:func:`robustness_rows` runs a standing / walking schedule under each of them.
"""

from __future__ import annotations

import copy
import logging
import math
from dataclasses import dataclass, field

import mujoco
import numpy as np

from warploco import robot as robot_mod
from warploco.export.deployed import DeployedPolicy, observation
from warploco.export.policy import PolicySpec
from warploco.imitation.motion_lib import heading
from warploco.rotations import quat_conj, quat_rotate

log = logging.getLogger(__name__)

SENSOR_TERMS = ("base_ang_vel", "projected_gravity", "joint_pos", "joint_vel")
"""Observation terms that :attr:`Perturbation.obs_noise` may perturb (in the quantity's own units)."""
DEFAULT_OBS_NOISE = {"base_ang_vel": 0.2, "projected_gravity": 0.05, "joint_pos": 0.01, "joint_vel": 1.5}
"""Std of the robustness table's observation noise per term [rad/s, -, rad, rad/s] (legged_gym's
noise scales at noise level 1)."""

NO_RESET_NOISE = {"joint_pos_noise_rad": 0.0, "joint_vel_noise_rad_s": 0.0, "root_vel_noise": 0.0, "random_yaw": False}
""":func:`rollout`'s ``resets`` for the exact standing pose at heading 0 (no joint, velocity or yaw noise)."""


# ----------------------------------------------------------------------------------------------
# The model


def build_model(sim) -> mujoco.MjModel:
    """The MjModel the MuJoCo Warp env builds (``H1GoalEnv._build_model``) for a ``SimCfg``: the H1 with
    the scene, ``self_collisions`` / ``leg_collisions``, ``timestep = dt``, ``iterations``, ``ls_iterations``."""
    options = robot_mod.SpecOptions(scene=True, self_collisions=sim.self_collisions, leg_collisions=sim.leg_collisions)
    m = robot_mod.build_spec(robot_mod.H1, options).compile()
    m.opt.timestep = sim.dt
    m.opt.iterations = sim.solver_iterations
    m.opt.ls_iterations = sim.ls_iterations
    return m


def sim_cfg_of(spec: PolicySpec, where: str = "sidecar"):
    """The ``SimCfg`` a version-2 sidecar's ``sim`` entry states; ``ValueError`` for a version-1 sidecar."""
    from warploco.config import SimCfg

    s = spec.sim
    if s is None:
        raise ValueError(
            f"{where}: field 'sim' is missing (sidecar format_version {spec.format_version}): the C MuJoCo engine "
            "needs the sim settings; upgrade it with warploco.export.policy.upgrade_sidecar or export again"
        )
    try:
        col = s["collisions"]
        return SimCfg(
            dt=float(s["timestep_s"]),
            decimation=int(s["decimation"]),
            solver_iterations=int(s["iterations"]),
            ls_iterations=int(s["ls_iterations"]),
            self_collisions=bool(col["self_collisions"]),
            leg_collisions=bool(col["leg_collisions"]),
        )
    except (KeyError, TypeError) as exc:
        raise ValueError(f"{where}: field 'sim' lacks {exc}") from None


def model_for(spec: PolicySpec, where: str = "sidecar") -> mujoco.MjModel:
    """:func:`build_model` of the sidecar's sim settings, checked against what the sidecar says the env's
    model has (solver, damping, armature, friction): ``ValueError`` naming the field otherwise."""
    sim = sim_cfg_of(spec, where)
    m = build_model(sim)
    s = spec.sim
    jids = [m.joint(n).id for n in robot_mod.JOINT_NAMES]
    dofs = m.jnt_dofadr[jids]
    floor = m.geom(robot_mod.FLOOR_GEOM).id
    checks = {
        "solver": mujoco.mjtSolver(m.opt.solver).name,
        "integrator": mujoco.mjtIntegrator(m.opt.integrator).name,
        "cone": mujoco.mjtCone(m.opt.cone).name,
        "joint_damping": m.dof_damping[dofs].tolist(),
        "joint_armature": m.dof_armature[dofs].tolist(),
        "friction_floor": m.geom_friction[floor].tolist(),
    }
    for key, here in checks.items():
        there = s.get(key)
        same = there == here if isinstance(here, str) else np.allclose(np.asarray(there, float), here, atol=1e-9)
        if not same:
            raise ValueError(f"{where}: field 'sim.{key}' is {there!r}, the model this code builds has {here!r}")
    if abs(sim.dt * sim.decimation - spec.policy_dt) > 1e-9:
        raise ValueError(f"{where}: field 'sim.timestep_s' x decimation != policy_dt {spec.policy_dt}")
    return m


# ----------------------------------------------------------------------------------------------
# Perturbations


@dataclass
class Perturbation:
    """Robustness perturbations of one rollout (all off by default).

    A field that is out of range raises ``ValueError`` naming it (:meth:`validate`, called on creation).
    """

    push_force: float = 0.0
    """Lateral push on the pelvis [N] along the heading frame's +y (negative: -y), applied through
    ``xfrc_applied`` at the pelvis centre of mass."""
    push_start_s: float = 1.0
    """Time of the push's start [s] (policy steps with ``push_start_s <= t dt < push_start_s + push_duration_s``)."""
    push_duration_s: float = 0.3
    """Push length [s]."""
    friction_scale: float = 1.0
    """Sliding friction of every geom (floor and robot) x this (MuJoCo uses the larger of the two geoms'
    coefficients, so both are scaled)."""
    mass_change: float = 0.0
    """Every link's mass and inertia x (1 + mass_change) (0.1: +10 %)."""
    latency_steps: int = 0
    """Action latency in policy steps: the action applied at step t is the one computed at t - k (0 before);
    the observation's ``last_action`` stays the policy's own previous output, ``action_rate`` is of the
    applied actions."""
    obs_noise: dict[str, float] = field(default_factory=dict)
    """Gaussian noise std per observation term (:data:`SENSOR_TERMS`), in the quantity's units, added
    before the observation's scale."""
    noise_seed: int = 0
    """Seed of the observation noise."""

    def __post_init__(self) -> None:
        self.validate()

    def validate(self) -> None:
        for name in ("push_force", "push_start_s", "push_duration_s", "friction_scale", "mass_change"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not math.isfinite(v):
                raise ValueError(f"Perturbation.{name} must be a finite number, got {v!r}")
        if self.push_start_s < 0:
            raise ValueError(f"Perturbation.push_start_s must be >= 0 s, got {self.push_start_s}")
        if self.push_duration_s < 0:
            raise ValueError(f"Perturbation.push_duration_s must be >= 0 s, got {self.push_duration_s}")
        if not self.friction_scale > 0:
            raise ValueError(f"Perturbation.friction_scale must be > 0, got {self.friction_scale}")
        if not self.mass_change > -1:
            raise ValueError(
                f"Perturbation.mass_change must be > -1 (masses x (1 + mass_change)), got {self.mass_change}"
            )
        k = self.latency_steps
        if isinstance(k, bool) or not isinstance(k, (int, np.integer)) or k < 0:
            raise ValueError(f"Perturbation.latency_steps must be an integer >= 0, got {k!r}")
        if not isinstance(self.obs_noise, dict):
            raise ValueError(f"Perturbation.obs_noise must be a dict term -> std, got {type(self.obs_noise).__name__}")
        for term, std in self.obs_noise.items():
            if term not in SENSOR_TERMS:
                raise ValueError(f"Perturbation.obs_noise[{term!r}]: unknown term (expected one of {SENSOR_TERMS})")
            if isinstance(std, bool) or not isinstance(std, (int, float)) or not std >= 0 or not math.isfinite(std):
                raise ValueError(f"Perturbation.obs_noise[{term!r}] must be a finite std >= 0, got {std!r}")

    def apply_to_model(self, m: mujoco.MjModel) -> mujoco.MjModel:
        """A copy of ``m`` with the friction and mass changes (``m`` itself is not changed)."""
        if self.friction_scale == 1.0 and self.mass_change == 0.0:
            return m
        m = copy.copy(m)
        m.geom_friction[:, 0] *= self.friction_scale
        if self.mass_change != 0.0:
            m.body_mass[1:] *= 1.0 + self.mass_change
            m.body_inertia[1:] *= 1.0 + self.mass_change
            mujoco.mj_setConst(m, mujoco.MjData(m))
        return m


# ----------------------------------------------------------------------------------------------
# State quantities (NumPy twins of the env's kernels), batched over envs


def heading_frame(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """World vectors v (E, K, 3) in the heading frame of q (E, 4)."""
    y = heading(q)[:, None]
    c, s = np.cos(y), np.sin(y)
    return np.stack([c * v[..., 0] + s * v[..., 1], -s * v[..., 0] + c * v[..., 1], v[..., 2]], axis=-1)


def _unit_quat(qpos: np.ndarray) -> np.ndarray:
    q = qpos[:, 3:7]
    n = np.linalg.norm(q, axis=1, keepdims=True)
    return np.where(n < 1e-12, np.array([1.0, 0, 0, 0]), q / np.where(n < 1e-12, 1.0, n))


@dataclass
class _Ids:
    qadr: np.ndarray
    dadr: np.ndarray
    hand_sites: np.ndarray
    foot_sites: np.ndarray
    ee_sites: np.ndarray
    foot_site_body: np.ndarray
    root_body: int
    floor: int
    geom_foot: np.ndarray

    @classmethod
    def of(cls, m: mujoco.MjModel) -> _Ids:
        from warploco.kernels.contacts import foot_geom_map

        jids = [m.joint(n).id for n in robot_mod.JOINT_NAMES]
        if [int(m.actuator_trnid[a, 0]) for a in range(m.nu)] != jids:
            raise ValueError("model: actuators must follow the robot's joint order")
        hand_sites = np.array([m.site(s).id for s in robot_mod.HAND_SITES])
        foot_sites = np.array([m.site(s).id for s in robot_mod.FOOT_SITES])
        return cls(
            qadr=np.asarray(m.jnt_qposadr[jids]),
            dadr=np.asarray(m.jnt_dofadr[jids]),
            hand_sites=hand_sites,
            foot_sites=foot_sites,
            ee_sites=np.concatenate([hand_sites, foot_sites]),
            foot_site_body=np.asarray(m.site_bodyid[foot_sites]),
            root_body=int(m.body(robot_mod.ROOT_BODY).id),
            floor=int(m.geom(robot_mod.FLOOR_GEOM).id),
            geom_foot=foot_geom_map(m, robot_mod.FOOT_BODIES),
        )


def foot_floor_contact(d: mujoco.MjData, floor: int, geom_foot: np.ndarray, max_dist: float, out: np.ndarray) -> None:
    """Set ``out[k]`` (a (2,) bool row) for each foot ``k`` that has a floor contact closer than ``max_dist``
    in ``d``'s contact list (``geom_foot``: geom -> foot index or -1, ``kernels.contacts.foot_geom_map``)."""
    if not d.ncon:
        return
    g = d.contact.geom[: d.ncon]
    near = d.contact.dist[: d.ncon] < max_dist
    other = np.where(g[:, 0] == floor, g[:, 1], np.where(g[:, 1] == floor, g[:, 0], -1))
    foot = np.where(other >= 0, geom_foot[np.maximum(other, 0)], -1)
    out[foot[(foot >= 0) & near]] = True


def state_quantities(
    m: mujoco.MjModel, datas: list[mujoco.MjData], *, contact_max_dist: float = 0.0, ids: _Ids | None = None
) -> dict:
    """What :func:`rollout` records of each env's current state (kinematics, com_pos and com_vel done).

    Returns arrays over the envs: ``base_lin_vel_h`` (E, 3), ``yaw_rate`` (E,), ``base_vel`` (E, 3) =
    (vx_h, vy_h, yaw rate), ``ee_pos_h`` (E, 4, 3) (left/right hand, left/right foot), ``hand_pos`` (E, 6),
    ``foot_vel_w`` (E, 2, 3), ``foot_contact`` (E, 2) bool, ``foot_slip`` (E,) (NaN: no foot down).
    """
    ids = ids or _Ids.of(m)
    qpos = np.stack([d.qpos for d in datas])
    qvel = np.stack([d.qvel for d in datas])
    q = _unit_quat(qpos)
    lin_h = heading_frame(q, qvel[:, None, 0:3])[:, 0]
    yaw_rate = quat_rotate(q, qvel[:, 3:6])[:, 2]
    p = np.stack([d.site_xpos[ids.ee_sites] for d in datas])  # (E, 4, 3)
    ee_h = heading_frame(q, p - qpos[:, None, 0:3])
    cvel = np.stack([d.cvel[ids.foot_site_body] for d in datas])  # (E, 2, 6): angular; linear
    com = np.stack([d.subtree_com[ids.root_body] for d in datas])  # (E, 3)
    foot_vel = cvel[..., 3:] + np.cross(cvel[..., :3], p[:, 2:4] - com[:, None])
    contact = np.zeros((len(datas), 2), bool)
    for e, d in enumerate(datas):
        foot_floor_contact(d, ids.floor, ids.geom_foot, contact_max_dist, contact[e])
    speed = np.linalg.norm(foot_vel[..., :2], axis=-1)
    n = contact.sum(1)
    with np.errstate(invalid="ignore", divide="ignore"):
        slip = np.where(n > 0, (contact * speed).sum(1) / np.maximum(n, 1), np.nan)
    return {
        "base_lin_vel_h": lin_h,
        "yaw_rate": yaw_rate,
        "base_vel": np.concatenate([lin_h[:, :2], yaw_rate[:, None]], axis=1),
        "ee_pos_h": ee_h,
        "hand_pos": ee_h[:, :2].reshape(len(datas), 6),
        "foot_vel_w": foot_vel,
        "foot_contact": contact,
        "foot_slip": slip,
    }


_BAD_STATE_WARNINGS = (
    mujoco.mjtWarning.mjWARN_BADQPOS,
    mujoco.mjtWarning.mjWARN_BADQVEL,
    mujoco.mjtWarning.mjWARN_BADQACC,
)


def nonfinite_state(datas: list[mujoco.MjData]) -> np.ndarray:
    """(E,) bool: an env's qpos/qvel is non-finite, or C MuJoCo has reset its MjData for a bad qpos, qvel
    or qacc (it warns and restarts from qpos0, which would otherwise pass for a standing robot)."""
    qpos_ok = np.array([np.isfinite(d.qpos).all() and np.isfinite(d.qvel).all() for d in datas], bool)
    warned = np.array([any(d.warning[int(w)].number > 0 for w in _BAD_STATE_WARNINGS) for d in datas], bool)
    return ~qpos_ok | warned


# ----------------------------------------------------------------------------------------------
# Initial states


def _training_entry(spec: PolicySpec, key: str, default):
    t = spec.training or {}
    return t.get(key, default)


def initial_state(
    m: mujoco.MjModel, d: mujoco.MjData, rng: np.random.Generator, resets: dict, ids: _Ids | None = None
) -> None:
    """Write one env's initial state into ``d`` (the default-pose branch of ``kernels/resets.py``; see the
    module docstring for what differs), then ``mj_forward``."""
    ids = ids or _Ids.of(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    lo, hi = robot_mod.H1.joint_array("range").T
    yaw = rng.uniform(-math.pi, math.pi) if resets.get("random_yaw", True) else 0.0
    d.qpos[3:7] = [math.cos(0.5 * yaw), 0.0, 0.0, math.sin(0.5 * yaw)]  # the keyframe's root is upright
    hp, hv, hr = (float(resets.get(k, 0.1)) for k in ("joint_pos_noise_rad", "joint_vel_noise_rad_s", "root_vel_noise"))
    q0 = d.qpos[ids.qadr].copy()
    d.qpos[ids.qadr] = np.clip(q0 + rng.uniform(-hp, hp, q0.size), lo, hi)
    d.qvel[:] = 0.0
    d.qvel[ids.dadr] = rng.uniform(-hv, hv, ids.dadr.size)
    d.qvel[0:6] = rng.uniform(-hr, hr, 6)
    mujoco.mj_kinematics(m, d)
    d.qpos[2] += float(resets.get("ground_clearance_m", 0.001)) - robot_mod.lowest_geom_point(m, d)
    mujoco.mj_forward(m, d)


# ----------------------------------------------------------------------------------------------
# Rollout


def rollout(
    policy: DeployedPolicy,
    command: np.ndarray,
    *,
    dt_policy: float,
    seed: int,
    model: mujoco.MjModel | None = None,
    perturb: Perturbation | None = None,
    resets: dict | None = None,
    env_offset: int = 0,
) -> dict[str, np.ndarray]:
    """Run ``policy`` on the goals ``command`` in C MuJoCo, one MjData per env (module docstring).

    Args:
        policy: The deployed policy (its sidecar gives scales, gains, sim settings, falls, resets).
        command: Goals per step and env (vx*, vy*, yaw*, p_L*, p_R*). Shape: (T, E, 9).
        dt_policy: Policy step [s]; must equal the sidecar's ``policy_dt``.
        seed: Seed of the initial states.
        model: The MjModel to use (default: :func:`model_for` the sidecar). Not modified.
        perturb: Robustness perturbations (default: none).
        resets: Initial-state distribution overriding the sidecar's ``training.resets`` (same keys,
            e.g. ``joint_pos_noise_rad = 0`` for the exact standing pose).
        env_offset: Index of the first env in the whole evaluation (env ``e``'s initial state is drawn
            from the stream ``(seed, env_offset + e)``, so a run split into shards equals the whole).

    Returns: ``base_vel`` (T, E, 3), ``hand_pos`` (T, E, 6), ``foot_slip`` (T, E), ``action_rate`` (T, E),
    ``prior`` (T, E) NaN, ``fell`` (T, E) bool, with :class:`warploco.rl.gate.Trace`'s semantics;
    values of an env after its fall are NaN.
    """
    spec = policy.spec
    command = np.asarray(command, np.float64)
    if command.ndim != 3 or command.shape[2] != 9:
        raise ValueError(f"rollout: command has shape {command.shape}, expected (T, E, 9)")
    if abs(float(dt_policy) - spec.policy_dt) > 1e-9:
        raise ValueError(f"rollout: dt_policy {dt_policy} differs from the sidecar's policy_dt {spec.policy_dt}")
    perturb = perturb or Perturbation()
    perturb.validate()
    base_model = model if model is not None else model_for(spec, str(policy.source))
    if abs(base_model.opt.timestep * spec.decimation - spec.policy_dt) > 1e-9:
        raise ValueError(
            f"rollout: model timestep {base_model.opt.timestep} x decimation {spec.decimation} "
            f"!= policy_dt {spec.policy_dt}"
        )
    m = perturb.apply_to_model(base_model)
    ids = _Ids.of(m)
    T, E, _ = command.shape
    falls = _training_entry(spec, "falls", {})
    min_h = float(falls.get("min_base_height_m", 0.55))
    cos_tilt = math.cos(float(falls.get("max_tilt_rad", 1.0)))
    contact_max_dist = float(_training_entry(spec, "foot_contact_max_dist_m", 0.0))
    resets = {**_training_entry(spec, "resets", {}), **(resets or {})}

    datas = [mujoco.MjData(m) for _ in range(E)]
    for e, d in enumerate(datas):  # one stream per env: the same env gets the same state in any shard
        initial_state(m, d, np.random.default_rng([int(seed), int(env_offset) + e]), resets, ids)
    noise_rng = np.random.default_rng(perturb.noise_seed)

    na = spec.action_dim
    q0 = np.asarray(spec.default_joint_pos)
    kp, kd = np.asarray(spec.kp), np.asarray(spec.kd)
    lim = np.asarray(spec.torque_limit)
    scale, clip = float(spec.action_scale), float(spec.action_clip)
    k_lat = int(perturb.latency_steps)
    qadr, dadr = ids.qadr, ids.dadr
    neg_lim = -lim

    out = {
        "base_vel": np.full((T, E, 3), np.nan),
        "hand_pos": np.full((T, E, 6), np.nan),
        "foot_slip": np.full((T, E), np.nan),
        "action_rate": np.full((T, E), np.nan),
        "prior": np.full((T, E), np.nan),
        "fell": np.zeros((T, E), bool),
    }
    alive = np.ones(E, bool)
    policy_last = np.zeros((E, na))  # the policy's own previous (processed) output: its last_action
    applied_last = np.zeros((E, na))
    queue = [np.zeros((E, na)) for _ in range(k_lat)]
    push_on = perturb.push_force != 0.0 and perturb.push_duration_s > 0
    for t in range(T):
        idx = np.flatnonzero(alive)
        if idx.size == 0:
            break
        live = [datas[e] for e in idx]
        qpos = np.stack([d.qpos for d in live])
        qvel = np.stack([d.qvel for d in live])
        quat = _unit_quat(qpos)
        raw = {
            "base_ang_vel": qvel[:, 3:6].copy(),
            "projected_gravity": quat_rotate(quat_conj(quat), np.broadcast_to([0.0, 0.0, -1.0], (idx.size, 3))),
            "joint_pos": qpos[:, ids.qadr],
            "joint_vel": qvel[:, ids.dadr],
        }
        for term, std in perturb.obs_noise.items():
            if std > 0:
                raw[term] = raw[term] + noise_rng.normal(scale=std, size=raw[term].shape)
        obs = observation(spec, **raw, last_action=policy_last[idx], command=command[t, idx])
        a = policy.act(obs).astype(np.float64)
        a = np.clip(np.where(np.isfinite(a), a, 0.0), -clip, clip)
        policy_last[idx] = a
        if k_lat:
            queue.append(np.zeros((E, na)))
            queue[-1][idx] = a
            applied = queue.pop(0)[idx]
        else:
            applied = a
        target = q0 + scale * applied
        push = push_on and perturb.push_start_s <= t * dt_policy + 1e-9 < perturb.push_start_s + perturb.push_duration_s
        if push:
            push_dir = perturb.push_force * np.array([[-math.sin(y), math.cos(y), 0.0] for y in heading(quat)])
        for j, e in enumerate(idx):
            d = datas[e]
            if push_on:
                d.xfrc_applied[ids.root_body, :3] = push_dir[j] if push else 0.0
            tgt, qp, qv, ctrl = target[j], d.qpos, d.qvel, d.ctrl
            for _ in range(spec.decimation):
                tau = kp * (tgt - qp[qadr]) - kd * qv[dadr]
                if not np.isfinite(tau).all():
                    tau[~np.isfinite(tau)] = 0.0
                np.minimum(np.maximum(tau, neg_lim, out=tau), lim, out=ctrl)  # clip to the torque limits
                mujoco.mj_step(m, d)
            mujoco.mj_kinematics(m, d)
            mujoco.mj_comPos(m, d)
            mujoco.mj_comVel(m, d)
        qs = state_quantities(m, live, contact_max_dist=contact_max_dist, ids=ids)
        out["base_vel"][t, idx] = qs["base_vel"]
        out["hand_pos"][t, idx] = qs["hand_pos"]
        out["foot_slip"][t, idx] = qs["foot_slip"]
        out["action_rate"][t, idx] = np.linalg.norm(applied - applied_last[idx], axis=1)
        applied_last[idx] = applied
        qpos = np.stack([d.qpos for d in live])
        finite = ~nonfinite_state(live)
        quat = _unit_quat(np.where(np.isfinite(qpos), qpos, 0.0))
        cos_t = 1.0 - 2.0 * (quat[:, 1] ** 2 + quat[:, 2] ** 2)
        fell = ~finite | (qpos[:, 2] < min_h) | (cos_t < cos_tilt)
        out["fell"][t, idx] = fell
        alive[idx[fell]] = False
    return out


def trace_from_rollout(
    arrays: dict, *, command: np.ndarray, scenario: np.ndarray, segment: np.ndarray, dt: float, names=None
):
    """A :class:`warploco.rl.gate.Trace` of :func:`rollout`'s arrays and the schedule that made ``command``."""
    from warploco.rl.gate import Trace

    kw = {} if names is None else {"names": tuple(names)}
    tr = Trace(
        dt=dt,
        scenario=np.asarray(scenario),
        segment=np.asarray(segment),
        command=np.asarray(command),
        base_vel=arrays["base_vel"],
        hand_pos=arrays["hand_pos"],
        foot_slip=arrays["foot_slip"],
        action_rate=arrays["action_rate"],
        prior=arrays["prior"],
        fell=arrays["fell"],
        **kw,
    )
    tr.check()
    return tr


# ----------------------------------------------------------------------------------------------
# Robustness table


class ZeroActionPolicy:
    """The parameter-free baseline: action 0 (PD to the default pose) with another policy's sidecar."""

    def __init__(self, spec: PolicySpec, source="zero-action baseline"):
        self.spec = spec
        self.source = source

    def act(self, obs: np.ndarray) -> np.ndarray:
        return np.zeros((obs.shape[0], self.spec.action_dim), np.float32)


def robustness_perturbations(
    obs_noise: dict[str, float] | None = None, *, push_start_s: float = 3.0
) -> dict[str, Perturbation]:
    """The robustness table's rows: name -> perturbation."""
    noise = dict(DEFAULT_OBS_NOISE if obs_noise is None else obs_noise)
    rows = {"nominal": Perturbation()}
    for f in (100, 150, 200, 250):
        rows[f"push_{f}N_0.3s"] = Perturbation(push_force=float(f), push_start_s=push_start_s, push_duration_s=0.3)
    rows["friction_x0.5"] = Perturbation(friction_scale=0.5)
    rows["friction_x1.5"] = Perturbation(friction_scale=1.5)
    rows["mass_-10%"] = Perturbation(mass_change=-0.1)
    rows["mass_+10%"] = Perturbation(mass_change=0.1)
    rows["latency_20ms"] = Perturbation(latency_steps=1)
    rows["obs_noise"] = Perturbation(obs_noise=noise)
    return rows


def robustness_rows(
    policy: DeployedPolicy,
    *,
    num_envs: int = 16,
    horizon_s: float = 6.0,
    walk_vx: float = 0.5,
    push_start_s: float = 3.0,
    settle_s: float = 1.0,
    seed: int = 1,
    obs_noise: dict[str, float] | None = None,
    baseline: bool = True,
    perturbations: dict[str, Perturbation] | None = None,
) -> list[dict]:
    """The robustness table (reported, not gated): each perturbation on a standing / walking schedule.

    Envs ``e`` even stand (goal 0), odd walk forward at ``walk_vx`` [m/s]; hands at the default pose's
    positions; one episode of ``horizon_s`` per env from :func:`initial_state` (``seed``); pushes start at
    ``push_start_s``. The latency row is 1 policy step (20 ms at 50 Hz). ``baseline`` adds the
    zero-action policy, unperturbed (the parameter-free row).

    Returns rows: ``name``, ``survival`` (envs alive at the end / envs; ``survival_stand`` /
    ``survival_walk`` of the standing / walking envs), ``falls``, ``trials`` (envs),
    ``fall_ub95`` (:func:`warploco.rl.gate.fall_upper_bound` of falls / trials), ``vel_err_ss`` and
    ``yaw_err_ss`` (mean over alive steps after ``settle_s``, except the push window and 1 s after it,
    of |v_xy - v*_xy| [m/s] and |yaw rate| [rad/s]; ``None`` with no such step), ``stand_drift``
    (the standing envs' mean |v_xy| over those steps).
    """
    spec = policy.spec
    dt = spec.policy_dt
    m = model_for(spec, str(policy.source))
    cmd, walk, steady = robustness_schedule(num_envs, horizon_s, dt, walk_vx, push_start_s, settle_s, model=m)
    rows_in = dict(perturbations or robustness_perturbations(obs_noise, push_start_s=push_start_s))
    runs = [(name, policy, p) for name, p in rows_in.items()]
    if baseline:
        runs.append(("zero_action_baseline", ZeroActionPolicy(spec, policy.source), Perturbation()))
    rows = []
    for name, pol, p in runs:
        r = rollout(pol, cmd, dt_policy=dt, seed=seed, model=m, perturb=p)
        rows.append(robustness_stats(name, r["base_vel"], r["fell"], cmd, walk, steady))
        log.info("robustness %s: survival %.3f (%d/%d falls)", name, rows[-1]["survival"], rows[-1]["falls"], num_envs)
    return rows


def robustness_schedule(
    num_envs: int, horizon_s: float, dt: float, walk_vx: float, push_start_s: float, settle_s: float, *, model=None
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The robustness table's goals (both engines): ``(command (T, E, 9), walk (E,) bool, steady (T,) bool)``.

    Envs ``e`` even stand, odd walk forward at ``walk_vx``; hands at the default pose's positions
    (``model``: the compiled H1 to take them from); ``steady``: the steps after ``settle_s`` outside the push
    window (``push_start_s`` + 0.3 s) and the second after it."""
    from warploco.kernels.commands import default_hand_positions

    T = int(round(horizon_s / dt))
    cmd = np.zeros((T, num_envs, 9))
    walk = np.arange(num_envs) % 2 == 1
    cmd[:, walk, 0] = walk_vx
    cmd[:, :, 3:] = default_hand_positions(model).reshape(6)
    tt = np.arange(T) * dt
    steady = (tt >= settle_s) & ~((tt >= push_start_s) & (tt < push_start_s + 0.3 + 1.0))
    return cmd, walk, steady


def robustness_stats(
    name: str, base_vel: np.ndarray, fell: np.ndarray, cmd: np.ndarray, walk: np.ndarray, steady: np.ndarray
) -> dict:
    """One row of the robustness table (:func:`robustness_rows`' fields) from a rollout: ``base_vel`` (T, E, 3)
    heading-frame (vx, vy, yaw rate), ``fell`` (T, E) bool; an env counts until its first fall (what an
    engine does after it, NaN or a new episode, is not used)."""
    from warploco.rl.gate import fall_upper_bound

    num_envs = fell.shape[1]
    fell_env = fell.any(axis=0)
    alive = (np.cumsum(fell, axis=0) - fell) == 0
    ok = alive & steady[:, None] & ~fell
    ev = np.linalg.norm(base_vel[..., :2] - cmd[..., :2], axis=-1)
    ey = np.abs(base_vel[..., 2] - cmd[..., 2])

    def mean(x, mask):
        mm = mask & np.isfinite(x)
        return float(x[mm].mean()) if mm.any() else None

    falls = int(fell_env.sum())
    n_walk = int(walk.sum())
    return {
        "name": name,
        "survival": 1.0 - falls / num_envs,
        "survival_stand": 1.0 - int(fell_env[~walk].sum()) / max(1, num_envs - n_walk),
        "survival_walk": 1.0 - int(fell_env[walk].sum()) / max(1, n_walk) if n_walk else None,
        "falls": falls,
        "trials": num_envs,
        "fall_ub95": fall_upper_bound(falls, num_envs),
        "vel_err_ss": mean(ev, ok),
        "yaw_err_ss": mean(ey, ok),
        "stand_drift": mean(np.linalg.norm(base_vel[..., :2], axis=-1), ok & ~walk[None]),
    }


def format_robustness(rows: list[dict]) -> str:
    """The robustness table as aligned text (``-``: not available)."""
    cols = (
        ("name", "s", 22),
        ("survival", ".3f", 8),
        ("survival_stand", ".3f", 14),
        ("survival_walk", ".3f", 13),
        ("falls", "d", 5),
        ("trials", "d", 6),
        ("fall_ub95", ".3f", 9),
        ("vel_err_ss", ".3f", 10),
        ("yaw_err_ss", ".3f", 10),
        ("stand_drift", ".3f", 11),
    )
    lines = ["  ".join(f"{c:<{w}}" if f == "s" else f"{c:>{w}}" for c, f, w in cols)]
    for r in rows:
        cells = []
        for c, f, w in cols:
            v = r.get(c)
            s = "-" if v is None else (str(v) if f == "s" else format(v, f))
            cells.append(f"{s:<{w}}" if f == "s" else f"{s:>{w}}")
        lines.append("  ".join(cells))
    return "\n".join(lines)
