"""warploco.rl.gait against scripted gaits with known step frequency, stride, clearance, double support
and arm swing; a shuffling and a stiff-armed gait told apart; the joint-angle distance and the prior."""

import json
import math

import numpy as np
import pytest

from warploco.rl import gait as G
from warploco.robot import JOINT_NAMES

FPS = 50.0
J = {n: i for i, n in enumerate(JOINT_NAMES)}


def scripted(
    *,
    step_hz=1.8,
    stride=0.6,
    clearance=0.08,
    double_support=0.2,
    arm_amp=0.3,
    arm="opposite",
    hip_amp=0.35,
    seconds=8.0,
    yaw=0.4,
    z0=0.015,
):
    """A walking gait along heading ``yaw``: each foot is down for a fraction 0.5 + ds / 2 of the stride
    (touchdown at phase 0), swings forward by ``stride`` on a cosine ramp and rises ``clearance * sin``;
    the pelvis moves at stride / period. Hip pitch follows its foot's phase; each shoulder pitch follows
    the opposite hip (``arm="opposite"``), the same-side hip (``"same"``) or stays still (``"stiff"``)."""
    period = 2.0 / step_hz
    beta = 0.5 + double_support / 2
    t = np.arange(int(seconds * FPS)) / FPS
    fwd = np.array([math.cos(yaw), math.sin(yaw)])
    left = np.array([-math.sin(yaw), math.cos(yaw)])
    feet = np.zeros((len(t), 2, 3))
    contact = np.zeros((len(t), 2), bool)
    q = np.zeros((len(t), 19))
    for k, shift in enumerate((0.0, 0.5)):
        x = t / period + shift
        cycle, phase = np.floor(x), x % 1.0
        stance = phase < beta
        u = np.clip((phase - beta) / (1 - beta), 0, 1)
        along = stride * (cycle + np.where(stance, 0.0, (1 - np.cos(np.pi * u)) / 2)) - stride * shift
        height = np.where(stance, 0.0, clearance * np.sin(np.pi * u))
        side = 0.1 if k == 0 else -0.1
        feet[:, k, :2] = along[:, None] * fwd + side * left
        feet[:, k, 2] = z0 + height
        contact[:, k] = stance
        q[:, J[("left", "right")[k] + "_hip_pitch"]] = hip_amp * np.cos(2 * np.pi * phase)
        q[:, J[("left", "right")[k] + "_knee"]] = 0.3 + 0.3 * np.sin(2 * np.pi * phase)
    for k, s in enumerate(("left", "right")):
        hip = q[:, J[("right", "left")[k] + "_hip_pitch"] if arm == "opposite" else J[s + "_hip_pitch"]]
        q[:, J[s + "_shoulder_pitch"]] = 0.0 if arm == "stiff" else arm_amp / hip_amp * hip
        q[:, J[s + "_elbow"]] = 0.3
    speed = stride / period
    root = np.zeros((len(t), 3))
    root[:, :2] = (speed * t - stride / 4)[:, None] * fwd
    root[:, 2] = 0.98
    quat = np.tile([math.cos(yaw / 2), 0, 0, math.sin(yaw / 2)], (len(t), 1))
    return G.GaitSeries(label="scripted", fps=FPS, root_pos=root, root_quat=quat, q=q, foot_pos=feet, contact=contact)


def _mean(sts, key):
    return float(np.mean([s[key] for s in sts]))


def test_human_like_scripted_gait_is_recovered_with_given_contacts():
    s = scripted()
    sts = G.strides(s)
    assert len(sts) >= 10 and {x["foot"] for x in sts} == {0, 1}
    assert _mean(sts, "step_freq") == pytest.approx(1.8, rel=0.01)
    assert _mean(sts, "stride_len") == pytest.approx(0.6, abs=0.005)
    assert _mean(sts, "speed") == pytest.approx(0.54, rel=0.01)
    assert abs(_mean(sts, "lateral")) < 0.01
    assert _mean(sts, "clearance") == pytest.approx(0.08, abs=0.002)
    assert _mean(sts, "double_support") == pytest.approx(0.2, abs=0.01)
    assert _mean(sts, "arm_amp") == pytest.approx(0.3, rel=0.05)
    assert abs(G._circ_mean_deg([x["arm_phase"] for x in sts])) < 8.0


