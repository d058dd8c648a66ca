"""kernels/control.py: action sanitising/clipping and PD torques against NumPy."""

import numpy as np
import pytest
import warp as wp

from warploco.kernels import control
from warploco.robot import H1

A = H1.num_joints
NQ, NV = 7 + A, 6 + A


def _f32(x, cpu, dtype=wp.float32):
    return wp.array(np.asarray(x, dtype=np.float32), dtype=dtype, device=cpu)


def _i32(x, cpu):
    return wp.array(np.asarray(x, dtype=np.int32), dtype=wp.int32, device=cpu)


def _random_actions(rng, n):
    a = rng.normal(scale=4.0, size=(n, A)).astype(np.float32)
    flat = a.reshape(-1)
    bad = rng.choice(flat.size, size=25, replace=False)
    flat[bad[:10]] = np.nan
    flat[bad[10:18]] = np.inf
    flat[bad[18:]] = -np.inf
    return a


@pytest.mark.parametrize("in_place", [False, True])
def test_process_actions_matches_numpy(cpu, rng, in_place):
    n, clip = 16, 3.0
    a = _random_actions(rng, n)
    count0 = rng.integers(0, 5, size=n).astype(np.int32)
    action_in = _f32(a, cpu)
    action_out = action_in if in_place else wp.full((n, A), 7.0, dtype=wp.float32, device=cpu)
    count = _i32(count0, cpu)
    control.process_actions(action_in, clip, action_out, count)

    bad = ~np.isfinite(a)
    want = np.clip(np.where(bad, 0.0, a), -clip, clip)
    got = action_out.numpy()
    assert np.all(np.isfinite(got))
    np.testing.assert_array_equal(got, want.astype(np.float32))
    np.testing.assert_array_equal(count.numpy(), count0 + bad.sum(axis=1))
    # the test exercises every branch: clipped, untouched and non-finite entries
    assert bad.sum() == 25 and np.any(np.abs(a[~bad]) > clip) and np.any(np.abs(a[~bad]) < clip)
    if not in_place:
        np.testing.assert_array_equal(action_in.numpy(), a)  # input not modified


def _pd_inputs(rng, n):
    lo, hi = H1.joint_array("range").T
    qpos = np.zeros((n, NQ))
    qpos[:, 7:] = rng.uniform(lo, hi, size=(n, A))
    qpos[:, :7] = rng.normal(size=(n, 7))
    qvel = rng.normal(scale=3.0, size=(n, NV))
    action = rng.uniform(-6.0, 6.0, size=(n, A))
    return qpos.astype(np.float32), qvel.astype(np.float32), action.astype(np.float32)


def _pd_numpy(qpos, qvel, action, qadr, dadr, q0, kp, kd, lim, scale):
    f = np.float64
    q = qpos[:, qadr].astype(f)
    qd = qvel[:, dadr].astype(f)
    tau = kp.astype(f) * (q0.astype(f) + f(scale) * action.astype(f) - q) - kd.astype(f) * qd
    return np.clip(tau, -lim, lim), tau


@pytest.mark.parametrize("permute", [False, True])
def test_pd_torques_match_numpy(cpu, rng, permute):
    n, scale = 16, 0.25
    qpos, qvel, action = _pd_inputs(rng, n)
    qadr = np.arange(7, NQ, dtype=np.int32)
    dadr = np.arange(6, NV, dtype=np.int32)
    if permute:  # the kernel must follow the address tables, not assume 7 + j / 6 + j
        perm = rng.permutation(A)
        qadr, dadr = qadr[perm], dadr[perm]
    q0 = H1.default_joint_pos.astype(np.float32)
    kp = H1.joint_array("kp").astype(np.float32)
    kd = H1.joint_array("kd").astype(np.float32)
    lim = H1.joint_array("torque_limit").astype(np.float32)
    ctrl = wp.full((n, A), np.nan, dtype=wp.float32, device=cpu)
    control.pd_torques(
        _f32(qpos, cpu),
        _f32(qvel, cpu),
        _f32(action, cpu),
        _i32(qadr, cpu),
        _i32(dadr, cpu),
        _f32(q0, cpu),
        _f32(kp, cpu),
        _f32(kd, cpu),
        _f32(lim, cpu),
        scale,
        ctrl,
    )
    want, raw = _pd_numpy(qpos, qvel, action, qadr, dadr, q0, kp, kd, lim, scale)
    got = ctrl.numpy()
    np.testing.assert_allclose(got, want, rtol=1e-5, atol=2e-4)
    assert np.all(np.abs(got) <= lim)
    clipped = np.abs(raw) > lim
    assert clipped.any() and (~clipped).any()  # both regimes exercised
    np.testing.assert_array_equal(np.abs(got[clipped]), np.broadcast_to(lim, got.shape)[clipped])


