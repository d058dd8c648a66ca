"""DAgger with a sampling-MPC corrective expert (issue 17, closed loop): can the actor learn to balance?

The one-step dynamics labels of ``warploco pretrain`` (and a time-varying LQR linearised at the reference,
``experiments/tvlqr_probe.py``) do not balance: every such policy falls in about a second. A predictive-sampling
MPC from the state the robot is actually in (:class:`BatchedMpc`: plans of PD targets around the reference's
inverse-dynamics targets, rolled out in C MuJoCo on the env's own model, cheapest plan's first target applied)
keeps walking clips up (:class:`warploco.imitation.mpc.BatchedMpc`). This script distils it into the actor:

1. start from an actor (``--init``: any ``actor.pt``, e.g. ``warploco pretrain``'s);
2. each round: ``--envs`` C MuJoCo envs start at random training-clip frames; every step the MPC labels the
   state the robot is in; the executed action is the MPC's with probability ``beta`` (1 in round 0, then
   ``--beta``), else the actor's (DAgger; ``--mix blend``: every step executes ``beta * mpc + (1 - beta) * actor``,
   which keeps the episodes long while the actor's share grows); an env that falls or reaches its clip's end
   restarts elsewhere;
3. after each round the actor is fitted (MSE on the action, Adam) to all labels so far; the labels
   (``labels.npz``), the actor (``actor_mpc_dagger.pt``) and the rounds (``rounds.json``) are written after
   every round, atomically, so a run cut short (a 10-minute GPU command) continues with ``--resume DIR``
   (its labels and actor; ``--rounds 0`` only evaluates);
4. the closed-loop table (``warploco.imitation.closed_loop.measure``, held state at a fall) of zero action,
   replay, extrapolate, the initial actor, the MPC expert itself and the distilled actor on the held-out and
   training clips, both engines optional.

    python experiments/mpc_dagger.py --motions lib.npz --init actor.pt --holdout NAME ... --out DIR
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import time
from pathlib import Path

import numpy as np
import torch

log = logging.getLogger("mpc_dagger")


class Collector:
    """E C-MuJoCo envs on reference clips, observations as the env builds them, per-env restarts."""

    def __init__(self, lib, clips: list[int], num_envs: int, env_cfg, *, goal_lookahead=5, seed=0):
        from warploco.imitation import closed_loop as CL

        self.lib, self.clips, self.env_cfg = lib, clips, env_cfg
        self.roll = CL.MjReferenceRollout(lib, num_envs, env_cfg=env_cfg, goal_lookahead=goal_lookahead)
        self.rng = np.random.default_rng(seed)
        self.last = self.roll.last_frame.numpy()

    def starts(self, k: int, min_remaining: int) -> np.ndarray:
        return self.roll.sample_starts(self.clips, self.rng, min_remaining=min_remaining)[:k]

    def start_all(self, min_remaining: int) -> None:
        self.roll.start(self.starts(self.roll.num_envs, min_remaining))

    def restart(self, envs: np.ndarray, min_remaining: int) -> None:
        self.roll.start(self.starts(len(envs), min_remaining), envs=envs)

    def step(self, frames: np.ndarray, action: np.ndarray, min_remaining: int) -> tuple[np.ndarray, np.ndarray]:
        """Apply ``action`` (E, 19) to every env at its reference ``frames``, advance the frames, and restart the
        envs that fell or reached their clip's end. Returns ``(fell (E,) bool, restarted env indices)``."""
        from warploco import robot

        r, q0 = self.roll, robot.H1.default_joint_pos
        r.qpos, r.qvel = r.dyn.step(r.qpos, r.qvel, q0 + self.env_cfg.control.action_scale * action)
        r.last_action = action
        r._frame = torch.as_tensor(np.minimum(frames + 1, self.last[frames]))
        fell = r.fallen().numpy()
        envs = np.nonzero(fell | (r._frame.numpy() >= self.last[frames]))[0]
        if len(envs):
            self.restart(envs, min_remaining)
        return fell, envs


