"""Domain randomisation, pushes, action latency and observation noise (``DomainRandCfg``; the
``robust`` preset), all in Warp kernels on MuJoCo Warp's batched model fields and data.

Which model fields vary per world. MuJoCo Warp stores a ``Model`` field with a leading world
dimension when its array spec starts with ``*`` (``mujoco_warp/_src/types.py``); ``put_model(mjm,
batch_sizes={name: nworld})`` gives it one row per world and the kernels index row ``worldid``.
This module batches (:data:`BATCHED_FIELDS`):

* ``geom_friction`` (``*, ngeom``): the sliding coefficient of every geom (floor and robot alike, so
  the contact's coefficient, the max of its two geoms', is the drawn value; spin/roll nominal);
* ``body_mass`` and ``body_inertia`` (``*, nbody``): every link scaled, the pelvis plus an added mass;
* ``body_ipos`` (``*, nbody``): the pelvis centre of mass offset;
* ``dof_damping`` and ``dof_armature`` (``*, nv``): the actuated joints (the free joint stays nominal).

Not batched here / not varied: ``geom_priority`` (``ngeom``, no world dimension: MuJoCo Warp cannot
vary it per world, hence friction on both geoms), ``body_subtreemass``, ``body_invweight0`` and
``dof_invweight0`` (derived quantities MuJoCo computes at compile time; they stay nominal: the
constraint regulariser uses the nominal inverse weights). :func:`check_batchable` refuses a field
without a world dimension with a ``ValueError`` naming it.

Per episode (at every reset, per env and joint): PD stiffness and damping factors, motor strength
(a factor on the PD torque before the torque limit) and the action latency ``k`` in policy steps
(the PD controller tracks the action of ``k`` steps ago; a reset clears the history to zeros).
Pushes: a horizontal force on the pelvis (``xfrc_applied``) of uniform magnitude and direction,
held for ``push_duration_s`` (whole policy steps), one every ``push_interval_s`` (uniform).
Observation noise: uniform per term on the policy observation (angular velocity, projected
gravity, joint angles, joint velocities), in physical units times the term's observation scale.

Every draw uses the env's domain-randomisation stream (one PCG state per env, seeded from
``cfg.seed``, separate from the goal/reset stream), so a seed reproduces it and the goal streams
are those of the same config without randomisation. A zero-width range gives its value exactly;
all ranges at their nominal values reproduce the nominal env bitwise.
"""

from __future__ import annotations

import dataclasses
from typing import TYPE_CHECKING

import numpy as np
import warp as wp

from warploco.kernels import control as k_ctrl
from warploco.kernels import observations as k_obs
from warploco.kernels._validate import check_array as _check

if TYPE_CHECKING:
    from warploco.config import DomainRandCfg

wp.set_module_options({"enable_backward": False})

BATCHED_FIELDS: tuple[str, ...] = (
    "geom_friction",
    "body_mass",
    "body_inertia",
    "body_ipos",
    "dof_damping",
    "dof_armature",
)
"""MuJoCo Warp ``Model`` fields this module varies per world."""
MAX_LATENCY = 2
"""Largest action latency [policy steps] (the history holds MAX_LATENCY + 1 actions)."""
RNG_SALT = 0x5EED
"""Added to ``cfg.seed`` for the domain-randomisation stream (int32 range kept)."""


def check_batchable(names) -> None:
    """``ValueError`` naming the first field that MuJoCo Warp cannot vary per world (its ``Model``
    array spec has no leading ``*`` world dimension, e.g. ``geom_priority``) or that is unknown."""
    from mujoco_warp._src import types, warp_util

    specs = {f.name: f.type for f in dataclasses.fields(types.Model) if warp_util.is_array_spec(f.type)}
    for name in names:
        if name not in specs:
            raise ValueError(f"domain randomisation: {name!r} is not a MuJoCo Warp Model array field")
        shape = getattr(specs[name], "shape", ())
        if not shape or shape[0] != "*":
            raise ValueError(
                f"domain randomisation: MuJoCo Warp cannot vary Model field {name!r} per world "
                f"(its shape {tuple(shape)} has no leading world dimension '*')"
            )


