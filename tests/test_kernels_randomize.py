"""kernels/randomize.py (issue 19): per-world model fields, per-episode gains and latency, pushes,
observation noise, the scaled PD law; the action second-difference reward; bad ranges."""

import dataclasses

import numpy as np
import pytest
import warp as wp

from warploco import robot
from warploco.config import DomainRandCfg, EnvCfg, ObservationCfg, RewardCfg, RewardTermCfg
from warploco.kernels import control as kctrl
from warploco.kernels import randomize as kr
from warploco.kernels import resets as kreset
from warploco.kernels import rewards as krew

DT = 0.02
A = robot.NUM_JOINTS


def params(**kw):
    return kr.domain_rand_params(DomainRandCfg(enabled=True, **kw), DT, ObservationCfg())


def seeded(n, seed, device):
    s = wp.zeros(n, dtype=wp.uint32, device=device)
    kreset.seed_rng(seed, s)
    return s


# --------------------------------------------------------------------------------------------
# Bad input


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("friction", (1.2, 0.3), "friction: empty range"),
        ("friction", (0.0, 1.0), "friction: min 0.0 must be >"),
        ("mass_scale", (-0.1, 1.0), "mass_scale"),
        ("kp_scale", (0.9, 0.8), "kp_scale: empty range"),
        ("damping_scale", (-1.0, 1.0), "damping_scale"),
        ("latency_steps", (-1, 1), "latency_steps"),
        ("push_force", (-5.0, 10.0), "push_force"),
        ("push_interval_s", (0.0, 1.0), "push_interval_s"),
        ("noise_joint_vel", -0.1, "noise_joint_vel"),
        ("push_duration_s", -0.3, "push_duration_s"),
    ],
)
def test_bad_ranges_name_the_field(field, value, match):
    cfg = DomainRandCfg(enabled=True, **{field: value})
    with pytest.raises(ValueError, match=match):
        cfg.validate()
    with pytest.raises(ValueError, match=match):
        EnvCfg(domain_rand=cfg).validate()


def test_latency_beyond_history_and_unbatchable_fields_are_refused():
    with pytest.raises(ValueError, match="latency_steps: max 3"):
        params(latency_steps=(0, 3))
    with pytest.raises(ValueError, match="'geom_priority'"):
        kr.check_batchable(["geom_friction", "geom_priority"])
    with pytest.raises(ValueError, match="'no_such_field'"):
        kr.check_batchable(["no_such_field"])
    kr.check_batchable(kr.BATCHED_FIELDS)  # every field this module varies has a world dimension
    assert kr.batch_sizes(7) == {name: 7 for name in kr.BATCHED_FIELDS}


# --------------------------------------------------------------------------------------------
# Model fields per world


@pytest.fixture(scope="module")
def mjm():
    return robot.compile_model(options=robot.SpecOptions(scene=True))


def _randomized_model(mjm, n, seed, cfg_kw, device):
    import mujoco_warp as mjw

    with wp.ScopedDevice(device):
        model = mjw.put_model(mjm, batch_sizes=kr.batch_sizes(n))
        jids = [mjm.joint(j).id for j in robot.JOINT_NAMES]
        dof_adr = wp.array(np.asarray(mjm.jnt_dofadr[jids], np.int32), dtype=wp.int32)
        root = mjm.body(robot.ROOT_BODY).id
        kr.randomize_model(params(**cfg_kw), mjm, model, dof_adr, root, seeded(n, seed, device))
    fields = {name: getattr(model, name).numpy().copy() for name in kr.BATCHED_FIELDS}
    return fields, np.asarray(mjm.jnt_dofadr[jids]), root


WIDE = dict(
    friction=(0.3, 1.5),
    mass_scale=(0.9, 1.1),
    base_added_mass=(-1.0, 1.0),
    com_offset=(-0.05, 0.05),
    damping_scale=(0.5, 1.5),
    armature_scale=(0.8, 1.2),
)


