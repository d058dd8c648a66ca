"""warploco/rl/robustness_warp.py (issue 19): each C MuJoCo perturbation becomes the zero-width domain
randomisation that makes it; the robustness env pushes laterally at the stated time and keeps its
observation noise through ``set_command``; the table's zero-action baseline falls."""

import math

import numpy as np
import pytest
import torch

from warploco.config import EnvCfg
from warploco.rl import engine_mujoco as em
from warploco.rl import robustness_warp as rw


def small() -> EnvCfg:
    cfg = EnvCfg()
    cfg.prior.reference = "standing_pose"
    return cfg


def test_perturbations_map_to_zero_width_ranges():
    rows = em.robustness_perturbations(push_start_s=3.0)
    nominal = rw.domain_rand_for(rows["nominal"], nominal_friction=1.0)
    assert nominal.enabled and nominal.friction == (1.0, 1.0) and nominal.mass_scale == (1.0, 1.0)
    assert nominal.push_force == (0.0, 0.0) and nominal.push_heading_angle is None and nominal.latency_steps == (0, 0)
    assert (nominal.noise_ang_vel, nominal.noise_joint_vel) == (0.0, 0.0)
    push = rw.domain_rand_for(rows["push_200N_0.3s"], nominal_friction=1.0)
    assert push.push_force == (200.0, 200.0) and push.push_duration_s == 0.3
    assert push.push_heading_angle == pytest.approx(math.pi / 2)  # the heading frame's +y, as in C MuJoCo
    assert push.push_interval_s[0] >= 1e5  # one push per episode
    right = rw.domain_rand_for(em.Perturbation(push_force=-150.0), nominal_friction=1.0)
    assert right.push_force == (150.0, 150.0) and right.push_heading_angle == pytest.approx(-math.pi / 2)
    assert rw.domain_rand_for(rows["friction_x0.5"], nominal_friction=0.8).friction == pytest.approx((0.4, 0.4))
    assert rw.domain_rand_for(rows["mass_+10%"], nominal_friction=1.0).mass_scale == pytest.approx((1.1, 1.1))
    assert rw.domain_rand_for(rows["latency_20ms"], nominal_friction=1.0).latency_steps == (1, 1)
    noisy = rw.domain_rand_for(rows["obs_noise"], nominal_friction=1.0)
    for term, field in rw.NOISE_FIELDS.items():  # uniform noise with the Gaussian's std
        assert getattr(noisy, field) == pytest.approx(math.sqrt(3.0) * em.DEFAULT_OBS_NOISE[term])
    with pytest.raises(ValueError, match="nominal_friction"):
        rw.domain_rand_for(rows["nominal"], nominal_friction=0.0)
    assert rw.nominal_friction_of(small()) == 1.0


def test_robustness_env_pushes_left_at_the_stated_step_and_noise_survives_set_command():
    n, dt = 4, small().policy_dt
    start = 0.2
    env = rw.robustness_env(small(), em.Perturbation(push_force=300.0, push_start_s=start, push_duration_s=0.1),
                            num_envs=n, horizon_steps=40, seed=1, device="cpu", nominal_friction=1.0)  # fmt: skip
    zero = torch.zeros(n, env.layout.num_actions)
    first = None
    for t in range(20):
        env.step(zero)
        f = env.data.xfrc_applied.numpy()[:, env.root_body, :3]
        if first is None and np.abs(f).max() > 0:
            first = t
            q = env.qpos[:, 3:7].numpy().astype(np.float64)
            yaw = np.arctan2(2 * (q[:, 0] * q[:, 3] + q[:, 1] * q[:, 2]), 1 - 2 * (q[:, 2] ** 2 + q[:, 3] ** 2))
            heading_y = f[:, 0] * -np.sin(yaw) + f[:, 1] * np.cos(yaw)  # the force on the heading frame's +y
            np.testing.assert_allclose(heading_y, 300.0, rtol=1e-3)
    assert first == round(start / dt)  # the step index of push_start_s, as in C MuJoCo's schedule
    cmd = torch.zeros(n, 9)
    noisy = rw.robustness_env(small(), em.Perturbation(obs_noise=dict(em.DEFAULT_OBS_NOISE)), num_envs=n,
                              horizon_steps=40, seed=1, device="cpu", nominal_friction=1.0)  # fmt: skip
    a, b = noisy.set_command(cmd)["policy"].clone(), noisy.set_command(cmd)["policy"].clone()
    assert not torch.equal(a[:, :44], b[:, :44]) and torch.equal(a[:, 44:], b[:, 44:])  # noise on the sensor terms
    quiet = rw.robustness_env(small(), em.Perturbation(), num_envs=n, horizon_steps=40, seed=1, device="cpu",
                              nominal_friction=1.0)  # fmt: skip
    assert torch.equal(quiet.set_command(cmd)["policy"], quiet.set_command(cmd)["policy"])


def test_table_rows_and_the_zero_action_baseline_falls():
    class Stand(torch.nn.Module):  # an "actor" that outputs 0: the baseline, through the policy path
        def forward(self, td):
            return torch.zeros(td["policy"].shape[0], 19)

    rows = rw.robustness_rows_warp(
        Stand(), small(), num_envs=4, horizon_s=4.0, push_start_s=1.0, settle_s=0.5, seed=1,
        perturbations={"nominal": em.Perturbation()}, device="cpu",
    )  # fmt: skip
    assert [r["name"] for r in rows] == ["nominal", "zero_action_baseline"]
    for r in rows:  # PD to the default pose does not stand for 4 s (C MuJoCo's baseline falls too)
        assert r["trials"] == 4 and r["falls"] == 4 and r["survival"] == 0.0 and r["fall_ub95"] > 0.5
    with pytest.raises(ValueError, match="motion library"):
        rw.robustness_rows_warp(Stand(), EnvCfg(), num_envs=2, horizon_s=1.0, device="cpu")
