"""How far the two evaluation engines differ on one deployed policy (issue 16: "state how close, measured").

    python experiments/cross_engine_mujoco.py --policy policy.onnx [--sidecar policy.json] \
        [--motions lib.npz] [--device cuda:0] [--horizon-s 10] --out DIR [--smoke]

One env per goal (stand, walk 0.5 / 1.0, backward -0.4, side 0.3, turn 0.6; hands at the default pose),
the same initial state in both engines (the standing pose on the ground, no noise, heading 0), the same
constant goal from the first step: the MuJoCo Warp env (``H1GoalEnv`` on ``--device``, the policy's
sidecar ``env_cfg``) and C MuJoCo (:func:`warploco.rl.engine_mujoco.rollout`). Reports per goal the
steady-state means (after 1 s) of vx, vy, yaw rate in each engine and their difference, and the largest
per-step difference per second of the horizon. Writes ``DIR/cross_engine.json`` (strict JSON) and prints
the table last. ``--smoke``: 1 s.
"""

from __future__ import annotations

import argparse
import logging
import platform
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from warploco.atomic import atomic_path  # noqa: E402
from warploco.export.deployed import DeployedPolicy  # noqa: E402
from warploco.export.policy import strict_json  # noqa: E402

GOALS = {
    "stand": (0.0, 0.0, 0.0),
    "walk_0.5": (0.5, 0.0, 0.0),
    "walk_1.0": (1.0, 0.0, 0.0),
    "backward": (-0.4, 0.0, 0.0),
    "side_left": (0.0, 0.3, 0.0),
    "turn_left": (0.0, 0.0, 0.6),
}


def warp_rollout(pol: DeployedPolicy, cmd: np.ndarray, device: str, motions: Path | None) -> tuple[np.ndarray, str]:
    """(T, E, 3) heading-frame vx, vy and yaw rate of the MuJoCo Warp env, NaN after a fall; and the card."""
    import torch

    from warploco.envs.h1_goal import H1GoalEnv, wp
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.kernels import observations as k_obs

    cfg = pol.env_cfg()
    for k in ("joint_pos_noise", "joint_vel_noise", "root_vel_noise"):
        setattr(cfg.resets, k, 0.0)
    cfg.resets.random_yaw = False
    cfg.resets.reference_prob = 0.0
    cfg.commands.resample_interval = (1.0e6, 1.0e6)
    T, E, _ = cmd.shape
    cfg.terminations.episode_length_s = T * cfg.policy_dt + 1.0
    lib = MotionLibrary.load(motions) if motions is not None else None
    if lib is None and cfg.prior.reference == "library":
        cfg.prior.reference = "standing_pose"  # the prior does not act on the dynamics
    env = H1GoalEnv(cfg, num_envs=E, device=device, motion_lib=lib)
    card = torch.cuda.get_device_name(env.torch_device) if "cuda" in env.device else "cpu"
    command = wp.to_torch(env.command)
    command[:] = torch.as_tensor(cmd[0], dtype=torch.float32, device=env.torch_device)
    d = env.data
    with wp.ScopedDevice(env.device):  # the first observation with the goal (no lag)
        k_obs.compute_observations(
            env.obs_params,
            d.qpos,
            d.qvel,
            env.qpos_adr,
            env.dof_adr,
            env.default_q,
            env.last_action,
            env.command,
            env.ee_pos_h,
            env.obs_policy,
            env.obs_critic,
        )
    out = np.full((T, E, 3), np.nan)
    alive = np.ones(E, bool)
    for t in range(T):
        command[:] = torch.as_tensor(cmd[t], dtype=torch.float32, device=env.torch_device)
        a = pol.act(env.obs["policy"].cpu().numpy())
        env.step(torch.as_tensor(a, device=env.torch_device))
        v = np.concatenate([wp.to_torch(env.base_lin_vel_h)[:, :2].cpu().numpy(), env.yaw_rate.numpy()[:, None]], 1)
        alive &= ~env.terminated_t.cpu().numpy()
        out[t] = np.where(alive[:, None], v, np.nan)
    return out, card


