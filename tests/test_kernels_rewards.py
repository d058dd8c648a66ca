"""kernels/rewards.py: every term (L2 and EXP) against NumPy, sums, alive/termination, NaN, errors."""

import dataclasses

import numpy as np
import pytest
import warp as wp

from warploco.envs.config import RewardCfg, RewardKind, RewardTermCfg
from warploco.kernels import rewards as kr

A, E = 19, 4
L2, EXP = RewardKind.L2, RewardKind.EXP


def _cfg(kind_lin, kind_yaw, kind_hand, rate=0.3):
    return RewardCfg(
        lin_vel=RewardTermCfg(weight=1.3, kind=kind_lin, sigma=0.6),
        yaw_rate=RewardTermCfg(weight=0.7, kind=kind_yaw, sigma=0.4),
        hand_pos=RewardTermCfg(weight=0.9, kind=kind_hand, sigma=0.3),
        action=RewardTermCfg(weight=0.05),
        action_rate=RewardTermCfg(weight=rate),
        prior=RewardTermCfg(weight=0.6),
        alive=0.8,
        termination=12.0,
    )


def _inputs(rng, n):
    return {
        "base_lin_vel_h": rng.normal(size=(n, 3)).astype(np.float32),
        "yaw_rate": rng.normal(size=n).astype(np.float32),
        "command": rng.normal(scale=0.6, size=(n, 9)).astype(np.float32),
        "ee_pos_h": rng.normal(scale=0.4, size=(n, E, 3)).astype(np.float32),
        "action": rng.normal(size=(n, A)).astype(np.float32),
        "last_action": rng.normal(size=(n, A)).astype(np.float32),
        "prior": rng.uniform(0, 1, n).astype(np.float32),
        "terminated": rng.random(n) < 0.3,
    }


def _np_rewards(x, cfg, dt):
    """Eq. 4 term by term, straight from the formulas (float64)."""
    f = {k: np.asarray(v, dtype=np.float64) for k, v in x.items() if k != "terminated"}
    term = x["terminated"]
    cmd = f["command"]
    e_lin = np.sum((f["base_lin_vel_h"][:, :2] - cmd[:, :2]) ** 2, axis=1)
    e_yaw = (f["yaw_rate"] - cmd[:, 2]) ** 2
    d_hand = f["ee_pos_h"][:, :2] - cmd[:, 3:9].reshape(-1, 2, 3)
    e_hand = np.sum(d_hand**2, axis=(1, 2))

    def track(e, t):
        return -t.weight * e if t.kind == L2 else t.weight * np.exp(-e / t.sigma**2)

    terms = np.stack(
        [
            track(e_lin, cfg.lin_vel),
            track(e_yaw, cfg.yaw_rate),
            track(e_hand, cfg.hand_pos),
            -cfg.action.weight * np.sum(f["action"] ** 2, axis=1),
            -cfg.action_rate.weight * np.sum((f["action"] - f["last_action"]) ** 2, axis=1),
            cfg.prior.weight * f["prior"],
            np.where(term, 0.0, cfg.alive),
            np.where(term, -cfg.termination, 0.0),
        ],
        axis=1,
    )
    scale = np.full(terms.shape[-1], dt)
    scale[-1] = 1.0  # termination is a one-off penalty
    terms = np.where(np.isfinite(terms), terms * scale, 0.0)
    terms = np.concatenate(
        [terms, np.zeros((len(terms), kr.NUM_REWARD_TERMS - len(kr.EQ4_TERMS)))], axis=1
    )  # shaping, smoothness: 0
    errors = np.stack(
        [np.sqrt(e_lin), np.abs(f["yaw_rate"] - cmd[:, 2]), np.linalg.norm(d_hand, axis=2).mean(axis=1)], axis=1
    )
    return terms.sum(axis=1), terms, np.where(np.isfinite(errors), errors, 0.0)


