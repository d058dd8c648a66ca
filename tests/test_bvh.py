"""imitation/bvh.py: parser + FK against hand-computed positions, rigs, rig-independence of the
retargeted motion (two rigs, one motion), bad input, and BVH clips through `retarget_files`."""

import json
import math
from pathlib import Path

import numpy as np
import pytest

from warploco.imitation import bvh, retarget, smpl

CMU = Path(__file__).resolve().parents[1] / "assets" / "motions" / "cmu"
WALK = CMU / "cmu_02_01_walk.bvh"


def _rx(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[1, 0, 0], [0, c, -s], [0, s, c]])


def _ry(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])


def _rz(a):
    c, s = math.cos(a), math.sin(a)
    return np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])


_R = {"X": _rx, "Y": _ry, "Z": _rz}


def _chain_text(order: str, angles: dict, frame_time="0.02", frames=None, extra_line=""):
    root = " ".join(f"{a}rotation" for a in order)
    vals = {"X": angles["X"], "Y": angles["Y"], "Z": angles["Z"]}
    row = "1.0 2.0 3.0 " + " ".join(" ".join(str(vals[a]) for a in order) for _ in range(3))
    n = 2 if frames is None else frames
    return (
        "HIERARCHY\nROOT Hips\n{\n\tOFFSET 0 0 0\n\tCHANNELS 6 Xposition Yposition Zposition " + root + "\n"
        "\tJOINT Knee\n\t{\n\t\tOFFSET 0 -2 0\n\t\tCHANNELS 3 " + root + "\n"
        "\t\tJOINT Ankle\n\t\t{\n\t\t\tOFFSET 0 -3 0.5\n\t\t\tCHANNELS 3 " + root + "\n"
        "\t\t\tEnd Site\n\t\t\t{\n\t\t\t\tOFFSET 0 0 1\n\t\t\t}\n\t\t}\n\t}\n}\n"
        f"MOTION\nFrames: {n}\nFrame Time: {frame_time}\n" + (row + "\n") * 2 + extra_line
    )


