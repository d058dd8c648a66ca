"""Probe (issue 17): can Newton 1.8.0's differentiable solvers simulate the H1 (assets/h1_usd/h1_scene.xml)
standing on the ground under PD at the env's rate (5 ms physics step), and do their tape gradients of the
next state with respect to the PD target match finite differences?

    .venv/bin/python experiments/newton_h1_probe.py --out experiments/results/newton_h1_probe.json

For each solver (Featherstone, SemiImplicit): build the H1 from the MJCF with a ground plane, finalize with
``requires_grad=True``, start from the standing keyframe, hold the default pose with Newton's joint PD
(``joint_target_ke/kd`` = the robot's kp/kd, targets = default pose) for ``--steps`` steps of 5 ms, and
record the pelvis height, max |qd| and NaNs. Then one policy step (4 physics steps) on a ``wp.Tape``: the
gradient of sum(q_next) w.r.t. the joint targets, against central finite differences (eps 1e-3 rad).
"""

from __future__ import annotations

import argparse
import json
import time
import traceback
from pathlib import Path

import numpy as np


def build(solver_name: str):
    import newton
    import warp as wp

    from warploco import robot

    b = newton.ModelBuilder()
    b.add_mjcf(str(Path(__file__).resolve().parents[1] / "assets/h1_usd/h1.xml"), floating=True)
    b.add_ground_plane()
    model = b.finalize(requires_grad=True)
    nq, nd = model.joint_coord_count, model.joint_dof_count
    q0 = robot.standing_qpos()
    jq = model.joint_q.numpy()
    # Newton's free joint: (x, y, z, qx, qy, qz, qw); MuJoCo's: (x, y, z, qw, qx, qy, qz).
    jq[:3] = q0[:3]
    jq[3:7] = [q0[4], q0[5], q0[6], q0[3]]
    jq[7:] = q0[7:]
    model.joint_q.assign(jq)
    ke = model.joint_target_ke.numpy()
    kd = model.joint_target_kd.numpy()
    ke[6:] = robot.H1.joint_array("kp") if hasattr(robot.H1, "joint_array") else robot.joint_array("kp")
    kd[6:] = robot.H1.joint_array("kd") if hasattr(robot.H1, "joint_array") else robot.joint_array("kd")
    model.joint_target_ke.assign(ke)
    model.joint_target_kd.assign(kd)
    mode = model.joint_target_mode.numpy()
    mode[-robot.NUM_JOINTS :] = int(newton.JointTargetMode.POSITION)
    model.joint_target_mode.assign(mode)
    if solver_name == "featherstone":
        solver = newton.solvers.SolverFeatherstone(model)
    else:
        solver = newton.solvers.SolverSemiImplicit(model)
    return newton, wp, model, solver, nq, nd


def _targets(model) -> np.ndarray:
    """Joint targets = the current joint angles (the standing pose), in the layout of ``joint_target_q``."""
    n = model.control().joint_target_q.shape[0]
    tgt = np.zeros(n, np.float32)
    tgt[-19:] = model.joint_q.numpy()[7:]
    return tgt


def run(solver_name: str, steps: int, dt: float) -> dict:
    newton, wp, model, solver, nq, nd = build(solver_name)
    out = {"solver": solver_name, "nq": nq, "nd": nd, "dt": dt}
    s0, s1 = model.state(), model.state()
    newton.eval_fk(model, model.joint_q, model.joint_qd, s0)
    ctrl = model.control()
    tgt = _targets(model)
    ctrl.joint_target_q.assign(tgt)
    heights, qdmax = [], []
    t0 = time.perf_counter()
    for k in range(steps):
        contacts = model.collide(s0)
        s0.clear_forces()
        solver.step(s0, s1, ctrl, contacts, dt)
        s0, s1 = s1, s0
        if k % 10 == 9 or k == steps - 1:
            bq = s0.body_q.numpy()
            heights.append(float(bq[0, 2]))
            qd = s0.body_qd.numpy()
            qdmax.append(float(np.abs(qd).max()))
            if not np.all(np.isfinite(bq)):
                out["nan_at_step"] = k + 1
                break
    out["wall_s"] = time.perf_counter() - t0
    out["pelvis_height_every_10"] = heights
    out["max_body_speed_every_10"] = qdmax
    # standing: no NaN, the pelvis stays within 5 cm of its start height (PD holding the default pose)
    out["stable"] = "nan_at_step" not in out and all(abs(h - heights[0]) < 0.05 for h in heights) and max(qdmax) < 50
    return out


