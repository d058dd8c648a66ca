"""Joint jerk of the real clips against the Unitree H1 retarget's 346 rad/s^3 (issue 21): how jerky the
source motion itself is, and the trade-off between the jerk term's strength and the key-point error.

For every real clip (the committed CMU BVH clips and, when present, ../shared/data's AMASS samples):

1. **The source's own jerk** at 30 Hz (the metrics code of the report, ``quality.joint_jerk`` /
   ``quality.point_jerk``): the joint-angle equivalent (the rotation vector of every SMPL joint's
   local rotation that the H1 has a counterpart for: hips, knees, ankles, spine3 (torso), shoulders,
   elbows; 3 components each) and the scaled human key points.
2. **The trade-off curve**: the whole retargeter with the jerk-penalised fit off (``jerk_cutoff=0``,
   the parameter-free baseline row: only the earlier smoothing passes) and at cutoffs from 12 down
   to 3 Hz: joint jerk at 30 Hz, mean key-point error, near-floor skate (mean, share > 0.5 m/s),
   limit violations, penetration.
3. **A lower bound on the key-point cost of smoothing**, independent of the robot: the IK targets
   themselves (the human re-posed on the robot's bones) fitted by the jerk-optimal smoother
   (``kernels.ik.jerk_smooth``, the least-squares trajectory with a third-difference penalty) at
   the same cutoffs: their mean distance to the raw targets and their point jerk.

    python experiments/retarget_jerk.py --out runs/retarget_jerk     # ~1 min on 2 CPU cores
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
SHARED = REPO.parent / "shared" / "data"
CUTOFFS = (0.0, 12.0, 10.0, 8.5, 7.0, 6.0, 5.0, 4.0, 3.0)
"""Jerk-fit cutoffs [Hz] of the curve (0: off, the baseline row); 8.5 is the default."""
H1_LIKE_JOINTS = ("left_hip", "right_hip", "left_knee", "right_knee", "left_ankle", "right_ankle", "spine3",
                  "left_shoulder", "right_shoulder", "left_elbow", "right_elbow")  # fmt: skip
"""SMPL joints whose local rotation has an H1 counterpart (hip yaw/roll/pitch, knee, ankle, torso, arm)."""


def source_joint_rotvec(motion) -> np.ndarray:
    """(T, len(H1_LIKE_JOINTS) * 3) rotation vectors [rad] of the joints' local rotations (parent^-1
    child, continuous in time, w >= 0)."""
    from warploco import rotations as rot
    from warploco.imitation import smpl

    out = []
    for name in H1_LIKE_JOINTS:
        j = smpl.JOINT_INDEX[name]
        p = smpl.SMPL_PARENTS[j]
        local = rot.quat_continuous(rot.quat_mul(rot.quat_conj(motion.joint_rot[:, p]), motion.joint_rot[:, j]))
        local = local * np.where(local[:, :1] < 0, -1.0, 1.0)
        out.append(rot.quat_to_axis_angle(local))
    return np.concatenate(out, axis=1)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", type=Path, required=True, help="output folder (jerk.json)")
    ap.add_argument("--fps", type=float, default=50.0, help="output frame rate [Hz]")
    args = ap.parse_args(argv)
    import logging

    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(name)s: %(message)s")
    from warploco.warp_setup import init_warp

    init_warp()
    from warploco.imitation import quality, retarget
    from warploco.kernels import ik

    paths = sorted((REPO / "assets" / "motions" / "cmu").glob("*.bvh")) + sorted((SHARED / "amass").glob("*_poses.npz"))
    loaded = [retarget.load_motion_file(p, fps=args.fps) for p in paths]
    model, rest, _ = retarget._solver_model(retarget.H1_KEYPOINTS, "cpu")
    rows = {m.name: {"frames": m.num_frames} for m, _, _ in loaded}
    for m, skel, _ in loaded:
        from warploco.imitation import smpl

        scale = retarget.fit_scale(smpl.rest_pose_positions(skel), rest)
        t = retarget.build_targets(m, rest, scale)
        has = np.all(np.isfinite(t.human_pos), axis=(0, 2))
        r = rows[m.name]
        r["source_joint_jerk_30hz"] = quality.joint_jerk(source_joint_rotvec(m), m.fps, rate=quality.JERK_RATE)
        r["source_point_jerk_30hz"] = quality.point_jerk(t.human_pos[:, has], m.fps, rate=quality.JERK_RATE)
        r["target_point_jerk_30hz"] = quality.point_jerk(t.pos, m.fps, rate=quality.JERK_RATE)
        bound = []
        for fc in CUTOFFS[1:]:
            lam = ik.jerk_lambda(fc, m.fps)
            y = ik.jerk_smooth(t.pos.reshape(m.num_frames, -1), [m.num_frames], lam, device="cpu").reshape(t.pos.shape)
            bound.append({"cutoff": fc, "kp_err_mean": float(np.linalg.norm(y - t.pos, axis=-1).mean()),
                          "point_jerk_30hz": quality.point_jerk(y, m.fps, rate=quality.JERK_RATE)})  # fmt: skip
        r["target_smoothing_bound"] = bound
        r["curve"] = []
    keys = ("jerk_30hz", "kp_err_mean", "skate_floor_mean", "skate_share_0p5", "limit_violations", "penetration",
            "point_jerk_30hz")  # fmt: skip
    for fc in CUTOFFS:
        cfg = dataclasses.replace(retarget.RetargetConfig(), jerk_cutoff=fc)
        res = retarget.retarget_motions([m for m, _, _ in loaded], skeletons=[s for _, s, _ in loaded], config=cfg,
                                        device="cpu", strict=True, progress=False)  # fmt: skip
        for c in res.report["clips"]:
            rows[c["name"]]["curve"].append({"cutoff": fc, **{k: c[k] for k in keys}})
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "jerk.json").write_text(json.dumps({"unitree_jerk_30hz": 346.0, "clips": rows}, indent=1) + "\n")

    print("Source jerk at 30 Hz (the human motion itself; Unitree's H1 retarget of a LAFAN1 dance: 346 rad/s^3)")
    print(f"{'clip':36s} {'frames':>6s} {'joint-angle eq. [rad/s^3]':>26s} {'human key pts [m/s^3]':>22s}"
          f" {'targets [m/s^3]':>16s}")  # fmt: skip
    for name, r in rows.items():
        print(f"{name:36s} {r['frames']:6d} {r['source_joint_jerk_30hz']:26.0f} {r['source_point_jerk_30hz']:22.0f}"
              f" {r['target_point_jerk_30hz']:16.0f}")  # fmt: skip
    print(
        "\nTrade-off: jerk-fit cutoff [Hz] (0 = off, the baseline) -> joint jerk at 30 Hz [rad/s^3] /"
        " mean key-point error [cm] / near-floor skate [m/s] (share > 0.5 m/s) / limit violations / penetration [cm]"
    )
    for name, r in rows.items():
        print(name)
        for c in r["curve"]:
            flag = " <- default" if c["cutoff"] == retarget.RetargetConfig().jerk_cutoff else ""
            ok = "meets 346 & <2 cm" if c["jerk_30hz"] <= 346 and c["kp_err_mean"] < 0.02 else ""
            print(f"  {c['cutoff']:5.1f} Hz: jerk {c['jerk_30hz']:6.0f}  kp {100 * c['kp_err_mean']:5.2f}  skate"
                  f" {c['skate_floor_mean']:.3f} ({c['skate_share_0p5']:.1%})  limits {c['limit_violations']}"
                  f"  pen {100 * c['penetration']:.2f}  {ok}{flag}")  # fmt: skip
        b = ", ".join(f"{x['cutoff']:g} Hz: {100 * x['kp_err_mean']:.2f} cm / {x['point_jerk_30hz']:.0f}"
                      for x in r["target_smoothing_bound"])  # fmt: skip
        print(f"  targets alone, jerk-optimal fit (error to the raw targets / point jerk, m/s^3;"
              f" raw {r['target_point_jerk_30hz']:.0f}): {b}")  # fmt: skip
    return 0


if __name__ == "__main__":
    sys.exit(main())
