"""kernels/prior.py: features and phi against a NumPy brute force, phi = 1 on library frames, capture."""

import numpy as np
import pytest
import warp as wp

from warploco.envs.config import PriorCfg
from warploco.kernels import prior as kp

A, E, NQ = 19, 4, 26
D = kp.FEATURE_DIM


def _states(rng, n):
    qpos = rng.normal(size=(n, NQ)).astype(np.float32)
    ee = rng.normal(scale=0.4, size=(n, E, 3)).astype(np.float32)
    return qpos, ee


def _features(qpos, ee, adr, wj, we, device):
    n = len(qpos)
    feat = wp.zeros((n, D), dtype=float, device=device)
    kp.prior_features(
        wp.array(qpos, device=device),
        wp.array(adr, device=device),
        wp.array(ee, dtype=wp.vec3, device=device),
        wj,
        we,
        feat,
    )
    return feat


def _np_phi(feat, lib, sigma):
    d = ((feat.astype(np.float64)[:, None, :] - lib.astype(np.float64)[None]) ** 2).sum(axis=2)
    return np.exp(-d.min(axis=1) / sigma)


def _phi(feat, lib, sigma, device, **kw):
    out = wp.zeros(len(feat), dtype=float, device=device)
    f = feat if isinstance(feat, wp.array) else wp.array(feat, device=device)
    kp.motion_prior(f, wp.array(lib, device=device), sigma, out, **kw)
    return out.numpy()


@pytest.mark.parametrize("weights", [(1.0, 0.0), (2.0, 0.5), (0.0, 3.0)])
def test_features_match_numpy(cpu, rng, weights):
    wj, we = weights
    qpos, ee = _states(rng, 65)
    adr = (7 + rng.permutation(A)).astype(np.int32)
    feat = _features(qpos, ee, adr, wj, we, cpu).numpy()
    ref = np.concatenate([np.sqrt(wj) * qpos[:, adr], np.sqrt(we) * ee.reshape(65, -1)], axis=1)
    np.testing.assert_allclose(feat, ref, rtol=1e-6, atol=1e-7)
    np.testing.assert_allclose(feat, kp.library_features(qpos[:, adr], ee, wj, we), rtol=1e-6, atol=1e-7)
    # The squared feature distance is the weighted pose distance.
    d = ((feat[0] - feat[1]) ** 2).sum()
    ref_d = wj * ((qpos[0, adr] - qpos[1, adr]) ** 2).sum() + we * ((ee[0] - ee[1]) ** 2).sum()
    np.testing.assert_allclose(d, ref_d, rtol=1e-5)


