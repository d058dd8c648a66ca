"""H1GoalEnv on the CPU: random rollouts, resets, NaN handling, determinism, graph vs eager, bad input."""

from __future__ import annotations

import logging

import mujoco
import numpy as np
import pytest
import torch

from warploco.envs.config import EnvCfg
from warploco.envs.h1_goal import H1GoalEnv, wp
from warploco.kernels import prior as k_prior
from warploco.robot import lowest_geom_point

N = 16


def _cfg(seed: int = 0) -> EnvCfg:
    """An env config for runs without a motion library: the prior compares with the standing pose."""
    cfg = EnvCfg(seed=seed)
    cfg.prior.reference = "standing_pose"
    return cfg


def _random_actions(steps: int, n: int = N, scale: float = 1.0, seed: int = 0) -> torch.Tensor:
    g = torch.Generator().manual_seed(seed)
    return scale * torch.randn(steps, n, 19, generator=g)


@pytest.fixture(scope="module")
def env() -> H1GoalEnv:
    return H1GoalEnv(_cfg(seed=1), num_envs=N, device="cpu")


def _state(env: H1GoalEnv) -> dict[str, np.ndarray]:
    return {
        "qpos": env.data.qpos.numpy().copy(),
        "qvel": env.data.qvel.numpy().copy(),
        "qacc_warmstart": env.data.qacc_warmstart.numpy().copy(),
        "command": env.command.numpy().copy(),
        "timer": env.command_timer.numpy().copy(),
        "obs_policy": env.obs_policy.numpy().copy(),
        "obs_critic": env.obs_critic.numpy().copy(),
        "reward": env.reward.numpy().copy(),
        "episode_length": env.episode_length.numpy().copy(),
        "rng": env.rng_state.numpy().copy(),
    }


def test_random_rollout_shapes_resets_and_no_nan(env):
    env.reset()
    actions = _random_actions(200, scale=1.5)
    total_done = 0
    for t in range(200):
        prev_len = env.episode_length_t.clone()
        obs, rew, term, tout = env.step(actions[t])
        assert obs["policy"].shape == (N, 72) and obs["critic"].shape == (N, 88)
        assert rew.shape == (N,) and term.shape == (N,) and tout.shape == (N,)
        assert term.dtype == torch.bool and tout.dtype == torch.bool
        for x in (obs["policy"], obs["critic"], rew, env.qpos, env.qvel):
            assert torch.isfinite(x).all(), f"non-finite values at step {t}"
        done = term | tout
        total_done += int(done.sum())
        # Done envs start a new episode (length 0, root back at the origin); the others go on.
        assert (env.episode_length_t[done] == 0).all()
        assert (env.episode_length_t[~done] == prev_len[~done] + 1).all()
        xy = env.qpos[:, :2]
        assert torch.allclose(xy[done], torch.zeros_like(xy[done]))
    # Random actions of this size topple H1s within 4 s: resets did happen.
    assert total_done > 0
    log = env.log_metrics()
    assert log["Env/falls"] >= 1
    for name in env.layout.reward_terms:
        assert np.isfinite(log[f"Reward/{name}"])


def test_injected_nan_resets_only_that_env_and_is_counted(env):
    env.reset()
    zero = torch.zeros(N, 19)
    for _ in range(3):
        env.step(zero)
    before = env.log_metrics()["Env/nonfinite_states"]
    qvel = env.data.qvel.numpy()
    qvel[5, 8] = np.nan
    env.data.qvel.assign(qvel)
    lengths = env.episode_length_t.clone()
    obs, rew, term, tout = env.step(zero)
    assert bool(term[5]) and int(env.episode_length_t[5]) == 0
    others = torch.arange(N) != 5
    assert not term[others].any()
    assert (env.episode_length_t[others] == lengths[others] + 1).all()
    assert torch.isfinite(env.qvel).all() and torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert env.log_metrics()["Env/nonfinite_states"] == before + 1


def test_nonfinite_actions_are_zeroed_and_counted(env):
    env.reset()
    a = torch.zeros(N, 19)
    a[2, 3] = float("nan")
    a[7, 0] = float("inf")
    before = env.log_metrics()["Env/nonfinite_actions"]
    obs, rew, *_ = env.step(a)
    assert torch.isfinite(obs["policy"]).all() and torch.isfinite(rew).all()
    assert env.log_metrics()["Env/nonfinite_actions"] == before + 2
    # the processed action (zeroed entries) is what the observation reports as the last action
    assert float(obs["policy"][2, 44 + 3]) == 0.0