def test_model_fields_vary_per_world_within_range_reproducibly(cpu, mjm):
    n = 64
    f, dofs, root = _randomized_model(mjm, n, 3, WIDE, cpu)
    again, _, _ = _randomized_model(mjm, n, 3, WIDE, cpu)
    other, _, _ = _randomized_model(mjm, n, 4, WIDE, cpu)
    for name in kr.BATCHED_FIELDS:
        assert f[name].shape[0] == n
        np.testing.assert_array_equal(f[name], again[name], err_msg=name)  # same seed, same draws
    mu = f["geom_friction"][:, :, 0]
    assert np.all(mu == mu[:, :1])  # one coefficient per world, on every geom (floor and robot)
    assert 0.3 <= mu.min() and mu.max() <= 1.5 and mu[:, 0].std() > 0.2
    np.testing.assert_array_equal(
        f["geom_friction"][:, :, 1:], np.broadcast_to(mjm.geom_friction[:, 1:], (n, mjm.ngeom, 2)).astype(np.float32)
    )
    assert not np.array_equal(mu, other["geom_friction"][:, :, 0])  # another seed, other draws
    m0 = mjm.body_mass.astype(np.float32)
    links = [b for b in range(mjm.nbody) if b != root and m0[b] > 0]
    ratio = f["body_mass"][:, links] / m0[links]
    assert ratio.min() >= 0.9 - 1e-6 and ratio.max() <= 1.1 + 1e-6 and ratio.std() > 0.03
    np.testing.assert_allclose(
        f["body_inertia"][:, links] / mjm.body_inertia[links], ratio[..., None] * np.ones(3), rtol=1e-5
    )
    added = f["body_mass"][:, root] - m0[root] * np.array([1.0])  # scale x nominal + added, |.| bounded
    assert np.all(np.abs(added) <= 0.1 * m0[root] + 1.0 + 1e-4)
    off = f["body_ipos"][:, root] - mjm.body_ipos[root]
    assert np.abs(off).max() <= 0.05 + 1e-6 and off.std() > 0.01
    np.testing.assert_array_equal(
        f["body_ipos"][:, links], np.broadcast_to(mjm.body_ipos[links], (n, len(links), 3)).astype(np.float32)
    )
    d = f["dof_damping"][:, dofs] / mjm.dof_damping[dofs]
    a = f["dof_armature"][:, dofs] / mjm.dof_armature[dofs]
    assert 0.5 - 1e-6 <= d.min() and d.max() <= 1.5 + 1e-6 and d.std() > 0.1
    assert 0.8 - 1e-6 <= a.min() and a.max() <= 1.2 + 1e-6 and a.std() > 0.05
    free = np.arange(6)  # the free joint keeps its nominal damping / armature
    np.testing.assert_array_equal(f["dof_damping"][:, free], 0.0 * f["dof_damping"][:, free] + mjm.dof_damping[free])


def test_zero_width_model_ranges_give_the_nominal_fields_exactly(cpu, mjm):
    import mujoco_warp as mjw

    n = 5
    f, _, _ = _randomized_model(mjm, n, 9, dict(base_added_mass=(0.0, 0.0)), cpu)  # nominal defaults
    with wp.ScopedDevice(cpu):
        nominal = mjw.put_model(mjm)
    for name in kr.BATCHED_FIELDS:
        ref = getattr(nominal, name).numpy()
        np.testing.assert_array_equal(f[name], np.broadcast_to(ref, f[name].shape), err_msg=name)


# --------------------------------------------------------------------------------------------
# Per episode, per step