@pytest.mark.parametrize("m", [1, 37, 600])
def test_phi_matches_brute_force(cpu, rng, m):
    lib = rng.normal(scale=0.5, size=(m, D)).astype(np.float32)
    n = 80
    near = lib[rng.integers(0, m, n // 2)] + rng.normal(scale=0.08, size=(n // 2, D))  # phi ~ 0.5..1
    far = rng.normal(scale=0.5, size=(n - n // 2, D))  # phi ~ exp(-15)
    feat = np.concatenate([near, far]).astype(np.float32)
    for sigma in (0.3, 2.0):
        phi = _phi(feat, lib, sigma, cpu)
        np.testing.assert_allclose(phi, _np_phi(feat, lib, sigma), rtol=2e-5, atol=1e-7)
        assert np.all((phi >= 0.0) & (phi <= 1.0))
    if m > 1:
        assert _phi(feat, lib, 2.0, cpu)[: n // 2].min() > 0.3  # the near states are recognised as near


def test_phi_is_one_on_library_frames(cpu, rng):
    qpos, ee = _states(rng, 200)
    adr = np.arange(7, 7 + A, dtype=np.int32)
    cfg = PriorCfg(joint_weight=1.5, ee_weight=0.7, sigma=0.5, max_frames=2048)
    feat = _features(qpos, ee, adr, cfg.joint_weight, cfg.ee_weight, cpu)
    # A library made by the kernel itself: exact.
    lib = feat.numpy()[::3]
    phi = _phi(feat, lib, cfg.sigma, cpu)
    assert np.all(phi[::3] == 1.0)
    assert np.all(phi[1::3] < 1.0)
    # A library made on the host (NumPy) from the same poses: equal to float32 round-off.
    host_lib = kp.prior_library(qpos[:, adr], ee, cfg)
    np.testing.assert_allclose(_phi(feat, host_lib, cfg.sigma, cpu), 1.0, atol=1e-6)


def test_prior_library_subsamples_evenly(rng):
    q = rng.normal(size=(95, A))
    ee = rng.normal(size=(95, E, 3))
    lib = kp.prior_library(q, ee, PriorCfg(max_frames=10, joint_weight=4.0, ee_weight=0.0))
    assert lib.shape == (10, D) and lib.dtype == np.float32
    np.testing.assert_allclose(lib[0, :A], 2.0 * q[0], rtol=1e-6)
    np.testing.assert_allclose(lib[-1, :A], 2.0 * q[-1], rtol=1e-6)
    assert np.all(lib[:, A:] == 0.0)
    assert kp.prior_library(q, ee, PriorCfg(max_frames=500)).shape == (95, D)
    with pytest.raises(ValueError, match="ee_pos_h"):
        kp.library_features(q, ee[:, :3], 1.0, 1.0)


@pytest.fixture
def cpu_blocks():
    old = wp.config.enable_cpu_blocks
    wp.config.enable_cpu_blocks = True
    yield
    wp.config.enable_cpu_blocks = old


def test_tiled_kernel_equals_serial(cpu, rng, cpu_blocks):
    """The CUDA kernel (blocks of 512 threads serving 32 envs, run on CPU fibers) equals the serial one."""
    for n, m in ((5, 3), (70, 37), (33, 300)):  # partial blocks; fewer rows than segments
        lib = rng.normal(scale=0.3, size=(m, D)).astype(np.float32)
        feat = (lib[rng.integers(0, m, n)] + rng.normal(scale=0.05, size=(n, D))).astype(np.float32)
        feat[n // 2, 4] = np.nan  # non-finite feature -> 0 on both paths
        serial = _phi(feat, lib, 0.7, cpu, tiled=False)
        tiled = _phi(feat, lib, 0.7, cpu, tiled=True)
        np.testing.assert_array_equal(tiled, serial)
        assert serial[n // 2] == 0.0
        ok = np.arange(n) != n // 2
        np.testing.assert_allclose(serial[ok], _np_phi(feat[ok], lib, 0.7), rtol=2e-5)


def test_tiled_on_cpu_needs_cpu_blocks(cpu):
    feat = wp.zeros((4, D), dtype=float, device=cpu)
    phi = wp.zeros(4, dtype=float, device=cpu)
    with pytest.raises(ValueError, match="enable_cpu_blocks"):
        kp.motion_prior(feat, wp.zeros((5, D), dtype=float, device=cpu), 1.0, phi, tiled=True)


def test_non_finite_inputs(cpu, rng):
    lib = rng.normal(size=(10, D)).astype(np.float32)
    feat = lib[:3].copy()
    feat[1, 5] = np.nan
    feat[2, 0] = np.inf
    np.testing.assert_array_equal(_phi(feat, lib, 1.0, cpu), [1.0, 0.0, 0.0])
    # A NaN library row is skipped: the nearest finite row decides.
    lib2 = lib.copy()
    lib2[0, 3] = np.nan
    phi = _phi(lib[:2], lib2, 1.0, cpu)
    np.testing.assert_allclose(phi, [_np_phi(lib[:1], lib2[1:], 1.0)[0], 1.0], rtol=2e-5)


def test_graph_replay_equals_eager(cpu, rng):
    qpos, ee = _states(rng, 48)
    adr = np.arange(7, 7 + A, dtype=np.int32)
    lib = rng.normal(scale=0.7, size=(90, D)).astype(np.float32)
    args = (wp.array(qpos, device=cpu), wp.array(adr, device=cpu), wp.array(ee, dtype=wp.vec3, device=cpu))
    wlib = wp.array(lib, device=cpu)
    feat_e = wp.zeros((48, D), dtype=float, device=cpu)
    phi_e = wp.zeros(48, dtype=float, device=cpu)
    kp.prior_features(*args, 1.0, 0.3, feat_e)
    kp.motion_prior(feat_e, wlib, 3.0, phi_e)
    feat_g, phi_g = wp.zeros_like(feat_e), wp.zeros_like(phi_e)
    with wp.ScopedCapture(device=cpu) as cap:
        kp.prior_features(*args, 1.0, 0.3, feat_g)
        kp.motion_prior(feat_g, wlib, 3.0, phi_g)
    wp.capture_launch(cap.graph)
    np.testing.assert_array_equal(feat_g.numpy(), feat_e.numpy())
    np.testing.assert_array_equal(phi_g.numpy(), phi_e.numpy())
    assert phi_e.numpy().max() > 0.0


def test_bad_inputs_raise(cpu):
    feat = wp.zeros((4, D), dtype=float, device=cpu)
    phi = wp.zeros(4, dtype=float, device=cpu)
    with pytest.raises(ValueError, match="library"):
        kp.motion_prior(feat, wp.zeros((5, D - 1), dtype=float, device=cpu), 1.0, phi)
    with pytest.raises(ValueError, match="library"):
        kp.motion_prior(feat, wp.zeros((0, D), dtype=float, device=cpu), 1.0, phi)
    with pytest.raises(ValueError, match="sigma"):
        kp.motion_prior(feat, wp.zeros((5, D), dtype=float, device=cpu), 0.0, phi)
    with pytest.raises(ValueError, match="feat"):
        kp.motion_prior(wp.zeros((3, D), dtype=float, device=cpu), wp.zeros((5, D), dtype=float, device=cpu), 1.0, phi)
    qpos = wp.zeros((4, NQ), dtype=float, device=cpu)
    ee = wp.zeros((4, E), dtype=wp.vec3, device=cpu)
    with pytest.raises(ValueError, match="qpos_adr"):
        kp.prior_features(qpos, wp.zeros(A, dtype=float, device=cpu), ee, 1.0, 1.0, feat)
    with pytest.raises(ValueError, match="weight"):
        kp.prior_features(qpos, wp.zeros(A, dtype=wp.int32, device=cpu), ee, -1.0, 1.0, feat)
    assert kp.feature_dim(A, E) == D == 31
    with pytest.raises(ValueError, match="joints"):
        kp.feature_dim(12, E)
    with pytest.raises(ValueError, match="joints"):
        kp.feature_dim(16, 5)  # also 31 features, but not the H1's layout