def test_seeded_runs_are_bitwise_repeatable_and_graph_equals_eager():
    actions = _random_actions(30, n=8, scale=1.0, seed=3)
    runs = []
    for use_graph in (True, True, False):
        e = H1GoalEnv(_cfg(seed=7), num_envs=8, device="cpu", use_graph=use_graph)
        for t in range(30):
            e.step(actions[t])
        runs.append(_state(e))
    for key in runs[0]:
        np.testing.assert_array_equal(runs[0][key], runs[1][key], err_msg=f"graph rerun differs: {key}")
        np.testing.assert_array_equal(runs[0][key], runs[2][key], err_msg=f"graph vs eager differs: {key}")
    other = H1GoalEnv(_cfg(seed=8), num_envs=8, device="cpu")
    assert not np.array_equal(
        other.data.qpos.numpy(), H1GoalEnv(_cfg(seed=7), num_envs=8, device="cpu").data.qpos.numpy()
    )


def test_buffers_are_never_rebound(env):
    ptrs = {k: v.data_ptr() for k, v in env.obs.items()}
    qpos_ptr = env.data.qpos.ptr
    env.step(torch.zeros(N, 19))
    env.reset()
    assert {k: v.data_ptr() for k, v in env.obs.items()} == ptrs
    assert env.data.qpos.ptr == qpos_ptr


def test_bad_inputs_raise_clear_errors(env):
    for n in (0, -3, 2.5, True):
        with pytest.raises(ValueError, match="num_envs"):
            H1GoalEnv(num_envs=n, device="cpu")
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(N, 18))
    with pytest.raises(ValueError, match="shape"):
        env.step(torch.zeros(N + 1, 19))
    with pytest.raises(ValueError, match="torch.Tensor"):
        env.step(np.zeros((N, 19)))
    with pytest.raises(ValueError, match="floating"):
        env.step(torch.zeros(N, 19, dtype=torch.int64))
    with pytest.raises(ValueError, match="unknown config key 'rewards.not_a_term'"):
        H1GoalEnv({"rewards": {"not_a_term": {"weight": 1.0}}}, num_envs=2, device="cpu")
    with pytest.raises(ValueError, match="unknown config key 'bogus'"):
        H1GoalEnv({"bogus": 1}, num_envs=2, device="cpu")
    with pytest.raises(ValueError, match="device"):
        H1GoalEnv(_cfg(), num_envs=2, device="cuda:7")


def test_error_mode_rejects_nonfinite_actions():
    cfg = _cfg()
    cfg.control.nonfinite_action = "error"
    e = H1GoalEnv(cfg, num_envs=2, device="cpu")
    a = torch.zeros(2, 19)
    a[1, 4] = float("nan")
    with pytest.raises(ValueError, match=r"non-finite action entries in envs \[1\]"):
        e.step(a)


def test_action_on_the_wrong_device_is_rejected(env):
    if not torch.cuda.is_available():
        a = torch.zeros(N, 19, device="meta")
    else:
        a = torch.zeros(N, 19, device="cuda")
    with pytest.raises(ValueError, match="is on"):
        env.step(a)


def test_warp_arrays_on_the_env_device(env):
    assert env.data.qpos.device == wp.get_device("cpu")
    assert env.obs["policy"].device == torch.device("cpu")


def _small_library():
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.robot import H1, standing_height

    t = np.arange(60) / 50.0
    q = np.tile(H1.default_joint_pos, (60, 1))
    q[:, 12] += 0.5 * t  # left shoulder pitch rises (monotone: identifies the frame)
    root_pos = np.stack([0.3 * t, 0.0 * t, np.full_like(t, standing_height())], axis=1)
    yaw = 0.5 * t
    root_quat = np.stack([np.cos(yaw / 2), 0 * t, 0 * t, np.sin(yaw / 2)], axis=1)
    return MotionLibrary.from_trajectories(
        fps=50.0, clip_names=["probe"], clip_sources=["test"], clip_length=[60], q=q, root_pos=root_pos,
        root_quat=root_quat,
    )  # fmt: skip