def test_kinematic_contacts_recover_the_gait_from_foot_trajectories():
    s = scripted(step_hz=1.6, stride=0.8, clearance=0.1, double_support=0.3)
    c = G.kinematic_contacts(s.foot_pos, FPS)
    assert (c == s.contact).mean() > 0.93
    sts = G.strides(s, contact=c)
    assert _mean(sts, "step_freq") == pytest.approx(1.6, rel=0.02)
    assert _mean(sts, "stride_len") == pytest.approx(0.8, abs=0.01)
    assert _mean(sts, "clearance") == pytest.approx(0.1, abs=0.003)
    assert _mean(sts, "double_support") == pytest.approx(0.3, abs=0.06)


def test_shuffling_and_stiff_armed_gaits_are_told_apart():
    human = G.strides(scripted())
    shuffle = G.strides(scripted(stride=0.08, clearance=0.004))
    assert _mean(shuffle, "clearance") < 0.01 < 0.07 < _mean(human, "clearance")
    assert _mean(shuffle, "stride_len") < 0.1 < 0.5 < _mean(human, "stride_len")
    stiff = G.strides(scripted(arm="stiff"))
    assert _mean(stiff, "arm_amp") < G.MIN_ARM_AMP < _mean(human, "arm_amp")
    assert all(math.isnan(x["arm_phase"]) for x in stiff)
    same_side = G.strides(scripted(arm="same"))
    assert abs(abs(G._circ_mean_deg([x["arm_phase"] for x in same_side])) - 180.0) < 8.0
    # the binned table: human in its speed bin only; the stiff-armed one has no defined arm phase there
    rows = G.bin_measures([scripted()], reference=[scripted()])
    full = [r for r in rows if r["strides"]]
    assert len(full) == 1 and full[0]["speed_lo"] <= 0.54 < full[0]["speed_hi"]
    assert full[0]["joint_w1"] == 0.0 and full[0]["arm_phase_defined"] == 1.0
    assert all(math.isnan(r["step_freq"]) and math.isnan(r["joint_w1"]) for r in rows if not r["strides"])
    stiff_row = next(r for r in G.bin_measures([scripted(arm="stiff")], reference=[scripted()]) if r["strides"])
    assert math.isnan(stiff_row["arm_phase"]) and stiff_row["arm_phase_defined"] == 0.0
    assert stiff_row["joint_w1"] > 0.005
    # shuffling at the human's speed (same period, tiny stride -> slower): compare at matched speed bins
    pose = G.pose_baseline_rows(np.zeros(19), None, reference=[scripted()])
    assert next(r for r in pose if r["speed_lo"] == full[0]["speed_lo"])["joint_w1"] > stiff_row["joint_w1"]


def test_wasserstein_distance_known_values():
    rng = np.random.default_rng(0)
    a = rng.normal(size=500)
    assert G.wasserstein_1d(a, a) == 0.0
    assert G.wasserstein_1d(a, rng.permutation(a)) == 0.0
    assert G.wasserstein_1d(a, a + 0.3) == pytest.approx(0.3, abs=1e-12)
    assert G.wasserstein_1d([0.0, 1.0], [0.0, 0.5, 1.0]) == pytest.approx(1 / 6)
    assert G.wasserstein_1d([0.0], [2.0, 4.0]) == pytest.approx(3.0)
    d = [G.joint_distance(np.tile(a[:, None], 19), np.tile(a[:, None], 19) + s) for s in (0.0, 0.1, 0.2, 0.4)]
    assert d[0] == 0.0 and d == sorted(d) and d[3] == pytest.approx(0.4)
    assert math.isnan(G.wasserstein_1d([], [1.0]))


def test_leave_one_out_spread_of_a_reference_set():
    same = [scripted(), scripted()]
    assert G.leave_one_out_w1(same)[0] == 0.0  # identical clips: no spread
    mixed = [scripted(hip_amp=0.35), scripted(hip_amp=0.45)]
    loo = G.leave_one_out_w1(mixed)
    assert loo[0] > 0.0 and all(math.isnan(x) for x in loo[1:])  # one bin has strides of both; others none
    assert math.isnan(G.leave_one_out_w1([scripted()])[0])  # one series: no spread