def mix_actions(a_mpc: np.ndarray, a_act: np.ndarray, beta: float, mix: str, rng) -> np.ndarray:
    """The executed action of a DAgger step, ``(envs, 19)``: ``switch``, each env's MPC action with probability
    ``beta`` else its actor's; ``blend``, ``beta * a_mpc + (1 - beta) * a_act``."""
    if mix == "blend":
        return beta * a_mpc + (1.0 - beta) * a_act
    if mix != "switch":
        raise ValueError(f"mix: expected 'switch' or 'blend', got {mix!r}")
    use = rng.random(len(a_mpc)) < beta
    return np.where(use[:, None], a_mpc, a_act)


def collect(col: Collector, mpc, actor, steps: int, beta: float, rng, *, mix: str = "switch") -> dict:
    """One DAgger round: ``steps`` steps of every env (``mix``: ``switch``, the MPC's action with probability
    ``beta`` else the actor's; ``blend``, their convex combination with weight ``beta`` on the MPC's); returns
    obs, MPC actions, each label's reference frame
    (``frames``: the global library frame the env was at), and the survival of this round's executed policy
    (episode lengths of completed episodes)."""
    from warploco import robot
    from warploco.actor import act

    r, ec = col.roll, col.env_cfg
    q0, scale, clip = robot.H1.default_joint_pos, ec.control.action_scale, ec.control.action_clip
    col.start_all(min_remaining=50)
    mpc.reset(np.arange(r.num_envs))
    ep = np.zeros(r.num_envs, np.int64)
    obs_l, act_l, frame_l, falls, lengths = [], [], [], 0, []
    for _ in range(steps):
        frames = r._frame.numpy().copy()
        obs = r._obs()
        a_mpc = (mpc(frames, r.qpos, r.qvel) - q0) / scale
        obs_l.append(obs.numpy().copy())
        frame_l.append(frames)
        act_l.append(a_mpc.astype(np.float32))
        if beta < 1.0:
            with torch.no_grad():
                a_act = np.clip(act(actor, obs).double().numpy(), -clip, clip)
            a = mix_actions(a_mpc, a_act, beta, mix, rng)
        else:
            a = a_mpc
        fell, envs = col.step(frames, a, min_remaining=50)
        ep += 1
        falls += int(fell.sum())
        lengths += ep[envs].tolist()
        ep[envs] = 0
        mpc.reset(envs)
    mean_ep = float(np.mean(lengths) * ec.policy_dt) if lengths else None
    return {"obs": np.concatenate(obs_l), "act": np.concatenate(act_l), "frames": np.concatenate(frame_l),
            "falls": falls, "episodes": len(lengths), "mean_episode_s": mean_ep}  # fmt: skip


def fit(actor, obs: np.ndarray, target: np.ndarray, *, epochs: int, lr: float, batch: int, seed: int,
        device: str = "cpu", val: tuple[np.ndarray, np.ndarray] | None = None, predict=None,
        weight_decay: float = 0.0) -> dict:  # fmt: skip
    """MSE on the action over (obs, target) on ``device`` (a CUDA device when given); the actor ends on the CPU.
    With ``val`` (obs, target of trajectories not fitted): its MSE after every epoch, and the actor ends at the
    epoch where it was lowest (early stopping). ``predict(actor, obs)``: the action (default: the rsl-rl
    actor's, :func:`warploco.actor.act`; a plain module: ``lambda m, x: m(x)``); ``weight_decay`` > 0: AdamW.
    Returns ``{"train": [...], "val": [...], "best_epoch": k}`` (``val`` empty and ``best_epoch`` the last
    without ``val``)."""
    from warploco.actor import act

    predict = predict or act
    dev = torch.device(device if device.startswith("cuda") else "cpu")
    actor.to(dev)
    g = torch.Generator(device=dev).manual_seed(seed)
    o, t = torch.as_tensor(obs, device=dev), torch.as_tensor(target, device=dev)
    params = [p for n, p in actor.named_parameters() if "obs_normalizer" not in n and p.requires_grad]
    opt = (
        torch.optim.AdamW(params, lr=lr, weight_decay=weight_decay) if weight_decay else torch.optim.Adam(params, lr=lr)
    )
    hist, val_hist, best, best_state = [], [], math.inf, None
    vo, vt = (torch.as_tensor(x, device=dev) for x in val) if val is not None else (None, None)
    for _ in range(epochs):
        perm = torch.randperm(len(o), generator=g, device=dev)
        tot = 0.0
        for s in range(0, len(o), batch):
            i = perm[s : s + batch]
            loss = (predict(actor, o[i]) - t[i]).square().mean()
            opt.zero_grad()
            loss.backward()
            opt.step()
            tot += float(loss.detach()) * len(i)
        hist.append(tot / len(o))
        if val is not None:
            with torch.no_grad():
                val_hist.append(float((predict(actor, vo) - vt).square().mean()))
            if val_hist[-1] < best:
                best, best_state = val_hist[-1], copy.deepcopy(actor.state_dict())
    if best_state is not None:
        actor.load_state_dict(best_state)
    actor.to("cpu")
    best_epoch = int(np.argmin(val_hist)) + 1 if val_hist else epochs
    return {"train": hist, "val": val_hist, "best_epoch": best_epoch}


