"""kernels/commands.py: goal timers, ranges, standing probability, forcing, hand targets, determinism."""

import dataclasses

import numpy as np
import pytest
import warp as wp

from warploco.envs.config import CommandCfg
from warploco.kernels import commands as kc
from warploco.robot import H1

DT = 0.02


@wp.kernel
def _seed_rng(seed: int, state_out: wp.array[wp.uint32]):
    i = wp.tid()
    state_out[i] = wp.rand_init(seed, i)


class Buffers:
    """Persistent command buffers of ``n`` envs, seeded like the env does."""

    def __init__(self, n, seed, device, hands, fraction=1.0):
        self.hand = wp.array(hands, dtype=wp.vec3, device=device)
        self.fraction = wp.array([fraction], dtype=float, device=device)
        self.force = wp.zeros(n, dtype=wp.bool, device=device)
        self.rng = wp.zeros(n, dtype=wp.uint32, device=device)
        self.timer = wp.zeros(n, dtype=float, device=device)
        self.command = wp.zeros((n, kc.COMMAND_DIM), dtype=float, device=device)
        wp.launch(_seed_rng, dim=n, inputs=[seed], outputs=[self.rng], device=device)

    def update(self, params):
        kc.update_commands(params, self.hand, self.fraction, self.force, self.rng, self.timer, self.command)

    def snapshot(self):
        return self.rng.numpy().copy(), self.timer.numpy().copy(), self.command.numpy().copy()


@pytest.fixture(scope="module")
def hands():
    return kc.default_hand_targets(32, seed=7)


@pytest.mark.parametrize("dt", [DT, 0.03])
def test_timers_resample_every_env_within_interval(cpu, hands, dt):
    n, steps = 64, int(round(40.0 / dt))
    p = kc.command_params(CommandCfg(), dt)
    b = Buffers(n, 1, cpu, hands)
    last = np.full(n, -1)
    intervals = [[] for _ in range(n)]
    rng_prev = b.rng.numpy().copy()
    timer_prev = b.timer.numpy().copy()
    for step in range(steps):
        b.update(p)
        rng_now, timer_now = b.rng.numpy().copy(), b.timer.numpy()
        resampled = rng_now != rng_prev
        # Envs that did not resample count down by exactly one (float32) step.
        np.testing.assert_array_equal(timer_now[~resampled], timer_prev[~resampled] - np.float32(dt))
        assert np.all(timer_now[resampled] > timer_prev[resampled])
        for i in np.flatnonzero(resampled):
            if last[i] >= 0:
                intervals[i].append(step - last[i])
            last[i] = step
        rng_prev, timer_prev = rng_now, timer_now.copy()
    k = np.concatenate([np.asarray(x) for x in intervals]) * dt
    lo, hi = CommandCfg().resample_interval
    assert all(len(x) >= int(40.0 / hi) - 1 for x in intervals), "an env did not resample often enough"
    assert k.min() >= lo - 1e-6 and k.max() <= hi + 1e-6, (k.min(), k.max())
    # The whole range is used (~1300 intervals, uniform over ~50 step counts).
    assert k.min() <= lo + 3 * dt and k.max() >= hi - 3 * dt
    assert abs(k.mean() - 0.5 * (lo + hi)) < 0.05
    k_lo, k_hi = kc.interval_step_range((lo, hi), dt)
    assert k_lo * dt >= lo - 1e-6 and k_hi * dt <= hi + 1e-6 and (k_lo - 1) * dt < lo and (k_hi + 1) * dt > hi


@pytest.mark.parametrize("interval", [(0.05, 0.05), (0.2, 0.21)])
def test_interval_narrower_than_a_step(cpu, hands, interval):
    """A range that holds no whole step count: a fixed interval of round(min / dt) steps."""
    p = kc.command_params(CommandCfg(resample_interval=interval), DT)
    k_lo, k_hi = kc.interval_step_range(interval, DT)
    assert k_lo == k_hi == round(interval[0] / DT + 1e-9)
    b = Buffers(16, 2, cpu, hands)
    b.force.fill_(True)
    b.update(p)
    np.testing.assert_allclose(b.timer.numpy(), k_lo * DT, rtol=1e-6)