def grad_check(solver_name: str, dt: float, sub: int = 4, eps: float = 1e-3) -> dict:
    newton, wp, model, solver, nq, nd = build(solver_name)
    tgt0 = _targets(model)
    nt = len(tgt0)

    def sim(tgt: np.ndarray, tape: bool):
        states = [model.state() for _ in range(sub + 1)]
        newton.eval_fk(model, model.joint_q, model.joint_qd, states[0])
        ctrl = model.control()
        ctrl.joint_target_q = wp.array(tgt, dtype=wp.float32, requires_grad=True)
        t = wp.Tape() if tape else None
        if t:
            t.__enter__()
        for k in range(sub):
            contacts = model.collide(states[k])
            states[k].clear_forces()
            solver.step(states[k], states[k + 1], ctrl, contacts, dt)
        # the next state's body positions, summed (a scalar of the next state)
        bq = states[-1].body_q
        val = wp.zeros(1, dtype=wp.float32, requires_grad=True)

        @wp.kernel
        def ssum(x: wp.array(dtype=wp.transform), o: wp.array(dtype=wp.float32)):
            i = wp.tid()
            p = wp.transform_get_translation(x[i])
            wp.atomic_add(o, 0, p[0] + p[1] + p[2])

        wp.launch(ssum, dim=bq.shape[0], inputs=[bq], outputs=[val])
        if t:
            t.__exit__(None, None, None)
            t.backward(val)
            return float(val.numpy()[0]), ctrl.joint_target_q.grad.numpy().copy()
        return float(val.numpy()[0]), None

    f0, g = sim(tgt0, True)
    fd = np.zeros(nt)
    for j in range(nt - 19, nt):
        tp, tm = tgt0.copy(), tgt0.copy()
        tp[j] += eps
        tm[j] -= eps
        fd[j] = (sim(tp, False)[0] - sim(tm, False)[0]) / (2 * eps)
    g = g[-19:]
    fd = fd[-19:]
    rel = float(np.linalg.norm(g - fd) / max(np.linalg.norm(fd), 1e-12))
    return {
        "solver": solver_name,
        "value": f0,
        "grad_norm": float(np.linalg.norm(g)),
        "fd_norm": float(np.linalg.norm(fd)),
        "rel_err": rel,
        "finite": bool(np.all(np.isfinite(g))),
    }


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--out", type=Path, required=True)
    ap.add_argument("--steps", type=int, default=200)
    args = ap.parse_args()
    import warp as wp

    wp.config.quiet = True
    res = {"forward": [], "gradient": []}
    for name in ("featherstone", "semi_implicit"):
        for what, fn in (
            ("forward", lambda name=name: run(name, args.steps, 0.005)),
            ("gradient", lambda name=name: grad_check(name, 0.005)),
        ):
            try:
                r = fn()
            except Exception as exc:  # a probe: record what failed
                r = {"solver": name, "error": f"{type(exc).__name__}: {exc}", "trace": traceback.format_exc()[-2000:]}
            res[what].append(r)
            print(json.dumps({k: v for k, v in r.items() if k != "trace"}))
    args.out.parent.mkdir(parents=True, exist_ok=True)
    args.out.write_text(json.dumps(res, indent=2) + "\n")


if __name__ == "__main__":
    main()
