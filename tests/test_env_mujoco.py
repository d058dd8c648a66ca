"""H1GoalEnv against C MuJoCo: after real steps, copy the qpos/qvel of a few worlds into C MuJoCo
``MjData``, run ``mj_forward``, compute the expected observations and eq.-4 reward terms in NumPy
(float64, from the formulas in kernels/observations.py and kernels/rewards.py), and compare."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
import torch

from warploco import robot
from warploco.config import EnvCfg, RewardKind
from warploco.envs.h1_goal import H1GoalEnv
from warploco.kernels import observations as k_obs

N = 12
EQ4_TERMS = ("lin_vel", "yaw_rate", "hand_pos", "action", "action_rate", "prior", "alive", "termination")


def _library():
    from warploco.imitation.motion_lib import MotionLibrary

    t = np.arange(50) / 50.0
    q = np.tile(robot.H1.default_joint_pos, (50, 1))
    q[:, 2] += 0.3 * np.sin(4 * t)  # left hip pitch
    q[:, 15] += 0.4 * np.sin(3 * t)  # right shoulder pitch
    root_pos = np.stack([0.4 * t, 0 * t, np.full_like(t, robot.standing_height())], axis=1)
    root_quat = np.tile([1.0, 0.0, 0.0, 0.0], (50, 1))
    return MotionLibrary.from_trajectories(
        fps=50.0, clip_names=["sway"], clip_sources=["test"], clip_length=[50], q=q, root_pos=root_pos,
        root_quat=root_quat,
    )  # fmt: skip


def _heading_rot(quat: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Body rotation matrix and the world -> heading-frame rotation of a (w, x, y, z) quaternion."""
    r = np.empty(9)
    mujoco.mju_quat2Mat(r, quat / np.linalg.norm(quat))
    r = r.reshape(3, 3)
    yaw = np.arctan2(r[1, 0], r[0, 0])
    c, s = np.cos(yaw), np.sin(yaw)
    return r, np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])


def _expected(env: H1GoalEnv, lib_feat: np.ndarray, i: int, cmd_before, cmd_after, prev_action) -> tuple:
    """NumPy observations (policy, critic) and reward terms of world ``i`` from C MuJoCo."""
    cfg, m = env.cfg, env.mj_model
    d = mujoco.MjData(m)
    d.qpos[:] = env.data.qpos.numpy()[i].astype(np.float64)
    d.qvel[:] = env.data.qvel.numpy()[i].astype(np.float64)
    mujoco.mj_forward(m, d)
    rot, to_h = _heading_rot(d.qpos[3:7])
    lin_h = to_h @ d.qvel[0:3]
    ang_b = d.qvel[3:6]
    yaw_rate = (rot @ ang_b)[2]
    grav = rot.T @ np.array([0.0, 0.0, -1.0])
    ee = np.stack([to_h @ (d.site(s).xpos - d.qpos[:3]) for s in robot.END_EFFECTOR_SITES])
    jq = np.array([d.joint(j).qpos[0] for j in robot.JOINT_NAMES])
    jv = np.array([d.joint(j).qvel[0] for j in robot.JOINT_NAMES])
    action = env.action.numpy()[i].astype(np.float64)

    o = cfg.observations
    cs = o.command_scale
    cmd_scale = np.array([cs[0], cs[1], cs[2], *([cs[3]] * 6)])
    policy = np.concatenate(
        [
            ang_b * o.ang_vel_scale,
            grav,
            (jq - robot.H1.default_joint_pos) * o.joint_pos_scale,
            jv * o.joint_vel_scale,
            action,
            cmd_after[i] * cmd_scale,
        ]
    )
    critic = np.concatenate([policy, lin_h * o.lin_vel_scale, [d.qpos[2]], ee.ravel()])
    policy, critic = np.clip(policy, -o.clip, o.clip), np.clip(critic, -o.clip, o.clip)

    r, dt, c = cfg.rewards, cfg.policy_dt, cmd_before[i]

    def tracking(e, term):
        if term.kind == RewardKind.EXP:
            return term.weight * np.exp(-e / term.sigma**2)
        return -term.weight * e

    feat = np.concatenate([np.sqrt(cfg.prior.joint_weight) * jq, np.sqrt(cfg.prior.ee_weight) * ee.ravel()])
    phi = np.exp(-((lib_feat - feat) ** 2).sum(axis=1).min() / cfg.prior.sigma)
    terminated = bool(env.terminated.numpy()[i])
    terms = {
        "lin_vel": tracking(((lin_h[:2] - c[0:2]) ** 2).sum(), r.lin_vel) * dt,
        "yaw_rate": tracking((yaw_rate - c[2]) ** 2, r.yaw_rate) * dt,
        "hand_pos": tracking(((ee[0] - c[3:6]) ** 2).sum() + ((ee[1] - c[6:9]) ** 2).sum(), r.hand_pos) * dt,
        "action": -r.action.weight * (action**2).sum() * dt,
        "action_rate": -r.action_rate.weight * ((action - prev_action[i]) ** 2).sum() * dt,
        "prior": r.prior.weight * phi * dt,
        "alive": 0.0 if terminated else r.alive * dt,
        "termination": -r.termination if terminated else 0.0,
    }
    return policy, critic, terms, phi