def _lowest_points(env: H1GoalEnv, qpos: np.ndarray) -> np.ndarray:
    """C MuJoCo: lowest robot geom point [m] of each qpos row (mj_kinematics on the env's model)."""
    m = env.mj_model
    d = mujoco.MjData(m)
    out = []
    for row in np.asarray(qpos, np.float64):
        d.qpos[:] = row
        mujoco.mj_kinematics(m, d)
        out.append(lowest_geom_point(m, d))
    return np.asarray(out)


def test_reference_state_init_and_prior_use_the_motion_library():
    lib = _small_library()
    cfg = EnvCfg(seed=4)
    cfg.resets.reference_prob = 1.0
    cfg.resets.random_yaw = False
    cfg.prior.ee_weight = 1.0  # the end effectors count in the prior too
    e = H1GoalEnv(cfg, num_envs=8, device="cpu", motion_lib=lib)
    qpos = e.qpos.numpy()
    ref_qpos, _ = lib.qpos_qvel(np.arange(lib.num_frames))
    # every env starts on a library frame: joints and orientation equal, root xy moved to the
    # origin, root z moved so that the lowest geom point sits at the ground clearance
    d = np.abs(qpos[:, None, 7:] - ref_qpos[None, :, 7:].astype(np.float32)).max(axis=2)
    frame = d.argmin(axis=1)
    assert (d.min(axis=1) < 1e-6).all()
    np.testing.assert_allclose(qpos[:, :2], 0.0, atol=1e-6)
    np.testing.assert_allclose(qpos[:, 3:7], ref_qpos[frame, 3:7], atol=1e-6)
    np.testing.assert_allclose(qpos[:, 2] - ref_qpos[frame, 2], e.reset_lift.numpy(), atol=1e-6)
    np.testing.assert_allclose(_lowest_points(e, qpos), cfg.resets.ground_clearance, atol=1e-5)
    # hand goals come from the library's hand positions
    hands = e.command.numpy()[:, 3:9].reshape(-1, 2, 3)
    lib_hands = lib.hand_targets().astype(np.float32)
    assert all(np.abs(lib_hands - h).max(axis=(1, 2)).min() < 1e-6 for h in hands)
    # phi = 1 on a library frame itself: the prior kernels on the reset state (joints and end
    # effectors of the frame, the prior library holding every frame) give exp(-0) = 1.
    assert e.prior_library.shape[0] == lib.num_frames
    k_prior.prior_features(e.data.qpos, e.qpos_adr, e.ee_pos_h, 1.0, 1.0, e.prior_feat)
    k_prior.motion_prior(e.prior_feat, e.prior_library, cfg.prior.sigma, e.prior_phi)
    np.testing.assert_allclose(e.prior_phi.numpy(), 1.0, atol=1e-5)
    # ... and less than 1 off the library: the same states with the left elbow bent by 0.3 rad
    qpos_off = qpos.copy()
    qpos_off[:, 7 + 14] += 0.3
    e.data.qpos.assign(qpos_off)
    k_prior.prior_features(e.data.qpos, e.qpos_adr, e.ee_pos_h, 1.0, 1.0, e.prior_feat)
    k_prior.motion_prior(e.prior_feat, e.prior_library, cfg.prior.sigma, e.prior_phi)
    assert (e.prior_phi.numpy() < np.exp(-0.08 / cfg.prior.sigma) + 1e-6).all()


def test_prior_reference_is_explicit():
    with pytest.raises(ValueError, match="prior.reference is 'library'.*no motion library"):
        H1GoalEnv(EnvCfg(), num_envs=2, device="cpu")
    with pytest.raises(ValueError, match="prior.reference must be"):
        H1GoalEnv({"prior": {"reference": "nearest"}}, num_envs=2, device="cpu")
    # standing pose: one prior frame, the standing keyframe's features
    e = H1GoalEnv(_cfg(), num_envs=2, device="cpu")
    assert e.prior_library.shape[0] == 1
    np.testing.assert_allclose(e.prior_library.numpy()[0, :19], e.robot.default_joint_pos, atol=1e-7)
    # a library with prior.reference = "standing_pose": the library gives goals, the prior stays standing
    e = H1GoalEnv(_cfg(), num_envs=2, device="cpu", motion_lib=_small_library())
    assert e.prior_library.shape[0] == 1