def batch_sizes(nworld: int) -> dict[str, int]:
    """``put_model``'s ``batch_sizes`` for :data:`BATCHED_FIELDS` (checked with :func:`check_batchable`)."""
    check_batchable(BATCHED_FIELDS)
    return {name: int(nworld) for name in BATCHED_FIELDS}


@wp.struct
class DomainRandParams:
    """Ranges of :class:`warploco.config.DomainRandCfg` (build with :func:`domain_rand_params`)."""

    friction: wp.vec2
    mass_scale: wp.vec2
    base_added_mass: wp.vec2
    com_offset: wp.vec2
    damping_scale: wp.vec2
    armature_scale: wp.vec2
    kp_scale: wp.vec2
    kd_scale: wp.vec2
    motor_strength: wp.vec2
    latency: wp.vec2i
    """Fewest, most latency steps (0 <= lo <= hi <= MAX_LATENCY)."""
    noise: wp.vec4
    """Half widths of the noise on (ang vel, gravity, joint pos, joint vel), physical units."""
    obs_scale: wp.vec3
    """Observation scales of (ang vel, joint pos, joint vel)."""
    obs_clip: float
    push_interval: wp.vec2i
    """Fewest, most policy steps between push starts (>= 1)."""
    push_force: wp.vec2
    push_steps: int
    """Policy steps a push lasts."""
    push_heading: int
    """1: every push along ``push_angle`` in the pelvis heading frame; 0: direction uniform."""
    push_angle: float


def domain_rand_params(cfg: DomainRandCfg, policy_dt: float, obs_cfg) -> DomainRandParams:
    """A :class:`DomainRandParams` from the config; ``ValueError`` naming a bad field (an empty range,
    a negative value where none can be, a latency beyond :data:`MAX_LATENCY`)."""
    cfg.validate()
    if not policy_dt > 0:
        raise ValueError(f"policy_dt must be > 0 s, got {policy_dt}")
    if cfg.latency_steps[1] > MAX_LATENCY:
        raise ValueError(f"domain_rand.latency_steps: max {cfg.latency_steps[1]} > {MAX_LATENCY} policy steps")
    p = DomainRandParams()
    for name in (
        "friction",
        "mass_scale",
        "base_added_mass",
        "com_offset",
        "damping_scale",
        "armature_scale",
        "kp_scale",
        "kd_scale",
        "motor_strength",
        "push_force",
    ):
        setattr(p, name, wp.vec2(*(float(v) for v in getattr(cfg, name))))
    p.latency = wp.vec2i(int(cfg.latency_steps[0]), int(cfg.latency_steps[1]))
    p.noise = wp.vec4(cfg.noise_ang_vel, cfg.noise_gravity, cfg.noise_joint_pos, cfg.noise_joint_vel)
    p.obs_scale = wp.vec3(obs_cfg.ang_vel_scale, obs_cfg.joint_pos_scale, obs_cfg.joint_vel_scale)
    p.obs_clip = float(obs_cfg.clip)
    lo, hi = cfg.push_interval_s
    k_lo = max(1, int(round(lo / policy_dt)))
    k_hi = max(k_lo, min(int(round(hi / policy_dt)), 2**30))
    p.push_interval = wp.vec2i(k_lo, k_hi)
    p.push_steps = int(round(cfg.push_duration_s / policy_dt))
    p.push_heading = 0 if cfg.push_heading_angle is None else 1
    p.push_angle = 0.0 if cfg.push_heading_angle is None else float(cfg.push_heading_angle)
    return p


# --------------------------------------------------------------------------------------------
# Model fields, per world (once, at construction)


