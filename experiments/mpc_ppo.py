"""Does RL on a tracking reward make a pretrained actor track in closed loop? (issue 17; CPU or GPU)

Every MSE distillation of the sampling-MPC expert gives students that fall at 0.7-1.5 s (``mpc_dagger.py``,
``mpc_privileged.py``, ``mpc_recurrent.py``); an ES probe on the last layer (``mpc_es.py``) moved survival by
+0.02-0.35 s. This script fine-tunes the whole student (or a pretrained actor) with PPO on a DeepMimic-style tracking
reward on the training clips, in C MuJoCo (``--engine mujoco``, CPU) or in MuJoCo Warp (``--engine warp``, the
env's model and captured step; thousands of envs on a GPU), then measures it on the held-out clips:

1. fit ``student_reference`` (or, ``--observation goal``, ``student_goal``) of ``mpc_privileged.py`` to a run's
   labels (the same fit and early stopping), or take the actor of an actor file (``--init-actor``, e.g.
   ``warploco pretrain``'s); it is the PPO actor's mean, with a learned state-independent log std (``--init-std`` in
   action units);
2. a batched tracking env (:class:`TrackingEnv`): reference state init at random frames of the training clips with
   ``closed_loop``'s start noise, per step reward ``0.5 exp(-(e_q/0.2)^2) + 0.3 exp(-(e_ee/0.1)^2) +
   0.2 exp(-(e_tilt/0.2)^2)`` (joint RMS [rad], mean hand/foot error [m], root tilt [rad] against the reference's
   next frame, all in [0, 1], so staying up pays), termination at a fall (``closed_loop``'s rule), truncation at
   the clip's end (bootstrapped);
3. PPO (clipped surrogate, GAE, a separate critic; the first ``--critic-warmup`` iterations train the critic only,
   so the first actor steps use a fitted value);
4. the closed-loop table (64 envs, the same starts as ``mpc_privileged.py``'s; ``--eval-engine``) on the held-out
   and the training clips: the parameter-free rows, the student before and after PPO (its mean action). A
   goal-observation student is also written as an actor file (``actor_ppo.pt``).

    python experiments/mpc_ppo.py --motions lib.npz --run RUN --holdout NAME ... --out DIR [--time-limit-s S]
    python experiments/mpc_ppo.py --motions lib.npz --init-actor actor.pt --observation goal --engine warp \
        --device cuda:0 --envs 4096 --holdout NAME ... --out DIR [--resume DIR/ppo.pt]
"""

from __future__ import annotations

import argparse
import copy
import json
import logging
import math
import sys
import time
from pathlib import Path

import numpy as np
import torch
from torch import nn

sys.path.insert(0, str(Path(__file__).resolve().parent))

log = logging.getLogger("mpc_ppo")

REWARD_SCALES = {"joint": 0.2, "ee": 0.1, "tilt": 0.2}
"""The error [rad, m, rad] at which a reward term has fallen to exp(-1)."""
REWARD_WEIGHTS = {"joint": 0.5, "ee": 0.3, "tilt": 0.2}


def tracking_reward(joint_err: torch.Tensor, ee_err: torch.Tensor, tilt: torch.Tensor) -> torch.Tensor:
    """DeepMimic-style reward in [0, 1] from the per-env joint RMS [rad], mean end-effector error [m] and root tilt
    [rad] against the reference's next frame."""
    terms = {"joint": joint_err, "ee": ee_err, "tilt": tilt}
    return sum(REWARD_WEIGHTS[k] * torch.exp(-(terms[k] / REWARD_SCALES[k]).square()) for k in terms)


def gae(rewards: torch.Tensor, values: torch.Tensor, next_values: torch.Tensor, dones: torch.Tensor,
        gamma: float, lam: float) -> tuple[torch.Tensor, torch.Tensor]:  # fmt: skip
    """Generalised advantage estimates and returns. ``rewards``, ``values``, ``dones`` (T, N): step t's reward,
    V(s_t) and whether the episode ended (fall or truncation) after step t; ``next_values`` (T, N): V(s_{t+1}) of
    the state the step reached (0 after a fall; the truncated state's value after a truncation, so a truncation
    bootstraps). The recursion stops at ``dones``."""
    T = rewards.shape[0]
    adv = torch.zeros_like(rewards)
    last = torch.zeros_like(rewards[0])
    for t in reversed(range(T)):
        delta = rewards[t] + gamma * next_values[t] - values[t]
        last = delta + gamma * lam * (1.0 - dones[t].float()) * last
        adv[t] = last
    return adv, adv + values