def test_prior_choice_is_logged(caplog):
    cfg = _cfg()
    cfg.rewards.prior.weight = 0.0
    cfg.prior.reference = "library"  # no library needed when the prior is off
    with caplog.at_level(logging.INFO, logger="warploco.envs.h1_goal"):
        H1GoalEnv(cfg, num_envs=2, device="cpu")
        H1GoalEnv(_cfg(), num_envs=2, device="cpu")
    msgs = [r.getMessage() for r in caplog.records]
    assert any("motion prior: off" in m for m in msgs) and any("the standing pose" in m for m in msgs), msgs


def _bumpy_library():
    """Reference frames whose roots sit up to 4 cm inside or above the floor, knees bending."""
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.robot import H1, standing_height

    t = np.arange(80) / 50.0
    q = np.tile(H1.default_joint_pos, (80, 1))
    q[:, 3] += 0.4 * np.sin(3 * t) ** 2  # left knee
    q[:, 11] += 0.3 * np.sin(2 * t)  # left shoulder pitch
    root_pos = np.stack([0 * t, 0 * t, standing_height() + 0.04 * np.sin(5 * t)], axis=1)
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (80, 1))
    return MotionLibrary.from_trajectories(
        fps=50.0, clip_names=["bumpy"], clip_sources=["test"], clip_length=[80], q=q, root_pos=root_pos,
        root_quat=root_quat,
    )  # fmt: skip


@pytest.mark.parametrize("reference_prob", [0.0, 0.5])
def test_no_reset_state_penetrates_the_floor(reference_prob):
    """Issue 7: joint noise on, many envs and draws (env start, full resets, in-step resets), with and
    without reference-state starts: C MuJoCo finds every reset state's lowest geom point at the
    clearance (never more than 2 mm inside the floor)."""
    cfg = _cfg(seed=11)
    cfg.resets.joint_pos_noise = 0.2
    cfg.terminations.episode_length_s = 0.1  # time-outs every 5 steps: in-step resets of every env
    cfg.resets.reference_prob = reference_prob
    n = 64
    e = H1GoalEnv(cfg, num_envs=n, device="cpu", motion_lib=_bumpy_library() if reference_prob else None)
    states = [e.qpos.numpy().copy()]
    for _ in range(3):
        e.reset()
        states.append(e.qpos.numpy().copy())
    for _ in range(10):
        e.step(torch.zeros(n, 19))
        done = e.reset_t.numpy()
        states.append(e.qpos.numpy()[done].copy())
    qpos = np.concatenate(states)
    assert len(qpos) >= 6 * n
    low = _lowest_points(e, qpos)
    assert low.min() >= -0.002, low.min()
    np.testing.assert_allclose(low, cfg.resets.ground_clearance, atol=1e-5)
    assert np.abs(e.reset_lift.numpy()).max() > 0.002  # the lift did something


def test_hand_target_curriculum_grows_on_the_device():
    cfg = _cfg(seed=3)
    cfg.commands.hand_curriculum_start = 0.25
    cfg.commands.hand_curriculum_steps = 8
    cfg.commands.hand_curriculum_interval = 2
    e = H1GoalEnv(cfg, num_envs=4, device="cpu")
    # the set is sorted nearest first (from the default hand positions)
    from warploco.kernels import commands as k_cmd

    hands = e.hand_targets.numpy()
    err = ((hands - k_cmd.default_hand_positions()) ** 2).sum(axis=(1, 2))
    assert np.all(np.diff(err) >= -1e-6)
    seen = []
    for _ in range(10):
        e.step(torch.zeros(4, 19))
        seen.append((e.log_metrics()["Curriculum/hand_target_fraction"], float(e.hand_fraction.numpy()[0])))
    host = [a for a, _ in seen]
    np.testing.assert_allclose([b for _, b in seen], host, rtol=1e-6)  # the device copy follows
    np.testing.assert_allclose(host, [0.25, 0.4375, 0.4375, 0.625, 0.625, 0.8125, 0.8125, 1.0, 1.0, 1.0])
    e.curriculum_step = 3  # resuming: the fraction of the last update at or before step 3
    assert e.hand_target_fraction == 0.4375 and float(e.hand_fraction.numpy()[0]) == 0.4375
    with pytest.raises(ValueError, match="curriculum_step"):
        e.curriculum_step = -1