@wp.kernel
def _randomize_model(
    # Model:
    params: DomainRandParams,
    root_body: int,
    dof_adr: wp.array[wp.int32],
    nominal_friction: wp.array[wp.vec3],
    nominal_mass: wp.array[float],
    nominal_inertia: wp.array[wp.vec3],
    nominal_ipos: wp.array[wp.vec3],
    nominal_damping: wp.array[float],
    nominal_armature: wp.array[float],
    # Data in/out:
    rng_state: wp.array[wp.uint32],
    # Data out:
    geom_friction: wp.array2d[wp.vec3],
    body_mass: wp.array2d[float],
    body_inertia: wp.array2d[wp.vec3],
    body_ipos: wp.array2d[wp.vec3],
    dof_damping: wp.array2d[float],
    dof_armature: wp.array2d[float],
):
    w = wp.tid()
    s = rng_state[w]
    mu = wp.randf(s, params.friction[0], params.friction[1])
    for g in range(nominal_friction.shape[0]):
        f = nominal_friction[g]
        geom_friction[w, g] = wp.vec3(mu, f[1], f[2])
    for b in range(nominal_mass.shape[0]):
        sc = wp.randf(s, params.mass_scale[0], params.mass_scale[1])
        m0 = nominal_mass[b]
        m = m0 * sc
        inertia = nominal_inertia[b] * sc
        if b == root_body:
            m = m + wp.randf(s, params.base_added_mass[0], params.base_added_mass[1])
            if m0 > 0.0:
                inertia = nominal_inertia[b] * (m / m0)
        body_mass[w, b] = m
        body_inertia[w, b] = inertia
        body_ipos[w, b] = nominal_ipos[b]
    lo = params.com_offset[0]
    hi = params.com_offset[1]
    off = wp.vec3(wp.randf(s, lo, hi), wp.randf(s, lo, hi), wp.randf(s, lo, hi))
    body_ipos[w, root_body] = nominal_ipos[root_body] + off
    for d in range(nominal_damping.shape[0]):
        dof_damping[w, d] = nominal_damping[d]
        dof_armature[w, d] = nominal_armature[d]
    for j in range(dof_adr.shape[0]):
        d = dof_adr[j]
        dof_damping[w, d] = nominal_damping[d] * wp.randf(s, params.damping_scale[0], params.damping_scale[1])
        dof_armature[w, d] = nominal_armature[d] * wp.randf(s, params.armature_scale[0], params.armature_scale[1])
    rng_state[w] = s


def randomize_model(params: DomainRandParams, mjm, model, dof_adr: wp.array, root_body: int, rng_state) -> None:
    """Draw every world's model fields (:data:`BATCHED_FIELDS`) around ``mjm``'s nominal values.

    Args:
        params: the ranges.
        mjm: the host ``MjModel`` (nominal values).
        model: the MuJoCo Warp model, built with ``batch_sizes=batch_sizes(N)``.
        dof_adr: dof address of each actuated joint. Shape: (A,) int32.
        root_body: the pelvis body id.
        rng_state: per-world random states (advanced). Shape: (N,) uint32.
    """
    n = rng_state.shape[0]
    dev = rng_state.device
    for name in BATCHED_FIELDS:
        arr = getattr(model, name)
        if arr.shape[0] != n:
            raise ValueError(f"model.{name}: {arr.shape[0]} world rows, expected {n} (put_model batch_sizes)")
    _check("dof_adr", dof_adr, wp.int32, (None,), dev)
    f32 = lambda x: wp.array(np.asarray(x, np.float32), dtype=wp.float32, device=dev)  # noqa: E731
    v3 = lambda x: wp.array(np.asarray(x, np.float32), dtype=wp.vec3, device=dev)  # noqa: E731
    wp.launch(
        _randomize_model,
        dim=n,
        inputs=[
            params,
            int(root_body),
            dof_adr,
            v3(mjm.geom_friction),
            f32(mjm.body_mass),
            v3(mjm.body_inertia),
            v3(mjm.body_ipos),
            f32(mjm.dof_damping),
            f32(mjm.dof_armature),
        ],
        outputs=[
            rng_state,
            model.geom_friction,
            model.body_mass,
            model.body_inertia,
            model.body_ipos,
            model.dof_damping,
            model.dof_armature,
        ],
        device=dev,
    )


# --------------------------------------------------------------------------------------------
# Per episode


