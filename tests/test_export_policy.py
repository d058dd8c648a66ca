"""Policy export: ONNX (onnxruntime) and TorchScript equal the torch actor on raw observations, normalisation
included; the sidecar (version 2) round-trips as strict JSON and states the formulas, training distribution, sim
settings, frames and PPO update count; a version-1 sidecar loads with a warning and upgrades from the run's
config.json; a checkpoint that is not a warploco policy is a clear error, nothing written."""

from __future__ import annotations

import dataclasses
import json
import logging

import numpy as np
import pytest
import torch
from ckpt_helpers import write_untrained_checkpoint
from tensordict import TensorDict

from warploco import robot
from warploco.config import EnvCfg, to_dict
from warploco.export import policy as pol
from warploco.kernels import observations
from warploco.rl import checkpoint as ck
from warploco.rl.config import PolicyCfg, RunnerCfg
from warploco.rl.presets import TrainCfg


def _cfg() -> TrainCfg:
    env = EnvCfg()
    env.control.action_scale = 0.3
    env.observations.joint_vel_scale = 0.07
    return TrainCfg(preset="test", env=env, runner=RunnerCfg(policy=PolicyCfg(actor_hidden_dims=(32, 16))), num_envs=8)


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    """A checkpoint as OnPolicyRunner.save writes it, with a 'trained' normaliser (non-trivial mean/std)."""
    torch.manual_seed(0)
    cfg = _cfg()
    # iter: rsl-rl's counter, one behind the PPO updates in a chunked run
    path = tmp_path_factory.mktemp("ckpt") / "model_42.pt"
    return write_untrained_checkpoint(path, cfg, iteration=42, meta_extra={"state": {"updates": 43}})


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory):
    return pol.export_policy(checkpoint, tmp_path_factory.mktemp("export") / "policy.onnx")


def test_models_equal_torch_actor(checkpoint, exported):
    import onnxruntime as ort

    actor = ck.build_actor(ck.load_checkpoint(checkpoint))
    rng = np.random.default_rng(1)
    obs = rng.normal(scale=3.0, size=(64, observations.POLICY_OBS_DIM)).astype(np.float32)
    with torch.no_grad():
        want = actor(TensorDict({"policy": torch.from_numpy(obs)}, batch_size=[64])).numpy()
        # the normaliser matters: without it the outputs differ
        raw = actor.mlp(torch.from_numpy(obs)).numpy()
    assert np.abs(raw - want).max() > 1e-2
    sess = ort.InferenceSession(str(exported.onnx), providers=["CPUExecutionProvider"])
    assert [i.name for i in sess.get_inputs()] == ["obs"] and [o.name for o in sess.get_outputs()] == ["actions"]
    got_onnx = sess.run(None, {"obs": obs})[0]
    assert got_onnx.shape == (64, robot.NUM_JOINTS)
    assert np.abs(got_onnx - want).max() < 1e-5
    assert np.abs(sess.run(None, {"obs": obs[:1]})[0] - want[:1]).max() < 1e-5  # any batch size
    jit = torch.jit.load(str(exported.torchscript))
    with torch.no_grad():
        got_jit = jit(torch.from_numpy(obs)).numpy()
    assert np.abs(got_jit - want).max() < 1e-5


def test_sidecar_round_trips_and_describes_the_env(exported):
    spec = pol.load_policy_spec(exported.sidecar)
    assert spec.to_json() == exported.sidecar.read_text()
    assert spec == pol.load_policy_spec(exported.sidecar)
    assert spec.iteration == 43 and spec.checkpoint == "model_42.pt"  # PPO updates, not rsl-rl's iter
    assert spec.joint_names == list(robot.JOINT_NAMES)
    assert spec.action_scale == pytest.approx(0.3) and spec.control_rate_hz == pytest.approx(50.0)
    assert spec.kp == robot.H1.joint_array("kp").tolist() and spec.kd == robot.H1.joint_array("kd").tolist()
    assert spec.default_joint_pos == robot.H1.default_joint_pos.tolist()
    assert spec.obs_dim == observations.POLICY_OBS_DIM and len(spec.obs_scale) == spec.obs_dim
    blocks = {b["name"]: b for b in spec.obs_layout}
    jv = blocks["joint_vel"]
    assert spec.obs_scale[jv["start"] : jv["stop"]] == pytest.approx([0.07] * robot.NUM_JOINTS)
    jp = blocks["joint_pos"]
    assert spec.obs_offset[jp["start"] : jp["stop"]] == spec.default_joint_pos
    assert spec.command_layout == {"lin_vel": [0, 2], "yaw_rate": [2, 3], "left_hand": [3, 6], "right_hand": [6, 9]}
    assert spec.obs_normalization_in_model


def test_bad_sidecar(tmp_path, exported):
    data = json.loads(exported.sidecar.read_text())
    data["format_version"] = 9
    bad = tmp_path / "bad.json"
    bad.write_text(json.dumps(data))
    with pytest.raises(ValueError, match=r"bad\.json: field 'format_version': expected 2, got 9"):
        pol.load_policy_spec(bad)