def main(argv: list[str] | None = None) -> int:
    from warploco.kernels.commands import default_hand_positions
    from warploco.rl import engine_mujoco as em

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--policy", type=Path, required=True)
    p.add_argument("--sidecar", type=Path, default=None)
    p.add_argument("--motions", type=Path, default=None, help="the run's motion library (prior reference)")
    p.add_argument("--device", default="cpu")
    p.add_argument("--horizon-s", type=float, default=10.0)
    p.add_argument("--smoke", action="store_true")
    p.add_argument("--out", type=Path, required=True)
    a = p.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    if a.smoke:
        a.horizon_s = 1.0
    pol = DeployedPolicy.from_onnx(a.policy, a.sidecar) if a.policy.suffix == ".onnx" else None
    if pol is None:
        pol = DeployedPolicy.from_checkpoint(a.policy)
    dt = pol.spec.policy_dt
    T = int(round(a.horizon_s / dt))
    names = list(GOALS)
    m = em.model_for(pol.spec, str(pol.source))
    cmd = np.zeros((T, len(names), 9))
    cmd[..., :3] = np.array([GOALS[n] for n in names])[None]
    cmd[..., 3:] = default_hand_positions(m).reshape(6)
    t0 = time.perf_counter()
    w, card = warp_rollout(pol, cmd, a.device, a.motions)
    t_warp = time.perf_counter() - t0
    t0 = time.perf_counter()
    c = em.rollout(pol, cmd, dt_policy=dt, seed=0, model=m, resets=em.NO_RESET_NOISE)["base_vel"]
    t_c = time.perf_counter() - t0
    ss = slice(min(int(round(1.0 / dt)), T - 1), T)
    rows = []
    for e, n in enumerate(names):
        mw, mc = np.nanmean(w[ss, e], 0), np.nanmean(c[ss, e], 0)
        rows.append(
            {
                "goal": n,
                "cmd": list(GOALS[n]),
                "warp_ss": mw.tolist(),
                "mujoco_ss": mc.tolist(),
                "abs_diff_ss": np.abs(mw - mc).tolist(),
                "warp_fell": bool(np.isnan(w[-1, e]).all()),
                "mujoco_fell": bool(np.isnan(c[-1, e]).all()),
            }
        )
    diff = np.abs(w - c)
    per_s = [
        {"t_s": k * dt, "max_abs_diff": np.nanmax(diff[k : k + int(round(1 / dt))], axis=(0, 1)).tolist()}
        for k in range(0, T, int(round(1 / dt)))
    ]
    try:
        commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True).stdout.strip()
    except OSError:
        commit = None
    out = {
        "policy": str(a.policy),
        "device": a.device,
        "card": card,
        "host": platform.machine(),
        "commit": commit,
        "horizon_s": a.horizon_s,
        "steady_state": "mean over t >= 1 s",
        "initial_state": "standing pose on the ground, no noise, heading 0 (both engines)",
        "wall_s": {"warp": t_warp, "mujoco": t_c},
        "rows": rows,
        "max_abs_diff_per_second": per_s,
    }
    a.out.mkdir(parents=True, exist_ok=True)
    with atomic_path(a.out / "cross_engine.json") as tmp:
        tmp.write_text(strict_json(out), encoding="utf-8")
    print(f"\ncross-engine ({card} MuJoCo Warp vs C MuJoCo CPU, {a.horizon_s} s, steady state t >= 1 s): {a.policy}")
    print(f"{'goal':<10} {'warp vx':>8} {'vy':>7} {'yaw':>7}   {'C vx':>7} {'vy':>7} {'yaw':>7}   {'|d|max':>8}")
    for r in rows:
        print(
            f"{r['goal']:<10} {r['warp_ss'][0]:+8.3f} {r['warp_ss'][1]:+7.3f} {r['warp_ss'][2]:+7.3f}   "
            f"{r['mujoco_ss'][0]:+7.3f} {r['mujoco_ss'][1]:+7.3f} {r['mujoco_ss'][2]:+7.3f}   "
            f"{max(r['abs_diff_ss']):8.1e}"
        )
    worst = np.nanmax(diff, axis=(0, 1))
    print(f"largest per-step difference over the horizon: vx {worst[0]:.1e}, vy {worst[1]:.1e}, yaw {worst[2]:.1e}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