def test_episode_draws_masked_within_range_reproducible(cpu):
    n = 256
    p = params(kp_scale=(0.8, 1.2), kd_scale=(0.7, 1.3), motor_strength=(0.9, 1.1), latency_steps=(0, 2))

    def draw(seed, mask):
        bufs = [wp.ones((n, A), dtype=float, device=cpu) for _ in range(3)]
        lat = wp.full(n, 7, dtype=wp.int32, device=cpu)
        hist = wp.full((n, kr.MAX_LATENCY + 1, A), 5.0, dtype=float, device=cpu)
        lla = wp.full((n, A), 5.0, dtype=float, device=cpu)
        push_left = wp.full(n, 3, dtype=wp.int32, device=cpu)
        m = wp.array(mask, dtype=wp.bool, device=cpu)
        kr.resample_episode(p, m, seeded(n, seed, cpu), *bufs, lat, hist, lla, push_left)
        return [b.numpy() for b in bufs] + [lat.numpy(), hist.numpy(), lla.numpy(), push_left.numpy()]

    mask = np.arange(n) % 2 == 0
    kp, kd, st, lat, hist, lla, pl = draw(1, mask)
    again = draw(1, mask)
    for x, y in zip([kp, kd, st, lat, hist, lla, pl], again, strict=True):
        np.testing.assert_array_equal(x, y)
    m = mask
    for arr, lo, hi in ((kp, 0.8, 1.2), (kd, 0.7, 1.3), (st, 0.9, 1.1)):
        assert lo <= arr[m].min() and arr[m].max() <= hi and arr[m].std() > 0.02
        np.testing.assert_array_equal(arr[~m], 1.0)  # untouched outside the mask
    assert set(np.unique(lat[m])) == {0, 1, 2} and np.all(lat[~m] == 7)
    assert np.all(hist[m] == 0) and np.all(lla[m] == 0) and np.all(pl[m] == 0)
    assert np.all(hist[~m] == 5) and np.all(pl[~m] == 3)


def test_latency_delays_the_applied_action_by_k_steps(cpu, rng):
    n, steps = 3, 6
    lat = wp.array(np.array([0, 1, 2], np.int32), dtype=wp.int32, device=cpu)
    hist = wp.zeros((n, kr.MAX_LATENCY + 1, A), dtype=float, device=cpu)
    applied = wp.zeros((n, A), dtype=float, device=cpu)
    actions = rng.normal(size=(steps, n, A)).astype(np.float32)
    for t in range(steps):
        kr.delay_actions(wp.array(actions[t], dtype=float, device=cpu), lat, hist, applied)
        got = applied.numpy()
        for i, k in enumerate([0, 1, 2]):
            want = actions[t - k, i] if t >= k else np.zeros(A, np.float32)  # zeros before the first action
            np.testing.assert_array_equal(got[i], want)


def test_pushes_apply_the_force_for_the_stated_duration(cpu):
    n, steps, root, nbody = 32, 400, 1, 4
    duration, interval = 0.3, (1.0, 2.0)
    p = params(push_force=(100.0, 250.0), push_duration_s=duration, push_interval_s=interval)

    def record(seed):
        rng_state = seeded(n, seed, cpu)
        timer, left = (wp.zeros(n, dtype=wp.int32, device=cpu) for _ in range(2))
        vec = wp.zeros(n, dtype=wp.vec3, device=cpu)
        xfrc = wp.zeros((n, nbody), dtype=wp.spatial_vector, device=cpu)
        qpos = wp.array(np.tile(np.r_[0.0, 0.0, 1.0, 1.0, 0.0, 0.0, 0.0], (n, 1)), dtype=float, device=cpu)
        forces = []
        for _ in range(steps):
            kr.pushes(p, root, rng_state, timer, left, vec, qpos, xfrc)
            forces.append(xfrc.numpy().copy())
        return np.stack(forces)  # (steps, n, nbody, 6)

    f = record(5)
    np.testing.assert_array_equal(f, record(5))  # reproducible per seed
    assert not np.array_equal(f, record(6))
    assert np.all(f[:, :, [0, 2, 3]] == 0) and np.all(f[:, :, root, 2:] == 0)  # horizontal force on the root only
    mag = np.linalg.norm(f[:, :, root, :2], axis=-1)
    on = mag > 0
    k = int(round(duration / DT))
    lo_gap, hi_gap = int(round(interval[0] / DT)), int(round(interval[1] / DT))
    for i in range(n):
        runs = np.flatnonzero(np.diff(np.r_[0, on[:, i].astype(int), 0]))
        starts, ends = runs[::2], runs[1::2]
        done = ends < steps  # a push still running when the record stops is cut short
        assert done.sum() >= 3
        np.testing.assert_array_equal((ends - starts)[done], k)  # exactly 0.3 s of policy steps each
        gaps = np.diff(starts)
        assert np.all((gaps >= lo_gap) & (gaps <= hi_gap))
        for s in starts:  # one constant force per push, magnitude in range
            seg = f[s : s + k, i, root, :2]
            assert np.all(seg == seg[0]) and 100.0 - 1e-3 <= np.linalg.norm(seg[0]) <= 250.0 + 1e-3


