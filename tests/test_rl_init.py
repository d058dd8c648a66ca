"""rl/init.py: a pretrained actor.pt loads into rsl-rl's OnPolicyRunner and acts like the pretraining
network on the same raw observations, before and after a PPO update's worth of normaliser statistics."""

import copy
import types

import numpy as np
import pytest
import torch
from rsl_rl.runners import OnPolicyRunner
from tensordict import TensorDict

from warploco import robot
from warploco import rotations as rot
from warploco.config import EnvCfg
from warploco.envs.h1_goal import H1GoalEnv
from warploco.envs.rsl_rl import RslRlVecEnv
from warploco.imitation import pretrain as P
from warploco.imitation.dagger import pretrain
from warploco.imitation.motion_lib import MotionLibrary
from warploco.rl.config import PolicyCfg, RunnerCfg, to_rsl_rl
from warploco.rl.init import apply_pretrained_actor, check_compatible

NUM_ENVS = 8


def small_library(n=60, clips=3, fps=50.0) -> MotionLibrary:
    """Clips walking forward at 0.3-0.7 m/s with joints oscillating around the default pose."""
    q, pos, quat = [], [], []
    for c in range(clips):
        t = np.arange(n) / fps
        v = 0.3 + 0.2 * c
        pos.append(np.stack([v * t, 0 * t, np.full(n, robot.standing_height())], -1))
        quat.append(rot.axis_angle_to_quat(np.stack([0 * t, 0 * t, 0.3 * c * t], -1)))
        phase = np.random.default_rng(c).uniform(0, 2 * np.pi, robot.NUM_JOINTS)
        q.append(robot.H1.default_joint_pos + 0.2 * np.sin(2 * np.pi * 1.2 * t[:, None] + phase))
    return MotionLibrary.from_trajectories(
        fps=fps,
        clip_names=[f"c{c}" for c in range(clips)],
        clip_sources=[f"c{c}.npz" for c in range(clips)],
        clip_length=[n] * clips,
        q=np.concatenate(q),
        root_pos=np.concatenate(pos),
        root_quat=np.concatenate(quat),
    )


@pytest.fixture(scope="module")
def setup(tmp_path_factory):
    lib = small_library()
    res = pretrain(lib, P.PretrainCfg(epochs=3, holdout_clips=("c2",), noise_copies=0), progress=False)
    path = tmp_path_factory.mktemp("init") / "actor.pt"
    P.save_actor(path, res.actor, policy_cfg=PolicyCfg(), env_cfg=EnvCfg(), meta={})
    env = RslRlVecEnv(H1GoalEnv(EnvCfg(), NUM_ENVS, "cpu", motion_lib=lib))
    obs = res.actor.obs_normalizer._mean + torch.randn(64, 72, generator=torch.Generator().manual_seed(0))
    return lib, res.actor, path, env, obs


def _runner(env, policy_cfg=None):
    return OnPolicyRunner(env, to_rsl_rl(RunnerCfg(policy=policy_cfg or PolicyCfg())), device="cpu")


def _act(actor, obs):
    return actor(TensorDict({"policy": obs}, batch_size=[obs.shape[0]]))


def _ppo_stats_update(runner, env, steps=24):
    """What one PPO iteration feeds the normaliser: rollout observations through update_normalization."""
    runner.alg.train_mode()
    for _ in range(steps):
        obs = env.get_observations()
        obs["policy"] = obs["policy"] + torch.randn_like(obs["policy"])  # RL states differ from the demos
        runner.alg.actor.update_normalization(obs)


@torch.no_grad()
def test_loaded_actor_matches_and_stays_frozen(setup):
    lib, actor, path, env, obs = setup
    runner = _runner(env)
    ckpt = apply_pretrained_actor(runner, path, init_std=0.3)
    assert ckpt["joint_names"] == list(robot.JOINT_NAMES)
    loaded = runner.alg.actor
    ref = P.act(actor, obs)
    loaded.eval()
    torch.testing.assert_close(_act(loaded, obs), ref, rtol=0, atol=1e-6)
    loaded.distribution.update(ref)
    torch.testing.assert_close(loaded.distribution.std, torch.full_like(ref, 0.3))
    _ppo_stats_update(runner, env)
    loaded.eval()
    torch.testing.assert_close(_act(loaded, obs), ref, rtol=0, atol=1e-6)

    # Without freezing, the same statistics move the actor's inputs (what the freeze prevents).
    free = _runner(env)
    apply_pretrained_actor(free, path, init_std=0.3, freeze_normalizer=False)
    _ppo_stats_update(free, env)
    free.alg.actor.eval()
    assert (_act(free.alg.actor, obs) - ref).abs().max() > 1e-3


@torch.no_grad()
def test_normaliser_folded_into_first_layer(setup):
    _, actor, path, env, obs = setup
    runner = _runner(env, PolicyCfg(obs_normalization=False))
    apply_pretrained_actor(runner, path, init_std=0.5)
    ref = P.act(actor, obs)
    _ppo_stats_update(runner, env)
    runner.alg.actor.eval()
    torch.testing.assert_close(_act(runner.alg.actor, obs), ref, rtol=1e-5, atol=1e-5)


def test_mismatches_are_refused(setup, tmp_path):
    _, _, path, env, _ = setup
    with pytest.raises(ValueError, match=r"actor_state_dict.*mlp\.0\.bias.*\(512,\).*\(256,\)"):
        apply_pretrained_actor(_runner(env, PolicyCfg(actor_hidden_dims=(256, 128))), path, init_std=0.3)
    ckpt = torch.load(path, weights_only=True)
    runner = _runner(env)
    cfg = EnvCfg()
    cfg.observations.joint_vel_scale = 0.1
    fake = types.SimpleNamespace(env=types.SimpleNamespace(cfg=cfg, num_actions=19), alg=runner.alg)
    with pytest.raises(ValueError, match="observation_cfg.*joint_vel_scale"):
        check_compatible(ckpt, fake, source=path)
    for field, value, match in (
        ("format_version", 99, "format_version"),
        ("format", "other", "field 'format'"),
        ("joint_names", list(reversed(robot.JOINT_NAMES)), "joint_names"),
    ):
        bad = copy.deepcopy(ckpt)
        bad[field] = value
        p = tmp_path / f"{field}.pt"
        torch.save(bad, p)
        with pytest.raises(ValueError, match=match) as exc:
            apply_pretrained_actor(runner, p, init_std=0.3)
        assert str(p) in str(exc.value)
    with pytest.raises(ValueError, match="init_std"):
        apply_pretrained_actor(runner, path, init_std=0.0)