def main(argv=None) -> None:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--motions", type=Path, required=True)
    p.add_argument("--init", type=Path, required=True, help="actor.pt to start from")
    p.add_argument("--holdout", nargs="+", required=True, help="held-out clip names")
    p.add_argument("--out", type=Path, required=True)
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--envs", type=int, default=32)
    p.add_argument("--steps", type=int, default=100, help="steps per round and env")
    p.add_argument("--beta", type=float, default=0.5, help="MPC share of executed actions after round 0")
    p.add_argument("--mix", choices=["switch", "blend"], default="switch", help="how rounds >= 1 mix MPC and "
                   "actor: switch per env and step with probability beta, or blend the two actions")  # fmt: skip
    p.add_argument("--epochs", type=int, default=30)
    p.add_argument("--lr", type=float, default=1e-3)
    p.add_argument("--samples", type=int, default=64)
    p.add_argument("--temperature", type=float, default=0.0, help="MPPI temperature (x the cost spread); 0: argmin")
    p.add_argument("--beta-decay", type=float, default=1.0, help="beta of round k >= 1: beta * beta_decay^(k-1)")
    p.add_argument("--horizon", type=int, default=20)
    p.add_argument("--no-warm-start", action="store_true", help="plans around zero, not the previous best plan")
    p.add_argument("--frame-noise", action="store_true", help="plan noise seeded by the reference frame (with "
                   "--no-warm-start: labels a deterministic function of state and frame)")  # fmt: skip
    p.add_argument("--iterations", type=int, default=1, help="planning rounds per step (MpcCfg.iterations)")
    p.add_argument("--w-v", type=float, default=0.0, help="root horizontal velocity weight (MpcCfg.w_v)")
    p.add_argument("--experts", type=int, default=1, help="label = the mean of this many independent experts "
                   "(their label noise / K, K times the cost)")  # fmt: skip
    p.add_argument("--eval-envs", type=int, default=32, help="envs per clip kind of the table; 0: no table")
    p.add_argument("--eval-horizon-s", type=float, default=6.0)
    p.add_argument("--expert-eval-envs", type=int, default=8, help="envs per clip kind of the MPC expert's row "
                   "(held-out clips only; ~0.25 s per step and env on 2 cores)")  # fmt: skip
    p.add_argument("--engines", nargs="+", default=["mujoco"], choices=["mujoco", "warp"])
    p.add_argument("--backend", choices=["mujoco", "warp"], default="mujoco", help="the MPC's rollouts")
    p.add_argument("--device", default="cpu", help="Warp device of --backend warp (cuda:0 on a GPU)")
    p.add_argument("--val-envs", type=int, default=0, help="envs whose trajectories are held out of the fit "
                   "(validation MSE, early stopping)")  # fmt: skip
    p.add_argument("--refit", action="store_true", help="fit the --init actor afresh to all labels every round "
                   "(default: go on fitting the current actor)")  # fmt: skip
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--resume", type=Path, help="a previous run's --out: continue from its labels and actor")
    args = p.parse_args(argv)
    if args.rounds < 0 or args.experts < 1:
        raise SystemExit(f"--rounds >= 0 and --experts >= 1 expected, got {args.rounds}, {args.experts}")
    if not 0 <= args.val_envs < args.envs:
        raise SystemExit(f"--val-envs: expected 0 <= it < --envs {args.envs}, got {args.val_envs}")
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(name)s %(message)s", datefmt="%H:%M:%S")

    from warploco.actor import load_actor, policy_cfg_of, save_actor
    from warploco.atomic import write_text_atomic
    from warploco.config import EnvCfg
    from warploco.imitation import closed_loop as CL
    from warploco.imitation import pretrain as P

    t_start = time.perf_counter()
    env_cfg = EnvCfg()
    lib = P.load_library(args.motions)
    unknown = sorted(set(args.holdout) - set(lib.clip_names))
    if unknown:
        raise SystemExit(f"--holdout: unknown clips {unknown}; the library has {list(lib.clip_names)}")
    train_clips = [c for c, n in enumerate(lib.clip_names) if n not in args.holdout]
    actor0, ckpt = load_actor(args.init)
    actor = copy.deepcopy(actor0)
    obs_all, act_all, env_all, frame_all, rounds = [], [], [], [], []
    if args.resume is not None:
        obs0, act0, env0, rounds = load_run(args.resume, lib, args.holdout, envs=args.envs)
        obs_all, act_all, env_all = [obs0], [act0], [env0]
        frame_all = [load_frames(args.resume, len(obs0))]
        actor, _ = load_actor(args.resume / "actor_mpc_dagger.pt")
        log.info("resumed %s: %d rounds, %d labels", args.resume, len(rounds), len(obs0))
        if args.rounds > 0:
            check_expert(args.resume, rounds, expert_spec(args))
    policy_cfg = policy_cfg_of(ckpt)
    meta = {"script": "experiments/mpc_dagger.py", "args": {k: str(v) for k, v in vars(args).items()},
            "rounds": rounds, "init": str(args.init)}  # fmt: skip
    mpc = make_mpc(lib, args.envs, env_cfg, args, seed=args.seed + len(rounds))
    col = Collector(lib, train_clips, args.envs, env_cfg, seed=args.seed + len(rounds))
    rng = np.random.default_rng(args.seed + 7 + len(rounds))
    for k in range(len(rounds), len(rounds) + args.rounds):
        t0 = time.perf_counter()
        beta = 1.0 if k == 0 else args.beta * args.beta_decay ** (k - 1)
        res = collect(col, mpc, actor, args.steps, beta, rng, mix=args.mix)
        obs_all.append(res["obs"])
        act_all.append(res["act"])
        env_all.append(np.tile(np.arange(args.envs, dtype=np.int32), args.steps))  # rows: (step, env), env fastest
        frame_all.append(res["frames"])
        obs, target, env = np.concatenate(obs_all), np.concatenate(act_all), np.concatenate(env_all)
        frames = None if any(f is None for f in frame_all) else np.concatenate(frame_all)
        val = env >= args.envs - args.val_envs  # whole trajectories held out of the fit (early stopping)
        if args.refit:  # classic DAgger: a fresh fit of the initial actor to the aggregate labels
            actor = copy.deepcopy(actor0)
        fr = fit(actor, obs[~val], target[~val], epochs=args.epochs, lr=args.lr, seed=args.seed + k,
                 batch=512 if args.envs < 256 else 4096, device=args.device,
                 val=(obs[val], target[val]) if val.any() else None)  # fmt: skip
        hist = fr["train"]
        rounds.append({"round": k, "beta": beta, "mix": args.mix if k > 0 else "expert", "labels": len(obs),
                       "falls": res["falls"], "episodes": res["episodes"], "mean_episode_s": res["mean_episode_s"],
                       "fit_first": hist[0], "fit_last": hist[-1], "val_best": min(fr["val"], default=None),
                       "best_epoch": fr["best_epoch"], "wall_s": time.perf_counter() - t0,
                       "expert": expert_spec(args)})  # fmt: skip
        rd = rounds[-1]
        vb = "-" if rd["val_best"] is None else f"{rd['val_best']:.4f}"
        log.info("round %d (beta %.2f): %d labels, %d falls in %d episodes, fit %.4f -> %.4f, val %s (epoch %d), "
                 "%.0f s", k, beta, rd["labels"], res["falls"], res["episodes"], hist[0], hist[-1], vb,
                 rd["best_epoch"], rd["wall_s"])  # fmt: skip
        save_run(args.out, lib, args.holdout, obs, target, env, rounds, frames=frames)
        save_actor(args.out / "actor_mpc_dagger.pt", actor, policy_cfg=policy_cfg, env_cfg=env_cfg, meta=meta)
    if not rounds:
        raise SystemExit("no DAgger round: give --rounds >= 1 or --resume a previous run")
    if args.rounds == 0 and args.resume.resolve() != args.out.resolve():
        save_actor(args.out / "actor_mpc_dagger.pt", actor, policy_cfg=policy_cfg, env_cfg=env_cfg, meta=meta)

    # closed loop: the baselines, the initial actor, the MPC expert and the distilled actor
    cfg = CL.ClosedLoopCfg(num_envs=args.eval_envs, horizon_s=args.eval_horizon_s, seed=args.seed + 1000)
    tables = {}
    for engine in args.engines if args.eval_envs > 0 else []:  # --eval-envs 0: labels and actor only
        for split, names in (("heldout", list(args.holdout)), ("train", [lib.clip_names[c] for c in train_clips])):
            dev = args.device if engine == "warp" else "cpu"
            rows = CL.measure(lib, {"init_actor": actor0, "mpc_dagger_actor": actor}, cfg, clips=names,
                              engine=engine, env_cfg=env_cfg, device=dev)  # fmt: skip
            tables[f"{engine}_{split}"] = rows
            print(CL.format_table(rows, title=f"{engine}, {split} clips"))
    if "mujoco" in args.engines and args.expert_eval_envs > 0:  # the expert itself (it plans in C MuJoCo)
        ecfg = CL.ClosedLoopCfg(num_envs=args.expert_eval_envs, horizon_s=args.eval_horizon_s, seed=args.seed + 1000)
        tables.setdefault("mujoco_heldout", []).extend(mpc_rows(lib, list(args.holdout), ecfg, env_cfg, args))
    report = {"rounds": rounds, "tables": tables, "wall_s": time.perf_counter() - t_start, "meta": meta}
    write_text_atomic(args.out / "mpc_dagger.json", json.dumps(report, indent=1, default=float))
    print_short_tables(tables)