def test_pd_torques_nonfinite_state_gives_zero_torque(cpu, rng):
    n = 4
    qpos, qvel, action = _pd_inputs(rng, n)
    qpos[1, 7 + 3] = np.nan
    qvel[2, 6 + 5] = np.inf
    ones = np.ones(A, np.float32)
    ctrl = wp.zeros((n, A), dtype=wp.float32, device=cpu)
    control.pd_torques(
        _f32(qpos, cpu),
        _f32(qvel, cpu),
        _f32(action, cpu),
        _i32(np.arange(7, NQ), cpu),
        _i32(np.arange(6, NV), cpu),
        _f32(np.zeros(A), cpu),
        _f32(ones * 50, cpu),
        _f32(ones, cpu),
        _f32(ones * 1e4, cpu),
        0.5,
        ctrl,
    )
    got = ctrl.numpy()
    assert np.all(np.isfinite(got))
    assert got[1, 3] == 0.0 and got[2, 5] == 0.0
    assert np.count_nonzero(got[[1, 2]] == 0.0) == 2  # only the affected joints
    want, _ = _pd_numpy(qpos, qvel, action, np.arange(7, NQ), np.arange(6, NV), np.zeros(A), ones * 50, ones, 1e4, 0.5)
    np.testing.assert_allclose(got[[0, 3]], want[[0, 3]], rtol=1e-5, atol=1e-4)


def test_launchers_reject_bad_arrays(cpu):
    n = 3
    a = wp.zeros((n, A), dtype=wp.float32, device=cpu)
    cnt = wp.zeros(n, dtype=wp.int32, device=cpu)
    with pytest.raises(ValueError, match="action_out: shape"):
        control.process_actions(a, 1.0, wp.zeros((n, A + 1), dtype=wp.float32, device=cpu), cnt)
    with pytest.raises(ValueError, match="nonfinite_count: dtype"):
        control.process_actions(a, 1.0, a, wp.zeros(n, dtype=wp.float32, device=cpu))
    with pytest.raises(ValueError, match="action_in: expected a warp array"):
        control.process_actions(np.zeros((n, A), np.float32), 1.0, a, cnt)
    qpos = wp.zeros((n, NQ), dtype=wp.float32, device=cpu)
    qvel = wp.zeros((n, NV), dtype=wp.float32, device=cpu)
    adr = wp.zeros(A, dtype=wp.int32, device=cpu)
    vec = wp.zeros(A, dtype=wp.float32, device=cpu)
    with pytest.raises(ValueError, match="kp: shape"):
        control.pd_torques(
            qpos, qvel, a, adr, adr, vec, wp.zeros(A - 1, dtype=wp.float32, device=cpu), vec, vec, 1.0, a
        )
    with pytest.raises(ValueError, match="qpos_adr: dtype"):
        control.pd_torques(qpos, qvel, a, vec, adr, vec, vec, vec, vec, 1.0, a)
    with pytest.raises(ValueError, match="qvel: shape"):
        control.pd_torques(
            qpos, wp.zeros((n + 1, NV), dtype=wp.float32, device=cpu), a, adr, adr, vec, vec, vec, vec, 1.0, a
        )


def test_graph_capture_replay_matches_eager(cpu, rng):
    n, replays = 8, 3
    qpos, qvel, action = _pd_inputs(rng, n)
    action = _random_actions(rng, n)
    model = [
        _i32(np.arange(7, NQ), cpu),
        _i32(np.arange(6, NV), cpu),
        _f32(H1.default_joint_pos, cpu),
        _f32(H1.joint_array("kp"), cpu),
        _f32(H1.joint_array("kd"), cpu),
        _f32(H1.joint_array("torque_limit"), cpu),
    ]

    def buffers():
        return dict(
            action_in=_f32(action, cpu),
            action=wp.zeros((n, A), dtype=wp.float32, device=cpu),
            count=wp.zeros(n, dtype=wp.int32, device=cpu),
            qpos=_f32(qpos, cpu),
            qvel=_f32(qvel, cpu),
            ctrl=wp.zeros((n, A), dtype=wp.float32, device=cpu),
        )

    def launch(b):
        control.process_actions(b["action_in"], 2.0, b["action"], b["count"])
        control.pd_torques(b["qpos"], b["qvel"], b["action"], *model, 0.25, b["ctrl"])

    eager, graph = buffers(), buffers()
    for _ in range(replays):
        launch(eager)
    with wp.ScopedCapture(device=cpu) as cap:
        launch(graph)
    assert not graph["count"].numpy().any()  # capture records, does not run
    for _ in range(replays):
        wp.capture_launch(cap.graph)
    for k in eager:
        np.testing.assert_array_equal(graph[k].numpy(), eager[k].numpy(), err_msg=k)
    assert graph["count"].numpy().sum() == replays * 25
