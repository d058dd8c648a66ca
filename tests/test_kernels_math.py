"""kernels/math.py: every wp.func through a tiny harness kernel, against NumPy."""

import numpy as np
import warp as wp
from np_oracles import quat_mul, quat_to_matrix

from warploco.kernels import math as km

_np_mat = quat_to_matrix


@wp.kernel
def _harness(
    qa: wp.array[wp.quat],
    qb: wp.array[wp.quat],
    v: wp.array[wp.vec3],
    yaw: wp.array[float],
    mul_out: wp.array[wp.quat],
    rot_out: wp.array[wp.vec3],
    rotinv_out: wp.array[wp.vec3],
    yaw_out: wp.array[float],
    yawq_out: wp.array[wp.quat],
    head_out: wp.array[wp.vec3],
    fromhead_out: wp.array[wp.vec3],
    grav_out: wp.array[wp.vec3],
    norm_out: wp.array[wp.quat],
):
    i = wp.tid()
    a = km.quat_normalize(qa[i])
    mul_out[i] = km.quat_mul(a, km.quat_normalize(qb[i]))
    rot_out[i] = km.rotate(a, v[i])
    rotinv_out[i] = km.rotate_inv(a, v[i])
    yaw_out[i] = km.yaw_of(a)
    yawq_out[i] = km.yaw_quat(yaw[i])
    head_out[i] = km.to_heading(a, v[i])
    fromhead_out[i] = km.from_heading(a, km.to_heading(a, v[i]))
    grav_out[i] = km.projected_gravity(a)
    norm_out[i] = km.quat_normalize(qa[i])


def test_math_funcs_match_numpy(cpu, rng):
    n = 257
    qa = rng.normal(size=(n, 4))
    qb = rng.normal(size=(n, 4))
    v = rng.normal(size=(n, 3))
    yaw = rng.uniform(-np.pi, np.pi, n)
    ua = qa / np.linalg.norm(qa, axis=1, keepdims=True)
    ub = qb / np.linalg.norm(qb, axis=1, keepdims=True)
    arr = lambda x, dt: wp.array(x.astype(np.float32), dtype=dt, device=cpu)  # noqa: E731
    outs = {
        k: wp.zeros(n, dtype=dt, device=cpu)
        for k, dt in [
            ("mul", wp.quat),
            ("rot", wp.vec3),
            ("rotinv", wp.vec3),
            ("yaw", float),
            ("yawq", wp.quat),
            ("head", wp.vec3),
            ("fromhead", wp.vec3),
            ("grav", wp.vec3),
            ("norm", wp.quat),
        ]
    }
    wp.launch(
        _harness,
        dim=n,
        inputs=[arr(qa, wp.quat), arr(qb, wp.quat), arr(v, wp.vec3), arr(yaw, float)],
        outputs=list(outs.values()),
        device=cpu,
    )
    got = {k: o.numpy() for k, o in outs.items()}
    R = _np_mat(ua)
    np.testing.assert_allclose(got["mul"], quat_mul(ua, ub), atol=2e-6)
    np.testing.assert_allclose(got["rot"], np.einsum("nij,nj->ni", R, v), atol=1e-5)
    np.testing.assert_allclose(got["rotinv"], np.einsum("nji,nj->ni", R, v), atol=1e-5)
    ref_yaw = np.arctan2(R[:, 1, 0], R[:, 0, 0])
    np.testing.assert_allclose(np.angle(np.exp(1j * (got["yaw"] - ref_yaw))), 0.0, atol=2e-5)
    np.testing.assert_allclose(
        got["yawq"], np.stack([np.cos(yaw / 2), 0 * yaw, 0 * yaw, np.sin(yaw / 2)], 1), atol=1e-6
    )
    c, s = np.cos(ref_yaw), np.sin(ref_yaw)
    head = np.stack([c * v[:, 0] + s * v[:, 1], -s * v[:, 0] + c * v[:, 1], v[:, 2]], 1)
    np.testing.assert_allclose(got["head"], head, atol=1e-5)
    np.testing.assert_allclose(got["fromhead"], v, atol=1e-5)
    np.testing.assert_allclose(got["grav"], -R[:, 2, :], atol=1e-5)
    np.testing.assert_allclose(got["norm"], ua, atol=1e-6)
