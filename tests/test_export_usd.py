"""USD export: time samples per frame, body transforms equal C MuJoCo FK, goal prims, determinism, bad input."""

from __future__ import annotations

import mujoco
import numpy as np
import pytest
from pxr import Gf, Usd, UsdGeom
from test_export_rollout import stepped_rollout

from warploco import robot
from warploco.export import rollout as ro
from warploco.export import usd

T, E = 20, 3


@pytest.fixture(scope="module")
def rollout_file(tmp_path_factory):
    return ro.write_rollout(tmp_path_factory.mktemp("usd") / "r.npz", **stepped_rollout(T, E, seed=1))


def _env_offset(stage, env_path):
    return np.array(
        UsdGeom.Xformable(stage.GetPrimAtPath(env_path)).ComputeLocalToWorldTransform(0).ExtractTranslation()
    )


@pytest.mark.parametrize("ext", ["usda", "usdc"])
def test_stage_matches_mujoco_fk(tmp_path, rollout_file, ext):
    out = usd.export_usd(rollout_file, tmp_path / f"r.{ext}", cfg=usd.UsdExportCfg(spacing=2.5))
    stage = Usd.Stage.Open(str(out))
    assert stage.GetStartTimeCode() == 0 and stage.GetEndTimeCode() == T - 1
    assert stage.GetTimeCodesPerSecond() == 50.0
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.z and UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == "/World"
    assert stage.GetPrimAtPath("/World/ground").IsA(UsdGeom.Mesh)
    r = ro.load_rollout(rollout_file)
    m = ro.default_model()
    d = mujoco.MjData(m)
    for k, env_id in enumerate(r.env_ids):
        env_path = f"/World/env_{env_id}"
        np.testing.assert_allclose(_env_offset(stage, env_path), [0.0, 2.5 * k, 0.0])
        for name in robot.H1.body_names:  # the asset's prim names are kept
            prim = stage.GetPrimAtPath(f"{env_path}/h1/{name}")
            assert prim, name
            assert prim.GetAttribute("xformOp:translate").GetNumTimeSamples() == T
            assert prim.GetAttribute("xformOp:orient").GetNumTimeSamples() == T
        for t in (0, 7, T - 1):
            d.qpos[:] = r.qpos[t, k]
            mujoco.mj_kinematics(m, d)
            for b, name in enumerate(robot.H1.body_names):
                xf = UsdGeom.Xformable(stage.GetPrimAtPath(f"{env_path}/h1/{name}"))
                mat = xf.ComputeLocalToWorldTransform(Usd.TimeCode(t))
                pos = np.array(mat.ExtractTranslation()) - [0.0, 2.5 * k, 0.0]
                assert np.abs(pos - d.xpos[b + 1]).max() < 1e-5, (t, name)
                for axis in range(3):  # body axes in the world
                    e = Gf.Vec3d(*np.eye(3)[axis])
                    got = np.array(mat.TransformDir(e))
                    want = d.xmat[b + 1].reshape(3, 3)[:, axis]
                    assert np.abs(got - want).max() < 1e-6, (t, name, axis)


