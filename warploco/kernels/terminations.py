"""Episode terminations: non-finite states, falls and time-outs.

- :func:`sanitize_state`: any NaN/Inf in an env's ``qpos``/``qvel`` -> that env is flagged,
  counted, and its state replaced by a safe one (so that the solver never propagates it); the
  state of every other env is not written.
- :func:`check_terminations`: advances the episode counters and decides, per env, whether the
  episode ended by a fall or a non-finite state (``terminated``) or by a time-out.

Shapes: N worlds, NQ / NV qpos / qvel sizes.
"""

from __future__ import annotations

import math
from typing import TYPE_CHECKING

import warp as wp

from warploco.kernels import math as km
from warploco.kernels._validate import check_array

if TYPE_CHECKING:
    from warploco.config import TerminationCfg

wp.set_module_options({"enable_backward": False})


@wp.kernel
def _sanitize_state(
    # Model:
    safe_qpos: wp.array[float],
    # Data in:
    qpos_in: wp.array2d[float],
    qvel_in: wp.array2d[float],
    # Data out:
    qpos_out: wp.array2d[float],
    qvel_out: wp.array2d[float],
    nonfinite_out: wp.array[bool],
    nonfinite_count_out: wp.array[wp.int32],
):
    worldid = wp.tid()
    nq = qpos_in.shape[1]
    nv = qvel_in.shape[1]
    nbad = wp.int32(0)
    for i in range(nq):
        if not wp.isfinite(qpos_in[worldid, i]):
            nbad += 1
    for i in range(nv):
        if not wp.isfinite(qvel_in[worldid, i]):
            nbad += 1
    nonfinite_out[worldid] = nbad > 0
    if nbad == 0:
        return
    nonfinite_count_out[worldid] = nonfinite_count_out[worldid] + 1
    for i in range(nq):
        qpos_out[worldid, i] = safe_qpos[i]
    for i in range(nv):
        qvel_out[worldid, i] = 0.0


def sanitize_state(
    qpos: wp.array,
    qvel: wp.array,
    safe_qpos: wp.array,
    nonfinite_out: wp.array,
    nonfinite_count: wp.array,
) -> None:
    """Flag, count and overwrite the state of every env with a NaN or Inf in ``qpos``/``qvel``.

    For such an env: ``qpos`` <- ``safe_qpos``, ``qvel`` <- 0, ``nonfinite_out`` <- True and
    ``nonfinite_count`` += 1. Other envs: ``nonfinite_out`` <- False, nothing else is written.

    Args:
        qpos: positions [m, rad], overwritten where non-finite. Shape: (N, NQ), float32.
        qvel: velocities [m/s, rad/s], zeroed where non-finite. Shape: (N, NV), float32.
        safe_qpos: replacement positions (e.g. the default standing pose). Shape: (NQ,), float32.
        nonfinite_out: the env's state was non-finite this call. Shape: (N,), bool.
        nonfinite_count: running count of non-finite states per env (incremented). Shape: (N,), int32.
    """
    check_array("qpos", qpos, wp.float32, (None, None))
    n, nq = qpos.shape
    dev = qpos.device
    check_array("qvel", qvel, wp.float32, (n, None), dev)
    check_array("safe_qpos", safe_qpos, wp.float32, (nq,), dev)
    check_array("nonfinite_out", nonfinite_out, wp.bool, (n,), dev)
    check_array("nonfinite_count", nonfinite_count, wp.int32, (n,), dev)
    wp.launch(
        _sanitize_state,
        dim=n,
        inputs=[safe_qpos, qpos, qvel],
        outputs=[qpos, qvel, nonfinite_out, nonfinite_count],
        device=dev,
    )


@wp.struct
class TerminationParams:
    """Fall and time-out thresholds (see :func:`termination_params`)."""

    min_height: float
    """Fall when the root height ``qpos[2]`` is below this [m]."""
    cos_max_tilt: float
    """Fall when the world-z component of the root's z axis (the cosine of its tilt) is below this."""
    max_episode_length: int
    """Time-out when the episode has lasted this many policy steps."""


