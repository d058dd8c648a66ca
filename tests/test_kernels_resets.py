"""kernels/resets.py: masked resets, noise bounds, seeding and reference-state init against NumPy."""

import numpy as np
import pytest
import warp as wp
from np_oracles import quat_mul

from warploco.envs.config import ResetCfg
from warploco.kernels import resets as kr
from warploco.robot import H1, standing_qpos

A = H1.num_joints
NQ, NV, K = 7 + A, 6 + A, 8
LO, HI = (x.astype(np.float32) for x in H1.joint_array("range").T)
DEFAULT = standing_qpos(H1).astype(np.float32)

# reset_envs' state arguments, in call order, with their dtypes
STATE = (
    ("qpos", np.float32),
    ("qvel", np.float32),
    ("qacc_warmstart", np.float32),
    ("ctrl", np.float32),
    ("time", np.float32),
    ("action", np.float32),
    ("last_action", np.float32),
    ("episode_length", np.int32),
    ("episode_sums", np.float32),
    ("last_episode_length_out", np.int32),
    ("last_episode_sums_out", np.float32),
)


def _random_state(rng, n):
    shapes = dict(
        qpos=(n, NQ),
        qvel=(n, NV),
        qacc_warmstart=(n, NV),
        ctrl=(n, A),
        time=(n,),
        action=(n, A),
        last_action=(n, A),
        episode_length=(n,),
        episode_sums=(n, K),
        last_episode_length_out=(n,),
        last_episode_sums_out=(n, K),
    )
    out = {}
    for name, dt in STATE:
        if dt == np.int32:
            out[name] = rng.integers(1, 1000, size=shapes[name]).astype(np.int32)
        else:
            out[name] = rng.normal(size=shapes[name]).astype(np.float32)
    return out


def _random_refs(rng, m):
    ref_qpos = np.zeros((m, NQ), np.float32)
    ref_qpos[:, :2] = rng.uniform(-5, 5, size=(m, 2))
    ref_qpos[:, 2] = rng.uniform(0.8, 1.1, size=m)
    quat = rng.normal(size=(m, 4))
    ref_qpos[:, 3:7] = quat / np.linalg.norm(quat, axis=1, keepdims=True)
    ref_qpos[:, 7:] = rng.uniform(LO, HI, size=(m, A))
    ref_qvel = rng.normal(size=(m, NV)).astype(np.float32)
    return ref_qpos, ref_qvel


def _run(cpu, params, mask, state, *, seed=7, refs=None, rng_state=None, repeats=1):
    """reset_envs on copies of ``state``; returns (state after, rng before, rng after) as NumPy."""
    n = mask.shape[0]
    arrs = {
        name: wp.array(state[name], dtype=wp.int32 if dt == np.int32 else wp.float32, device=cpu) for name, dt in STATE
    }
    rng_wp = wp.zeros(n, dtype=wp.uint32, device=cpu)
    if rng_state is None:
        kr.seed_rng(seed, rng_wp)
    else:
        rng_wp.assign(rng_state)
    rng0 = rng_wp.numpy().copy()
    ref_qpos, ref_qvel = refs if refs is not None else (np.zeros((1, NQ), np.float32), np.zeros((1, NV), np.float32))
    f = lambda x: wp.array(x, dtype=wp.float32, device=cpu)  # noqa: E731
    i = lambda x: wp.array(np.asarray(x, np.int32), dtype=wp.int32, device=cpu)  # noqa: E731
    for _ in range(repeats):
        kr.reset_envs(
            params,
            wp.array(mask, dtype=wp.bool, device=cpu),
            f(DEFAULT),
            f(LO),
            f(HI),
            i(np.arange(7, NQ)),
            i(np.arange(6, NV)),
            f(ref_qpos),
            f(ref_qvel),
            rng_wp,
            *arrs.values(),
        )
    return {k: v.numpy() for k, v in arrs.items()}, rng0, rng_wp.numpy()


def _bits(x):
    return np.ascontiguousarray(x).view(np.uint32)


