"""Motion prior phi(s, s_ref) = exp(-min_j |f(s) - l_j|^2 / sigma) over M library frames.

Features (``FEATURE_DIM = A + 3E = 31`` for the H1) are square-root weighted so that the squared
Euclidean distance between two feature vectors is the weighted pose distance::

    f = [sqrt(joint_weight) * q (A joint angles [rad]),
         sqrt(ee_weight) * p_e (E end effectors, pelvis-relative, heading frame [m], flattened)]
    |f - l|^2 = joint_weight |q - q_l|^2 + ee_weight sum_e |p_e - p_e,l|^2

The robot's features come from :func:`prior_features` (a kernel); library features from the same
kernel on reference states, or from :func:`library_features` on the host (NumPy, same formula).

Cost of :func:`motion_prior`: N * M * D squared differences per call (8192 x 2048 x 31 ~ 0.5 G).
On the CPU one thread per env loops over the M rows. On CUDA a block of 512 threads serves 32 envs:
each env's rows are split over 16 segments (16 x more threads than envs, for occupancy), the 32
lanes of a warp read the same library row at once (broadcast loads), and a tile reduction takes
the minimum over the segments. Both give bitwise the same phi. Measured on an H100 (N = 8192,
graph replay): M = 512 / 2048 / 4096 -> 37 / 128 / 249 us; one thread per env: 394 / 1558 / 3119 us.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
import warp as wp

from warploco.kernels._validate import check_array as _check
from warploco.robot import END_EFFECTOR_SITES, NUM_JOINTS

if TYPE_CHECKING:
    from warploco.config import PriorCfg

# max_unroll: the loops over the 31 features unroll, so feature vectors stay in registers.
_MODULE_OPTIONS = {"enable_backward": False, "max_unroll": 32}
wp.set_module_options(_MODULE_OPTIONS)

NUM_EE = len(END_EFFECTOR_SITES)
FEATURE_DIM = NUM_JOINTS + 3 * NUM_EE
"""Length of a prior feature vector (31 for the H1)."""


def feature_dim(num_joints: int = NUM_JOINTS, num_ee: int = NUM_EE) -> int:
    """Feature length ``num_joints + 3 * num_ee``; the kernels are built for the H1's (19, 4) only.

    Raises ``ValueError`` for another robot size.
    """
    if (num_joints, num_ee) != (NUM_JOINTS, NUM_EE):
        raise ValueError(
            f"prior kernels are built for {NUM_JOINTS} joints and {NUM_EE} end effectors, got ({num_joints}, {num_ee})"
        )
    return FEATURE_DIM


FEATURE_SLICES: dict[str, slice] = {
    "joint_pos": slice(0, NUM_JOINTS),
    "ee_pos": slice(NUM_JOINTS, FEATURE_DIM),
}
"""Blocks of a feature vector."""

_A = wp.constant(NUM_JOINTS)
_D = wp.constant(FEATURE_DIM)
vec_feature = wp.types.vector(length=FEATURE_DIM, dtype=wp.float32)


@wp.kernel
def _prior_features(
    # Model:
    qpos_adr: wp.array[wp.int32],
    joint_weight: float,
    ee_weight: float,
    # Data in:
    qpos_in: wp.array2d[float],
    ee_pos_h_in: wp.array2d[wp.vec3],
    # Data out:
    feat_out: wp.array2d[float],
):
    i, k = wp.tid()
    if k < _A:
        feat_out[i, k] = wp.sqrt(joint_weight) * qpos_in[i, qpos_adr[k]]
    else:
        e = (k - _A) // 3
        c = (k - _A) % 3
        feat_out[i, k] = wp.sqrt(ee_weight) * ee_pos_h_in[i, e][c]


def prior_features(
    qpos: wp.array2d[float],
    qpos_adr: wp.array[wp.int32],
    ee_pos_h: wp.array2d[wp.vec3],
    joint_weight: float,
    ee_weight: float,
    feat_out: wp.array2d[float],
) -> None:
    """Square-root weighted pose features of every env (module docstring). Graph-capturable.

    Args:
        qpos: generalised positions. Shape: (N, NQ) float32.
        qpos_adr: qpos address of each actuated joint. Shape: (A,) int32.
        ee_pos_h: end effectors, pelvis-relative, heading frame [m]. Shape: (N, E) vec3.
        joint_weight: weight of the squared joint-angle distance [1/rad^2], >= 0.
        ee_weight: weight of the squared end-effector distance [1/m^2], >= 0.
        feat_out: Shape: (N, FEATURE_DIM) float32.
    """
    n = feat_out.shape[0]
    dev = feat_out.device
    _check("feat_out", feat_out, wp.float32, (n, FEATURE_DIM), dev)
    _check("qpos", qpos, wp.float32, (n, None), dev)
    _check("qpos_adr", qpos_adr, wp.int32, (NUM_JOINTS,), dev)
    _check("ee_pos_h", ee_pos_h, wp.vec3, (n, NUM_EE), dev)
    if not (joint_weight >= 0.0 and ee_weight >= 0.0):
        raise ValueError(f"joint_weight and ee_weight must be >= 0, got {joint_weight}, {ee_weight}")
    wp.launch(
        _prior_features,
        dim=(n, FEATURE_DIM),
        inputs=[qpos_adr, float(joint_weight), float(ee_weight), qpos, ee_pos_h],
        outputs=[feat_out],
        device=dev,
    )


@wp.func
def _feature_row(a: wp.array2d[float], row: int) -> vec_feature:
    f = vec_feature()
    for k in range(_D):
        f[k] = a[row, k]
    return f


@wp.func
def _all_finite(f: vec_feature) -> bool:
    ok = wp.isfinite(f[0])
    for k in range(1, _D):
        ok = ok and wp.isfinite(f[k])
    return ok


@wp.func
def _min_distance(f: vec_feature, library: wp.array2d[float], first: int, stride: int) -> float:
    """Smallest |f - library_j|^2 over rows j = first, first + stride, ... (+inf if none; NaN rows skipped)."""
    best = float(wp.inf)
    for j in range(first, library.shape[0], stride):
        d = wp.float32(0.0)
        for k in range(_D):
            x = f[k] - library[j, k]
            d += x * x
        if d < best:
            best = d
    return best


@wp.func
def _phi_of(scaled: float) -> float:
    """exp(scaled) for scaled = -d / sigma <= 0; 0 if not finite."""
    phi = wp.exp(scaled)
    return wp.where(wp.isfinite(phi), phi, 0.0)


@wp.kernel
def _motion_prior_serial(
    # Model:
    library: wp.array2d[float],
    neg_inv_sigma: float,
    # Data in:
    feat_in: wp.array2d[float],
    # Data out:
    phi_out: wp.array[float],
):
    i = wp.tid()
    f = _feature_row(feat_in, i)
    best = float(wp.inf)
    if _all_finite(f):
        best = _min_distance(f, library, 0, 1)
    phi_out[i] = _phi_of(best * neg_inv_sigma)


def _make_tiled_kernel(envs_per_block: int, segments: int):
    """The CUDA variant: a block of ``envs_per_block * segments`` threads serves ``envs_per_block`` envs.

    Thread ``lane`` takes env ``lane % envs_per_block`` and every ``segments``-th library row from
    ``lane // envs_per_block``. With 32 envs per block the 32 lanes of a warp read the same library
    row at the same time (one broadcast load per element), and the block reduces the segment minima
    of each env with a tile reduction.
    """
    epb, seg = envs_per_block, segments

    @wp.kernel(module="unique", module_options=_MODULE_OPTIONS)
    def _motion_prior_tiled(
        # Model:
        library: wp.array2d[float],
        neg_inv_sigma: float,
        # Data in:
        feat_in: wp.array2d[float],
        # Data out:
        phi_out: wp.array[float],
    ):
        block, lane = wp.tid()
        i = block * epb + lane % epb
        best = float(wp.inf)
        if i < feat_in.shape[0]:
            f = _feature_row(feat_in, i)
            if _all_finite(f):
                best = _min_distance(f, library, lane // epb, seg)
        minima = wp.tile_reduce(wp.min, wp.tile_reshape(wp.tile(best), shape=(seg, epb)), axis=0)
        wp.tile_store(phi_out, wp.tile_map(_phi_of, minima * neg_inv_sigma), offset=block * epb)

    return _motion_prior_tiled


_ENVS_PER_BLOCK = 32
_SEGMENTS = 16
BLOCK_DIM = _ENVS_PER_BLOCK * _SEGMENTS
"""Threads per block of the CUDA variant of :func:`motion_prior`."""
_motion_prior_tiled = _make_tiled_kernel(_ENVS_PER_BLOCK, _SEGMENTS)


def motion_prior(
    feat: wp.array2d[float],
    library: wp.array2d[float],
    sigma: float,
    phi_out: wp.array[float],
    *,
    tiled: bool | None = None,
) -> None:
    """phi = exp(-min_j |feat - library_j|^2 / sigma) per env, in [0, 1]. Graph-capturable.

    An env with a non-finite feature gets phi = 0; library rows with a NaN distance are skipped.
    Cost and threading in the module docstring.

    Args:
        feat: robot features (:func:`prior_features`). Shape: (N, FEATURE_DIM) float32.
        library: library frame features, same weights. Shape: (M, FEATURE_DIM) float32, M >= 1.
        sigma: distance scale (> 0), in the units of the weighted squared distance.
        phi_out: Shape: (N,) float32.
        tiled: use the block-cooperative kernel (default: on CUDA devices). On the CPU it needs
            ``wp.config.enable_cpu_blocks`` (tests); the serial kernel gives identical results.
    """
    n = phi_out.shape[0]
    dev = phi_out.device
    _check("phi_out", phi_out, wp.float32, (n,), dev)
    _check("feat", feat, wp.float32, (n, FEATURE_DIM), dev)
    _check("library", library, wp.float32, (None, FEATURE_DIM), dev)
    if library.shape[0] < 1:
        raise ValueError("library: need at least one frame")
    if not sigma > 0.0:
        raise ValueError(f"sigma must be > 0, got {sigma}")
    if tiled is None:
        tiled = dev.is_cuda
    neg_inv_sigma = float(-1.0 / np.float32(sigma))
    if tiled:
        if dev.is_cpu and not wp.config.enable_cpu_blocks:
            raise ValueError("tiled=True on the CPU needs wp.config.enable_cpu_blocks = True")
        wp.launch_tiled(
            _motion_prior_tiled,
            dim=(n + _ENVS_PER_BLOCK - 1) // _ENVS_PER_BLOCK,
            inputs=[library, neg_inv_sigma, feat],
            outputs=[phi_out],
            block_dim=BLOCK_DIM,
            device=dev,
        )
    else:
        wp.launch(_motion_prior_serial, dim=n, inputs=[library, neg_inv_sigma, feat], outputs=[phi_out], device=dev)


def library_features(q: np.ndarray, ee_pos_h: np.ndarray, joint_weight: float, ee_weight: float) -> np.ndarray:
    """Host (NumPy) features of library frames, the formula of :func:`prior_features`.

    Args:
        q: joint angles [rad]. Shape: (M, A).
        ee_pos_h: end effectors, pelvis-relative, heading frame [m]. Shape: (M, E, 3).

    Returns:
        Shape: (M, FEATURE_DIM) float32.
    """
    q = np.asarray(q, dtype=np.float32)
    ee = np.asarray(ee_pos_h, dtype=np.float32)
    if q.ndim != 2 or q.shape[1] != NUM_JOINTS:
        raise ValueError(f"q: shape {q.shape}, expected (M, {NUM_JOINTS})")
    if ee.shape != (q.shape[0], NUM_EE, 3):
        raise ValueError(f"ee_pos_h: shape {ee.shape}, expected ({q.shape[0]}, {NUM_EE}, 3)")
    if not (joint_weight >= 0.0 and ee_weight >= 0.0):
        raise ValueError(f"joint_weight and ee_weight must be >= 0, got {joint_weight}, {ee_weight}")
    wj = np.sqrt(np.float32(joint_weight))
    we = np.sqrt(np.float32(ee_weight))
    return np.concatenate([wj * q, we * ee.reshape(len(q), -1)], axis=1).astype(np.float32)


def prior_library(q: np.ndarray, ee_pos_h: np.ndarray, cfg: PriorCfg) -> np.ndarray:
    """Library features for :func:`motion_prior`: at most ``cfg.max_frames`` frames, evenly subsampled.

    Args:
        q: joint angles of every library frame [rad]. Shape: (T, A).
        ee_pos_h: their end effectors, pelvis-relative, heading frame [m]. Shape: (T, E, 3).

    Returns:
        Shape: (min(T, max_frames), FEATURE_DIM) float32.
    """
    t = len(q)
    if t < 1:
        raise ValueError("prior_library: no frames")
    if cfg.max_frames < 1:
        raise ValueError(f"max_frames must be >= 1, got {cfg.max_frames}")
    idx = np.unique(np.linspace(0, t - 1, min(t, cfg.max_frames)).round().astype(np.int64))
    return library_features(np.asarray(q)[idx], np.asarray(ee_pos_h)[idx], cfg.joint_weight, cfg.ee_weight)
