"""DeployedPolicy: the ONNX + sidecar path equals the checkpoint path on the same observations; the deployer's
observation formula (sidecar alone) equals the env's policy observation; every bad input is one clear error
line naming the file and the field."""

from __future__ import annotations

import dataclasses
import json

import numpy as np
import pytest
import torch
from ckpt_helpers import write_untrained_checkpoint

from warploco import robot
from warploco.config import EnvCfg
from warploco.export import policy as pol
from warploco.export.deployed import DeployedPolicy, check_spec, observation
from warploco.kernels import observations
from warploco.rl.config import PolicyCfg, RunnerCfg
from warploco.rl.presets import TrainCfg


def _env_cfg() -> EnvCfg:
    env = EnvCfg()
    env.observations.joint_vel_scale = 0.07  # non-default scales: the sidecar must carry them
    env.observations.ang_vel_scale = 0.3
    env.prior.reference = "standing_pose"
    return env


@pytest.fixture(scope="module")
def checkpoint(tmp_path_factory):
    torch.manual_seed(0)
    cfg = TrainCfg(
        preset="test", env=_env_cfg(), runner=RunnerCfg(policy=PolicyCfg(actor_hidden_dims=(32, 16))), num_envs=8
    )
    return write_untrained_checkpoint(tmp_path_factory.mktemp("ckpt") / "model_7.pt", cfg, iteration=7)


@pytest.fixture(scope="module")
def exported(checkpoint, tmp_path_factory):
    return pol.export_policy(checkpoint, tmp_path_factory.mktemp("export") / "policy.onnx")


def test_onnx_equals_checkpoint(checkpoint, exported):
    a = DeployedPolicy.from_onnx(exported.onnx)
    b = DeployedPolicy.from_checkpoint(checkpoint)
    assert a.spec == b.spec  # one spec, whichever source
    rng = np.random.default_rng(0)
    obs = rng.normal(scale=2.0, size=(33, observations.POLICY_OBS_DIM)).astype(np.float32)
    ya, yb = a.act(obs), b.act(obs)
    assert ya.shape == (33, robot.NUM_JOINTS) and ya.dtype == np.float32
    assert np.abs(ya - yb).max() < 1e-5
    assert np.abs(ya).max() > 1e-3  # not a trivially zero policy
    with pytest.raises(ValueError, match=r"act: obs has shape \(3, 71\), expected \(B, 72\)"):
        a.act(obs[:3, :71])


def test_observation_formula_equals_env(checkpoint):
    from warploco.envs.h1_goal import H1GoalEnv, wp

    spec = DeployedPolicy.from_checkpoint(checkpoint).spec
    env = H1GoalEnv(_env_cfg(), num_envs=3, device="cpu")
    rng = np.random.default_rng(1)
    qadr, dadr = env.qpos_adr.numpy(), env.dof_adr.numpy()
    checked = 0
    for _ in range(3):
        env.step(torch.as_tensor(rng.normal(scale=0.5, size=(3, robot.NUM_JOINTS)), dtype=torch.float32))
        qpos, qvel = env.data.qpos.numpy().astype(np.float64), env.data.qvel.numpy().astype(np.float64)
        q = qpos[:, 3:7] / np.linalg.norm(qpos[:, 3:7], axis=1, keepdims=True)
        w, x, y, z = q.T  # world (0, 0, -1) in the body frame: -(third row of R)
        grav = -np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], axis=1)
        got = observation(
            spec,
            base_ang_vel=qvel[:, 3:6],
            projected_gravity=grav,
            joint_pos=qpos[:, qadr],
            joint_vel=qvel[:, dadr],
            last_action=env.last_action.numpy(),
            command=env.command.numpy(),
        )
        want = env.obs_policy.numpy()
        assert np.abs(got - want).max() < 1e-5
        # a deployer who subtracts the default pose a second time is off by it
        twice = observation(
            spec,
            qvel[:, 3:6],
            grav,
            qpos[:, qadr] - robot.H1.default_joint_pos,
            qvel[:, dadr],
            env.last_action.numpy(),
            env.command.numpy(),
        )
        assert np.abs(twice - want).max() > 0.1
        checked += 1
    assert checked == 3
    wp.synchronize()


def _one_line(exc: pytest.ExceptionInfo) -> str:
    msg = str(exc.value)
    assert "\n" not in msg
    return msg


def _write_sidecar(tmp_path, exported, name: str, **changes) -> tuple:
    """A copy of the ONNX with an edited sidecar next to it."""
    onnx = tmp_path / f"{name}.onnx"
    onnx.write_bytes(exported.onnx.read_bytes())
    data = json.loads(exported.sidecar.read_text())
    data.update(changes)
    (tmp_path / f"{name}.json").write_text(json.dumps(data))
    return onnx, data


