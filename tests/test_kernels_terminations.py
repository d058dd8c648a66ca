"""kernels/terminations.py: non-finite state handling and falls/time-outs against NumPy."""

import math

import numpy as np
import pytest
import warp as wp

from warploco.envs.config import TerminationCfg
from warploco.kernels import terminations as kt
from warploco.robot import H1, standing_qpos

A = H1.num_joints
NQ, NV = 7 + A, 6 + A


def _bits(x):
    return np.ascontiguousarray(x).view(np.uint32)


@pytest.mark.parametrize(
    ("field", "col", "value"),
    [("qpos", 9, np.nan), ("qvel", 0, np.inf), ("qpos", 3, -np.inf), ("qvel", NV - 1, np.nan)],
)
def test_sanitize_state_flags_counts_and_overwrites_only_that_env(cpu, rng, field, col, value):
    n, bad_env = 8, 5
    qpos = rng.normal(size=(n, NQ)).astype(np.float32)
    qvel = rng.normal(size=(n, NV)).astype(np.float32)
    qpos[2, 4] = -0.0  # signed zeros and denormals must survive bitwise in untouched envs
    qvel[1, 2] = np.float32(1e-40)
    {"qpos": qpos, "qvel": qvel}[field][bad_env, col] = value
    safe = standing_qpos(H1).astype(np.float32)
    count0 = rng.integers(0, 3, size=n).astype(np.int32)

    qpos_wp = wp.array(qpos, dtype=wp.float32, device=cpu)
    qvel_wp = wp.array(qvel, dtype=wp.float32, device=cpu)
    flag = wp.full(n, True, dtype=wp.bool, device=cpu)  # must be rewritten False where finite
    count = wp.array(count0, dtype=wp.int32, device=cpu)
    kt.sanitize_state(qpos_wp, qvel_wp, wp.array(safe, dtype=wp.float32, device=cpu), flag, count)

    others = np.arange(n) != bad_env
    want_flag = ~others
    np.testing.assert_array_equal(flag.numpy(), want_flag)
    np.testing.assert_array_equal(count.numpy(), count0 + want_flag)
    got_qpos, got_qvel = qpos_wp.numpy(), qvel_wp.numpy()
    np.testing.assert_array_equal(got_qpos[bad_env], safe)
    np.testing.assert_array_equal(got_qvel[bad_env], 0.0)
    np.testing.assert_array_equal(_bits(got_qpos[others]), _bits(qpos[others]))
    np.testing.assert_array_equal(_bits(got_qvel[others]), _bits(qvel[others]))

    # the repaired state is finite: a second call flags nothing and counts nothing
    kt.sanitize_state(qpos_wp, qvel_wp, wp.array(safe, dtype=wp.float32, device=cpu), flag, count)
    assert not flag.numpy().any()
    np.testing.assert_array_equal(count.numpy(), count0 + want_flag)


def _np_terminations(qpos, nonfinite, length, fall_count, min_height, max_tilt, max_len):
    length = length + 1
    h = qpos[:, 2].astype(np.float64)
    q = qpos[:, 3:7].astype(np.float64)
    with np.errstate(invalid="ignore"):
        q = q / np.linalg.norm(q, axis=1, keepdims=True)
        cos_tilt = 1.0 - 2.0 * (q[:, 1] ** 2 + q[:, 2] ** 2)
    bad = nonfinite | ~np.isfinite(h) | ~np.isfinite(cos_tilt)
    with np.errstate(invalid="ignore"):
        fall = ~bad & ((h < min_height) | (cos_tilt < math.cos(max_tilt)))
    terminated = bad | fall
    time_out = (length >= max_len) & ~terminated
    return length, terminated, time_out, terminated | time_out, fall_count + fall, cos_tilt


