"""Can a feedback expert with full access to the reference keep the H1 up on a clip? (issue 17, closed loop)

Time-varying LQR along each reference clip, in C MuJoCo on the env's own model (the PD as position
actuators, :class:`warploco.imitation.diffsim.PdDynamics`): feed-forward PD targets ``u_ff(t)`` (inverse
dynamics at the reference, :meth:`PdDynamics.inverse_targets`, or the reference's next frame), the policy
step linearised at the reference state (``mujoco.mjd_transitionFD`` on each of the ``decimation`` physics
steps, chained), a backward Riccati pass, and ``u = u_ff(t) - K_t (x ⊖ x_ref(t))`` in closed loop. The
rows beside it have no feedback gain: zero action (PD to the default pose), replay (PD to ``q_ref[t+1]``),
the inverse-dynamics targets open loop.

This is an upper-bound probe for the corrective expert of DAgger: it reads the reference state and time,
which the actor's observation does not hold. If it cannot keep a clip up, no actor distilled from it can.

    python experiments/tvlqr_probe.py --motions lib.npz --out DIR [--clips NAME ...] [--starts 4]
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import time
from pathlib import Path

import numpy as np

log = logging.getLogger("tvlqr_probe")


def tangent_diff(m, qpos_ref: np.ndarray, qpos: np.ndarray) -> np.ndarray:
    import mujoco

    out = np.zeros(m.nv)
    mujoco.mj_differentiatePos(m, out, 1.0, qpos_ref, qpos)
    return out


def linearise_clip(dyn, qpos: np.ndarray, qvel: np.ndarray, u_ff: np.ndarray, eps: float = 1e-6):
    """A_t (2nv, 2nv), B_t (2nv, nu) of the policy step at each reference state with target u_ff[t]."""
    import mujoco

    m = dyn.model
    d = mujoco.MjData(m)
    nv, nu = m.nv, m.nu
    n = len(qpos)
    A = np.zeros((n, 2 * nv, 2 * nv))
    B = np.zeros((n, 2 * nv, nu))
    Ak = np.zeros((2 * nv, 2 * nv))
    Bk = np.zeros((2 * nv, nu))
    for t in range(n):
        mujoco.mj_resetData(m, d)
        d.qpos[:] = qpos[t]
        d.qvel[:] = qvel[t]
        d.ctrl[:] = u_ff[t]
        At, Bt = np.eye(2 * nv), np.zeros((2 * nv, nu))
        for _ in range(dyn.decimation):
            mujoco.mjd_transitionFD(m, d, eps, 0, Ak, Bk, None, None)
            At = Ak @ At
            Bt = Ak @ Bt + Bk
            mujoco.mj_step(m, d)
        A[t], B[t] = At, Bt
    return A, B


def foot_clearance(m, qpos: np.ndarray) -> np.ndarray:
    """Lowest foot (ankle-link geoms) to floor distance of each state [m] (negative: penetration)."""
    import mujoco

    d = mujoco.MjData(m)
    floor = mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_GEOM, "floor")
    feet = [i for i in range(m.ngeom) if "ankle" in (m.geom(i).name or "")]
    if floor < 0 or not feet:
        raise ValueError("tvlqr_probe: the model needs a 'floor' geom and ankle-link geoms")
    ft = np.zeros(6)
    out = np.zeros(len(qpos))
    for t, q in enumerate(qpos):
        d.qpos[:] = q
        mujoco.mj_kinematics(m, d)
        mujoco.mj_collision(m, d)
        out[t] = min(mujoco.mj_geomDistance(m, d, floor, g, 0.5, ft) for g in feet)
    return out


def riccati(A, B, Q, R, Qf):
    n = len(A)
    K = np.zeros((n, B.shape[2], A.shape[1]))
    P = Qf.copy()
    for t in range(n - 1, -1, -1):
        a, b = A[t], B[t]
        bp = b.T @ P
        K[t] = np.linalg.solve(R + bp @ b, bp @ a)
        P = Q + a.T @ P @ (a - b @ K[t])
        P = 0.5 * (P + P.T)
    return K


def cost_weights(nv: int, nu: int, args) -> tuple[np.ndarray, np.ndarray]:
    qd = np.zeros(2 * nv)
    qd[0:2] = args.w_xy
    qd[2] = args.w_z
    qd[3:6] = args.w_rot
    qd[6:nv] = args.w_joint
    qd[nv : nv + 3] = args.w_linvel
    qd[nv + 3 : nv + 6] = args.w_angvel
    qd[nv + 6 :] = args.w_jointvel
    return np.diag(qd), args.w_u * np.eye(nu)


def simulate(dyn, lib, g0: int, g_end: int, policy, env_cfg, start=None) -> dict:
    """C MuJoCo closed loop from reference frame g0 to g_end; survival [s] and joint RMS error with the state
    at a fall held (as warploco track)."""
    from warploco import robot

    tc = env_cfg.terminations
    clip_a = env_cfg.control.action_clip
    scale = env_cfg.control.action_scale
    q0 = robot.H1.default_joint_pos
    qpos, qvel = lib.qpos_qvel(np.array([g0])) if start is None else (start[0][None].copy(), start[1][None].copy())
    errs, t_fall = [], None
    held = None
    for k, g in enumerate(range(g0, g_end)):
        target = policy(k, g, qpos[0], qvel[0])
        a = np.clip((target - q0) / scale, -clip_a, clip_a)
        qpos, qvel = dyn.step(qpos, qvel, (q0 + scale * a)[None])
        if t_fall is None:
            q = qpos[0, 3:7] / np.linalg.norm(qpos[0, 3:7])
            cos_tilt = 1.0 - 2.0 * (q[1] ** 2 + q[2] ** 2)
            bad = not np.isfinite(qpos).all() or qpos[0, 2] < tc.min_base_height or cos_tilt < math.cos(tc.max_tilt)
            e = float(np.sqrt(np.mean((qpos[0, 7:] - lib.q[g + 1]) ** 2))) if np.isfinite(qpos).all() else np.nan
            if bad:
                t_fall = (k + 1) * env_cfg.policy_dt
                held = e if np.isfinite(e) else (errs[-1] if errs else np.nan)
            else:
                errs.append(e)
                continue
        errs.append(held)
    return {
        "survival_s": t_fall if t_fall is not None else (g_end - g0) * env_cfg.policy_dt,
        "finished": t_fall is None,
        "joint_err": float(np.nanmean(errs)),
    }


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--motions", type=Path, required=True)
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--clips", nargs="*", default=None, help="clip names (substring match); default all")
    p.add_argument("--starts", type=int, default=1, help="start frames per clip (evenly in its first half)")
    p.add_argument("--max-s", type=float, default=10.0)
    p.add_argument("--ff", choices=("inverse", "replay"), default="inverse")
    p.add_argument("--mpc", action="store_true", help="also run the sampling-MPC row (slow: ~0.1 s per step)")
    p.add_argument("--mpc-samples", type=int, default=64)
    p.add_argument("--mpc-horizon", type=int, default=20)
    p.add_argument("--mpc-sigma", type=float, default=0.1)
    p.add_argument("--mpc-wq", type=float, default=10.0)
    p.add_argument("--ground-mm", type=float, default=None,
                   help="lower every reference frame so that its lowest foot is this deep in the floor [mm] "
                        "(default: the library's heights)")  # fmt: skip
    for name, v in (("w_xy", 0.0), ("w_z", 10.0), ("w_rot", 100.0), ("w_joint", 10.0), ("w_linvel", 1.0),
                    ("w_angvel", 1.0), ("w_jointvel", 0.1), ("w_u", 0.1)):  # fmt: skip
        p.add_argument("--" + name.replace("_", "-"), dest=name, type=float, default=v)
    args = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s", datefmt="%H:%M:%S")

    from warploco.config import EnvCfg
    from warploco.imitation import diffsim as DS
    from warploco.imitation.motion_lib import MotionLibrary

    env_cfg = EnvCfg()
    lib = MotionLibrary.load(args.motions)
    dyn = DS.PdDynamics(env_cfg, nthread=1)
    if args.mpc:
        from warploco.imitation import mpc as M

        mcfg = M.MpcCfg(samples=args.mpc_samples, horizon=args.mpc_horizon, sigma=args.mpc_sigma, w_q=args.mpc_wq)
        mpc = M.BatchedMpc(lib, 1, env_cfg, mcfg)
    m = dyn.model
    Q, R = cost_weights(m.nv, m.nu, args)
    q0 = np.asarray(__import__("warploco.robot", fromlist=["H1"]).H1.default_joint_pos)
    rows = []
    t_start = time.perf_counter()
    for c, name in enumerate(lib.clip_names):
        if args.clips and not any(s in name for s in args.clips):
            continue
        sl = lib.clip_slice(c)
        g = np.arange(sl.start, sl.stop - 1)
        qpos, qvel = lib.qpos_qvel(g)
        if args.ground_mm is not None:
            qpos[:, 2] -= foot_clearance(m, qpos) + 1e-3 * args.ground_mm
        _, qvel_next = lib.qpos_qvel(g + 1)
        if args.ff == "inverse":
            u_ff, root_res = dyn.inverse_targets(qpos, qvel, qvel_next)
        else:
            u_ff, root_res = lib.q[g + 1].astype(np.float64), np.full((len(g), 6), np.nan)
        t0 = time.perf_counter()
        A, B = linearise_clip(dyn, qpos, qvel, u_ff)
        K = riccati(A, B, Q, R, Q)
        t_lin = time.perf_counter() - t0
        n_max = int(round(args.max_s / env_cfg.policy_dt))
        for s in range(args.starts):
            k0 = int(s * (len(g) // 2) / max(1, args.starts))
            g0, g_end = sl.start + k0, min(sl.stop - 1, sl.start + k0 + n_max)

            def tvlqr(k, gi, qp, qv, _K=K, _u=u_ff, _qp=qpos, _qv=qvel, _base=sl.start):
                i = gi - _base
                dx = np.concatenate([tangent_diff(m, _qp[i], qp), qv - _qv[i]])
                return _u[i] - _K[i] @ dx

            policies = {
                "zero_action": lambda k, gi, qp, qv: q0,
                "replay": lambda k, gi, qp, qv: lib.q[gi + 1],
                f"{args.ff}_open_loop": lambda k, gi, qp, qv, _u=u_ff, _b=sl.start: _u[gi - _b],
                "tvlqr": tvlqr,
            }
            if args.mpc:  # the library's expert (warploco.imitation.mpc), one env, fresh plan per start
                mpc.reset()
                policies["sampling_mpc"] = lambda k, gi, qp, qv: mpc([gi], qp[None], qv[None])[0]
            for pname, pol in policies.items():
                r = simulate(dyn, lib, g0, g_end, pol, env_cfg, start=(qpos[k0], qvel[k0]))
                rows.append({"clip": name, "start_frame": k0, "clip_s": (g_end - g0) * env_cfg.policy_dt,
                             "policy": pname, **r})  # fmt: skip
                log.info("%-40s start %3d %-20s survival %.2f / %.2f s  joint err %.3f", name, k0, pname,
                         r["survival_s"], (g_end - g0) * env_cfg.policy_dt, r["joint_err"])  # fmt: skip
        clear = foot_clearance(m, qpos)
        res_f, res_m = np.linalg.norm(root_res[:, :3], axis=1).mean(), np.linalg.norm(root_res[:, 3:], axis=1).mean()
        for r in rows:
            if r["clip"] == name:
                r.update(root_residual_force_n=float(res_f), root_residual_moment_nm=float(res_m),
                         foot_clearance_median_mm=float(1e3 * np.median(clear)))  # fmt: skip
        log.info("%s: linearised %d frames in %.1f s; |root residual| mean %.0f N / %.0f N m; lowest foot %.1f mm "
                 "above the floor (median; %.0f %% of frames in contact)", name, len(g), t_lin, res_f, res_m,
                 1e3 * np.median(clear), 100 * np.mean(clear <= 0))  # fmt: skip
    args.out.mkdir(parents=True, exist_ok=True)
    res = {"args": {k: (str(v) if isinstance(v, Path) else v) for k, v in vars(args).items()}, "rows": rows,
           "wall_s": time.perf_counter() - t_start}  # fmt: skip
    (args.out / "tvlqr_probe.json").write_text(json.dumps(res, indent=1))
    print(f"robot weight {float(m.body_subtreemass[0]) * 9.81:.0f} N")
    print(f"{'policy':<22} {'runs':>5} {'survival mean [s]':>18} {'finished':>9} {'joint err':>10}")
    for pname in dict.fromkeys(r["policy"] for r in rows):
        rr = [r for r in rows if r["policy"] == pname]
        surv, fin, err = (np.mean([r[k] for r in rr]) for k in ("survival_s", "finished", "joint_err"))
        print(f"{pname:<22} {len(rr):>5} {surv:>18.2f} {fin:>9.2f} {err:>10.3f}")


if __name__ == "__main__":
    main()