def test_prior_phi_equals_the_kernel():
    import warp as wp

    from warploco.config import PriorCfg
    from warploco.kernels import prior as P

    rng = np.random.default_rng(1)
    cfg = PriorCfg(sigma=0.7, joint_weight=1.0, ee_weight=0.5, max_frames=64)
    lib_q, lib_ee = rng.normal(0, 0.3, (200, 19)), rng.normal(0, 0.3, (200, 4, 3))
    library = P.prior_library(lib_q, lib_ee, cfg)
    q, ee = rng.normal(0, 0.3, (16, 19)), rng.normal(0, 0.3, (16, 4, 3))
    kept = np.unique(np.linspace(0, 199, 64).round().astype(int))[[0, 9, 30, 63]]  # rows prior_library keeps
    q[:4], ee[:4] = lib_q[kept], lib_ee[kept]  # phi = 1
    host = G.prior_phi(q, ee, library, cfg)
    dev = wp.get_device("cpu")
    phi = wp.zeros(16, dtype=wp.float32, device=dev)
    feat = wp.array(P.library_features(q, ee, cfg.joint_weight, cfg.ee_weight), dtype=wp.float32, device=dev)
    P.motion_prior(feat, wp.array(library, dtype=wp.float32, device=dev), cfg.sigma, phi)
    np.testing.assert_allclose(host, phi.numpy(), rtol=1e-4, atol=1e-6)
    np.testing.assert_allclose(host[:4], 1.0, atol=1e-5)
    assert host[4:].max() < 0.99


def test_rollout_and_library_sources_agree(tmp_path):
    """A rollout recorded from a clip's states gives the clip's foot sites and end effectors."""
    from warploco import robot
    from warploco import rotations as rot
    from warploco.export.rollout import load_rollout, write_rollout
    from warploco.imitation.motion_lib import MotionLibrary

    t = np.arange(40) / FPS
    pos = np.stack([0.5 * t, 0 * t, np.full_like(t, robot.standing_height())], -1)
    quat = rot.axis_angle_to_quat(np.stack([0 * t, 0 * t, 0.4 + 0.3 * t], -1))
    q = robot.H1.default_joint_pos + 0.2 * np.sin(2 * np.pi * 1.2 * t[:, None] + np.arange(19))
    lib = MotionLibrary.from_trajectories(fps=FPS, clip_names=["c"], clip_sources=["c.npz"], clip_length=[40],
                                          q=q, root_pos=pos, root_quat=quat)  # fmt: skip
    qpos, qvel = lib.qpos_qvel(np.arange(40))
    path = write_rollout(tmp_path / "r.npz", qpos=qpos[:, None], qvel=qvel[:, None], command=np.zeros((40, 1, 9)),
                         action=np.zeros((40, 1, 19)), done=np.zeros((40, 1), bool), env_ids=[0], fps=FPS)  # fmt: skip
    (rs,) = G.series_from_rollout(load_rollout(path))
    (ls,) = G.series_from_motion_library(lib)
    np.testing.assert_allclose(rs.foot_pos, ls.foot_pos, atol=1e-4)
    np.testing.assert_allclose(rs.ee_pos_h, ls.ee_pos_h, atol=1e-4)
    np.testing.assert_allclose(rs.q, ls.q, atol=1e-12)
    (mj,) = G.series_from_rollout(load_rollout(path), contacts="mujoco", contact_max_dist=0.05)
    assert mj.contact is not None and mj.contact.shape == (40, 2)
    done = np.zeros((40, 1), bool)
    done[19] = True  # episode split: frames 0..19 and 20..39
    path2 = write_rollout(tmp_path / "r2.npz", qpos=qpos[:, None], qvel=qvel[:, None], command=np.zeros((40, 1, 9)),
                          action=np.zeros((40, 1, 19)), done=done, env_ids=[0], fps=FPS)  # fmt: skip
    assert [s.num_frames for s in G.series_from_rollout(load_rollout(path2))] == [20, 20]
    # the table script on these files: strict JSON, one row per (source, bin), the baseline row
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "experiments"))
    import gait_table

    lib.save(tmp_path / "lib.npz")
    out = tmp_path / "gait.json"
    gait_table.main(["--rollout", f"arm={path}", "--motions", str(tmp_path / "lib.npz"), "--out", str(out)])
    res = json.loads(out.read_text(), parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))
    assert [r["row"] for r in res["rows"]] == ["arm"] * 3 + ["human_clips"] * 3 + ["default_pose"] * 3
    assert all(r["joint_w1"] is None or r["joint_w1"] >= 0 for r in res["rows"])
    with pytest.raises(SystemExit):
        gait_table.main(["--rollout", str(tmp_path / "missing.npz"), "--motions", str(tmp_path / "lib.npz"),
                         "--out", str(out)])  # fmt: skip


def test_bad_input_names_the_field():
    s = scripted()
    with pytest.raises(G.GaitError, match="foot_pos"):
        G.GaitSeries(label="x", fps=FPS, root_pos=s.root_pos, root_quat=s.root_quat, q=s.q, foot_pos=s.foot_pos[:, :1])
    with pytest.raises(G.GaitError, match="speed bin edges"):
        G.bin_measures([s], edges=(0.5, 0.3))
    with pytest.raises(G.GaitError, match="contacts"):
        G.series_from_rollout(None, contacts="magic")
