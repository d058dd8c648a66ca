"""Resets of finished episodes, inside the (graph-captured) step.

:func:`reset_envs` gives every env whose ``reset`` flag is set a new initial state — the default
pose with uniform noise, or (with probability ``reference_prob``) a motion-library reference
frame — and clears its solver warm start, controls, time, actions and episode statistics after
copying them to ``last_*``. Envs whose flag is clear are not written at all (bitwise untouched,
their random streams included).

Random numbers: one persistent ``uint32`` PCG state per env (:func:`seed_rng`), advanced only
by the env's own draws, so runs are bitwise repeatable for a seed.

Shapes: N worlds, NQ / NV qpos / qvel sizes, A actuated joints, NU actuators, M reference frames,
K logged reward terms.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import warp as wp

from warploco.kernels import math as km
from warploco.kernels._validate import check_array

if TYPE_CHECKING:
    from warploco.config import ResetCfg

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _seed_rng(seed: int, rng_state_out: wp.array[wp.uint32]):
    worldid = wp.tid()
    rng_state_out[worldid] = wp.rand_init(seed, worldid)


def seed_rng(seed: int, rng_state: wp.array) -> None:
    """Initialise per-env random states: ``rng_state[i] = wp.rand_init(seed, i)``.

    Args:
        seed: seed of the whole batch (int32 range).
        rng_state: PCG states (written). Shape: (N,), uint32.
    """
    check_array("rng_state", rng_state, wp.uint32, (None,))
    if not -(2**31) <= int(seed) < 2**31:
        raise ValueError(f"seed {seed} does not fit in int32")
    wp.launch(_seed_rng, dim=rng_state.shape[0], inputs=[int(seed)], outputs=[rng_state], device=rng_state.device)


@wp.struct
class ResetParams:
    """Initial-state distribution (see :func:`reset_params`)."""

    joint_pos_noise: float
    """Half width of the uniform joint-angle noise around the default pose [rad]."""
    joint_vel_noise: float
    """Half width of the uniform joint-velocity noise [rad/s]."""
    root_vel_noise: float
    """Half width of the uniform root linear [m/s] and angular [rad/s] velocity noise."""
    random_yaw: int
    """1: heading drawn uniformly in [-pi, pi) (added to a reference frame's heading); 0: kept."""
    reference_prob: float
    """Probability of starting from a reference frame (when ``num_ref > 0``)."""
    num_ref: int
    """Number of usable reference frames (rows of ``ref_qpos``); 0: never."""


def reset_params(cfg: ResetCfg, *, num_ref: int = 0) -> ResetParams:
    """A validated :class:`ResetParams` from the config.

    Args:
        cfg: noise half widths (>= 0), ``random_yaw`` and ``reference_prob`` in [0, 1].
        num_ref: number of usable reference frames (>= 0; 0 disables reference-state init).
    """
    for name in ("joint_pos_noise", "joint_vel_noise", "root_vel_noise"):
        v = float(getattr(cfg, name))
        if not (math.isfinite(v) and v >= 0.0):
            raise ValueError(f"resets.{name} must be finite and >= 0, got {v}")
    if not 0.0 <= cfg.reference_prob <= 1.0:
        raise ValueError(f"resets.reference_prob must be in [0, 1], got {cfg.reference_prob}")
    if int(num_ref) < 0:
        raise ValueError(f"num_ref must be >= 0, got {num_ref}")
    p = ResetParams()
    p.joint_pos_noise = float(cfg.joint_pos_noise)
    p.joint_vel_noise = float(cfg.joint_vel_noise)
    p.root_vel_noise = float(cfg.root_vel_noise)
    p.random_yaw = 1 if cfg.random_yaw else 0
    p.reference_prob = float(cfg.reference_prob)
    p.num_ref = int(num_ref)
    return p


@wp.kernel
def _reset_envs(
    # Model:
    params: ResetParams,
    default_qpos: wp.array[float],
    joint_lower: wp.array[float],
    joint_upper: wp.array[float],
    qpos_adr: wp.array[wp.int32],
    dof_adr: wp.array[wp.int32],
    ref_qpos: wp.array2d[float],
    ref_qvel: wp.array2d[float],
    # Data in:
    reset_in: wp.array[bool],
    # Data out:
    rng_state_out: wp.array[wp.uint32],
    qpos_out: wp.array2d[float],
    qvel_out: wp.array2d[float],
    qacc_warmstart_out: wp.array2d[float],
    ctrl_out: wp.array2d[float],
    time_out: wp.array[float],
    action_out: wp.array2d[float],
    last_action_out: wp.array2d[float],
    episode_length_out: wp.array[wp.int32],
    episode_sums_out: wp.array2d[float],
    last_episode_length_out: wp.array[wp.int32],
    last_episode_sums_out: wp.array2d[float],
):
    worldid = wp.tid()
    if not reset_in[worldid]:
        return
    nq = qpos_out.shape[1]
    nv = qvel_out.shape[1]
    na = qpos_adr.shape[0]
    s = rng_state_out[worldid]

    # episode bookkeeping
    last_episode_length_out[worldid] = episode_length_out[worldid]
    episode_length_out[worldid] = 0
    for k in range(episode_sums_out.shape[1]):
        last_episode_sums_out[worldid, k] = episode_sums_out[worldid, k]
        episode_sums_out[worldid, k] = 0.0

    yaw = 0.0
    if params.random_yaw != 0:
        yaw = wp.pi * (2.0 * wp.randf(s) - 1.0)
    turn = km.yaw_quat(yaw)
    root_quat = turn

    use_ref = False
    if params.num_ref > 0:
        use_ref = wp.randf(s) < params.reference_prob

    if use_ref:
        frame = wp.randi(s, 0, params.num_ref)
        for i in range(nq):
            qpos_out[worldid, i] = ref_qpos[frame, i]
        for i in range(nv):
            qvel_out[worldid, i] = ref_qvel[frame, i]
        rq = km.quat_from_qpos(ref_qpos, frame, 3)
        root_quat = km.quat_mul(turn, rq)
        qpos_out[worldid, 0] = 0.0
        qpos_out[worldid, 1] = 0.0
        lin = km.rotate(turn, km.vec3_from_row(ref_qvel, frame, 0))
        for i in range(3):
            qvel_out[worldid, i] = lin[i]
        # qvel[3:6] (body-frame angular velocity) is unchanged by a world yaw rotation
    else:
        for i in range(nq):
            qpos_out[worldid, i] = default_qpos[i]
        for i in range(nv):
            qvel_out[worldid, i] = 0.0
        dq = wp.quat(default_qpos[3], default_qpos[4], default_qpos[5], default_qpos[6])
        root_quat = km.quat_mul(turn, km.quat_normalize(dq))
        hp = params.joint_pos_noise
        for j in range(na):
            q = default_qpos[qpos_adr[j]] + wp.randf(s, -hp, hp)
            qpos_out[worldid, qpos_adr[j]] = wp.clamp(q, joint_lower[j], joint_upper[j])
        hv = params.joint_vel_noise
        for j in range(na):
            qvel_out[worldid, dof_adr[j]] = wp.randf(s, -hv, hv)
        hr = params.root_vel_noise
        for i in range(6):
            qvel_out[worldid, i] = wp.randf(s, -hr, hr)
    for i in range(4):
        qpos_out[worldid, 3 + i] = root_quat[i]

    for i in range(nv):
        qacc_warmstart_out[worldid, i] = 0.0
    for i in range(ctrl_out.shape[1]):
        ctrl_out[worldid, i] = 0.0
    for j in range(action_out.shape[1]):
        action_out[worldid, j] = 0.0
        last_action_out[worldid, j] = 0.0
    time_out[worldid] = 0.0
    rng_state_out[worldid] = s


def reset_envs(
    params: ResetParams,
    reset: wp.array,
    default_qpos: wp.array,
    joint_lower: wp.array,
    joint_upper: wp.array,
    qpos_adr: wp.array,
    dof_adr: wp.array,
    ref_qpos: wp.array,
    ref_qvel: wp.array,
    rng_state: wp.array,
    qpos: wp.array,
    qvel: wp.array,
    qacc_warmstart: wp.array,
    ctrl: wp.array,
    time: wp.array,
    action: wp.array,
    last_action: wp.array,
    episode_length: wp.array,
    episode_sums: wp.array,
    last_episode_length_out: wp.array,
    last_episode_sums_out: wp.array,
) -> None:
    """Reset every env with ``reset[i]`` set; leave the others untouched (bitwise).

    For a reset env, in this order:

    1. ``last_episode_length_out`` / ``last_episode_sums_out`` <- the episode's length and sums,
       which are then zeroed.
    2. A heading offset ``yaw`` ~ U[-pi, pi) if ``random_yaw``, else 0 [rad].
    3. With probability ``reference_prob`` (only if ``num_ref > 0``) a reference frame
       k ~ U{0, ..., num_ref - 1}: ``qpos = ref_qpos[k]`` with root x, y <- 0 (z kept) and the root
       quaternion pre-multiplied by the yaw rotation; ``qvel = ref_qvel[k]`` with the world linear
       velocity rotated by the yaw (body angular and joint velocities unchanged); no noise.
    4. Otherwise the default state: ``default_qpos`` with the root quaternion turned by the yaw,
       joint angles + U(-joint_pos_noise, joint_pos_noise) clipped to ``[joint_lower, joint_upper]``,
       joint velocities U(-joint_vel_noise, joint_vel_noise), root linear (world) and angular (body)
       velocities U(-root_vel_noise, root_vel_noise) per component; other qvel entries 0.
    5. ``qacc_warmstart``, ``ctrl``, ``time``, ``action`` and ``last_action`` zeroed.

    Graph-capturable: no host reads, no allocation; kinematics (``site_xpos``, ``cvel``...) of a
    reset env are stale until the solver's next ``kinematics``/``forward``.

    Args:
        params: initial-state distribution (:func:`reset_params`).
        reset: which envs to reset. Shape: (N,), bool.
        default_qpos: default state (root position [m], quaternion (w, x, y, z), joint angles [rad]).
            Shape: (NQ,), float32.
        joint_lower: joint lower limits [rad]. Shape: (A,), float32.
        joint_upper: joint upper limits [rad]. Shape: (A,), float32.
        qpos_adr: qpos address of each actuated joint. Shape: (A,), int32.
        dof_adr: qvel address of each actuated joint. Shape: (A,), int32.
        ref_qpos: reference positions (rows ``>= num_ref`` unused). Shape: (M >= 1, NQ), float32.
        ref_qvel: reference velocities (root linear: world, angular: body). Shape: (M, NV), float32.
        rng_state: per-env PCG states (advanced for reset envs). Shape: (N,), uint32.
        qpos, qvel, qacc_warmstart: MuJoCo Warp state. Shapes: (N, NQ), (N, NV), (N, NV), float32.
        ctrl: actuator controls [N m]. Shape: (N, NU), float32.
        time: simulation time [s]. Shape: (N,), float32.
        action, last_action: the env's action buffers. Shape: (N, A), float32.
        episode_length: policy steps of the running episode. Shape: (N,), int32.
        episode_sums: per-term reward sums of the running episode. Shape: (N, K), float32.
        last_episode_length_out: length of the episode that just ended. Shape: (N,), int32.
        last_episode_sums_out: reward sums of the episode that just ended. Shape: (N, K), float32.
    """
    if not isinstance(params, ResetParams.cls):
        raise ValueError(f"params: expected ResetParams, got {type(params).__name__}")
    check_array("qpos", qpos, wp.float32, (None, None))
    n, nq = qpos.shape
    dev = qpos.device
    if nq < 7:
        raise ValueError(f"qpos: shape {tuple(qpos.shape)} has no free-joint root (needs >= 7 columns)")
    check_array("qvel", qvel, wp.float32, (n, None), dev)
    nv = qvel.shape[1]
    check_array("qpos_adr", qpos_adr, wp.int32, (None,), dev)
    na = qpos_adr.shape[0]
    check_array("reset", reset, wp.bool, (n,), dev)
    check_array("default_qpos", default_qpos, wp.float32, (nq,), dev)
    check_array("joint_lower", joint_lower, wp.float32, (na,), dev)
    check_array("joint_upper", joint_upper, wp.float32, (na,), dev)
    check_array("dof_adr", dof_adr, wp.int32, (na,), dev)
    check_array("ref_qpos", ref_qpos, wp.float32, (None, nq), dev)
    if ref_qpos.shape[0] < max(1, params.num_ref):
        raise ValueError(f"ref_qpos: {ref_qpos.shape[0]} rows, need >= max(1, num_ref={params.num_ref})")
    check_array("ref_qvel", ref_qvel, wp.float32, (ref_qpos.shape[0], nv), dev)
    check_array("rng_state", rng_state, wp.uint32, (n,), dev)
    check_array("qacc_warmstart", qacc_warmstart, wp.float32, (n, nv), dev)
    check_array("ctrl", ctrl, wp.float32, (n, None), dev)
    check_array("time", time, wp.float32, (n,), dev)
    check_array("action", action, wp.float32, (n, na), dev)
    check_array("last_action", last_action, wp.float32, (n, na), dev)
    check_array("episode_length", episode_length, wp.int32, (n,), dev)
    check_array("episode_sums", episode_sums, wp.float32, (n, None), dev)
    check_array("last_episode_length_out", last_episode_length_out, wp.int32, (n,), dev)
    check_array("last_episode_sums_out", last_episode_sums_out, wp.float32, (n, episode_sums.shape[1]), dev)
    wp.launch(
        _reset_envs,
        dim=n,
        inputs=[params, default_qpos, joint_lower, joint_upper, qpos_adr, dof_adr, ref_qpos, ref_qvel, reset],
        outputs=[
            rng_state,
            qpos,
            qvel,
            qacc_warmstart,
            ctrl,
            time,
            action,
            last_action,
            episode_length,
            episode_sums,
            last_episode_length_out,
            last_episode_sums_out,
        ],
        device=dev,
    )