@pytest.mark.parametrize("kind", [RewardKind.EXP, RewardKind.L2])
def test_step_observations_and_rewards_match_c_mujoco(kind):
    lib = _library()
    cfg = EnvCfg(seed=5)
    cfg.resets.reference_prob = 0.5
    cfg.prior.ee_weight = 2.0
    cfg.prior.sigma = 0.5
    cfg.rewards.action_rate.weight = 0.05
    cfg.commands.resample_interval = (0.1, 0.2)  # goals change within the test: rewards use the old ones
    for name in ("lin_vel", "yaw_rate", "hand_pos"):
        getattr(cfg.rewards, name).kind = kind
    env = H1GoalEnv(cfg, num_envs=N, device="cpu", motion_lib=lib)
    ref_qpos, _ = lib.qpos_qvel(np.arange(lib.num_frames))
    ee_h = lib.end_effectors_heading()
    lib_feat = np.concatenate(
        [np.sqrt(cfg.prior.joint_weight) * ref_qpos[:, 7:], np.sqrt(cfg.prior.ee_weight) * ee_h.reshape(len(ee_h), -1)],
        axis=1,
    )
    names = env.layout.reward_terms
    assert set(EQ4_TERMS) <= set(names)
    gen = torch.Generator().manual_seed(0)
    checked, phis = 0, []
    changed = 0
    for _ in range(12):
        cmd_before = env.command.numpy().astype(np.float64)
        prev_action = env.action.numpy().astype(np.float64)
        env.step(0.4 * torch.randn(N, 19, generator=gen))
        cmd_after = env.command.numpy().astype(np.float64)
        reset = env.reset_buf.numpy()
        changed += int((np.any(cmd_after != cmd_before, axis=1) & ~reset).sum())
        terms_env = env.reward_terms.numpy()
        # the step's reward is the sum of its logged terms (whatever terms exist)
        np.testing.assert_allclose(env.reward.numpy(), terms_env.sum(axis=1), rtol=1e-5, atol=1e-6)
        for i in np.flatnonzero(~reset)[:4]:  # reset worlds hold a new state: their reward is the old one's
            policy, critic, terms, phi = _expected(env, lib_feat, i, cmd_before, cmd_after, prev_action)
            np.testing.assert_allclose(env.obs_policy.numpy()[i], policy, atol=1e-4, err_msg=f"policy obs, world {i}")
            np.testing.assert_allclose(env.obs_critic.numpy()[i], critic, atol=1e-4, err_msg=f"critic obs, world {i}")
            for name in EQ4_TERMS:  # per second (the termination penalty is paid once, not per second)
                scale = 1.0 if name == "termination" else 1.0 / cfg.policy_dt
                got, want = terms_env[i, names.index(name)] * scale, terms[name] * scale
                np.testing.assert_allclose(got, want, atol=1e-5, rtol=1e-4, err_msg=f"{name}, world {i}")
            np.testing.assert_allclose(env.prior_phi.numpy()[i], phi, atol=1e-5)
            phis.append(phi)
            checked += 1
    assert checked >= 30 and changed > 0
    # the check is not vacuous: the prior is neither saturated nor zero, the hands are off target
    assert 0.01 < min(phis) and max(phis) < 0.999, phis
    assert env.obs_critic.shape[1] == k_obs.CRITIC_OBS_DIM