def _noise_params(*, num_ref=0, **kw):
    base = dict(joint_pos_noise=0.1, joint_vel_noise=0.2, root_vel_noise=0.3, random_yaw=True)
    return kr.reset_params(ResetCfg(**{**base, **kw}), num_ref=num_ref)


def test_reset_changes_only_masked_envs(cpu, rng):
    n = 64
    mask = rng.random(n) < 0.5
    state = _random_state(rng, n)
    after, rng0, rng1 = _run(cpu, _noise_params(), mask, state)
    keep = ~mask
    assert mask.sum() > 10 and keep.sum() > 10
    for name, _ in STATE:  # untouched envs: bitwise equal in every buffer, their random streams included
        np.testing.assert_array_equal(_bits(after[name][keep]), _bits(state[name][keep]), err_msg=name)
    np.testing.assert_array_equal(rng1[keep], rng0[keep])
    assert np.all(rng1[mask] != rng0[mask])

    # reset envs: bookkeeping copied then zeroed, solver/controller buffers zeroed
    np.testing.assert_array_equal(after["last_episode_length_out"][mask], state["episode_length"][mask])
    np.testing.assert_array_equal(after["last_episode_sums_out"][mask], state["episode_sums"][mask])
    for name in ("episode_length", "episode_sums", "qacc_warmstart", "ctrl", "time", "action", "last_action"):
        assert np.all(after[name][mask] == 0), name
    q = after["qpos"][mask]
    np.testing.assert_array_equal(q[:, :3], np.broadcast_to(DEFAULT[:3], (mask.sum(), 3)))
    np.testing.assert_allclose(q[:, 4:6], 0.0, atol=0)  # a pure yaw of the (identity) default orientation
    np.testing.assert_allclose(np.linalg.norm(q[:, 3:7], axis=1), 1.0, atol=1e-6)
    assert np.all(np.abs(q[:, 7:] - DEFAULT[7:]) <= 0.1 + 1e-6)
    assert np.all((q[:, 7:] >= LO) & (q[:, 7:] <= HI))
    v = after["qvel"][mask]
    assert np.all(np.abs(v[:, :6]) <= 0.3 + 1e-6) and np.all(np.abs(v[:, 6:]) <= 0.2 + 1e-6)
    assert np.abs(v[:, 6:]).max() > 0.15 and np.abs(q[:, 7:] - DEFAULT[7:]).max() > 0.07  # noise is drawn


def test_noise_bounds_limits_and_yaw_coverage_over_many_draws(cpu, rng):
    n, repeats, pos_noise = 2048, 8, 1.0  # large joint noise: the joint limits must clip
    params = _noise_params(joint_pos_noise=pos_noise)
    mask = np.ones(n, bool)
    state = _random_state(rng, n)
    yaws, qs, vs = [], [], []
    rng_state = None
    for _ in range(repeats):
        after, _, rng_state = _run(cpu, params, mask, state, seed=3, rng_state=rng_state)
        q, v = after["qpos"], after["qvel"]
        yaws.append(2.0 * np.arctan2(q[:, 6], q[:, 3]))
        qs.append(q[:, 7:])
        vs.append(v)
    q = np.concatenate(qs)
    v = np.concatenate(vs)
    lo_n = np.maximum(DEFAULT[7:] - pos_noise, LO)
    hi_n = np.minimum(DEFAULT[7:] + pos_noise, HI)
    assert np.all((q >= lo_n - 1e-6) & (q <= hi_n + 1e-6))
    assert np.all((q >= LO) & (q <= HI))
    at_limit = (q == LO) | (q == HI)
    assert at_limit.mean() > 0.05  # clipping happened
    assert np.all(np.abs(v[:, :6]) <= 0.3 + 1e-6) and np.all(np.abs(v[:, 6:]) <= 0.2 + 1e-6)
    # joint velocity noise is uniform on [-0.2, 0.2): mean 0, variance 0.2^2 / 3
    assert abs(v[:, 6:].mean()) < 0.003 and abs(v[:, 6:].var() - 0.04 / 3) < 0.0005
    yaw = np.concatenate(yaws)
    yaw = np.angle(np.exp(1j * yaw))
    assert yaw.min() < -np.pi + 0.01 and yaw.max() > np.pi - 0.01
    hist, _ = np.histogram(yaw, bins=16, range=(-np.pi, np.pi))
    expect = yaw.size / 16
    assert np.all(np.abs(hist - expect) < 0.1 * expect)


