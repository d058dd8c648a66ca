"""imitation/fk_torch.py: the torch.autograd bridge of the Warp FK, against C MuJoCo and gradcheck."""

import mujoco
import numpy as np
import pytest
import torch

from warploco import robot
from warploco.imitation.fk_torch import TorchFk


@pytest.fixture(scope="module")
def fk(cpu):
    return TorchFk(device="cpu")


def _inputs(qpos, dtype, requires_grad=False):
    t = torch.as_tensor(qpos, dtype=dtype)
    parts = (t[:, :3], t[:, 3:7], t[:, 7:])
    return [p.clone().requires_grad_(requires_grad) for p in parts]


def test_float32_matches_mujoco_sites(fk, rng, random_qpos):
    m = robot.compile_model()
    d = mujoco.MjData(m)
    qpos = random_qpos(rng, 32)
    pts = fk(*_inputs(qpos, torch.float32)).numpy()
    assert pts.shape == (32, 4, 3) and pts.dtype == np.float32
    sites = [mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_SITE, n) for n in robot.END_EFFECTOR_SITES]
    for i in range(len(qpos)):
        d.qpos[:] = qpos[i]
        mujoco.mj_kinematics(m, d)
        np.testing.assert_allclose(pts[i], d.site_xpos[sites], atol=1e-5)
    pts64 = fk(*_inputs(qpos, torch.float64)).numpy()
    np.testing.assert_allclose(pts64, pts, atol=1e-5)


def test_gradcheck_float64(fk, rng, random_qpos):
    qpos = random_qpos(rng, 3, spread=0.8)
    qpos[:, 3:7] *= 1.3  # a non-unit root quaternion: the kernel normalises it (and differentiates that)
    args = _inputs(qpos, torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(fk, tuple(args), eps=1e-6, atol=1e-7, rtol=1e-6)


def test_float32_gradients_match_float64(fk, rng, random_qpos):
    """The production float32 kernel's adjoint agrees with the gradchecked float64 overload, and repeated
    backward passes do not accumulate stale gradients (the tape and buffers are zeroed)."""
    qpos = random_qpos(rng, 8)
    w = torch.as_tensor(rng.normal(size=(8, 4, 3)))
    grads = {}
    for dtype in (torch.float64, torch.float32, torch.float32):
        args = _inputs(qpos, dtype, requires_grad=True)
        (fk(*args) * w.to(dtype)).sum().backward()
        g = torch.cat([a.grad.to(torch.float64) for a in args], dim=1)
        if dtype in grads:
            torch.testing.assert_close(g, grads[dtype], rtol=0, atol=0)
        grads[dtype] = g
    scale = grads[torch.float64].abs().max()
    torch.testing.assert_close(grads[torch.float32], grads[torch.float64], rtol=0, atol=2e-5 * float(scale))


def test_two_pending_forwards_get_separate_buffers(fk, rng, random_qpos):
    qa, qb = random_qpos(rng, 4), random_qpos(rng, 4)
    a, b = _inputs(qa, torch.float32, True), _inputs(qb, torch.float32, True)
    pa, pb = fk(*a), fk(*b)  # both graphs alive before either backward
    (pa.sum() + 2.0 * pb.sum()).backward()
    a2, b2 = _inputs(qa, torch.float32, True), _inputs(qb, torch.float32, True)
    fk(*a2).sum().backward()
    (2.0 * fk(*b2)).sum().backward()
    for x, y in zip(a + b, a2 + b2, strict=True):
        torch.testing.assert_close(x.grad, y.grad)


def test_bad_inputs(fk):
    z = torch.zeros
    with pytest.raises(ValueError, match=r"joint_q \(N, 19\)"):
        fk(z(2, 3), z(2, 4), z(2, 18))
    with pytest.raises(ValueError, match="share a dtype"):
        fk(z(2, 3), z(2, 4), z(2, 19, dtype=torch.float64))
    with pytest.raises(ValueError, match="float32 or float64"):
        fk(z(2, 3, dtype=torch.int64), z(2, 4), z(2, 19))