def termination_params(cfg: TerminationCfg, max_episode_length: int) -> TerminationParams:
    """A validated :class:`TerminationParams` from the config.

    Args:
        cfg: fall thresholds (``min_base_height`` [m], ``max_tilt`` in [0, pi] [rad]).
        max_episode_length: episode length in policy steps (>= 1; ``EnvCfg.max_episode_length``).
    """
    min_height, max_tilt = float(cfg.min_base_height), float(cfg.max_tilt)
    if not math.isfinite(min_height):
        raise ValueError(f"terminations.min_base_height must be finite, got {min_height}")
    if not 0.0 <= max_tilt <= math.pi:
        raise ValueError(f"terminations.max_tilt must be in [0, pi] rad, got {max_tilt}")
    if int(max_episode_length) < 1:
        raise ValueError(f"max_episode_length must be >= 1 policy step, got {max_episode_length}")
    p = TerminationParams()
    p.min_height = min_height
    p.cos_max_tilt = math.cos(max_tilt)
    p.max_episode_length = int(max_episode_length)
    return p


@wp.kernel
def _check_terminations(
    # Model:
    params: TerminationParams,
    # Data in:
    qpos_in: wp.array2d[float],
    nonfinite_in: wp.array[bool],
    # Data out:
    episode_length_out: wp.array[wp.int32],
    terminated_out: wp.array[bool],
    time_out_out: wp.array[bool],
    reset_out: wp.array[bool],
    fall_count_out: wp.array[wp.int32],
):
    worldid = wp.tid()
    length = episode_length_out[worldid] + 1
    episode_length_out[worldid] = length

    height = qpos_in[worldid, 2]
    q = km.quat_from_qpos(qpos_in, worldid, 3)
    # world z of the root z axis: 1 - 2 (x^2 + y^2)
    cos_tilt = 1.0 - 2.0 * (q[1] * q[1] + q[2] * q[2])
    bad = nonfinite_in[worldid] or not (wp.isfinite(height) and wp.isfinite(cos_tilt))
    fall = False
    if not bad:
        fall = height < params.min_height or cos_tilt < params.cos_max_tilt
    terminated = bad or fall
    time_out = length >= params.max_episode_length and not terminated

    terminated_out[worldid] = terminated
    time_out_out[worldid] = time_out
    reset_out[worldid] = terminated or time_out
    if fall:
        fall_count_out[worldid] = fall_count_out[worldid] + 1


def check_terminations(
    params: TerminationParams,
    qpos: wp.array,
    nonfinite: wp.array,
    episode_length: wp.array,
    terminated_out: wp.array,
    time_out_out: wp.array,
    reset_out: wp.array,
    fall_count: wp.array,
) -> None:
    """Advance episode lengths, then detect falls, non-finite states and time-outs.

    Per env: ``episode_length += 1`` first; ``terminated`` = non-finite (``nonfinite`` or a
    non-finite root) or a fall (root height < ``min_height`` or tilt cosine < ``cos_max_tilt``);
    ``time_out`` = ``episode_length >= max_episode_length`` and not ``terminated``;
    ``reset`` = either. ``fall_count`` += 1 on a fall of a finite state (non-finite states are
    counted by :func:`sanitize_state`).

    Args:
        params: thresholds (:func:`termination_params`).
        qpos: positions; root height at ``[2]`` [m], quaternion (w, x, y, z) at ``[3:7]``.
            Shape: (N, NQ), float32.
        nonfinite: the state was non-finite (from :func:`sanitize_state`). Shape: (N,), bool.
        episode_length: policy steps in the current episode (incremented). Shape: (N,), int32.
        terminated_out: fell or non-finite. Shape: (N,), bool.
        time_out_out: reached the maximum length without terminating. Shape: (N,), bool.
        reset_out: the env needs a reset. Shape: (N,), bool.
        fall_count: running count of falls per env (incremented). Shape: (N,), int32.
    """
    if not isinstance(params, TerminationParams.cls):
        raise ValueError(f"params: expected TerminationParams, got {type(params).__name__}")
    check_array("qpos", qpos, wp.float32, (None, None))
    n = qpos.shape[0]
    dev = qpos.device
    if qpos.shape[1] < 7:
        raise ValueError(f"qpos: shape {tuple(qpos.shape)} has no free-joint root (needs >= 7 columns)")
    check_array("nonfinite", nonfinite, wp.bool, (n,), dev)
    check_array("episode_length", episode_length, wp.int32, (n,), dev)
    for name, arr in (("terminated_out", terminated_out), ("time_out_out", time_out_out), ("reset_out", reset_out)):
        check_array(name, arr, wp.bool, (n,), dev)
    check_array("fall_count", fall_count, wp.int32, (n,), dev)
    wp.launch(
        _check_terminations,
        dim=n,
        inputs=[params, qpos, nonfinite],
        outputs=[episode_length, terminated_out, time_out_out, reset_out, fall_count],
        device=dev,
    )