def test_bad_inputs_are_one_clear_error(tmp_path, exported):
    # no sidecar next to the ONNX
    lone = tmp_path / "lone.onnx"
    lone.write_bytes(exported.onnx.read_bytes())
    with pytest.raises(ValueError) as e:
        DeployedPolicy.from_onnx(lone)
    assert "lone.onnx: its sidecar" in _one_line(e) and "lone.json does not exist" in str(e.value)

    spec = json.loads(exported.sidecar.read_text())
    names = list(spec["joint_names"])
    swapped = [names[1], names[0], *names[2:]]
    layout = [dict(b) for b in spec["obs_layout"]]
    layout[0], layout[1] = {**layout[1], "start": 0, "stop": 3}, {**layout[0], "start": 3, "stop": 6}
    jp = next(b for b in spec["obs_layout"] if b["name"] == "joint_pos")
    no_offset = list(spec["obs_offset"])
    no_offset[jp["start"] : jp["stop"]] = [0.0] * robot.NUM_JOINTS
    odd_scale = list(spec["obs_scale"])
    odd_scale[jp["start"] + 3] *= 2.0
    cases = {
        "robot": ({"robot": "g1"}, r"field 'robot' is 'g1', this code builds 'h1'"),
        "joints": ({"joint_names": swapped}, r"field 'joint_names'"),
        "layout": ({"obs_layout": layout}, r"field 'obs_layout'"),
        "offset": (
            {"obs_offset": no_offset},
            r"field 'obs_offset'\[9\] \(joint_pos\) is 0\.0, this code's observation layout has 0\.3",
        ),
        "scale": ({"obs_scale": odd_scale}, r"field 'obs_scale'\[9\] \(joint_pos\)"),
        "formula": ({"obs_formula": "obs = x * scale"}, r"field 'obs_formula'"),
        "input": (
            {"model_input": "x"},
            r"ONNX inputs \['obs'\] disagree with the sidecar input\.json: field 'model_input'",
        ),
        "output": ({"model_output": "a"}, r"ONNX outputs \['actions'\] disagree .*field 'model_output'"),
        "version": ({"format_version": 3}, r"field 'format_version': expected 2, got 3"),
        "dt": ({"policy_dt": 0.03}, r"field 'policy_dt' 0\.03 != physics_dt"),
    }
    for name, (changes, pattern) in cases.items():
        onnx, _ = _write_sidecar(tmp_path, exported, name, **changes)
        with pytest.raises(ValueError, match=pattern) as e:
            DeployedPolicy.from_onnx(onnx)
        msg = _one_line(e)
        assert f"{name}." in msg, msg  # names the file

    # ONNX dims that disagree with the sidecar: a (batch, 50) -> (batch, 19) graph
    import onnx
    from onnx import TensorProto, helper

    w = helper.make_tensor("w", TensorProto.FLOAT, [50, 19], np.zeros(50 * 19, np.float32))
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["obs", "w"], ["actions"])],
        "small",
        [helper.make_tensor_value_info("obs", TensorProto.FLOAT, ["batch", 50])],
        [helper.make_tensor_value_info("actions", TensorProto.FLOAT, ["batch", 19])],
        [w],
    )
    small = tmp_path / "small.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)]), small)
    (tmp_path / "small.json").write_text(exported.sidecar.read_text())
    with pytest.raises(
        ValueError, match=r"small\.onnx: ONNX input 'obs' has shape \['batch', 50\].*\(batch, 72\)"
    ) as e:
        DeployedPolicy.from_onnx(small)
    _one_line(e)

    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not onnx")
    (tmp_path / "junk.json").write_text(exported.sidecar.read_text())
    with pytest.raises(ValueError, match=r"junk\.onnx: not an ONNX model") as e:
        DeployedPolicy.from_onnx(junk)
    _one_line(e)


def test_version1_sidecar_still_drives_the_model(tmp_path, exported):
    spec = pol.load_policy_spec(exported.sidecar)
    d = dataclasses.asdict(spec)
    for k in ("obs_formula", "control", "training", "sim", "frames", "env_cfg", "upgraded_from"):
        d.pop(k)
    d["format_version"] = 1
    onnx = tmp_path / "v1.onnx"
    onnx.write_bytes(exported.onnx.read_bytes())
    (tmp_path / "v1.json").write_text(json.dumps(d))
    old = DeployedPolicy.from_onnx(onnx)
    obs = np.zeros((2, spec.obs_dim), np.float32)
    assert np.array_equal(old.act(obs), DeployedPolicy.from_onnx(exported.onnx).act(obs))
    check_spec(old.spec, "v1.json")