def print_short_tables(tables: dict[str, list[dict]], *, policy_width: int = 18) -> None:
    """The short table printed last: one line per closed-loop row of every named table."""
    print(f"{'table':<16} {'kind':<10} {'policy':<{policy_width}} {'survival mean [s]':>17} {'finished':>9} "
          f"{'joint err':>10}")  # fmt: skip
    for name, rows in tables.items():
        for r in rows:
            print(f"{name:<16} {r['kind']:<10} {r['policy']:<{policy_width}} {r['survival_mean_s']:>17.2f} "
                  f"{r['finished_frac']:>9.2f} {r['joint_err']:>10.3f}")  # fmt: skip


def save_run(out: Path, lib, holdout, obs: np.ndarray, act: np.ndarray, env: np.ndarray, rounds: list[dict], *,
             frames: np.ndarray | None = None) -> None:  # fmt: skip
    """The labels so far and the rounds, each written atomically (the labels first: ``rounds.json`` names
    a label count that ``labels.npz`` holds); ``frames``: each label's global reference frame (when every
    round recorded it)."""
    from warploco.atomic import atomic_path, write_text_atomic

    extra = {} if frames is None else {"frames": np.asarray(frames, dtype=np.int64)}
    with atomic_path(out / "labels.npz") as tmp:
        np.savez(tmp, obs=obs, act=act, env=env, clip_names=np.asarray(lib.clip_names),
                 holdout=np.asarray(sorted(holdout)), **extra)  # fmt: skip
    write_text_atomic(out / "rounds.json", json.dumps(rounds, indent=1, default=float))