def adapt_lr(lr: float, kl: float, desired_kl: float, lo: float = 1e-7, hi: float = 1e-3) -> float:
    """rsl-rl's adaptive schedule: the step shrinks by 1.5 when the minibatch's KL exceeds twice the target,
    grows by 1.5 below half of it, within ``[lo, hi]``."""
    if kl > 2.0 * desired_kl:
        return max(lo, lr / 1.5)
    if 0.0 <= kl < 0.5 * desired_kl:
        return min(hi, lr * 1.5)
    return lr


def make_critic(student, hidden=(512, 256, 128)):
    """V(s): a one-output ``mpc_privileged.Student`` on the student's normalised inputs (its mean / std, copied)."""
    from mpc_privileged import Student

    critic = Student(torch.zeros(1, student.mean.numel()), hidden=hidden, out=1)
    critic.mean.copy_(student.mean)
    critic.std.copy_(student.std)
    return critic


def _linears(seq: nn.Module) -> list[nn.Linear]:
    return [m for m in seq if isinstance(m, nn.Linear)]


def _copy_layers(src: nn.Module, dst: nn.Module) -> None:
    """The weights and biases of ``src``'s linear layers into ``dst``'s (same shapes, in order)."""
    with torch.no_grad():
        for a, b in zip(_linears(src), _linears(dst), strict=True):
            b.weight.copy_(a.weight)
            b.bias.copy_(a.bias)


def _action_gap(actor, student, obs: torch.Tensor) -> float:
    """Largest |action difference| of an actor file's actor and a student on ``obs``."""
    from warploco.actor import act

    with torch.no_grad():
        return float((act(actor.eval(), obs) - student(obs)).abs().max())


def student_from_actor(path: Path):
    """An actor file (``warploco.actor.load_actor``: rsl-rl MLP + observation normaliser) as an
    ``mpc_privileged.Student`` (the same layers and normalisation), checked to act alike on random observations;
    :func:`export_actor` is its inverse."""
    from mpc_privileged import Student

    from warploco.actor import load_actor

    actor, _ = load_actor(path)
    lin = _linears(actor.mlp)
    acts = {type(m) for m in actor.mlp if not isinstance(m, nn.Linear)}
    if acts != {nn.ELU}:
        raise ValueError(f"{path}: field 'policy_cfg': the student is an ELU MLP, the actor's activations are {acts}")
    student = Student(torch.zeros(1, lin[0].in_features), hidden=[m.out_features for m in lin[:-1]],
                      out=lin[-1].out_features)  # fmt: skip
    _copy_layers(actor.mlp, student.net)
    norm = actor.obs_normalizer
    with torch.no_grad():
        if hasattr(norm, "_mean"):  # rsl-rl's EmpiricalNormalization divides by std + eps
            student.mean.copy_(norm._mean.view_as(student.mean))
            student.std.copy_((norm._std + norm.eps).view_as(student.std))
        else:
            student.mean.zero_()
            student.std.fill_(1.0)
    gap = _action_gap(actor, student, torch.randn(64, lin[0].in_features))
    if not gap < 1e-4:
        raise RuntimeError(f"student_from_actor: {path}'s actor and the student differ by {gap:.2e}")
    return student.eval()