def test_ranges_and_standing_probability_over_1e4_samples(cpu, hands):
    n = 10_000
    cfg = CommandCfg(lin_vel_x=(-0.7, 1.3), lin_vel_y=(-0.4, 0.2), yaw_rate=(-1.0, 0.5), standing_prob=0.3)
    p = kc.command_params(cfg, DT)
    b = Buffers(n, 3, cpu, hands)
    b.force.fill_(True)
    b.update(p)
    _, timer, cmd = b.snapshot()
    standing = np.all(cmd[:, :3] == 0.0, axis=1)
    # Binomial standard deviation sqrt(0.3 * 0.7 / 1e4) ~ 0.0046.
    assert abs(standing.mean() - 0.3) < 0.02
    moving = cmd[~standing]
    for col, (lo, hi) in enumerate([cfg.lin_vel_x, cfg.lin_vel_y, cfg.yaw_rate]):
        x = moving[:, col]
        assert x.min() >= lo and x.max() <= hi, (col, x.min(), x.max())
        span = hi - lo
        assert x.min() - lo < 0.01 * span and hi - x.max() < 0.01 * span, (col, x.min(), x.max())
        assert abs(x.mean() - 0.5 * (lo + hi)) < 0.02 * span
        assert abs(np.median(x) - 0.5 * (lo + hi)) < 0.03 * span
    # Fresh timers: whole steps within the interval, both ends reached.
    assert timer.min() >= 1.0 - 1e-6 and timer.max() <= 2.0 + 1e-6
    assert timer.min() <= 1.0 + 1e-6 and timer.max() >= 2.0 - 1e-6
    np.testing.assert_allclose(timer / DT, np.round(timer / DT), atol=1e-3)


@pytest.mark.parametrize("prob", [0.0, 1.0])
def test_standing_probability_extremes(cpu, hands, prob):
    b = Buffers(2000, 4, cpu, hands)
    b.force.fill_(True)
    b.update(kc.command_params(CommandCfg(standing_prob=prob), DT))
    standing = np.all(b.command.numpy()[:, :3] == 0.0, axis=1)
    assert standing.mean() == prob


def test_hand_targets_come_from_the_set(cpu, hands):
    n = 10_000
    b = Buffers(n, 5, cpu, hands)
    b.force.fill_(True)
    b.update(kc.command_params(CommandCfg(), DT))
    cmd = b.command.numpy()
    pairs = cmd[:, 3:9].reshape(n, 2, 3)
    match = np.all(pairs[:, None] == hands[None], axis=(2, 3))  # (n, K): exact equality
    assert np.all(match.sum(axis=1) >= 1), "a hand target is not a row of the set"
    counts = match.argmax(axis=1)
    hist = np.bincount(counts, minlength=len(hands))
    # Uniform over K = 32 rows: 312.5 expected per row, binomial sd ~17.4.
    assert hist.min() > 225 and hist.max() < 400, hist


def test_force_resamples_immediately_and_leaves_others_alone(cpu, hands):
    n = 256
    p = kc.command_params(CommandCfg(standing_prob=0.0), DT)
    b = Buffers(n, 6, cpu, hands)
    for _ in range(3):
        b.update(p)
    rng0, timer0, cmd0 = b.snapshot()
    mask = np.random.default_rng(0).random(n) < 0.3
    b.force.assign(mask)
    b.update(p)
    rng1, timer1, cmd1 = b.snapshot()
    assert np.all(rng1[mask] != rng0[mask])
    assert np.all(np.any(cmd1[mask, :3] != cmd0[mask, :3], axis=1))
    assert np.all(timer1[mask] >= 1.0 - 1e-6) and np.all(timer1[mask] <= 2.0 + 1e-6)
    # Timers were at most 2 s - 3 steps; forced envs got a fresh interval; others ticked once.
    np.testing.assert_array_equal(rng1[~mask], rng0[~mask])
    np.testing.assert_array_equal(cmd1[~mask], cmd0[~mask])
    np.testing.assert_array_equal(timer1[~mask], timer0[~mask] - np.float32(DT))


def test_seeded_runs_are_repeatable(cpu, hands):
    def run(seed):
        p = kc.command_params(CommandCfg(), DT)
        b = Buffers(128, seed, cpu, hands)
        force_rng = np.random.default_rng(1)
        for _ in range(150):
            b.force.assign(force_rng.random(128) < 0.05)
            b.update(p)
        return b.snapshot()

    a, a2, c = run(11), run(11), run(12)
    for x, y in zip(a, a2, strict=True):
        np.testing.assert_array_equal(x, y)
    assert not np.array_equal(a[2], c[2])


def test_graph_replay_equals_eager(cpu, hands):
    n, steps = 64, 120
    p = kc.command_params(CommandCfg(resample_interval=(0.1, 0.3)), DT)
    force = np.random.default_rng(2).random(n) < 0.1
    eager = Buffers(n, 9, cpu, hands)
    eager.force.assign(force)
    for _ in range(steps):
        eager.update(p)
    graph = Buffers(n, 9, cpu, hands)
    graph.force.assign(force)
    start = graph.snapshot()
    with wp.ScopedCapture(device=cpu) as cap:
        graph.update(p)
    graph.rng.assign(start[0])  # in place: the captured pointers stay valid
    graph.timer.assign(start[1])
    graph.command.assign(start[2])
    for _ in range(steps):
        wp.capture_launch(cap.graph)
    for x, y in zip(eager.snapshot(), graph.snapshot(), strict=True):
        np.testing.assert_array_equal(x, y)


