"""Policy export: ONNX (onnxruntime) and TorchScript equal the torch actor on raw observations, normalisation
included; the sidecar round-trips; a checkpoint that is not a warploco policy is a clear error, nothing written."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from tensordict import TensorDict

from warploco import robot
from warploco.config import EnvCfg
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
    actor = ck.make_actor(cfg.runner)
    norm = actor.obs_normalizer
    with torch.no_grad():
        norm._mean.copy_(torch.randn_like(norm._mean))
        norm._std.copy_(torch.rand_like(norm._std) * 2 + 0.1)
        norm._var.copy_(norm._std**2)
        norm.count.fill_(1000)
    data = {
        "actor_state_dict": actor.state_dict(),
        "critic_state_dict": {},
        "optimizer_state_dict": {},
        "iter": 42,
        "infos": {"warploco": ck.make_meta(cfg)},
    }
    path = tmp_path_factory.mktemp("ckpt") / "model_42.pt"
    torch.save(data, path)
    return path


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
    assert spec.iteration == 42 and spec.checkpoint == "model_42.pt"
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
    with pytest.raises(ValueError, match=r"bad\.json: field 'format_version': expected 1, got 9"):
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