class TrackingEnv:
    """Batched tracking episodes on a reference rollout's state, observation and fall rule: C MuJoCo
    (``engine="mujoco"``, ``closed_loop.MjReferenceRollout``, CPU) or the MuJoCo Warp env (``engine="warp"``,
    ``dagger.ReferenceRollout`` on ``device``, one captured graph per step). The observation is the policy's, plus
    (``reference``) ``mpc_privileged.reference_features`` of the current frame. Tensors live on :attr:`device`."""

    def __init__(self, lib, clips: list[int], num_envs: int, env_cfg, *, start_noise: float, seed: int,
                 min_remaining: int = 25, balance_kinds: bool = False, reference: bool = True,
                 engine: str = "mujoco", device: str = "cpu"):  # fmt: skip
        from warploco import robot
        from warploco.imitation import closed_loop as CL
        from warploco.imitation import dagger as D

        if engine not in ("mujoco", "warp"):
            raise ValueError(f"TrackingEnv: engine {engine!r}, expected 'mujoco' or 'warp'")
        if engine == "mujoco" and device != "cpu":
            raise ValueError(f"TrackingEnv: the mujoco engine runs on the CPU, got device {device!r}")
        self.lib, self.cfg, self.engine = lib, env_cfg, engine
        if engine == "mujoco":
            self.roll = CL.MjReferenceRollout(lib, num_envs, env_cfg=env_cfg, goal_lookahead=5)
            self.device = torch.device("cpu")
        else:
            self.roll = D.ReferenceRollout(lib, num_envs, device, env_cfg=env_cfg, goal_lookahead=5)
            self.device = self.roll.env.torch_device
        self.rng = np.random.default_rng(seed)
        self.start_noise, self.min_remaining, self.reference = start_noise, min_remaining, reference
        by_kind = CL.clips_by_kind(lib, [lib.clip_names[c] for c in clips])
        self.groups = list(by_kind.values()) if balance_kinds else [clips]
        self.q0 = robot.H1.default_joint_pos
        self.num_joints = robot.NUM_JOINTS
        self.steps = torch.zeros(num_envs, dtype=torch.int64, device=self.device)
        self.roll.start(self._draw(num_envs), joint_offset=self._noise(num_envs))

    def _draw(self, k: int) -> np.ndarray:
        """``k`` start frames: uniform over the frames of the clips, or (``balance_kinds``) over those of a clip kind
        drawn uniformly per env."""
        draws = [self.roll.sample_starts(g, self.rng, min_remaining=self.min_remaining)[:k] for g in self.groups]
        pick = self.rng.integers(0, len(draws), size=k)
        return np.stack(draws)[pick, np.arange(k)]

    def _noise(self, k: int) -> np.ndarray:
        return self.start_noise * self.rng.standard_normal((k, self.num_joints))

    def obs(self, ee: torch.Tensor | None = None) -> torch.Tensor:
        """The student's input; ``ee``: the current state's end effectors when already computed (C MuJoCo)."""
        from mpc_privileged import reference_features

        r = self.roll
        base = r._obs(ee).float() if self.engine == "mujoco" else r.env.obs["policy"].clone()
        if not self.reference:
            return base
        feats = torch.as_tensor(reference_features(self.lib, r._frame.cpu().numpy()), device=self.device)
        return torch.cat([base, feats.float()], 1)

    def _physics(self, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """One policy step of the engine; returns the fall flags (N,), the qpos (N, 26, float32) and the end
        effectors in the heading frame (N, 4, 3) of the state reached."""
        r = self.roll
        clip = self.cfg.control.action_clip
        if self.engine == "warp":
            from warploco.warp_setup import init_warp

            wp = init_warp()
            _, _, nonfinite, _ = r.env.step(torch.nan_to_num(action.float(), nan=0.0).clamp(-clip, clip).contiguous())
            fell = r.fallen() | nonfinite  # the env resets a non-finite state itself (falls are disabled there)
            return fell, r.env.qpos, wp.to_torch(r.env.ee_pos_h)
        a = np.clip(np.nan_to_num(action.double().numpy(), nan=0.0), -clip, clip)
        r.qpos, r.qvel = r.dyn.step(r.qpos, r.qvel, self.q0 + r.action_scale * a)
        r.last_action = a
        bad = ~np.isfinite(r.qpos).all(1) | ~np.isfinite(r.qvel).all(1)
        if bad.any():  # a blown-up env is a fall; give it a finite state so the batch's kernels go on
            qp0, qv0 = self.lib.qpos_qvel(r._start[bad])
            r.qpos[bad], r.qvel[bad] = qp0, qv0
        fell = r.fallen() | torch.as_tensor(bad)
        return fell, torch.as_tensor(r.qpos, dtype=torch.float32), r._ee()

    def step(self, action: torch.Tensor) -> dict:
        """Apply ``action`` (N, 19) [action units]; returns the reward, ``fell`` / ``truncated`` (N,), the
        observation reached (``obs_next``, before any reset) and the observation to act on next (``obs``: reset envs
        start a new episode), the envs that restarted (``restarted``, ascending) and the lengths of the episodes that
        ended."""
        from warploco.imitation.dagger import tilt_angle_sq_torch

        r = self.roll
        frame = r._frame
        fell, qpos, ee = self._physics(action)
        nxt = torch.minimum(frame + 1, r.last_frame[frame])
        r._frame = nxt
        self.steps += 1
        jerr = (qpos[:, 7:] - r.q_ref[nxt]).square().mean(1).sqrt()
        eerr = (ee - r.ee_ref[nxt]).norm(dim=-1).mean(1)
        tilt = tilt_angle_sq_torch(qpos[:, 3:7], r.root_quat_ref[nxt]).sqrt()
        reward = torch.where(fell, 0.0, tracking_reward(jerr, eerr, tilt))
        truncated = ~fell & (nxt >= r.last_frame[nxt])
        if self.engine == "warp":
            r._set_goals()  # the next frame's goal into the command, observations rebuilt
            obs_next = self.obs()
        else:
            obs_next = self.obs(ee)
        done = fell | truncated
        idx = torch.nonzero(done).squeeze(1)  # the step's one host sync: the restarts are drawn on the host
        lengths = self.steps[idx]
        if len(idx):
            k = len(idx)
            r.start(self._draw(k), envs=idx.cpu().numpy(), joint_offset=self._noise(k))
            self.steps[idx] = 0
            obs = self.obs()  # (warp: start rebuilt the observations)
        else:
            obs = obs_next
        return {"reward": reward, "fell": fell, "truncated": truncated, "obs_next": obs_next, "obs": obs,
                "restarted": idx, "lengths": lengths, "lengths_fell": fell[idx], "joint_err": jerr}  # fmt: skip


def export_actor(student, template: Path, path: Path, obs: torch.Tensor, env_cfg, meta: dict) -> None:
    """Write a goal-observation student as an actor file (``warploco.actor.save_actor``; the architecture and policy
    config of the actor file ``template``), checking that the file's actor acts as the student on ``obs``;
    :func:`student_from_actor` is its inverse."""
    from warploco.actor import load_actor, policy_cfg_of, save_actor

    actor, ckpt = load_actor(template)
    shapes_s = [tuple(m.weight.shape) for m in _linears(student.net)]
    shapes_a = [tuple(m.weight.shape) for m in _linears(actor.mlp)]
    if shapes_s != shapes_a:
        raise ValueError(f"export_actor: the student's layers {shapes_s} differ from {template}'s {shapes_a}")
    _copy_layers(student.net, actor.mlp)
    norm = actor.obs_normalizer
    with torch.no_grad():  # rsl-rl's EmpiricalNormalization divides by std + eps; the student by std (>= eps)
        norm._mean.copy_(student.mean.view_as(norm._mean))
        norm._std.copy_((student.std - norm.eps).view_as(norm._std))
        norm._var.copy_(norm._std.square())
    gap = _action_gap(actor, student, obs)
    if not gap < 1e-4:
        raise RuntimeError(f"export_actor: the exported actor differs from the student by {gap:.2e}")
    save_actor(path, actor, policy_cfg=policy_cfg_of(ckpt), env_cfg=env_cfg, meta=meta)
    log.info("wrote %s (max action gap to the student %.1e)", path, gap)


def main(argv=None) -> None:
    from mpc_dagger import print_short_tables
    from mpc_es import add_table_arguments, split_tables, start_logging
    from mpc_privileged import add_run_arguments, fit_student, load_split, reference_features, student_policy

    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    add_run_arguments(p, run_required=False)
    p.add_argument(
        "--init-actor",
        type=Path,
        default=None,
        help="start from this actor file (any that warploco train --init accepts; goal observation) instead of a "
        "student fitted to --run's labels",
    )
    p.add_argument("--engine", choices=("mujoco", "warp"), default="mujoco", help="the training env's physics")
    p.add_argument("--device", default="cpu", help="Warp / torch device of the warp engine (cuda:0)")
    p.add_argument("--envs", type=int, default=256, help="parallel training envs")
    p.add_argument("--horizon", type=int, default=24, help="steps per env per PPO iteration")
    p.add_argument("--iterations", type=int, default=100000, help="PPO iterations (or until --time-limit-s)")
    p.add_argument("--time-limit-s", type=float, default=3600.0, help="stop training after this wall time")
    p.add_argument("--critic-warmup", type=int, default=10, help="iterations that train only the critic")
    p.add_argument("--init-std", type=float, default=0.15, help="initial action std [action units]")
    p.add_argument("--actor-lr", type=float, default=1e-5, help="initial actor step (then adapted to --desired-kl)")
    p.add_argument(
        "--desired-kl", type=float, default=0.01, help="rsl-rl's adaptive step: /1.5 above 2x, *1.5 below 0.5x"
    )
    p.add_argument("--critic-lr", type=float, default=5e-4)
    p.add_argument("--epochs-ppo", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--clip", type=float, default=0.2)
    p.add_argument("--gamma", type=float, default=0.98)
    p.add_argument("--lam", type=float, default=0.95)
    p.add_argument("--start-noise", type=float, default=0.02)
    p.add_argument(
        "--observation",
        choices=("reference", "goal"),
        default="reference",
        help="the student's inputs: the policy observation + reference features, or the policy observation "
        "only (goal; then also written as an actor file, actor_ppo.pt, that warploco train --init loads)",
    )
    p.add_argument(
        "--balance-kinds",
        action="store_true",
        help="start each episode on a clip kind drawn uniformly (default: uniform over all frames)",
    )
    p.add_argument("--checkpoint-every", type=int, default=20)
    p.add_argument("--resume", type=Path, default=None, help="a ppo.pt of an earlier call (actor, critic, optimisers)")
    add_table_arguments(p)
    args = p.parse_args(argv)
    if args.envs < 1 or args.horizon < 1 or args.init_std <= 0:
        raise SystemExit(f"--envs >= 1, --horizon >= 1, --init-std > 0 expected, got {args.envs}, {args.horizon}, "
                         f"{args.init_std}")  # fmt: skip
    if (args.run is None) == (args.init_actor is None):
        raise SystemExit("give exactly one of --run (fit a student to an mpc_dagger.py run) and --init-actor")
    if args.init_actor is not None and args.observation != "goal":
        raise SystemExit("--init-actor: an actor file observes the goal only; pass --observation goal")
    start_logging()

    from warploco import robot
    from warploco.atomic import atomic_path, write_text_atomic
    from warploco.config import EnvCfg

    t0 = time.perf_counter()
    torch.set_num_threads(2)
    env_cfg = EnvCfg()
    reference = args.observation == "reference"
    if args.init_actor is not None:
        from warploco.imitation import pretrain as P

        lib = P.load_library(args.motions)
        student, fit, labels = student_from_actor(args.init_actor), None, 0
        template, name = args.init_actor, "init_actor"
        log.info("%s: the student of actor file %s", name, args.init_actor)
    else:
        lib, obs, act, env, frames, rounds, val = load_split(args)
        x = (np.concatenate([obs, reference_features(lib, frames)], 1) if reference else obs).astype(np.float32)
        student, fit = fit_student(x, act.astype(np.float32), val, epochs=args.epochs, lr=args.lr, batch=512,
                                   seed=args.seed)  # fmt: skip
        template, name, labels = args.run / "actor_mpc_dagger.pt", f"student_{args.observation}", len(obs)
        log.info(f"{name}: train MSE %.4f, val MSE %.4f (epoch %d)", fit["train_mse"], fit["val_mse"],
                 fit["best_epoch"])  # fmt: skip
    before = copy.deepcopy(student)
    torch.manual_seed(args.seed + 7)
    train_clips = [c for c, n in enumerate(lib.clip_names) if n not in args.holdout]
    tenv = TrackingEnv(lib, train_clips, args.envs, env_cfg, start_noise=args.start_noise, seed=args.seed + 11,
                       balance_kinds=args.balance_kinds, reference=reference, engine=args.engine,
                       device=args.device)  # fmt: skip
    dev = tenv.device
    actor = student.to(dev).train()
    critic = make_critic(student).to(dev)
    log_std = nn.Parameter(torch.full((robot.NUM_JOINTS,), math.log(args.init_std), device=dev))
    opt_a = torch.optim.Adam([*actor.net.parameters(), log_std], lr=args.actor_lr)
    opt_c = torch.optim.Adam(critic.parameters(), lr=args.critic_lr)
    history, it0 = [], 0
    if args.resume is not None:
        ck = torch.load(args.resume, weights_only=False, map_location=dev)
        actor.load_state_dict(ck["actor"])
        critic.load_state_dict(ck["critic"])
        with torch.no_grad():
            log_std.copy_(ck["log_std"])
        opt_a.load_state_dict(ck["opt_a"])
        opt_c.load_state_dict(ck["opt_c"])
        history, it0 = ck["history"], ck["iteration"]
        log.info("resumed %s at iteration %d", args.resume, it0)
        tenv.rng = np.random.default_rng(args.seed + 11 + it0)  # fresh episode starts for the continuation
    args.out.mkdir(parents=True, exist_ok=True)

    def save(it: int) -> None:
        ck = {"actor": actor.state_dict(), "critic": critic.state_dict(), "log_std": log_std.detach(),
              "opt_a": opt_a.state_dict(), "opt_c": opt_c.state_dict(), "history": history,
              "iteration": it, "args": {k: str(v) for k, v in vars(args).items()}}  # fmt: skip
        with atomic_path(args.out / "ppo.pt") as tmp:
            torch.save(ck, tmp)

    actor_lr = opt_a.param_groups[0]["lr"]
    o = tenv.obs()
    T, N = args.horizon, args.envs
    steps_total = sum(h["samples"] for h in history)
    t_train = time.perf_counter()
    it = it0
    while it < it0 + args.iterations and time.perf_counter() - t_train < args.time_limit_s:
        ti = time.perf_counter()
        buf = {k: [] for k in ("obs", "act", "mu", "logp", "val", "rew", "next_val", "done")}
        ended_t, ended_fell_t, jerr_t = [], [], []  # device tensors, read once per iteration (no per-step sync)
        with torch.no_grad():
            v = critic(o).squeeze(-1)  # the critic changed in the last update: V(o) afresh once per iteration
            for _ in range(T):
                mu = actor(o)
                std = log_std.exp()
                a = mu + std * torch.randn_like(mu)
                logp = torch.distributions.Normal(mu, std).log_prob(a).sum(-1)
                s = tenv.step(a)
                done = s["fell"] | s["truncated"]
                v_reached = critic(s["obs_next"]).squeeze(-1)
                nv = torch.where(s["fell"], 0.0, v_reached)
                for k, val_ in (("obs", o), ("act", a), ("mu", mu), ("logp", logp), ("val", v), ("rew", s["reward"]),
                                ("next_val", nv), ("done", done)):  # fmt: skip
                    buf[k].append(val_)
                ended_t.append(s["lengths"])
                ended_fell_t.append(s["lengths_fell"])
                jerr_t.append(s["joint_err"].mean())
                o = s["obs"]
                v = v_reached  # V of the next observation: the reached state's, except where an episode restarted
                if len(s["restarted"]):  # (v_reached is not stored: nv is a new tensor)
                    v[s["restarted"]] = critic(o[s["restarted"]]).squeeze(-1)
        ended = torch.cat(ended_t).tolist()
        ended_fell = torch.cat(ended_fell_t).tolist()
        jerrs = torch.stack(jerr_t).double().cpu().numpy()
        B = {k: torch.stack(v) for k, v in buf.items()}
        adv, ret = gae(B["rew"], B["val"], B["next_val"], B["done"], args.gamma, args.lam)
        flat = {k: v.reshape(T * N, *v.shape[2:]) for k, v in B.items()}
        adv_f, ret_f = adv.reshape(-1), ret.reshape(-1)
        adv_f = (adv_f - adv_f.mean()) / (adv_f.std() + 1e-8)
        train_actor = it >= args.critic_warmup
        std_old = log_std.detach().exp().clone()
        kls, clipfrac, vloss = [], [], []
        for _ in range(args.epochs_ppo):
            perm = torch.randperm(T * N, device=dev)
            for mb in perm.chunk(args.minibatches):
                ob = flat["obs"][mb]
                v = critic(ob).squeeze(-1)
                lv = (v - ret_f[mb]).square().mean()
                opt_c.zero_grad()
                lv.backward()
                nn.utils.clip_grad_norm_(critic.parameters(), 1.0)
                opt_c.step()
                vloss.append(lv.item())
                if not train_actor:
                    continue
                mu = actor(ob)
                dist = torch.distributions.Normal(mu, log_std.exp())
                logp = dist.log_prob(flat["act"][mb]).sum(-1)
                ratio = (logp - flat["logp"][mb]).exp()
                a_mb = adv_f[mb]
                la = -torch.min(ratio * a_mb, ratio.clamp(1 - args.clip, 1 + args.clip) * a_mb).mean()
                opt_a.zero_grad()
                la.backward()
                nn.utils.clip_grad_norm_([*actor.net.parameters(), log_std], 1.0)
                opt_a.step()
                with torch.no_grad():  # analytic KL(old || new) of the diagonal Gaussians, rsl-rl's schedule
                    s_old, s_new = std_old, log_std.exp()
                    kl = (torch.log(s_new / s_old) + (s_old.square() + (flat["mu"][mb] - mu).square())
                          / (2 * s_new.square()) - 0.5).sum(-1).mean()  # fmt: skip
                    kls.append(float(kl))
                    actor_lr = adapt_lr(actor_lr, kls[-1], args.desired_kl)
                    for g in opt_a.param_groups:
                        g["lr"] = actor_lr
                    clipfrac.append(float(((ratio - 1).abs() > args.clip).float().mean()))
        steps_total += T * N
        h = {"iteration": it, "samples": T * N, "samples_total": steps_total,
             "reward_mean": float(B["rew"].mean()), "episodes_ended": len(ended),
             "episode_len_s": float(np.mean(ended)) * env_cfg.policy_dt if ended else math.nan,
             "fall_frac": float(np.mean(ended_fell)) if ended_fell else math.nan,
             "joint_err": float(np.mean(jerrs)), "value_loss": float(np.mean(vloss)),
             "kl": float(np.mean(kls)) if kls else 0.0, "clip_frac": float(np.mean(clipfrac)) if clipfrac else 0.0,
             "std": float(log_std.detach().exp().mean()), "actor_lr": actor_lr, "actor_trained": train_actor,
             "wall_s": time.perf_counter() - ti}  # fmt: skip
        history.append(h)
        log.info("it %4d: %7d samples, reward %.3f, %3d episodes ended (%.2f s, %.0f %% falls), joint %.3f, "
                 "V loss %.4f, kl %.4f, clip %.2f, std %.3f, lr %.1e, %.1f s", it, steps_total, h["reward_mean"],
                 h["episodes_ended"], h["episode_len_s"], 100 * h["fall_frac"], h["joint_err"], h["value_loss"],
                 h["kl"], h["clip_frac"], h["std"], actor_lr, h["wall_s"])  # fmt: skip
        it += 1
        if it % args.checkpoint_every == 0:
            save(it)
    save(it)
    actor = actor.cpu().eval()

    experts = {name: student_policy(before, lib, reference=reference),
               f"{name}_ppo": student_policy(actor, lib, reference=reference)}  # fmt: skip
    if not reference:
        export_actor(actor, template, args.out / "actor_ppo.pt", tenv.obs().cpu(), env_cfg,
                     meta={"script": "experiments/mpc_ppo.py", "samples": steps_total, "engine": args.engine,
                           "args": {k: str(v) for k, v in vars(args).items()}})  # fmt: skip
    tables = {}
    if args.eval_envs > 0:
        tables = split_tables(lib, args, [lib.clip_names[c] for c in train_clips], env_cfg, experts)
    report = {
        "fit": fit,
        "history": history,
        "tables": tables,
        "labels": labels,
        "engine": args.engine,
        "device": args.device,
        "samples_total": steps_total,
        "wall_s": time.perf_counter() - t0,
        "reward": {"scales": REWARD_SCALES, "weights": REWARD_WEIGHTS},
        "meta": {"script": "experiments/mpc_ppo.py", "args": {k: str(v) for k, v in vars(args).items()}},
    }
    write_text_atomic(args.out / "mpc_ppo.json", json.dumps(report, indent=1, default=float))
    if tables:
        print_short_tables(tables, policy_width=24)


if __name__ == "__main__":
    main()