def test_yaw_is_fixed_without_random_yaw(cpu, rng):
    n = 32
    after, _, _ = _run(cpu, _noise_params(random_yaw=False), np.ones(n, bool), _random_state(rng, n))
    np.testing.assert_array_equal(after["qpos"][:, 3:7], np.broadcast_to(DEFAULT[3:7], (n, 4)))


def test_seeded_resets_are_bitwise_repeatable(cpu, rng):
    n = 64
    mask = rng.random(n) < 0.7
    state = _random_state(rng, n)
    refs = _random_refs(rng, 6)
    params = _noise_params(reference_prob=0.5, num_ref=6)
    a, _, ra = _run(cpu, params, mask, state, seed=11, refs=refs, repeats=3)
    b, _, rb = _run(cpu, params, mask, state, seed=11, refs=refs, repeats=3)
    c, _, _ = _run(cpu, params, mask, state, seed=12, refs=refs, repeats=3)
    for name, _ in STATE:
        np.testing.assert_array_equal(_bits(a[name]), _bits(b[name]), err_msg=name)
    np.testing.assert_array_equal(ra, rb)
    assert not np.array_equal(a["qpos"][mask], c["qpos"][mask])


@pytest.mark.parametrize("random_yaw", [True, False])
def test_reference_state_init_matches_numpy(cpu, rng, random_yaw):
    n, m = 64, 5
    ref_qpos, ref_qvel = _random_refs(rng, m + 2)
    ref_qpos[m:] = np.nan  # rows beyond num_ref must never be used
    ref_qvel[m:] = np.nan
    mask = np.ones(n, bool)
    mask[::7] = False
    params = _noise_params(random_yaw=random_yaw, reference_prob=1.0, num_ref=m)
    state = _random_state(rng, n)
    after, _, _ = _run(cpu, params, mask, state, refs=(ref_qpos, ref_qvel))
    q, v = after["qpos"][mask], after["qvel"][mask]
    assert np.all(np.isfinite(q)) and np.all(np.isfinite(v))
    # which frame each env got: the joint angles are copied exactly, and differ between frames
    match = np.all(q[:, None, 7:] == ref_qpos[None, :m, 7:], axis=2)
    assert np.all(match.sum(axis=1) == 1)
    k = match.argmax(axis=1)
    assert len(np.unique(k)) == m  # every usable frame is drawn
    rq, rv = ref_qpos[k].astype(np.float64), ref_qvel[k].astype(np.float64)
    np.testing.assert_array_equal(q[:, :2], 0.0)
    np.testing.assert_array_equal(q[:, 2], ref_qpos[k, 2])
    np.testing.assert_array_equal(v[:, 3:], ref_qvel[k, 3:])  # body angular and joint velocities unchanged
    # new orientation = yaw rotation * reference orientation
    rq_conj = rq[:, 3:7] * np.array([1, -1, -1, -1])
    turn = quat_mul(q[:, 3:7].astype(np.float64), rq_conj)
    turn *= np.sign(turn[:, :1])
    np.testing.assert_allclose(turn[:, 1:3], 0.0, atol=2e-6)
    yaw = 2.0 * np.arctan2(turn[:, 3], turn[:, 0])
    if random_yaw:
        assert np.abs(yaw).max() > 1.0
    else:
        np.testing.assert_allclose(yaw, 0.0, atol=2e-6)
    c, s = np.cos(yaw), np.sin(yaw)
    lin = np.stack([c * rv[:, 0] - s * rv[:, 1], s * rv[:, 0] + c * rv[:, 1], rv[:, 2]], 1)
    np.testing.assert_allclose(v[:, :3], lin, atol=2e-6)
    for name, _ in STATE:
        np.testing.assert_array_equal(_bits(after[name][~mask]), _bits(state[name][~mask]), err_msg=name)


