"""The sampling-MPC corrective expert (warploco.imitation.mpc): both rollout backends agree, and the expert
keeps a real CMU walk up where zero action, replay and the inverse-dynamics targets fall."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from warploco import robot
from warploco.config import EnvCfg
from warploco.imitation import mpc as M


@pytest.fixture(scope="module")
def cmu_lib():
    """The two committed CMU BVH clips (real motion capture), retargeted on the CPU (a few seconds)."""
    from warploco.imitation import default_set, retarget

    return retarget.retarget_files(default_set.default_clip_files(), device="cpu", strict=True).library


def _walk(lib):
    c = [i for i, n in enumerate(lib.clip_names) if n.startswith("cmu_02")][0]
    return int(lib.clip_start[c])


def _survival(lib, policy, g0: int, steps: int, env_cfg: EnvCfg) -> int:
    """Policy steps before the env's fall termination (``steps`` if none), C MuJoCo."""
    from warploco.imitation import diffsim as DS

    dyn = DS.PdDynamics(env_cfg, nthread=1)
    tc = env_cfg.terminations
    qpos, qvel = lib.qpos_qvel(np.array([g0]))
    for k in range(steps):
        qpos, qvel = dyn.step(qpos, qvel, policy(g0 + k, qpos, qvel)[None])
        q = qpos[0, 3:7] / np.linalg.norm(qpos[0, 3:7])
        if qpos[0, 2] < tc.min_base_height or 1 - 2 * (q[1] ** 2 + q[2] ** 2) < math.cos(tc.max_tilt):
            return k + 1
    return steps


def test_expert_keeps_a_cmu_walk_up_where_the_parameter_free_policies_fall(cmu_lib):
    env_cfg = EnvCfg()
    # 1.2 s of cmu_02_01 from its first frame. Measured with this small planner (32 plans x 0.2 s): seeds 0, 1, 2
    # stay up 95, 65, 67 steps; zero action falls after 40, replay after 49.
    g0, steps = _walk(cmu_lib), 60
    expert = M.BatchedMpc(cmu_lib, 1, env_cfg, M.MpcCfg(samples=32, horizon=10, seed=0))
    q0 = robot.H1.default_joint_pos
    u_ff = expert.u_ff.numpy()
    rows = {
        "zero_action": _survival(cmu_lib, lambda g, qp, qv: q0, g0, steps, env_cfg),
        "replay": _survival(cmu_lib, lambda g, qp, qv: cmu_lib.q[g + 1], g0, steps, env_cfg),
        "inverse_dynamics": _survival(cmu_lib, lambda g, qp, qv: u_ff[g], g0, steps, env_cfg),
        "mpc": _survival(cmu_lib, lambda g, qp, qv: expert([g], qp, qv)[0], g0, steps, env_cfg),
    }
    assert rows["mpc"] == steps, rows
    for name in ("zero_action", "replay", "inverse_dynamics"):
        assert rows[name] < 55, rows  # each falls within 1.1 s


def test_warp_rollouts_equal_c_mujoco(cmu_lib, cpu):
    """Same model, same PD, same contacts: one policy step of MuJoCo Warp (float32) from 4 reference states
    with perturbed targets lands where C MuJoCo's does."""
    env_cfg = EnvCfg()
    g = _walk(cmu_lib) + np.array([0, 10, 20, 30])
    qpos, qvel = cmu_lib.qpos_qvel(g)
    rng = np.random.default_rng(0)
    target = cmu_lib.q[g + 1] + rng.normal(0, 0.05, (4, robot.NUM_JOINTS))
    from warploco.imitation import diffsim as DS

    dyn = DS.PdDynamics(env_cfg)
    c = M.MujocoRollouts(dyn)
    w = M.WarpRollouts(dyn, env_cfg, 4, "cpu")
    t = lambda x: torch.as_tensor(x)  # noqa: E731
    qp_c, qv_c = c.step(t(qpos), t(qvel), t(target))
    qp_w, qv_w = w.step(t(qpos).float(), t(qvel).float(), t(target).float())
    assert (qp_w.double() - qp_c).abs().max() < 2e-3
    assert (qv_w.double() - qv_c).abs().max() < 0.1 * qv_c.abs().max()
    # and a different target moves the Warp result (the ctrl is read)
    qp_w2, _ = w.step(t(qpos).float(), t(qvel).float(), t(target + 0.2).float())
    assert (qp_w2 - qp_w).abs().max() > 1e-3