def _yawed_qpos(yaw: np.ndarray) -> np.ndarray:
    """Free-joint qpos rows (pelvis at 1 m) whose heading is ``yaw``, tilted 0.2 rad about x as well."""
    q = np.zeros((len(yaw), 7))
    qz = np.stack([np.cos(yaw / 2), np.zeros_like(yaw), np.zeros_like(yaw), np.sin(yaw / 2)], axis=1)
    qx = np.array([np.cos(0.1), np.sin(0.1), 0.0, 0.0])  # a roll does not change the heading
    w1, x1, y1, z1 = qz.T
    w2, x2, y2, z2 = qx
    q[:, 2] = 1.0
    w = w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2
    x = w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2
    y = w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2
    z = w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2
    q[:, 3:] = np.stack([w, x, y, z], axis=1)
    return q


@pytest.mark.parametrize("angle", [np.pi / 2, -np.pi / 2])
def test_pushes_along_the_heading_frame(cpu, rng, angle):
    """push_heading_angle: every push points at that angle from the pelvis's heading (NumPy oracle), with the
    magnitudes and start steps of the uniform mode (the same random stream)."""
    n, root, nbody, steps = 16, 1, 3, 60
    yaw = rng.uniform(-np.pi, np.pi, n)
    kw = dict(push_force=(100.0, 250.0), push_duration_s=0.1, push_interval_s=(0.4, 0.6))

    def record(heading):
        p = params(**kw, push_heading_angle=heading)
        rng_state = seeded(n, 3, cpu)
        timer, left = (wp.zeros(n, dtype=wp.int32, device=cpu) for _ in range(2))
        vec = wp.zeros(n, dtype=wp.vec3, device=cpu)
        xfrc = wp.zeros((n, nbody), dtype=wp.spatial_vector, device=cpu)
        qpos = wp.array(_yawed_qpos(yaw), dtype=float, device=cpu)
        out = []
        for _ in range(steps):
            kr.pushes(p, root, rng_state, timer, left, vec, qpos, xfrc)
            out.append(xfrc.numpy()[:, root, :3].copy())
        return np.stack(out)  # (steps, n, 3)

    lateral, uniform = record(angle), record(None)
    mag = np.linalg.norm(lateral, axis=-1)
    np.testing.assert_allclose(mag, np.linalg.norm(uniform, axis=-1), rtol=1e-5, atol=1e-4)  # same pushes
    on = mag > 0
    assert on.any(axis=0).all()
    want = np.stack([np.cos(yaw + angle), np.sin(yaw + angle)], axis=1)  # (n, 2)
    got = lateral[..., :2] / np.where(on, mag, 1.0)[..., None]
    np.testing.assert_allclose(got[on], np.broadcast_to(want, lateral[..., :2].shape)[on], atol=1e-5)
    assert np.all(lateral[..., 2] == 0)


def test_push_heading_angle_must_be_finite():
    for bad in (float("nan"), float("inf"), True, "left"):
        with pytest.raises(ValueError, match="push_heading_angle"):
            DomainRandCfg(enabled=True, push_heading_angle=bad).validate()


def test_observation_noise_per_term_within_bounds(cpu, rng):
    n = 512
    obs_cfg = ObservationCfg()
    p = params(noise_ang_vel=0.2, noise_gravity=0.05, noise_joint_pos=0.01, noise_joint_vel=1.5)
    base = rng.normal(size=(n, 72)).astype(np.float32)
    obs = wp.array(base, dtype=float, device=cpu)
    kr.observation_noise(p, seeded(n, 2, cpu), obs)
    d = obs.numpy() - base
    same = wp.array(base, dtype=float, device=cpu)
    kr.observation_noise(p, seeded(n, 2, cpu), same)
    np.testing.assert_array_equal(same.numpy(), obs.numpy())  # reproducible per seed
    bounds = [
        (slice(0, 3), 0.2 * obs_cfg.ang_vel_scale),
        (slice(3, 6), 0.05),
        (slice(6, 25), 0.01 * obs_cfg.joint_pos_scale),
        (slice(25, 44), 1.5 * obs_cfg.joint_vel_scale),
    ]
    for sl, half in bounds:
        assert np.abs(d[:, sl]).max() <= half * (1 + 1e-5) + 1e-6
        assert d[:, sl].std() > 0.45 * half  # uniform: std = half / sqrt(3) = 0.577 half
    np.testing.assert_array_equal(d[:, 44:], 0.0)  # last action and command are exact
    zero = wp.array(base, dtype=float, device=cpu)
    kr.observation_noise(params(), seeded(n, 2, cpu), zero)
    np.testing.assert_array_equal(zero.numpy(), base)