def test_not_a_warploco_checkpoint(tmp_path, checkpoint):
    other = tmp_path / "rsl_rl_plain.pt"
    data = torch.load(checkpoint, weights_only=False)
    data["infos"] = {}
    torch.save(data, other)
    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"\x00not a checkpoint")
    out = tmp_path / "out" / "policy.onnx"
    with pytest.raises(ValueError, match=r"rsl_rl_plain\.pt: not a warploco policy checkpoint"):
        pol.export_policy(other, out)
    with pytest.raises(ValueError, match=r"junk\.pt: not a torch checkpoint"):
        pol.export_policy(junk, out)
    with pytest.raises(ValueError, match="expected an .onnx file"):
        pol.export_policy(checkpoint, tmp_path / "out" / "policy.bin")
    assert not out.parent.exists() or list(out.parent.iterdir()) == []


def test_sidecar_v2_states_formulas_distribution_sim_frames(exported):
    json.loads(exported.sidecar.read_text(), parse_constant=lambda c: pytest.fail(f"bare JSON token {c}"))
    spec = pol.load_policy_spec(exported.sidecar)
    assert spec.format_version == 2 and spec.obs_formula == pol.OBS_FORMULA
    assert "clip((x[i] - obs_offset[i]) * obs_scale[i]" in spec.obs_formula
    blocks = {b["name"]: b for b in spec.obs_layout}
    # the offset subtracts the default pose: the description must not ask for it a second time
    assert "minus" not in blocks["joint_pos"]["description"]
    assert "do not subtract the default pose yourself" in blocks["joint_pos"]["description"]
    c = spec.control
    assert "q* = default_joint_pos + action_scale * a" in c["pd_target"]
    assert "every physics step (decimation 4 at dt 0.005 s)" in c["torque_update"]
    assert c["last_action_at_start"].startswith("0") and "deterministic mean" in c["action"]
    t = spec.training
    env = _cfg().env
    assert t["seed"] == env.seed
    assert t["command_ranges"]["lin_vel_x"] == list(env.commands.lin_vel_x)
    assert t["command_ranges"]["yaw_rate"] == list(env.commands.yaw_rate)
    h = t["hand_goals"]
    assert h["source"].startswith("default reachable set") and h["count"] == env.commands.num_hand_targets
    assert all(lo <= mu <= hi for lo, mu, hi in zip(h["min"], h["mean"], h["max"], strict=True))
    s = spec.sim
    assert s["timestep_s"] == 0.005 and s["iterations"] == env.sim.solver_iterations and s["solver"] == "mjSOL_NEWTON"
    assert s["joint_damping"] == [robot.H1.joint_damping] * robot.NUM_JOINTS
    assert s["joint_armature"] == [robot.H1.joint_armature] * robot.NUM_JOINTS
    assert s["collisions"]["leg_collisions"] is env.sim.leg_collisions
    assert "torso_link" in spec.frames["imu_site"] and "world z" in spec.frames["yaw_rate"]


def test_strict_json_writes_null_for_nan():
    text = pol.strict_json({"a": float("nan"), "b": [1.0, float("inf")], "c": np.float32(2.5)})
    assert json.loads(text, parse_constant=lambda c: pytest.fail(c)) == {"a": None, "b": [1.0, None], "c": 2.5}


def _v1_of(spec: pol.PolicySpec) -> dict:
    """What version 1 wrote: no v2 fields, rsl-rl's iter, "minus the default pose" in joint_pos."""
    d = dataclasses.asdict(spec)
    for k in ("obs_formula", "control", "training", "sim", "frames", "env_cfg", "upgraded_from"):
        d.pop(k)
    d["format_version"], d["iteration"] = 1, 42
    return d


def test_v1_sidecar_loads_with_a_warning_and_upgrades(tmp_path, exported, caplog):
    spec = pol.load_policy_spec(exported.sidecar)
    v1 = tmp_path / "policy_v1.json"
    v1.write_text(json.dumps(_v1_of(spec)))
    with caplog.at_level(logging.WARNING):
        old = pol.load_policy_spec(v1)
    assert old.format_version == 1 and old.sim is None and "upgrade_sidecar" in caplog.text
    cfg = _cfg()
    config = {"train": to_dict(cfg), "seed": cfg.env.seed}
    up = pol.upgrade_sidecar(v1, config)
    assert up["format_version"] == 2 and up["iteration"] == 42  # from the name model_42.pt
    assert up["upgraded_from"]["iteration_v1"] == 42
    out = tmp_path / "policy_v2.json"
    out.write_text(pol.strict_json(up))
    new = pol.load_policy_spec(out)
    assert new.sim == spec.sim and new.training == spec.training and new.obs_scale == spec.obs_scale
    assert new.env_cfg == spec.env_cfg == to_dict(cfg.env)
    # another run's config (other joint-velocity scale) is refused, naming the field
    other = TrainCfg(preset="test", env=EnvCfg(), runner=cfg.runner, num_envs=8)
    with pytest.raises(ValueError, match=r"policy_v1\.json: field 'obs_scale' differs from the env config"):
        pol.upgrade_sidecar(v1, {"train": to_dict(other)})
    with pytest.raises(ValueError, match=r"field 'format_version': expected 1 to upgrade"):
        pol.upgrade_sidecar(out, config)
    with pytest.raises(ValueError, match=r"field 'train.env'"):
        pol.upgrade_sidecar(v1, {"seed": 0})