def test_bad_configuration_is_refused(cmu_lib):
    with pytest.raises(ValueError, match="samples"):
        M.BatchedMpc(cmu_lib, 1, cfg=M.MpcCfg(samples=1))
    with pytest.raises(ValueError, match="backend"):
        M.BatchedMpc(cmu_lib, 1, backend="bullet")
    expert = M.BatchedMpc(cmu_lib, 2, cfg=M.MpcCfg(samples=2, horizon=1))
    qpos, qvel = cmu_lib.qpos_qvel(np.array([0]))
    with pytest.raises(ValueError, match="1 states for 2 envs"):
        expert([0], qpos, qvel)


def test_mpc_dagger_resume_files_checked(tmp_path, cmu_lib):
    """experiments/mpc_dagger.py's per-round files round-trip, and --resume refuses labels of another library,
    another held-out set (held-out clips would leak into the labels) or a label count its rounds do not name."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import mpc_dagger as MD

    obs, act = np.zeros((6, 4), np.float32), np.ones((6, 19), np.float32)
    hold = ["cmu_02_01_walk"]
    MD.save_run(tmp_path, cmu_lib, hold, obs, act, np.arange(6) % 3, [{"round": 0, "labels": 6}])
    assert MD.load_frames(tmp_path) is None  # a run saved without frames
    MD.save_run(tmp_path, cmu_lib, hold, obs, act, np.arange(6) % 3, [{"round": 0, "labels": 6}], frames=np.arange(6))
    (tmp_path / "actor_mpc_dagger.pt").write_bytes(b"")  # load_run checks it exists; load_actor reads it
    o, a, env, rounds = MD.load_run(tmp_path, cmu_lib, hold, envs=3)
    assert o.shape == (6, 4) and a.shape == (6, 19) and env.tolist() == [0, 1, 2, 0, 1, 2] and rounds[0]["labels"] == 6
    assert MD.load_frames(tmp_path).tolist() == list(range(6))
    with pytest.raises(SystemExit, match="field 'frames'"):
        MD.load_frames(tmp_path, 7)
    assert MD.load_run_with_frames(tmp_path, cmu_lib, hold, envs=3)[3].tolist() == list(range(6))
    MD.save_run(tmp_path, cmu_lib, hold, obs, act, np.arange(6) % 3, [{"round": 0, "labels": 6}])  # no frames
    with pytest.raises(SystemExit, match="no field 'frames'"):
        MD.load_run_with_frames(tmp_path, cmu_lib, hold, envs=3)
    with pytest.raises(SystemExit, match="field 'holdout'"):
        MD.load_run(tmp_path, cmu_lib, [], envs=3)
    (tmp_path / "rounds.json").write_text(json.dumps([{"round": 0, "labels": 7}]))
    with pytest.raises(SystemExit, match="rounds.json: field 'labels'"):
        MD.load_run(tmp_path, cmu_lib, hold, envs=3)
    np.savez(tmp_path / "labels.npz", obs=obs, act=act, clip_names=np.asarray(["other"]), holdout=np.asarray(hold))
    with pytest.raises(SystemExit, match="field 'clip_names'"):
        MD.load_run(tmp_path, cmu_lib, hold, envs=3)
    (tmp_path / "labels.npz").unlink()
    with pytest.raises(SystemExit, match="no labels.npz"):
        MD.load_run(tmp_path, cmu_lib, hold, envs=3)


def test_ensemble_is_the_mean_of_its_experts(cmu_lib):
    """MpcEnsemble's target is the mean of independent experts' targets in the same state (each expert's own
    seed and warm start), and it refuses experts of different env counts."""
    cfg = lambda s: M.MpcCfg(samples=4, horizon=2, knot=1, temperature=0.5, seed=s)  # noqa: E731 (MPPI: every plan counts)
    g = np.array([_walk(cmu_lib) + 5])
    qpos, qvel = cmu_lib.qpos_qvel(g)
    alone = [M.BatchedMpc(cmu_lib, 1, cfg=cfg(s))(g, qpos, qvel) for s in (0, 1)]
    ens = M.MpcEnsemble([M.BatchedMpc(cmu_lib, 1, cfg=cfg(s)) for s in (0, 1)])
    np.testing.assert_allclose(ens(g, qpos, qvel), 0.5 * (alone[0] + alone[1]), atol=1e-12)
    assert np.abs(alone[0] - alone[1]).max() > 1e-6  # two seeds, two labels: the mean is not one of them
    with pytest.raises(ValueError, match="one env count"):
        M.MpcEnsemble([M.BatchedMpc(cmu_lib, 1, cfg=cfg(0)), M.BatchedMpc(cmu_lib, 2, cfg=cfg(0))])


def test_frame_noise_without_warm_start_is_a_function_of_state_and_frame(cmu_lib):
    """MpcCfg(frame_noise=True, warm_start=False): the same state at the same frame gets the same label whatever
    the expert did before (its history, the other envs of the batch); with a warm start, the history changes it."""
    g0 = _walk(cmu_lib) + 5
    g = np.array([g0, g0 + 7])
    qpos, qvel = cmu_lib.qpos_qvel(g)
    mk = lambda **kw: M.BatchedMpc(cmu_lib, 2, cfg=M.MpcCfg(samples=4, horizon=2, knot=1, temperature=0.5, **kw))  # noqa: E731
    fresh, busy = mk(frame_noise=True, warm_start=False), mk(frame_noise=True, warm_start=False)
    busy(g + 3, *cmu_lib.qpos_qvel(g + 3))  # another history
    busy(g[::-1].copy(), qpos[::-1].copy(), qvel[::-1].copy())
    np.testing.assert_array_equal(fresh(g, qpos, qvel), busy(g, qpos, qvel))
    warm_fresh, warm_busy = mk(frame_noise=True), mk(frame_noise=True)
    warm_busy(g + 3, *cmu_lib.qpos_qvel(g + 3))
    assert np.abs(warm_fresh(g, qpos, qvel) - warm_busy(g, qpos, qvel)).max() > 1e-6


def test_planning_rounds_refine_the_plan(cmu_lib):
    """MpcCfg.iterations: round 2 samples around round 1's cheapest plan (which it keeps as a sample), so with
    argmin its cheapest cost is never above round 1's, and with frame noise round 1 is the one-round expert's
    own plan; the root velocity term adds cost; bad values are refused."""
    g = np.array([_walk(cmu_lib) + 5, _walk(cmu_lib) + 20])
    qpos, qvel = cmu_lib.qpos_qvel(g)
    qpos[:, 7:] += 0.05  # off the reference: plans differ in cost
    mk = lambda **kw: M.BatchedMpc(cmu_lib, 2, cfg=M.MpcCfg(samples=6, horizon=3, knot=1, frame_noise=True,  # noqa: E731
                                                            warm_start=False, **kw))  # fmt: skip
    one, two = mk(), mk(iterations=2)
    one(g, qpos, qvel)
    two(g, qpos, qvel)
    best1, best2 = one.last_cost.min(1).values, two.last_cost.min(1).values
    assert (best2 <= best1 + 1e-9).all()
    assert torch.allclose(two.last_cost[:, 0], best1, rtol=1e-9, atol=1e-12)  # round 2 keeps round 1's plan
    with_v = mk(w_v=5.0)
    with_v(g, qpos, qvel)
    assert (with_v.last_cost > one.last_cost - 1e-12).all() and (with_v.last_cost - one.last_cost).max() > 1e-6
    for bad in (dict(iterations=0), dict(w_v=-1.0)):
        with pytest.raises(ValueError, match="iterations|w_v"):
            M.MpcCfg(**bad).validate()


def test_mpc_dagger_resume_refuses_another_expert(tmp_path):
    """More rounds on a run's labels must come from the run's expert: a changed option is named."""
    import argparse
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import mpc_dagger as MD

    ns = argparse.Namespace(samples=64, horizon=20, temperature=0.1, experts=1, no_warm_start=False,
                            frame_noise=False, iterations=1, w_v=0.0)  # fmt: skip
    rounds = [{"round": 0, "labels": 6, "expert": MD.expert_spec(ns)}]
    MD.check_expert(tmp_path, rounds, MD.expert_spec(ns))  # the same expert
    MD.check_expert(tmp_path, [{"round": 0, "labels": 6}], MD.expert_spec(ns))  # rounds of before the field
    ns.iterations = 4
    with pytest.raises(SystemExit, match=r"field 'expert'.*iterations.*\(1, 4\)"):
        MD.check_expert(tmp_path, rounds, MD.expert_spec(ns))


def test_dagger_mixes_switch_and_blend():
    """``switch`` executes one of the two actions per env; ``blend`` their convex combination."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import mpc_dagger as MD

    a_mpc, a_act = np.ones((64, 19)), -np.ones((64, 19))
    blend = MD.mix_actions(a_mpc, a_act, 0.25, "blend", np.random.default_rng(0))
    np.testing.assert_allclose(blend, -0.5)
    sw = MD.mix_actions(a_mpc, a_act, 0.25, "switch", np.random.default_rng(0))
    assert set(np.unique(sw)) == {-1.0, 1.0} and (sw == sw[:, :1]).all()  # whole actions, never a mix
    assert 4 <= (sw[:, 0] > 0).sum() <= 28  # about a quarter of the 64 envs execute the MPC's action
    with pytest.raises(ValueError, match="mix"):
        MD.mix_actions(a_mpc, a_act, 0.25, "average", np.random.default_rng(0))