def test_scaled_pd_equals_numpy_and_nominal_bitwise(cpu, rng, random_qpos):
    from warploco.robot import H1

    n = 16
    m = robot.compile_model()
    jids = [m.joint(j).id for j in robot.JOINT_NAMES]
    qadr, dadr = np.asarray(m.jnt_qposadr[jids], np.int32), np.asarray(m.jnt_dofadr[jids], np.int32)
    qpos = random_qpos(rng, n).astype(np.float32)
    qvel = rng.normal(size=(n, m.nv)).astype(np.float32)
    act = rng.normal(size=(n, A)).astype(np.float32)
    kp, kd, lim = (H1.joint_array(k).astype(np.float32) for k in ("kp", "kd", "torque_limit"))
    q0 = np.asarray(H1.default_joint_pos, np.float32)
    scales = [rng.uniform(0.8, 1.2, size=(n, A)).astype(np.float32) for _ in range(3)]
    f = lambda x, dt=float: wp.array(x, dtype=dt, device=cpu)  # noqa: E731
    args = (f(qpos), f(qvel), f(act), f(qadr, wp.int32), f(dadr, wp.int32), f(q0), f(kp), f(kd), f(lim), 0.25)
    out = wp.zeros((n, A), dtype=float, device=cpu)
    kr.pd_torques_scaled(*args, *(f(s) for s in scales), out)
    tau = (kp * scales[0] * (q0 + 0.25 * act - qpos[:, qadr]) - kd * scales[1] * qvel[:, dadr]) * scales[2]
    np.testing.assert_allclose(out.numpy(), np.clip(tau, -lim, lim), rtol=1e-5, atol=1e-4)
    ones = [wp.ones((n, A), dtype=float, device=cpu) for _ in range(3)]
    kr.pd_torques_scaled(*args, *ones, out)
    ref = wp.zeros((n, A), dtype=float, device=cpu)
    kctrl.pd_torques(args[0], args[1], args[2], args[3], args[4], args[5], args[6], args[7], args[8], 0.25, ref)
    np.testing.assert_array_equal(out.numpy(), ref.numpy())


# --------------------------------------------------------------------------------------------
# Smoothness reward


def test_action_accel_term_equals_numpy(cpu, rng):
    n = 64
    a, a1, a2 = (rng.normal(size=(n, A)).astype(np.float32) for _ in range(3))
    a[0] = np.nan  # a non-finite term becomes 0
    cfg = dataclasses.replace(RewardCfg(), action_accel=RewardTermCfg(weight=0.02))
    terms = wp.zeros((n, krew.NUM_REWARD_TERMS), dtype=float, device=cpu)
    f = lambda x: wp.array(x, dtype=float, device=cpu)  # noqa: E731
    krew.smoothness_terms(cfg, DT, f(a), f(a1), f(a2), terms)
    col = krew.REWARD_TERMS.index("action_accel")
    want = -0.02 * np.sum((a - 2 * a1 + a2).astype(np.float64) ** 2, axis=1) * DT
    want[0] = 0.0
    got = terms.numpy()
    np.testing.assert_allclose(got[:, col], want, rtol=1e-5)
    assert np.all(np.delete(got, col, axis=1) == 0)  # only its own column
    with pytest.raises(ValueError, match="action_accel.weight"):
        krew.smoothness_terms(
            dataclasses.replace(cfg, action_accel=RewardTermCfg(weight=-1.0)), DT, f(a), f(a1), f(a2), terms
        )