def load_run(
    run: Path, lib, holdout, *, envs: int | None = None
) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[dict]]:
    """``(obs, act, env, rounds)`` of ``--resume DIR`` (``env``: each label's env, so the run's env count is
    ``env.max() + 1``; files written before it was saved get ``row % envs``, their rows being (step, env), with
    ``envs`` from the run's ``mpc_dagger.json`` when not given); ``SystemExit`` naming the file and field when it
    does not belong to this library and held-out set or its label count disagrees with its rounds."""
    for f in ("labels.npz", "rounds.json", "actor_mpc_dagger.pt"):
        if not (run / f).is_file():
            raise SystemExit(f"--resume {run}: no {f} (expected a previous mpc_dagger.py --out)")
    with np.load(run / "labels.npz") as z:
        missing = {"obs", "act", "clip_names", "holdout"} - set(z.files)
        if missing:
            raise SystemExit(f"{run / 'labels.npz'}: fields {sorted(missing)} missing")
        obs, act, names = z["obs"], z["act"], [str(n) for n in z["clip_names"]]
        held = [str(n) for n in z["holdout"]]
        env = z["env"] if "env" in z.files else None
    if names != list(lib.clip_names):
        raise SystemExit(f"{run / 'labels.npz'}: field 'clip_names': labels of another library ({names})")
    if held != sorted(holdout):
        raise SystemExit(f"{run / 'labels.npz'}: field 'holdout': labelled with {held} held out, --holdout is "
                         f"{sorted(holdout)} (held-out clips would leak into the labels)")  # fmt: skip
    rounds = json.loads((run / "rounds.json").read_text())
    if not rounds or rounds[-1].get("labels") != len(obs) or len(act) != len(obs):
        raise SystemExit(f"{run / 'rounds.json'}: field 'labels': {rounds[-1].get('labels') if rounds else None} "
                         f"!= {len(obs)} observations / {len(act)} actions in labels.npz")  # fmt: skip
    if env is None:
        if envs is None:
            report = run / "mpc_dagger.json"
            if not report.is_file():
                raise SystemExit(
                    f"{run / 'labels.npz'}: no field 'env' and no {report.name} to read the run's --envs from"
                )
            envs = int(json.loads(report.read_text())["meta"]["args"]["envs"])
        if len(obs) % envs:
            raise SystemExit(f"{run / 'labels.npz'}: no field 'env' and {len(obs)} labels are not rows of {envs} envs")
        env = (np.arange(len(obs)) % envs).astype(np.int32)
    return obs, act, env, rounds