def test_es_gradient_points_up_a_linear_fitness():
    """The antithetic, rank-shaped ES estimate of ``experiments/mpc_es.py`` ascends: on f(theta) = c . theta its
    direction matches c (and flips with c); the ranks are centred."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import mpc_es as ES

    r = ES.centred_ranks(np.array([3.0, -1.0, 2.0, 0.0]))
    np.testing.assert_allclose(r, [0.5, -0.5, 1 / 6, -1 / 6])
    rng = np.random.default_rng(0)
    c = rng.standard_normal(20)
    eps = rng.standard_normal((400, 20))
    theta, sigma = rng.standard_normal(20), 0.1
    for sign in (1.0, -1.0):
        f_plus, f_minus = (eps * sigma + theta) @ (sign * c), (-eps * sigma + theta) @ (sign * c)
        g = ES.es_gradient(eps, f_plus, f_minus, sigma)
        cos = g @ (sign * c) / np.linalg.norm(g) / np.linalg.norm(c)
        assert cos > 0.9, cos


def test_tracking_ppo_gae_bootstraps_truncations_not_falls():
    """``experiments/mpc_ppo.py``: GAE equals a hand-written loop; a truncated step keeps the value of the state it
    reached, a fall gets none; the reward is in [0, 1], 1 only at zero error; the adaptive step follows rsl-rl."""
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import mpc_ppo as PPO

    g = torch.Generator().manual_seed(0)
    T, N, gamma, lam = 6, 3, 0.9, 0.8
    rew, val = torch.rand(T, N, generator=g), torch.rand(T, N, generator=g)
    nxt = torch.cat([val[1:], torch.rand(1, N, generator=g)])
    done = torch.zeros(T, N, dtype=torch.bool)
    done[2, 0] = True  # env 0 falls after step 2: no value after it
    nxt[2, 0] = 0.0
    done[3, 1] = True  # env 1 is truncated after step 3: the reached state's value (0.7) bootstraps
    nxt[3, 1] = 0.7
    adv, ret = PPO.gae(rew, val, nxt, done, gamma, lam)
    ref = torch.zeros(T, N)
    for n in range(N):
        a = 0.0
        for t in reversed(range(T)):
            a = rew[t, n] + gamma * nxt[t, n] - val[t, n] + (0.0 if done[t, n] else gamma * lam * a)
            ref[t, n] = a
    torch.testing.assert_close(adv, ref)
    torch.testing.assert_close(ret, adv + val)
    assert float(adv[3, 1]) == pytest.approx(float(rew[3, 1] + gamma * 0.7 - val[3, 1]))
    assert float(adv[2, 0]) == pytest.approx(float(rew[2, 0] - val[2, 0]))

    z = torch.zeros(4)
    assert torch.allclose(PPO.tracking_reward(z, z, z), torch.ones(4))
    r = PPO.tracking_reward(
        torch.tensor([0.1, 0.3, 0.5]), torch.tensor([0.05, 0.1, 0.2]), torch.tensor([0.1, 0.3, 0.5])
    )
    assert (r > 0).all() and (r < 1).all() and (r.diff() < 0).all()  # larger errors pay less

    assert PPO.adapt_lr(1e-4, 0.05, 0.01) == pytest.approx(1e-4 / 1.5)
    assert PPO.adapt_lr(1e-4, 0.001, 0.01) == pytest.approx(1.5e-4)
    assert PPO.adapt_lr(1e-4, 0.01, 0.01) == 1e-4
    assert PPO.adapt_lr(1e-3, 0.0, 0.01) == 1e-3  # clamped