class Buffers:
    def __init__(self, x, device):
        n = len(x["prior"])
        vec = {"base_lin_vel_h": wp.vec3, "ee_pos_h": wp.vec3, "terminated": wp.bool}
        self.inputs = {
            k: wp.array(v, dtype=vec[k], device=device) if k in vec else wp.array(v, device=device)
            for k, v in x.items()
        }
        self.reward = wp.zeros(n, dtype=float, device=device)
        self.terms = wp.zeros((n, kr.NUM_REWARD_TERMS), dtype=float, device=device)
        self.sums = wp.zeros((n, kr.NUM_REWARD_TERMS), dtype=float, device=device)
        self.errors = wp.zeros((n, 3), dtype=float, device=device)

    def set(self, x):
        for k, v in x.items():
            self.inputs[k].assign(v)

    def launch(self, params):
        i = self.inputs
        kr.compute_rewards(
            params,
            i["base_lin_vel_h"],
            i["yaw_rate"],
            i["command"],
            i["ee_pos_h"],
            i["action"],
            i["last_action"],
            i["prior"],
            i["terminated"],
            self.reward,
            self.terms,
            self.sums,
            self.errors,
        )

    def outputs(self):
        return self.reward.numpy(), self.terms.numpy(), self.sums.numpy(), self.errors.numpy()