@pytest.mark.parametrize("radius", [0.8, np.inf])
def test_default_hand_targets_reachable_set(radius):
    t = kc.default_hand_targets(300, seed=3, joint_radius=radius)
    assert t.shape == (300, 2, 3) and t.dtype == np.float32
    np.testing.assert_array_equal(t, kc.default_hand_targets(300, seed=3, joint_radius=radius))
    assert not np.array_equal(t, kc.default_hand_targets(300, seed=4, joint_radius=radius))
    # Sorted easiest first: the squared error of the default pose against each target grows.
    e = ((t - kc.default_hand_positions()) ** 2).sum(axis=(1, 2))
    assert np.all(np.diff(e) >= 0)
    # Rejection rules, checked from the robot table (torso box at (0, 0, 0.25) of the torso link,
    # which sits at the pelvis origin with the torso joint at its default 0).
    torso = next(b for b in H1.bodies if b.name == "torso_link")
    box = next(g for g in torso.geoms if g.name == "torso")
    half = np.asarray(box.size) + 0.05
    inside = np.all(np.abs(t - np.asarray(box.pos)) <= half, axis=2)
    assert not inside.any()
    assert t[..., 2].min() >= 0.0
    assert np.linalg.norm(t[:, 0] - t[:, 1], axis=1).min() >= 0.1
    # Reachability: within the arm's chain length of its shoulder pitch joint.
    for side, h in (("left", 0), ("right", 1)):
        chain = [b for b in H1.bodies if b.name.startswith(side) and ("shoulder" in b.name or "elbow" in b.name)]
        reach = sum(np.linalg.norm(b.pos) for b in chain[1:]) + np.linalg.norm([0.28, 0.0, -0.015])
        shoulder = np.asarray(chain[0].pos)
        assert np.linalg.norm(t[:, h] - shoulder, axis=1).max() <= reach + 1e-4
        # The left hand is on the left, mostly (arms may cross, the hands never meet).
        assert np.mean((1 if h == 0 else -1) * (t[:, h, 1]) > 0) > 0.8
    # A spread-out set, not one pose: the whole-range set spans >= 0.5 m along every axis, the
    # near-default one >= 0.2 m, and its hands stay within reach of the default hand positions.
    span = t.reshape(-1, 3).max(0) - t.reshape(-1, 3).min(0)
    assert np.all(span > (0.5 if np.isinf(radius) else 0.2)), span
    per_hand = np.linalg.norm(t - kc.default_hand_positions(), axis=2)
    if np.isfinite(radius):
        assert 0.15 < np.median(per_hand) < 0.4 and per_hand.max() < 0.8, np.median(per_hand)
    else:
        assert np.median(per_hand) > 0.5


def test_default_hand_positions_match_the_standing_keyframe():
    import mujoco

    from warploco import robot

    m = robot.compile_model()
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, m.key("stand").id)
    mujoco.mj_kinematics(m, d)
    hands = np.stack([d.site(n).xpos - d.qpos[:3] for n in robot.HAND_SITES])
    np.testing.assert_allclose(kc.default_hand_positions(), hands, atol=1e-12)


def test_order_by_distance_sorts_by_squared_error_stably(rng):
    ref = rng.normal(size=(2, 3))
    t = rng.normal(size=(50, 2, 3))
    t[10] = t[3]  # a tie keeps the original order
    out = kc.order_by_distance(t, ref)
    e = ((t - ref) ** 2).sum(axis=(1, 2))
    np.testing.assert_array_equal(out, t[np.argsort(e, kind="stable")])
    assert np.all(np.diff(((out - ref) ** 2).sum(axis=(1, 2))) >= 0)


@pytest.mark.parametrize(("fraction", "usable"), [(0.25, 8), (0.2, 7), (1e-6, 1), (0.0, 1), (1.0, 32)])
def test_hand_fraction_limits_the_rows_drawn(cpu, hands, fraction, usable):
    """Goals come from the first clamp(ceil(f K), 1, K) rows only, uniformly (K = 32)."""
    n = 4000
    b = Buffers(n, 5, cpu, hands, fraction=fraction)
    b.force.fill_(True)
    b.update(kc.command_params(CommandCfg(), DT))
    pairs = b.command.numpy()[:, 3:9].reshape(n, 2, 3)
    rows = np.all(pairs[:, None] == hands[None], axis=(2, 3)).argmax(axis=1)
    hist = np.bincount(rows, minlength=len(hands))
    assert hist[usable:].sum() == 0 and np.all(hist[:usable] > 0), hist
    expected = n / usable
    assert np.all(np.abs(hist[:usable] - expected) < 5 * np.sqrt(expected) + 1), hist