def test_goal_prims_present_and_animated(tmp_path, rollout_file):
    stage = Usd.Stage.Open(str(usd.export_usd(rollout_file, tmp_path / "r.usda", envs=[2, 0])))
    r = ro.load_rollout(rollout_file)
    assert [p.GetName() for p in stage.GetPrimAtPath("/World").GetChildren()] == ["ground", "env_6", "env_0"]
    for k, c in enumerate((2, 0)):
        goals = f"/World/env_{r.env_ids[c]}/goals"
        for h, name in enumerate(usd.HAND_TARGET_PRIMS):
            s = stage.GetPrimAtPath(f"{goals}/{name}")
            assert s.IsA(UsdGeom.Sphere)
            assert s.GetAttribute("xformOp:translate").GetNumTimeSamples() == T
            for t in (0, 11):
                p = np.array(UsdGeom.Xformable(s).ComputeLocalToWorldTransform(t).ExtractTranslation())
                np.testing.assert_allclose(p - [0.0, 2.0 * k, 0.0], r.hand_target_w[t, c, h], atol=1e-9)
        arrow = stage.GetPrimAtPath(f"{goals}/{usd.VELOCITY_PRIM}")
        assert arrow.GetChild("shaft").IsA(UsdGeom.Cylinder) and arrow.GetChild("head").IsA(UsdGeom.Cone)
        assert arrow.GetAttribute("xformOp:orient").GetNumTimeSamples() == T
        yaw_rate = arrow.GetAttribute("warploco:yawRateCommand")
        for t in (3, 9):
            assert yaw_rate.Get(t) == pytest.approx(r.command[t, c, 2])
            # the arrow's x axis points along the commanded velocity, rotated to the world
            q = r.qpos[t, c, 3:7]
            yaw = np.arctan2(2 * (q[1] * q[2] + q[0] * q[3]), 1 - 2 * (q[2] ** 2 + q[3] ** 2))
            v = r.command[t, c, :2]
            vw = np.array([np.cos(yaw) * v[0] - np.sin(yaw) * v[1], np.sin(yaw) * v[0] + np.cos(yaw) * v[1], 0])
            mat = UsdGeom.Xformable(arrow).ComputeLocalToWorldTransform(t)
            np.testing.assert_allclose(np.array(mat.TransformDir(Gf.Vec3d(1, 0, 0))), vw, atol=1e-9)
        # the hand targets and the arrow move over time
        s = stage.GetPrimAtPath(f"{goals}/left_hand_target").GetAttribute("xformOp:translate")
        assert s.Get(0) != s.Get(T - 1)


def test_writing_twice_is_byte_identical(tmp_path, rollout_file):
    for ext in ("usda", "usdc"):
        a = usd.export_usd(rollout_file, tmp_path / f"a.{ext}").read_bytes()
        b = usd.export_usd(rollout_file, tmp_path / f"a.{ext}").read_bytes()
        assert a == b
    flat = usd.export_usd(rollout_file, tmp_path / "flat.usda", cfg=usd.UsdExportCfg(flatten=True))
    assert b"references" not in flat.read_bytes()  # self-contained
    stage = Usd.Stage.Open(str(flat))
    assert stage.GetPrimAtPath("/World/env_0/h1/pelvis").GetAttribute("xformOp:translate").GetNumTimeSamples() == T
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.usda", "a.usdc", "flat.usda"]  # no temp files left


def test_bad_input_leaves_no_output(tmp_path, rollout_file):
    with np.load(rollout_file) as z:
        data = {k: z[k] for k in z.files}
    cases = {
        "version.npz": dict(data, format_version=np.int64(7)),
        "bodies.npz": dict(
            data,
            body_names=data["body_names"][:-1],
            body_pos=data["body_pos"][:, :, :-1],
            body_quat=data["body_quat"][:, :, :-1],
        ),
    }
    for name, arrays in cases.items():
        np.savez(tmp_path / name, **arrays)
    out = tmp_path / "out" / "r.usda"
    with pytest.raises(ro.RolloutError, match=r"version\.npz: field 'format_version': expected 1, got 7"):
        usd.export_usd(tmp_path / "version.npz", out)
    with pytest.raises(ro.RolloutError, match=r"bodies\.npz: field 'body_names': missing bodies right_elbow_link"):
        usd.export_usd(tmp_path / "bodies.npz", out)
    with pytest.raises(ValueError, match="envs \\[5\\]"):
        usd.export_usd(rollout_file, out, envs=[5])
    with pytest.raises(ValueError, match="expected a .usd, .usda or .usdc"):
        usd.export_usd(rollout_file, tmp_path / "out" / "r.txt")
    assert not out.parent.exists() or list(out.parent.iterdir()) == []