def load_frames(run: Path, n: int | None = None) -> np.ndarray | None:
    """Each label's global reference frame from ``run/labels.npz`` (None for files written before it was
    saved); ``SystemExit`` when it does not have one frame per label."""
    with np.load(run / "labels.npz") as z:
        if "frames" not in z.files:
            return None
        frames, count = z["frames"], len(z["obs"]) if n is None else n
    if frames.shape != (count,):
        raise SystemExit(f"{run / 'labels.npz'}: field 'frames': shape {frames.shape}, expected ({count},)")
    return frames


def load_run_with_frames(run: Path, lib, holdout, *, envs: int | None = None):
    """``(obs, act, env, frames, rounds)`` of a run whose ``labels.npz`` has each label's reference frame
    (:func:`load_run`'s checks); ``SystemExit`` naming the file when it has none."""
    obs, act, env, rounds = load_run(run, lib, holdout, envs=envs)
    frames = load_frames(run, len(obs))
    if frames is None:
        raise SystemExit(f"{run / 'labels.npz'}: no field 'frames' (written before mpc_dagger.py saved them: "
                         "rerun it)")  # fmt: skip
    return obs, act, env, frames, rounds


def expert_spec(args) -> dict:
    """The expert options that shape a label: ``MpcCfg``'s fields and ``experts`` (what :func:`make_mpc` builds;
    recorded with each round, compared on ``--resume``)."""
    return {"samples": args.samples, "horizon": args.horizon, "temperature": args.temperature,
            "experts": getattr(args, "experts", 1), "warm_start": not getattr(args, "no_warm_start", False),
            "frame_noise": getattr(args, "frame_noise", False), "iterations": getattr(args, "iterations", 1),
            "w_v": getattr(args, "w_v", 0.0)}  # fmt: skip