def test_hand_fraction_is_read_on_the_device_by_a_captured_graph(cpu, hands):
    n = 2000
    b = Buffers(n, 8, cpu, hands, fraction=0.1)
    b.force.fill_(True)
    p = kc.command_params(CommandCfg(), DT)
    with wp.ScopedCapture(device=cpu) as cap:
        b.update(p)
    top = []
    for f in (0.1, 1.0):
        b.fraction.fill_(f)  # in place: the graph sees the new value
        wp.capture_launch(cap.graph)
        pairs = b.command.numpy()[:, 3:9].reshape(n, 2, 3)
        top.append(np.all(pairs[:, None] == hands[None], axis=(2, 3)).argmax(axis=1).max())
    assert top[0] == 3 and top[1] >= 28, top  # ceil(0.1 * 32) = 4 rows, then all 32


def test_hand_fraction_schedule():
    f = [kc.hand_fraction_schedule(s, 0.2, 1000) for s in (0, 250, 500, 1000, 5000, -3)]
    np.testing.assert_allclose(f, [0.2, 0.4, 0.6, 1.0, 1.0, 0.2])
    assert kc.hand_fraction_schedule(0, 0.2, 0) == 1.0


def test_hand_term_is_informative_at_the_default_pose():
    """Issue 7: fraction of default-distribution targets whose hand term exp(-e / sigma^2), at the
    default pose, exceeds 10 % of its maximum (e = sum over hands |p_h - p_h*|^2)."""
    from warploco.config import RewardCfg

    c, sigma = CommandCfg(), RewardCfg().hand_pos.sigma
    t = kc.default_hand_targets(c.num_hand_targets, c.hand_target_seed, joint_radius=c.hand_joint_radius)
    term = np.exp(-((t - kc.default_hand_positions()) ** 2).sum(axis=(1, 2)) / sigma**2)
    informative = term > 0.1
    start = informative[: int(np.ceil(c.hand_curriculum_start * len(t)))].mean()
    full_range = kc.default_hand_targets(1000, c.hand_target_seed, joint_radius=np.inf)
    old = np.exp(-((full_range - kc.default_hand_positions()) ** 2).sum(axis=(1, 2)) / 0.2**2) > 0.1
    print(
        f"\nhand term > 10 % of max at the default pose (sigma {sigma} m, radius {c.hand_joint_radius} rad): "
        f"{informative.mean():.3f} of {len(t)} targets (curriculum start {c.hand_curriculum_start}: {start:.3f}); "
        f"median term {np.median(term):.3f}; old full-range set with sigma 0.2: {old.mean():.3f}"
    )
    assert informative.mean() > 0.6 and start == 1.0
    assert old.mean() < 0.05


def test_bad_inputs_raise(cpu, hands):
    b = Buffers(8, 0, cpu, hands)
    p = kc.command_params(CommandCfg(), DT)
    with pytest.raises(ValueError, match="timer"):
        kc.update_commands(p, b.hand, b.fraction, b.force, b.rng, wp.zeros(7, dtype=float, device=cpu), b.command)
    with pytest.raises(ValueError, match="force_in.*dtype"):
        kc.update_commands(p, b.hand, b.fraction, wp.zeros(8, dtype=wp.int32, device=cpu), b.rng, b.timer, b.command)
    with pytest.raises(ValueError, match="hand_targets"):
        kc.update_commands(
            p, wp.zeros((0, 2), dtype=wp.vec3, device=cpu), b.fraction, b.force, b.rng, b.timer, b.command
        )
    with pytest.raises(ValueError, match="hand_fraction"):
        kc.update_commands(p, b.hand, wp.zeros(2, dtype=float, device=cpu), b.force, b.rng, b.timer, b.command)
    with pytest.raises(ValueError, match="policy_dt"):
        kc.command_params(CommandCfg(), 0.0)
    with pytest.raises(ValueError, match="lin_vel_x"):
        kc.command_params(dataclasses.replace(CommandCfg(), lin_vel_x=(1.0, 0.0)), DT)
    with pytest.raises(ValueError, match="num"):
        kc.default_hand_targets(0, seed=0)
    with pytest.raises(ValueError, match="joint_radius"):
        kc.default_hand_targets(4, seed=0, joint_radius=0.0)
    with pytest.raises(ValueError, match="hand_targets: shape"):
        kc.order_by_distance(np.zeros((4, 3)), np.zeros((2, 3)))