@pytest.mark.parametrize("kinds", [(L2, L2, L2), (EXP, EXP, EXP), (EXP, L2, EXP)], ids=["l2", "exp", "mixed"])
@pytest.mark.parametrize("dt", [0.02, 1.0])
def test_terms_match_numpy(cpu, rng, kinds, dt):
    cfg = _cfg(*kinds)
    x = _inputs(rng, 513)
    b = Buffers(x, cpu)
    b.launch(kr.reward_params(cfg, dt))
    reward, terms, sums, errors = b.outputs()
    ref_r, ref_t, ref_e = _np_rewards(x, cfg, dt)
    np.testing.assert_allclose(terms, ref_t, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(reward, ref_r, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(errors, ref_e, rtol=1e-5, atol=1e-5)
    np.testing.assert_array_equal(sums, terms)  # first step: sums start at zero
    # Signs: L2 tracking terms are penalties, EXP ones bonuses in [0, w dt].
    for k, kind in enumerate(kinds):
        if kind == L2:
            assert terms[:, k].max() <= 0.0
        else:
            assert terms[:, k].min() >= 0.0


def test_episode_sums_accumulate(cpu, rng):
    cfg = _cfg(EXP, L2, EXP)
    p = kr.reward_params(cfg, 0.02)
    x1, x2, x3 = (_inputs(rng, 100) for _ in range(3))
    b = Buffers(x1, cpu)
    total = np.zeros((100, kr.NUM_REWARD_TERMS), dtype=np.float32)
    for x in (x1, x2, x3):
        b.set(x)
        b.launch(p)
        total += _np_rewards(x, cfg, 0.02)[1].astype(np.float32)
    np.testing.assert_allclose(b.sums.numpy(), total, rtol=1e-5, atol=1e-5)


def test_alive_and_termination(cpu, rng):
    cfg = _cfg(L2, L2, L2)
    dt = 0.02
    x = _inputs(rng, 200)
    b = Buffers(x, cpu)
    b.launch(kr.reward_params(cfg, dt))
    terms = b.terms.numpy()
    term = x["terminated"]
    assert 0 < term.sum() < len(term)
    alive, ended = kr.REWARD_TERMS.index("alive"), kr.REWARD_TERMS.index("termination")
    np.testing.assert_allclose(terms[~term, alive], cfg.alive * dt, rtol=1e-6)
    assert np.all(terms[term, alive] == 0.0) and np.all(terms[~term, ended] == 0.0)
    np.testing.assert_allclose(terms[term, ended], -cfg.termination, rtol=1e-6)


def test_non_finite_terms_become_zero(cpu, rng):
    cfg = _cfg(L2, EXP, L2)
    x = _inputs(rng, 8)
    x["action"][0, 3] = np.nan  # action and action_rate of env 0
    x["base_lin_vel_h"][1, 0] = np.inf  # lin_vel of env 1 (L2: -inf)
    x["prior"][2] = np.nan
    x["yaw_rate"][3] = np.nan  # EXP term of a NaN error
    x["ee_pos_h"][4, 1, 2] = -np.inf  # hand_pos of env 4
    x["ee_pos_h"][5, 2, 0] = np.nan  # a foot: unused by the reward, must not matter
    b = Buffers(x, cpu)
    p = kr.reward_params(cfg, 0.02)
    b.launch(p)
    b.launch(p)
    reward, terms, sums, errors = b.outputs()
    assert np.all(np.isfinite(reward)) and np.all(np.isfinite(terms)) and np.all(np.isfinite(sums))
    assert np.all(np.isfinite(errors))
    idx = kr.REWARD_TERMS.index
    zero = [(0, "action"), (0, "action_rate"), (1, "lin_vel"), (2, "prior"), (3, "yaw_rate"), (4, "hand_pos")]
    for env, name in zero:
        assert terms[env, idx(name)] == 0.0, (env, name)
    assert errors[1, 0] == 0.0 and errors[3, 1] == 0.0 and errors[4, 2] == 0.0
    ref_r, ref_t, ref_e = _np_rewards(x, cfg, 0.02)
    np.testing.assert_allclose(terms, ref_t, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(reward, ref_r, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(errors, ref_e, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(sums, 2 * terms, rtol=1e-6, atol=1e-7)


def test_errors_out(cpu):
    """Hand-made case: known errors in SI units."""
    x = _inputs(np.random.default_rng(1), 1)
    x["base_lin_vel_h"][0] = [1.0, 0.5, 9.0]  # z is ignored
    x["command"][0, :3] = [0.7, 0.1, 0.25]
    x["yaw_rate"][0] = -0.25
    x["ee_pos_h"][0, 0] = x["command"][0, 3:6] + [0.3, 0.0, 0.4]  # 0.5 m off
    x["ee_pos_h"][0, 1] = x["command"][0, 6:9] + [0.0, 0.1, 0.0]  # 0.1 m off
    b = Buffers(x, cpu)
    b.launch(kr.reward_params(RewardCfg(), 0.02))
    np.testing.assert_allclose(b.errors.numpy()[0], [0.5, 0.5, 0.3], atol=2e-6)


def test_graph_replay_equals_eager(cpu, rng):
    cfg = _cfg(EXP, L2, EXP)
    p = kr.reward_params(cfg, 0.02)
    x = _inputs(rng, 64)
    eager, graph = Buffers(x, cpu), Buffers(x, cpu)
    for _ in range(3):
        eager.launch(p)
    with wp.ScopedCapture(device=cpu) as cap:
        graph.launch(p)
    for _ in range(3):
        wp.capture_launch(cap.graph)
    for a, g in zip(eager.outputs(), graph.outputs(), strict=True):
        np.testing.assert_array_equal(a, g)


def test_params_and_bad_inputs(cpu, rng):
    cfg = _cfg(EXP, L2, EXP)
    p = kr.reward_params(cfg, 0.02)
    assert list(p.kinds) == [int(kr.KIND_EXP), int(kr.KIND_L2), int(kr.KIND_EXP)]
    np.testing.assert_allclose(list(p.weights), [1.3, 0.7, 0.9, 0.05, 0.3, 0.6, 0.8, 12.0], rtol=1e-6)
    with pytest.raises(ValueError, match="weight"):
        kr.reward_params(dataclasses.replace(cfg, action=RewardTermCfg(weight=-1.0)), 0.02)
    with pytest.raises(ValueError, match="sigma"):
        kr.reward_params(dataclasses.replace(cfg, lin_vel=RewardTermCfg(weight=1.0, kind=EXP, sigma=0.0)), 0.02)
    with pytest.raises(ValueError, match="action.kind"):
        kr.reward_params(dataclasses.replace(cfg, action=RewardTermCfg(weight=1.0, kind=EXP)), 0.02)
    with pytest.raises(ValueError, match="policy_dt"):
        kr.reward_params(cfg, -0.02)
    b = Buffers(_inputs(rng, 4), cpu)
    b.inputs["terminated"] = wp.zeros(4, dtype=wp.int32, device=cpu)
    with pytest.raises(ValueError, match="terminated"):
        b.launch(p)
    b = Buffers(_inputs(rng, 4), cpu)
    b.errors = wp.zeros((4, 2), dtype=float, device=cpu)
    with pytest.raises(ValueError, match="errors_out"):
        b.launch(p)