@wp.kernel
def _resample_episode(
    params: DomainRandParams,
    mask: wp.array[wp.bool],
    rng_state: wp.array[wp.uint32],
    kp_scale: wp.array2d[float],
    kd_scale: wp.array2d[float],
    strength: wp.array2d[float],
    latency: wp.array[wp.int32],
    action_hist: wp.array3d[float],
    last_last_action: wp.array2d[float],
    push_left: wp.array[wp.int32],
):
    i = wp.tid()
    if not mask[i]:
        return
    s = rng_state[i]
    for j in range(kp_scale.shape[1]):
        kp_scale[i, j] = wp.randf(s, params.kp_scale[0], params.kp_scale[1])
        kd_scale[i, j] = wp.randf(s, params.kd_scale[0], params.kd_scale[1])
        strength[i, j] = wp.randf(s, params.motor_strength[0], params.motor_strength[1])
        last_last_action[i, j] = 0.0
        for k in range(action_hist.shape[1]):
            action_hist[i, k, j] = 0.0
    latency[i] = wp.randi(s, params.latency[0], params.latency[1] + 1)
    push_left[i] = 0
    rng_state[i] = s


def resample_episode(
    params, mask, rng_state, kp_scale, kd_scale, strength, latency, action_hist, last_last_action, push_left
) -> None:
    """For the envs in ``mask``: new PD factors, motor strengths (per joint) and latency; clear the
    action history, the second-previous action and any push in progress. Graph-capturable.

    Shapes: mask (N,) bool; rng_state (N,) uint32; kp_scale, kd_scale, strength, last_last_action
    (N, A) float32; latency (N,) int32; action_hist (N, MAX_LATENCY + 1, A) float32; push_left (N,) int32.
    """
    n = mask.shape[0]
    dev = mask.device
    _check("mask", mask, wp.bool, (n,), dev)
    _check("rng_state", rng_state, wp.uint32, (n,), dev)
    a = kp_scale.shape[1]
    for name, arr in (("kp_scale", kp_scale), ("kd_scale", kd_scale), ("strength", strength)):
        _check(name, arr, wp.float32, (n, a), dev)
    _check("last_last_action", last_last_action, wp.float32, (n, a), dev)
    _check("latency", latency, wp.int32, (n,), dev)
    _check("action_hist", action_hist, wp.float32, (n, MAX_LATENCY + 1, a), dev)
    _check("push_left", push_left, wp.int32, (n,), dev)
    wp.launch(
        _resample_episode,
        dim=n,
        inputs=[params, mask],
        outputs=[rng_state, kp_scale, kd_scale, strength, latency, action_hist, last_last_action, push_left],
        device=dev,
    )


@wp.kernel
def _zero_rows(mask: wp.array[wp.bool], out: wp.array2d[float]):
    i, j = wp.tid()
    if mask[i]:
        out[i, j] = 0.0


def zero_rows(mask: wp.array, out: wp.array) -> None:
    """``out[i] = 0`` for the envs in ``mask``. Shapes: mask (N,) bool, out (N, A) float32."""
    _check("mask", mask, wp.bool, (out.shape[0],), out.device)
    wp.launch(_zero_rows, dim=out.shape, inputs=[mask], outputs=[out], device=out.device)


# --------------------------------------------------------------------------------------------
# Per policy step


@wp.kernel
def _delay_actions(
    action_in: wp.array2d[float],
    latency: wp.array[wp.int32],
    action_hist: wp.array3d[float],
    applied_out: wp.array2d[float],
):
    i, j = wp.tid()
    for k in range(action_hist.shape[1] - 1, 0, -1):
        action_hist[i, k, j] = action_hist[i, k - 1, j]
    action_hist[i, 0, j] = action_in[i, j]
    applied_out[i, j] = action_hist[i, latency[i], j]


def delay_actions(action: wp.array, latency: wp.array, action_hist: wp.array, applied_out: wp.array) -> None:
    """Push this step's action into the history and write the action of ``latency[i]`` steps ago
    (0: this one) to ``applied_out``. Graph-capturable.

    Shapes: action, applied_out (N, A) float32; latency (N,) int32 in [0, MAX_LATENCY];
    action_hist (N, MAX_LATENCY + 1, A) float32 (in/out; row 0 the newest).
    """
    n, a = action.shape
    dev = action.device
    _check("action", action, wp.float32, (n, a), dev)
    _check("applied_out", applied_out, wp.float32, (n, a), dev)
    _check("latency", latency, wp.int32, (n,), dev)
    _check("action_hist", action_hist, wp.float32, (n, MAX_LATENCY + 1, a), dev)
    wp.launch(_delay_actions, dim=(n, a), inputs=[action, latency], outputs=[action_hist, applied_out], device=dev)