def check_expert(run: Path, rounds: list[dict], spec: dict) -> None:
    """``SystemExit`` naming ``rounds.json``'s field ``expert`` when more labels would come from another expert
    than the run's (rounds written before the field was saved are not checked)."""
    saved = rounds[-1].get("expert") if rounds else None
    if saved is not None and saved != spec:
        diff = {k: (saved.get(k), spec.get(k)) for k in sorted(set(saved) | set(spec)) if saved.get(k) != spec.get(k)}
        raise SystemExit(f"{run / 'rounds.json'}: field 'expert': the run's labels come from another expert "
                         f"(saved vs now: {diff}); give the same expert options or a new --out")  # fmt: skip


def make_mpc(lib, num_envs: int, env_cfg, args, *, seed: int):
    """The expert: one :class:`BatchedMpc`, or with ``--experts K`` > 1 the mean of K independent ones."""
    from warploco.imitation import mpc as M

    spec = expert_spec(args)
    k = spec.pop("experts")

    def one(s):
        cfg = M.MpcCfg(**spec, seed=s)
        return M.BatchedMpc(lib, num_envs, env_cfg, cfg, backend=args.backend, device=args.device)

    return one(seed) if k == 1 else M.MpcEnsemble([one(seed + 7919 * i) for i in range(k)])


def mpc_rows(lib, names, cfg, env_cfg, args, *, baselines: bool = False, blend_actor=None,
             blends: tuple[float, ...] = ()) -> list[dict]:  # fmt: skip
    """The MPC expert as a row of the C MuJoCo table (``closed_loop.measure``'s starts, horizon and held
    errors); with ``baselines`` also the table's parameter-free rows of the same starts (else dropped: the main
    table has them). With ``blend_actor``, its own row (``actor``, the same starts) and one more row per α of
    ``blends``, ``mpc_blend_<α>``: the executed action is ``(1 - α) · expert + α · actor`` (the expert replans
    from the state that reached), i.e. how much of the actor's deviation from the expert the closed loop
    tolerates."""
    from warploco import robot
    from warploco.imitation import closed_loop as CL
    from warploco.imitation import dagger as D

    mpc = make_mpc(lib, cfg.num_envs, env_cfg, args, seed=args.seed + 99)
    q0, scale = robot.H1.default_joint_pos, env_cfg.control.action_scale
    actor = D.actor_policy(blend_actor) if blend_actor is not None else None

    def expert_row(alpha: float):
        def make(roll):
            mpc.reset()  # fresh plans for each clip kind's starts

            def policy(obs):
                a = torch.as_tensor((mpc(roll._frame.numpy(), roll.qpos, roll.qvel) - q0) / scale)
                return a if alpha == 0 else (1 - alpha) * a + alpha * actor(obs).to(a.dtype)

            return policy

        return make

    experts = {"mpc_expert": expert_row(0.0)}
    for alpha in blends:
        if not 0 < alpha <= 1 or actor is None:
            raise ValueError(f"blend {alpha}: expected 0 < α <= 1 and an actor to blend")
        experts[f"mpc_blend_{alpha:g}"] = expert_row(alpha)
    actors = {} if blend_actor is None else {"actor": blend_actor}
    rows = CL.measure(lib, actors, cfg, clips=names, engine="mujoco", env_cfg=env_cfg, experts=experts)
    return rows if baselines else [r for r in rows if r["policy"] not in CL.ROW_NAMES]


if __name__ == "__main__":
    main()