def test_check_terminations_matches_numpy(cpu, rng):
    n, min_height, max_tilt, max_len = 256, 0.55, 1.0, 50
    qpos = np.tile(standing_qpos(H1), (n, 1)).astype(np.float32)
    qpos[:, 2] = rng.uniform(0.3, 1.1, size=n)
    quat = rng.normal(size=(n, 4))
    quat[: n // 2, 1:3] *= 0.3  # plenty of upright and of tilted bodies
    qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    nonfinite = rng.random(n) < 0.1
    length = rng.integers(max_len - 4, max_len + 2, size=n).astype(np.int32)
    fall_count = rng.integers(0, 4, size=n).astype(np.int32)
    # edge cases (upright, tall unless stated)
    upright = np.array([1.0, 0.0, 0.0, 0.0], np.float32)
    edge = {
        0: dict(length=max_len - 1),  # reaches exactly the maximum: time-out
        1: dict(length=max_len - 2),  # one short of it: nothing
        2: dict(length=max_len - 1, nonfinite=True),  # non-finite wins over the time-out
        3: dict(length=max_len - 1, height=0.2),  # a fall wins over the time-out
        4: dict(height=min_height),  # exactly at the height limit: not a fall (strict <)
        5: dict(height=np.nan),  # non-finite root without the flag: terminated, not counted as a fall
        6: dict(length=0, quat=[np.cos(0.6), np.sin(0.6), 0.0, 0.0]),  # tilt 1.2 rad > 1.0: fall
        7: dict(length=0, quat=[np.cos(0.4), 0.0, np.sin(0.4), 0.0]),  # tilt 0.8 rad: upright enough
    }
    for i, e in edge.items():
        length[i] = e.get("length", 3)
        nonfinite[i] = e.get("nonfinite", False)
        qpos[i, 2] = e.get("height", 1.0)
        qpos[i, 3:7] = e.get("quat", upright)
    want = _np_terminations(qpos, nonfinite, length, fall_count, min_height, max_tilt, max_len)
    cos_tilt = want[-1]
    keep = np.abs(cos_tilt - math.cos(max_tilt)) > 1e-4  # away from float32 ties (edge rows all pass)
    keep[list(edge)] = True

    params = kt.termination_params(TerminationCfg(min_base_height=min_height, max_tilt=max_tilt), max_len)
    arrs = dict(
        length=wp.array(length, dtype=wp.int32, device=cpu),
        terminated=wp.zeros(n, dtype=wp.bool, device=cpu),
        time_out=wp.full(n, True, dtype=wp.bool, device=cpu),
        reset=wp.zeros(n, dtype=wp.bool, device=cpu),
        fall_count=wp.array(fall_count, dtype=wp.int32, device=cpu),
    )
    kt.check_terminations(
        params,
        wp.array(qpos, dtype=wp.float32, device=cpu),
        wp.array(nonfinite, dtype=wp.bool, device=cpu),
        *arrs.values(),
    )
    got = [a.numpy() for a in arrs.values()]
    for g, w, name in zip(got, want[:5], arrs, strict=True):
        np.testing.assert_array_equal(g[keep], w[keep], err_msg=name)
    length_g, term_g, tout_g, reset_g, falls_g = got
    assert tout_g[0] and not term_g[0]
    assert not (tout_g[1] or term_g[1] or reset_g[1])
    assert term_g[2] and not tout_g[2] and falls_g[2] == fall_count[2]
    assert term_g[3] and not tout_g[3] and falls_g[3] == fall_count[3] + 1
    assert not term_g[4]
    assert term_g[5] and falls_g[5] == fall_count[5]
    assert term_g[6] and falls_g[6] == fall_count[6] + 1
    assert not term_g[7]
    # the random part exercises every outcome
    assert term_g.sum() > 10 and tout_g.sum() > 10 and (~reset_g).sum() > 10
    np.testing.assert_array_equal(length_g, length + 1)


def test_params_and_launchers_reject_bad_input(cpu):
    with pytest.raises(ValueError, match="max_tilt"):
        kt.termination_params(TerminationCfg(max_tilt=4.0), 10)
    with pytest.raises(ValueError, match="max_episode_length"):
        kt.termination_params(TerminationCfg(), 0)
    n = 3
    qpos = wp.zeros((n, NQ), dtype=wp.float32, device=cpu)
    qvel = wp.zeros((n, NV), dtype=wp.float32, device=cpu)
    b = wp.zeros(n, dtype=wp.bool, device=cpu)
    i = wp.zeros(n, dtype=wp.int32, device=cpu)
    with pytest.raises(ValueError, match="safe_qpos: shape"):
        kt.sanitize_state(qpos, qvel, wp.zeros(NQ - 1, dtype=wp.float32, device=cpu), b, i)
    with pytest.raises(ValueError, match="nonfinite_count: dtype"):
        kt.sanitize_state(qpos, qvel, wp.zeros(NQ, dtype=wp.float32, device=cpu), b, b)
    params = kt.termination_params(TerminationCfg(), 10)
    with pytest.raises(ValueError, match="episode_length: dtype"):
        kt.check_terminations(params, qpos, b, wp.zeros(n, dtype=wp.float32, device=cpu), b, b, b, i)
    with pytest.raises(ValueError, match="reset_out: shape"):
        kt.check_terminations(params, qpos, b, i, b, b, wp.zeros(n + 1, dtype=wp.bool, device=cpu), i)
    with pytest.raises(ValueError, match="params"):
        kt.check_terminations(object(), qpos, b, i, b, b, b, i)


def test_graph_capture_replay_matches_eager(cpu, rng):
    n, replays, max_len = 8, 5, 3
    qpos = np.tile(standing_qpos(H1), (n, 1)).astype(np.float32)
    qpos[:, 2] = rng.uniform(0.3, 1.1, size=n)
    qpos[2, 10] = np.nan
    qvel = rng.normal(size=(n, NV)).astype(np.float32)
    params = kt.termination_params(TerminationCfg(), max_len)
    safe = wp.array(standing_qpos(H1).astype(np.float32), dtype=wp.float32, device=cpu)

    def buffers():
        b = dict(qpos=wp.array(qpos, dtype=wp.float32, device=cpu), qvel=wp.array(qvel, dtype=wp.float32, device=cpu))
        for k in ("nonfinite", "terminated", "time_out", "reset"):
            b[k] = wp.zeros(n, dtype=wp.bool, device=cpu)
        for k in ("nonfinite_count", "length", "falls"):
            b[k] = wp.zeros(n, dtype=wp.int32, device=cpu)
        return b

    def launch(b):
        kt.sanitize_state(b["qpos"], b["qvel"], safe, b["nonfinite"], b["nonfinite_count"])
        kt.check_terminations(
            params, b["qpos"], b["nonfinite"], b["length"], b["terminated"], b["time_out"], b["reset"], b["falls"]
        )

    eager, graph = buffers(), buffers()
    for _ in range(replays):
        launch(eager)
    with wp.ScopedCapture(device=cpu) as cap:
        launch(graph)
    for _ in range(replays):
        wp.capture_launch(cap.graph)
    for k in eager:
        np.testing.assert_array_equal(graph[k].numpy(), eager[k].numpy(), err_msg=k)
    np.testing.assert_array_equal(graph["length"].numpy(), replays)
    assert graph["nonfinite_count"].numpy()[2] == 1 and graph["time_out"].numpy().any()