@wp.kernel
def _pd_torques_scaled(
    qpos_adr: wp.array[wp.int32],
    dof_adr: wp.array[wp.int32],
    default_q: wp.array[float],
    kp: wp.array[float],
    kd: wp.array[float],
    torque_limit: wp.array[float],
    action_scale: float,
    kp_scale: wp.array2d[float],
    kd_scale: wp.array2d[float],
    strength: wp.array2d[float],
    qpos_in: wp.array2d[float],
    qvel_in: wp.array2d[float],
    action_in: wp.array2d[float],
    ctrl_out: wp.array2d[float],
):
    worldid, actid = wp.tid()
    q = qpos_in[worldid, qpos_adr[actid]]
    qd = qvel_in[worldid, dof_adr[actid]]
    target = default_q[actid] + action_scale * action_in[worldid, actid]
    s = strength[worldid, actid]  # motor strength scales both gains (exact at 1: the nominal torque)
    k_p = kp[actid] * kp_scale[worldid, actid] * s
    k_d = kd[actid] * kd_scale[worldid, actid] * s
    ctrl_out[worldid, actid] = k_ctrl.pd_torque(k_p, k_d, target, q, qd, torque_limit[actid])


def pd_torques_scaled(
    qpos, qvel, action, qpos_adr, dof_adr, default_q, kp, kd, torque_limit, action_scale, kp_scale, kd_scale,
    strength, ctrl_out,
) -> None:  # fmt: skip
    """``kernels.control.pd_torques`` with per-env, per-joint factors: ``tau = s (kp c_p (q* - q) -
    kd c_d qd)``, clamped to the torque limit (factors 1: the nominal torques, bitwise).

    Shapes: qpos (N, NQ), qvel (N, NV), action / kp_scale / kd_scale / strength / ctrl_out (N, A)
    float32; qpos_adr, dof_adr (A,) int32; default_q, kp, kd, torque_limit (A,) float32.
    """
    n, a = ctrl_out.shape
    dev = ctrl_out.device
    for name, arr in (("action", action), ("kp_scale", kp_scale), ("kd_scale", kd_scale), ("strength", strength)):
        _check(name, arr, wp.float32, (n, a), dev)
    wp.launch(
        _pd_torques_scaled,
        dim=(n, a),
        inputs=[
            qpos_adr,
            dof_adr,
            default_q,
            kp,
            kd,
            torque_limit,
            float(action_scale),
            kp_scale,
            kd_scale,
            strength,
            qpos,
            qvel,
            action,
        ],
        outputs=[ctrl_out],
        device=dev,
    )


@wp.kernel
def _pushes(
    params: DomainRandParams,
    root_body: int,
    rng_state: wp.array[wp.uint32],
    push_timer: wp.array[wp.int32],
    push_left: wp.array[wp.int32],
    push_vec: wp.array[wp.vec3],
    qpos: wp.array2d[float],
    xfrc_applied: wp.array2d[wp.spatial_vector],
):
    i = wp.tid()
    t = push_timer[i] - 1
    if t <= 0:
        s = rng_state[i]
        mag = wp.randf(s, params.push_force[0], params.push_force[1])
        ang = wp.randf(s, -wp.pi, wp.pi)  # drawn in both modes: the random stream does not depend on the mode
        if params.push_heading == 1:  # the free joint's quaternion (w, x, y, z) at qpos[3:7] -> heading yaw
            qw, qx, qy, qz = qpos[i, 3], qpos[i, 4], qpos[i, 5], qpos[i, 6]
            yaw = wp.atan2(2.0 * (qw * qz + qx * qy), 1.0 - 2.0 * (qy * qy + qz * qz))
            ang = yaw + params.push_angle
        t = wp.randi(s, params.push_interval[0], params.push_interval[1] + 1)
        rng_state[i] = s
        push_vec[i] = wp.vec3(mag * wp.cos(ang), mag * wp.sin(ang), 0.0)
        push_left[i] = params.push_steps
    push_timer[i] = t
    f = wp.vec3(0.0)
    if push_left[i] > 0:
        f = push_vec[i]
        push_left[i] = push_left[i] - 1
    xfrc_applied[i, root_body] = wp.spatial_vector(f[0], f[1], f[2], 0.0, 0.0, 0.0)