@pytest.mark.parametrize("order", ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"])
def test_hand_written_chain_every_channel_order(tmp_path, order):
    """Rotations compose in the listed order (R = R_first R_second R_third, degrees); positions
    are parent + parent world rotation @ OFFSET; the root's position channels replace its OFFSET."""
    angles = {"X": 30.0, "Y": -50.0, "Z": 75.0}
    b = bvh.parse_bvh(tmp_path / "c.bvh", _chain_text(order, angles))
    local = np.eye(3)
    for a in order:
        local = local @ _R[a](math.radians(angles[a]))
    w0 = local
    w1 = w0 @ local
    p0 = np.array([1.0, 2.0, 3.0])
    p1 = p0 + w0 @ np.array([0.0, -2.0, 0.0])
    p2 = p1 + w1 @ np.array([0.0, -3.0, 0.5])
    pos, world = bvh.forward_kinematics(b)
    np.testing.assert_allclose(pos[0], [p0, p1, p2], atol=1e-12)
    np.testing.assert_allclose(world[0, 2], w1 @ local, atol=1e-12)
    assert b.fps == pytest.approx(50.0) and b.end_sites[2].tolist() == [0.0, 0.0, 1.0]
    again = bvh.parse_bvh(tmp_path / "d.bvh", b.to_text())  # the writer round-trips
    np.testing.assert_allclose(bvh.forward_kinematics(again)[0], pos, atol=1e-5)


def test_rigs_map_the_same_22_joints(tmp_path):
    cg, mx = bvh.parse_bvh(WALK), bvh.parse_bvh(CMU / "cmu_131_01_start_walk_stop_3dsmax.bvh")
    assert bvh.detect_rig(cg) is bvh.CMU_CGSPEED and bvh.detect_rig(mx) is bvh.CMU_3DSMAX
    names = " ".join(bvh.LAFAN1.joints.values()).split()
    parents = {"Hips": None, "LeftUpLeg": "Hips", "RightUpLeg": "Hips", "Spine": "Hips"}
    for side in ("Left", "Right"):
        parents.update({f"{side}Leg": f"{side}UpLeg", f"{side}Foot": f"{side}Leg", f"{side}Toe": f"{side}Foot"})
        parents.update({f"{side}Shoulder": "Spine2", f"{side}Arm": f"{side}Shoulder"})
        parents.update({f"{side}ForeArm": f"{side}Arm", f"{side}Hand": f"{side}ForeArm"})
    parents.update({"Spine1": "Spine", "Spine2": "Spine1", "Neck": "Spine2", "Head": "Neck"})
    order = ["Hips"]
    while len(order) < len(parents):  # parents first
        order += [n for n, p in parents.items() if p in order and n not in order]
    lafan = bvh.Bvh(
        path="lafan.bvh", names=tuple(order),
        parents=np.array([-1 if parents[n] is None else order.index(parents[n]) for n in order]),
        offsets=np.array([[40.0, 0, 0] if n != "Hips" else [-42.0, 91.6, -40.1] for n in order]),
        channels=tuple(("Zrotation", "Yrotation", "Xrotation") for _ in order),
        frame_time=1 / 30, motion=np.zeros((2, 3 * len(order))),
    )  # fmt: skip
    assert bvh.detect_rig(lafan) is bvh.LAFAN1 and sorted(names) == sorted(order)
    for rig in bvh.BUILTIN_RIGS:
        assert list(rig.joints) == list(smpl.SMPL_JOINT_NAMES)
        assert len(set(rig.joints.values())) == 22
    cmu_m = bvh.load_motion(WALK)
    assert cmu_m.rig == "cmu_cgspeed" and cmu_m.motion.joint_pos.shape == (143, 22, 3)  # 2.86 s at 50 Hz
    p = cmu_m.motion.joint_pos
    assert 0.85 < p[:, 0, 2].mean() < 1.1  # pelvis height [m] in CMU units x 0.05644
    assert np.all(p[:, smpl.JOINT_INDEX["head"], 2] > p[:, 0, 2] + 0.3)  # z up
    assert 3.0 < p[-1, 0, 0] - p[0, 0, 0] < 4.0  # the 3.6 m walk along +x (Y-up file, +z forward)


def _euler(m: np.ndarray, order: str) -> np.ndarray:
    """Angles [deg] (F, 3) with m = R_o0 R_o1 R_o2 for the orders used below (XYZ and ZXY)."""
    if order == "XYZ":
        b = np.arcsin(np.clip(m[:, 0, 2], -1, 1))
        return np.degrees(np.stack([np.arctan2(-m[:, 1, 2], m[:, 2, 2]), b, np.arctan2(-m[:, 0, 1], m[:, 0, 0])], 1))
    b = np.arcsin(np.clip(m[:, 2, 1], -1, 1))  # ZXY
    return np.degrees(np.stack([np.arctan2(-m[:, 0, 1], m[:, 1, 1]), b, np.arctan2(-m[:, 2, 0], m[:, 2, 2])], 1))


def _rewrite_in_other_rig(a: bvh.Bvh, frames: int) -> tuple[bvh.Bvh, dict]:
    """The same motion (same world joint positions) in a rig with other names (3dsMax-like), other
    units (cm), other bone axes (the whole zero pose rotated), arms pointing down in the zero pose,
    and other channel orders (XYZ; ZXY on the arms)."""
    rmat, trans = bvh.local_transforms(a)
    rmat, trans = rmat[:frames], trans[:frames]
    _, world = bvh.forward_kinematics(a, rmat, trans)
    g = _rx(0.4) @ _rz(-math.pi / 2)  # a rig whose zero pose lies along another axis
    arm_names = {"LeftArm", "LeftForeArm", "LeftHand", "LeftFingerBase", "LeftHandIndex1", "LThumb"}
    arm_names |= {n.replace("Left", "Right").replace("LThumb", "RThumb") for n in arm_names}
    e = np.array([(_rz(-math.pi / 2) if "Left" in n or n == "LThumb" else _rz(math.pi / 2)) @ g
                  if n in arm_names else g for n in a.names])  # fmt: skip
    scale = bvh.CMU_UNIT / 0.01
    offsets = np.empty_like(a.offsets)
    local_b = np.empty_like(rmat)
    for j, p in enumerate(a.parents):
        ep = e[p] if p >= 0 else np.eye(3)
        offsets[j] = scale * ep @ a.offsets[j]
        wp = world[:, p] if p >= 0 else np.eye(3)
        local_b[:, j] = ep @ np.swapaxes(wp, -1, -2) @ world[:, j] @ e[j].T if p >= 0 else world[:, j] @ e[j].T
    ends = {j: scale * e[j] @ v for j, v in a.end_sites.items()}
    rename = dict(zip(bvh.CMU_CGSPEED.joints.values(), bvh.CMU_3DSMAX.joints.values(), strict=True))
    names = tuple(rename.get(n, n + "_x") for n in a.names)
    chans, cols = [], []
    for j, n in enumerate(a.names):
        order = "ZXY" if n in arm_names else "XYZ"
        ang = _euler(local_b[:, j], order)
        if j == 0:
            chans.append(("Xposition", "Yposition", "Zposition") + tuple(f"{c}rotation" for c in order))
            cols.append(np.concatenate([scale * trans[:, 0], ang], axis=1))
        else:
            chans.append(tuple(f"{c}rotation" for c in order))
            cols.append(ang)
    b = bvh.Bvh(path="b.bvh", names=names, parents=a.parents.copy(), offsets=offsets, channels=tuple(chans),
                end_sites=ends, frame_time=a.frame_time, motion=np.concatenate(cols, axis=1))  # fmt: skip
    mapping = {"name": "cm_rig", "unit": 0.01, "up": "y", "joints": dict(bvh.CMU_3DSMAX.joints)}
    return b, mapping


def test_two_rigs_one_motion_same_h1_trajectories(tmp_path, cpu):
    """One motion written in two rigs (names, units, bone axes, rest pose, channel orders) gives the
    same SMPL joints and, retargeted together, H1 joint trajectories equal to 1e-4 rad."""
    a = bvh.parse_bvh(WALK)
    b, mapping = _rewrite_in_other_rig(a, frames=120)
    a_path, b_path, rig_path = tmp_path / "a.bvh", tmp_path / "b.bvh", tmp_path / "rig.json"
    a.motion = a.motion[:120]
    a_path.write_text(a.to_text())
    b_path.write_text(b.to_text(digits=12))
    rig_path.write_text(json.dumps(mapping))
    ma, mb = bvh.load_motion(a_path), bvh.load_motion(b_path, rig=rig_path)
    assert (ma.rig, mb.rig) == ("cmu_cgspeed", "cm_rig")
    np.testing.assert_allclose(mb.motion.joint_pos, ma.motion.joint_pos, atol=1e-9)
    np.testing.assert_allclose(mb.skeleton.offsets, ma.skeleton.offsets, atol=1e-9)
    dots = np.abs(np.sum(mb.motion.joint_rot * ma.motion.joint_rot, axis=-1))
    assert dots.min() > 1 - 1e-8
    res = retarget.retarget_motions([ma.motion, mb.motion], skeletons=[ma.skeleton, mb.skeleton], device=cpu)
    lib = res.library
    qa, qb = lib.q[lib.clip_slice(0)], lib.q[lib.clip_slice(1)]
    assert np.abs(qa - qb).max() < 1e-4
    assert np.abs(qa).max() > 0.3  # the motion is not trivial


def _good(tmp_path, **kw):
    return _chain_text("ZYX", {"X": 5.0, "Y": 10.0, "Z": 20.0}, **kw)


@pytest.mark.parametrize(
    ("mutate", "match"),
    [
        (lambda t: t[: t.index("Frames:") + 20], r"truncated|expected 'Frame Time"),
        (lambda t: t.rstrip("\n").rsplit("\n", 1)[0] + "\n", r"truncated: Frames says 2 but only 1 motion lines"),
        (lambda t: t.replace("Frame Time: 0.02", "Frame Time: 0"), r":\d+: Frame Time must be > 0"),
        (lambda t: t.replace("Frame Time: 0.02", "Frame Time: -0.01"), r"Frame Time must be > 0"),
        (lambda t: t.rstrip("\n") + " 7.0\n", r":\d+: motion line has 13 values; the hierarchy has 12 channels"),
        (lambda t: t.rstrip("\n")[: t.rstrip("\n").rindex(" ")] + " nan\n", r":\d+: joint 'Ankle': NaN or Inf"),
        (lambda t: t.replace("CHANNELS 3 Z", "CHANNELS 2 Z", 1), r":\d+: joint 'Knee': CHANNELS 2 lists 3"),
        (lambda t: t.replace("HIERARCHY", "HIERARCY"), r"expected 'HIERARCHY'"),
        (lambda t: t.replace("\t}\n}\nMOTION", "\t}\nMOTION"), r"MOTION before the hierarchy is closed"),
    ],
)
def test_bad_files_name_file_line_or_joint(tmp_path, mutate, match):
    path = tmp_path / "bad.bvh"
    path.write_text(mutate(_good(tmp_path)))
    with pytest.raises(bvh.BvhError, match=match) as info:
        bvh.load_motion(path)
    assert str(path) in str(info.value)


def test_unknown_rig_and_bad_mapping(tmp_path):
    path = tmp_path / "chain.bvh"
    path.write_text(_good(tmp_path))
    with pytest.raises(bvh.BvhError, match=r"chain.bvh: unknown rig: .*pass a rig mapping file"):
        bvh.load_motion(path)
    bad = tmp_path / "rig.toml"
    bad.write_text('unit = 0.01\n[joints]\npelvis = "Hips"\n')
    with pytest.raises(
        ValueError, match=r"rig.toml: rig 'rig': joints must map all 22 SMPL joints; missing \['left_hip'"
    ):
        bvh.load_motion(path, rig=bad)
    full = tmp_path / "full.json"
    full.write_text(json.dumps({"unit": 0.01, "joints": {j: "Hips" for j in smpl.SMPL_JOINT_NAMES} | {"head": "Nose"}}))
    with pytest.raises(bvh.BvhError, match=r"maps joints the file lacks: \['head -> Nose'\]"):
        bvh.load_motion(path, rig=full)
    nounit = tmp_path / "nounit.json"
    nounit.write_text(json.dumps({"joints": {}}))
    with pytest.raises(ValueError, match=r"nounit.json: field 'unit'"):
        bvh.load_rig(nounit)


def test_retarget_files_mixes_bvh_and_skips_bad_ones(tmp_path, cpu):
    bad = tmp_path / "broken.bvh"
    bad.write_text(WALK.read_text()[:20000])  # truncated in the motion section
    res = retarget.retarget_files([WALK, bad], device=cpu)
    (clip,) = res.report["clips"]
    assert (clip["name"], clip["format"], clip["rig"]) == ("cmu_02_01_walk", "bvh", "cmu_cgspeed")
    assert res.report["skipped"][0]["source"] == str(bad) and "truncated" in res.report["skipped"][0]["error"]
    for key in ("root_path_err", "heading_err"):
        assert key in clip and key in res.library.metrics
    assert clip["kp_err_mean"] <= 0.02 and clip["penetration"] <= 0.01 and clip["limit_violations"] == 0
    assert clip["foot_skate"] <= 1.5 * clip["source_foot_skate"] + 0.01
    assert clip["root_path_err"] <= 0.05 and clip["heading_err"] <= 5.0
    with pytest.raises(bvh.BvhError, match="truncated"):
        retarget.retarget_files([WALK, bad], device=cpu, strict=True)