def test_reference_probability(cpu, rng):
    n, m = 4096, 3
    refs = _random_refs(rng, m)
    state = _random_state(rng, n)
    mask = np.ones(n, bool)

    def ref_fraction(prob, num_ref):
        after, _, _ = _run(cpu, _noise_params(reference_prob=prob, num_ref=num_ref), mask, state, refs=refs)
        return np.all(after["qpos"][:, None, 7:] == refs[0][None, :, 7:], axis=2).any(axis=1).mean()

    assert ref_fraction(0.0, m) == 0.0
    assert ref_fraction(1.0, 0) == 0.0  # no reference states: always the default pose
    assert ref_fraction(1.0, m) == 1.0
    assert abs(ref_fraction(0.3, m) - 0.3) < 0.03


def test_params_and_launcher_reject_bad_input(cpu, rng):
    with pytest.raises(ValueError, match="reference_prob"):
        _noise_params(reference_prob=1.5)
    with pytest.raises(ValueError, match="joint_pos_noise"):
        _noise_params(joint_pos_noise=-0.1)
    with pytest.raises(ValueError, match="seed"):
        kr.seed_rng(2**40, wp.zeros(3, dtype=wp.uint32, device=cpu))
    n = 4
    state = _random_state(rng, n)
    with pytest.raises(ValueError, match="ref_qpos: 3 rows"):
        _run(cpu, _noise_params(reference_prob=1.0, num_ref=5), np.ones(n, bool), state, refs=_random_refs(rng, 3))
    with pytest.raises(ValueError, match="reset: shape"):
        _run(cpu, _noise_params(), np.ones(n + 1, bool), state)
    bad = dict(state, time=state["time"].astype(np.float32)[:, None])
    with pytest.raises(ValueError, match="time: shape"):
        _run(cpu, _noise_params(), np.ones(n, bool), bad)
    with pytest.raises(ValueError, match="params"):
        kr.reset_envs(None, *([None] * 20))


def test_graph_capture_replay_matches_eager(cpu, rng):
    n, m, replays = 16, 4, 3
    mask = rng.random(n) < 0.6
    state = _random_state(rng, n)
    ref_qpos, ref_qvel = _random_refs(rng, m)
    params = _noise_params(reference_prob=0.5, num_ref=m)
    f = lambda x: wp.array(x, dtype=wp.float32, device=cpu)  # noqa: E731
    i = lambda x: wp.array(np.asarray(x, np.int32), dtype=wp.int32, device=cpu)  # noqa: E731
    model = [f(DEFAULT), f(LO), f(HI), i(np.arange(7, NQ)), i(np.arange(6, NV)), f(ref_qpos), f(ref_qvel)]
    reset = wp.array(mask, dtype=wp.bool, device=cpu)

    def buffers():
        b = {
            name: wp.array(state[name], dtype=wp.int32 if dt == np.int32 else wp.float32, device=cpu)
            for name, dt in STATE
        }
        b["rng"] = wp.zeros(n, dtype=wp.uint32, device=cpu)
        return b

    def launch(b):
        kr.seed_rng(5, b["rng"])
        for _ in range(replays):  # successive resets draw new states
            kr.reset_envs(params, reset, *model, b["rng"], *(b[name] for name, _ in STATE))

    eager, graph = buffers(), buffers()
    launch(eager)
    with wp.ScopedCapture(device=cpu) as cap:
        launch(graph)
    np.testing.assert_array_equal(graph["qpos"].numpy(), state["qpos"])  # capture records, does not run
    wp.capture_launch(cap.graph)
    for k in eager:
        np.testing.assert_array_equal(_bits(graph[k].numpy()), _bits(eager[k].numpy()), err_msg=k)
    wp.capture_launch(cap.graph)  # a replay re-seeds, so it gives the same result again
    for k in eager:
        np.testing.assert_array_equal(_bits(graph[k].numpy()), _bits(eager[k].numpy()), err_msg=k)