def pushes(params, root_body: int, rng_state, push_timer, push_left, push_vec, qpos, xfrc_applied) -> None:
    """Once per policy step, before the physics substeps: count the push timer down; when it runs out
    start a push (force magnitude uniform in ``push_force``; horizontal direction uniform, or
    ``push_angle`` in the pelvis heading frame of ``qpos`` at that step when ``push_heading``; next start
    after ``push_interval`` steps); while a push lasts (``push_steps`` policy steps) write its force on
    the pelvis to ``xfrc_applied`` (MuJoCo layout: force, then torque), else zero. Graph-capturable.

    Shapes: rng_state (N,) uint32; push_timer, push_left (N,) int32; push_vec (N,) vec3; qpos (N, nq)
    float32 (free joint first); xfrc_applied (N, nbody) spatial_vector.
    """
    n = rng_state.shape[0]
    dev = rng_state.device
    _check("push_timer", push_timer, wp.int32, (n,), dev)
    _check("push_left", push_left, wp.int32, (n,), dev)
    _check("push_vec", push_vec, wp.vec3, (n,), dev)
    _check("qpos", qpos, wp.float32, (n, None), dev)
    _check("xfrc_applied", xfrc_applied, wp.spatial_vector, (n, None), dev)
    if qpos.shape[1] < 7:
        raise ValueError(f"qpos: {qpos.shape[1]} columns, expected >= 7 (a free joint first)")
    wp.launch(
        _pushes,
        dim=n,
        inputs=[params, int(root_body)],
        outputs=[rng_state, push_timer, push_left, push_vec, qpos, xfrc_applied],
        device=dev,
    )


# Noisy columns of the policy observation (kernels.observations layout): ang vel, gravity, joint pos, joint vel.
_GRAV = wp.constant(k_obs.POLICY_SLICES["projected_gravity"].start)
_JPOS = wp.constant(k_obs.POLICY_SLICES["joint_pos"].start)
_JVEL = wp.constant(k_obs.POLICY_SLICES["joint_vel"].start)
_NOISY = wp.constant(k_obs.POLICY_SLICES["joint_vel"].stop)


@wp.kernel
def _observation_noise(params: DomainRandParams, rng_state: wp.array[wp.uint32], obs: wp.array2d[float]):
    i = wp.tid()
    s = rng_state[i]
    for c in range(_NOISY):
        half = wp.float32(0.0)
        if c < _GRAV:
            half = params.noise[0] * params.obs_scale[0]
        elif c < _JPOS:
            half = params.noise[1]
        elif c < _JVEL:
            half = params.noise[2] * params.obs_scale[1]
        else:
            half = params.noise[3] * params.obs_scale[2]
        x = obs[i, c] + wp.randf(s, -half, half)
        obs[i, c] = wp.clamp(x, -params.obs_clip, params.obs_clip)
    rng_state[i] = s


def observation_noise(params, rng_state, obs_policy) -> None:
    """Add uniform noise to the policy observation's columns 0:44 (angular velocity, projected
    gravity, joint angles, joint velocities; ``kernels.observations`` layout), half widths
    ``params.noise`` times the term's scale, then clip. Graph-capturable.

    Shapes: rng_state (N,) uint32; obs_policy (N, 72) float32 (in/out).
    """
    n = obs_policy.shape[0]
    dev = obs_policy.device
    _check("rng_state", rng_state, wp.uint32, (n,), dev)
    _check("obs_policy", obs_policy, wp.float32, (n, None), dev)
    if obs_policy.shape[1] < _NOISY:
        raise ValueError(f"obs_policy: {obs_policy.shape[1]} columns, expected >= {_NOISY}")
    wp.launch(_observation_noise, dim=n, inputs=[params], outputs=[rng_state, obs_policy], device=dev)
