"""PPO training (stage 2): rsl-rl's ``OnPolicyRunner`` and PPO as shipped, on :class:`H1GoalEnv`.

:func:`train` builds everything from a typed :class:`~warploco.rl.presets.TrainCfg` and writes a run
folder::

    RUN/config.json         the full config (preset, env, runner, sizes, seed, device, command line)
    RUN/train.csv           one row per PPO iteration (:data:`CSV_COLUMNS`)
    RUN/model_<it>.pt       checkpoints (atomic: temp file + rename), one per ``save_interval``
                            iterations and at the end; ``latest_checkpoint(RUN)`` finds the newest
    RUN/events.*            TensorBoard logs (rsl-rl's table + our per-term rewards and errors)
    RUN/report.json         summary of the last call (env steps, wall time, throughput)

Checkpoints are rsl-rl's own (``actor_state_dict``, ``critic_state_dict``, ``optimizer_state_dict``,
``iter``) plus ``infos["warploco"]`` (:mod:`warploco.rl.checkpoint`): metadata that lets a
checkpoint be checked against the observation layout and robot it is loaded into, and the
training state that makes ``--resume`` continue the run exactly (torch RNG states, the env's state
and random streams, the logger's running sums, PPO's adaptive learning rate is in the optimizer).

No host syncs in the collection loop apart from rsl-rl's own reward bookkeeping, which this runner
replaces by device-side accumulation (one sync per iteration): rsl-rl's logger calls
``nonzero().cpu()`` every step.
"""

from __future__ import annotations

import csv
import dataclasses
import json
import logging
import math
import re
import time
from dataclasses import dataclass
from pathlib import Path

import torch
from rsl_rl.runners import OnPolicyRunner

from warploco.atomic import atomic_path, write_text_atomic
from warploco.config import to_dict
from warploco.envs.h1_goal import H1GoalEnv
from warploco.envs.rsl_rl import RslRlVecEnv
from warploco.rl import checkpoint as ckpt_mod
from warploco.rl.config import to_rsl_rl
from warploco.rl.presets import TrainCfg

log = logging.getLogger(__name__)

CSV_COLUMNS = (
    "iteration",
    "env_steps",
    "wall_s",
    "mean_return",
    "mean_episode_length",
    "lin_vel_error",
    "yaw_rate_error",
    "hand_pos_error",
    "fall_rate",
    "episodes",
    "collect_s",
    "learn_s",
    "action_std",
    "learning_rate",
)
"""Columns of ``train.csv``: PPO updates done, env steps so far, training wall time [s], mean return
and length [steps] of the (up to 100) latest finished episodes, mean goal errors over the
iteration's steps [m/s, rad/s, m], fraction of the iteration's finished episodes that fell, number
of finished episodes, the iteration's collection and update times [s], mean action std, PPO lr."""


@dataclass
class TrainResult:
    """What :func:`train` did."""

    run_dir: Path
    checkpoint: Path
    iterations: int
    """PPO updates in the run so far (all calls of a resumed run)."""
    env_steps: int
    wall_s: float
    """Training wall time of the whole run so far [s]."""
    steps_per_s: float
    """Env steps per second of this call (collection + update)."""
    collect_s: float
    """Collection time of this call [s]."""
    learn_s: float
    """PPO update time of this call [s]."""
    world_size: int = 1
    """Processes (ranks) that trained; ``env_steps`` and ``steps_per_s`` are totals over them."""


class WarplocoRunner(OnPolicyRunner):
    """``OnPolicyRunner`` with atomic checkpoints carrying warploco metadata and training state,
    sync-free episode bookkeeping, a per-iteration CSV, and an action-std guard.

    With ``dist`` (:mod:`warploco.rl.distributed`), one rank of a data-parallel run: NCCL on
    ``cuda:LOCAL_RANK`` or gloo on the CPU, advantages normalised over all ranks, the CSV's episode
    statistics and env steps totals over the ranks, checkpoints (rank 0 only) holding every rank's state.
    """

    def __init__(
        self, env: RslRlVecEnv, cfg: TrainCfg, log_dir: Path | None, device: str, meta: dict, dist=None
    ) -> None:
        self.dist = dist  # read by _configure_multi_gpu, which OnPolicyRunner.__init__ calls
        self.world_size = dist.world_size if dist is not None else 1
        self._rank_states: tuple[int, list] | None = None
        super().__init__(env, to_rsl_rl(cfg.runner), log_dir=str(log_dir) if log_dir else None, device=device)
        if dist is not None:
            from warploco.rl.distributed import normalize_advantages_globally

            normalize_advantages_globally(self.alg)
        self.meta = meta
        self.updates = 0
        self.wall_s = 0.0
        self.collect_s = 0.0  # this process's collection / update seconds
        self.learn_s = 0.0
        self.csv_path = Path(log_dir) / "train.csv" if log_dir else None
        n = env.num_envs
        dev = torch.device(device)
        self._ret = torch.zeros(n, device=dev)
        self._len = torch.zeros(n, device=dev)
        self._done_ret: list[torch.Tensor] = []
        self._done_len: list[torch.Tensor] = []
        self._done_mask: list[torch.Tensor] = []
        self._err_sum = torch.zeros(3, device=dev)
        self._falls = torch.zeros((), device=dev)
        self._steps_in_it = 0
        # Checkpoints come from the chunked learn() calls of train(): each saves once, at its end.
        # rsl-rl's periodic save (``it % save_interval == 0``, true at a fresh run's first iteration
        # whatever the interval) is skipped by save() unless the iteration logged last is the final one.
        self._final_it = True
        self.logger.process_env_step = self._process_env_step  # sync-free replacement
        self._rsl_log = self.logger.log
        self.logger.log = self._log

    def _configure_multi_gpu(self) -> None:
        """rsl-rl's multi-GPU setup from ``self.dist`` (not the environment), gloo on the CPU allowed."""
        info = self.dist
        self.gpu_world_size = self.world_size
        self.is_distributed = info is not None
        self.gpu_local_rank = info.local_rank if info is not None else 0
        self.gpu_global_rank = info.rank if info is not None else 0
        if info is None:
            self.cfg["multi_gpu"] = None
            return
        from warploco.rl import distributed as wl_dist

        if torch.device(self.device).type == "cuda" and self.device != f"cuda:{info.local_rank}":
            raise ValueError(f"device {self.device} of rank {info.rank}: expected cuda:{info.local_rank} or cpu")
        self.cfg["multi_gpu"] = {"global_rank": info.rank, "local_rank": info.local_rank, "world_size": info.world_size}
        wl_dist.init_process_group(info, self.device)

    # -- per step / per iteration bookkeeping ------------------------------------------------------

    def _process_env_step(self, rewards, dones, extras, intrinsic_rewards=None) -> None:
        if self.logger.writer is not None and "log" in extras:
            self.logger.ep_extras.append(extras["log"])
        done = dones > 0
        self._ret += rewards
        self._len += 1
        self._done_ret.append(self._ret.clone())
        self._done_len.append(self._len.clone())
        self._done_mask.append(done)
        self._ret.masked_fill_(done, 0.0)
        self._len.masked_fill_(done, 0.0)
        env = self.env.env
        self._err_sum += env.errors_t.mean(dim=0)
        self._falls += env.terminated_t.sum()  # a terminated env is always done (reset in the step)
        self._steps_in_it += 1

    def _log(self, **kw) -> None:
        mask = torch.stack(self._done_mask)
        rets, lens = torch.stack(self._done_ret)[mask], torch.stack(self._done_len)[mask]
        if self.dist is None:
            n_done = int(mask.sum())  # host syncs: once per PPO iteration, not per env step
            self.logger.rewbuffer.extend(rets[-100:].tolist())
            self.logger.lenbuffer.extend(lens[-100:].tolist())
            errs = (self._err_sum / max(self._steps_in_it, 1)).tolist()
            falls = float(self._falls)
        else:
            from warploco.rl.distributed import episode_stats

            n_done, falls, errs = episode_stats(self, mask, rets, lens)
        self._done_ret.clear(), self._done_len.clear(), self._done_mask.clear()
        self._err_sum.zero_(), self._falls.zero_()
        self._steps_in_it = 0
        self.alg.get_policy().distribution.repair_()  # std guard after the update
        self._rsl_log(**kw)
        self.updates += 1
        self.wall_s += kw["collect_time"] + kw["learn_time"]
        self.collect_s += kw["collect_time"]
        self.learn_s += kw["learn_time"]
        buf = self.logger
        row = {
            "iteration": self.updates,
            "env_steps": self.updates * self.env.num_envs * self.world_size * self.cfg["num_steps_per_env"],
            "wall_s": round(self.wall_s, 3),
            "mean_return": sum(buf.rewbuffer) / len(buf.rewbuffer) if buf.rewbuffer else math.nan,
            "mean_episode_length": sum(buf.lenbuffer) / len(buf.lenbuffer) if buf.lenbuffer else math.nan,
            "lin_vel_error": errs[0],
            "yaw_rate_error": errs[1],
            "hand_pos_error": errs[2],
            "fall_rate": falls / n_done if n_done else 0.0,
            "episodes": n_done,
            "collect_s": round(kw["collect_time"], 4),
            "learn_s": round(kw["learn_time"], 4),
            "action_std": float(kw["action_std"].detach().mean()),
            "learning_rate": kw["learning_rate"],
        }
        if self.csv_path is not None:
            new = not self.csv_path.exists()
            with open(self.csv_path, "a", newline="") as f:
                w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
                if new:
                    w.writeheader()
                w.writerow(row)
        if self.logger.writer is not None:
            for k in ("lin_vel_error", "yaw_rate_error", "hand_pos_error", "fall_rate"):
                self.logger.writer.add_scalar(f"Goal/{k}", row[k], kw["it"])
        self._final_it = kw["it"] == kw["total_it"] - 1
        if self.dist is not None and self._final_it:
            # rsl-rl saves after this (rank 0 only): collect the other ranks' training state now
            from warploco.rl.distributed import gather_to_main

            self._rank_states = (self.updates, gather_to_main(self.training_state()))

    # -- checkpoints -------------------------------------------------------------------------------

    def save(self, path: str, infos: dict | None = None) -> None:
        """Atomic rsl-rl checkpoint with ``infos["warploco"]`` = metadata + training state.

        Distributed: rank 0 writes, with ``state["world_size"]`` and ``state["rank_states"]`` (ranks
        1.., gathered at the iteration's log); the other ranks write nothing."""
        if not self._final_it or (self.dist is not None and not self.dist.is_main):
            return  # rsl-rl's periodic save mid-chunk, or a rank that is not rank 0
        path = str(Path(path).with_name(f"model_{self.updates}.pt"))  # named by PPO updates done
        saved = self.alg.save()
        saved["iter"] = self.current_learning_iteration
        state = self.training_state()
        if self.dist is not None:
            if self._rank_states is None or self._rank_states[0] != self.updates:
                raise RuntimeError(f"no rank states gathered at update {self.updates} (save outside a save iteration)")
            state["world_size"] = self.world_size
            state["rank_states"] = self._rank_states[1][1:]
        saved["infos"] = {**(infos or {}), "warploco": {**self.meta, "state": state}}
        ckpt_mod.atomic_torch_save(saved, Path(path))

    def training_state(self) -> dict:
        """Everything beyond the networks and optimizer that the next iteration depends on."""
        cuda = torch.device(self.device).type == "cuda"
        return {
            "updates": self.updates,
            "wall_s": self.wall_s,
            "torch_rng": torch.get_rng_state(),
            "cuda_rng": torch.cuda.get_rng_state(torch.device(self.device)) if cuda else None,
            "env": self.env.env.state_dict(),
            "vec_env_steps": self.env._steps,
            "episode_return": self._ret.cpu(),
            "episode_length": self._len.cpu(),
            "rewbuffer": list(self.logger.rewbuffer),
            "lenbuffer": list(self.logger.lenbuffer),
        }

    def load_training_state(self, state: dict) -> None:
        from warploco.rl.distributed import state_of_rank

        state = state_of_rank(state, self.dist)
        self.updates = int(state["updates"])
        self.wall_s = float(state["wall_s"])
        torch.set_rng_state(state["torch_rng"])
        if state.get("cuda_rng") is not None and torch.device(self.device).type == "cuda":
            torch.cuda.set_rng_state(state["cuda_rng"], torch.device(self.device))
        if state.get("env") is not None:
            self.env.env.load_state_dict(state["env"])
            self.env._steps = int(state["vec_env_steps"])
            self._ret.copy_(state["episode_return"])
            self._len.copy_(state["episode_length"])
        else:  # a checkpoint made portable by checkpoint.strip_env_state: the envs start afresh
            log.warning("checkpoint holds no env state: every env starts a new episode (not an exact resume)")
        self.logger.rewbuffer.extend(state["rewbuffer"])
        self.logger.lenbuffer.extend(state["lenbuffer"])


# ------------------------------------------------------------------------------------------------


def build_env(cfg: TrainCfg, *, device: str, motion_lib=None) -> RslRlVecEnv:
    """The env of a training run, wrapped for rsl-rl (``log_interval`` from the config)."""
    return RslRlVecEnv(
        H1GoalEnv(cfg.env, num_envs=cfg.num_envs, device=device, motion_lib=motion_lib),
        log_interval=cfg.log_interval,
    )


def build_runner(
    cfg: TrainCfg,
    vec_env: RslRlVecEnv,
    *,
    log_dir: Path | None,
    motions: Path | None = None,
    init: Path | None = None,
    dist=None,
) -> WarplocoRunner:
    """A :class:`WarplocoRunner` on ``vec_env`` with the checkpoint metadata of ``cfg`` (``dist``: this
    process's :class:`~warploco.rl.distributed.RankInfo` in a distributed run; ``cfg.num_envs`` the total)."""
    meta = ckpt_mod.make_meta(cfg, motions=motions, init=init)
    return WarplocoRunner(vec_env, cfg, log_dir, str(vec_env.device), meta, dist=dist)


def latest_checkpoint(run_dir: Path) -> Path:
    """The newest ``model_<it>.pt`` of a run folder (by PPO updates stored in it, then iteration)."""
    run_dir = Path(run_dir)
    found = sorted(
        (int(m.group(1)), p) for p in run_dir.glob("model_*.pt") if (m := re.fullmatch(r"model_(\d+)\.pt", p.name))
    )
    if not found:
        raise FileNotFoundError(f"{run_dir}: no checkpoint (model_<iteration>.pt) to resume from")
    return found[-1][1]


def train(
    cfg: TrainCfg,
    *,
    run_dir: Path,
    motions: Path | None = None,
    init: Path | None = None,
    resume: bool = False,
    device: str = "cpu",
    seed: int = 0,
    time_limit_s: float | None = None,
    chunk_iterations: int | None = None,
) -> TrainResult:
    """Train (or continue training) a policy; see the module docstring for what ``run_dir`` holds.

    Args:
        cfg: The preset and its overrides (``cfg.max_env_steps`` is the run's total budget).
        run_dir: Run folder (created; with ``resume``, the folder of the run to continue).
        motions: Motion library (.npz) for the prior / hand goals / reference states.
        init: Pretrained actor (``warploco pretrain``'s ``actor.pt``) to start from.
        resume: Continue the run in ``run_dir`` from its newest checkpoint, exactly.
        device: ``cpu`` or ``cuda:N`` (distributed: ``cpu`` or ``cuda:LOCAL_RANK``).
        seed: Seed of torch and of the env's random streams.
        time_limit_s: Stop (with a checkpoint) at the first chunk boundary after this many seconds.
        chunk_iterations: Iterations per ``learn`` call between time checks and checkpoints
            (default ``runner.save_interval``).
    """
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.rl import distributed as wl_dist

    run_dir = Path(run_dir)
    # under torchrun: one rank; cfg.num_envs is the total, the env streams those of the total-env run,
    # the torch seed seed + rank, rank 0 alone writes the run folder (warploco.rl.distributed)
    dist = wl_dist.from_env()
    world, rank = (dist.world_size, dist.rank) if dist is not None else (1, 0)
    main = rank == 0
    n_local = wl_dist.split_envs(cfg.num_envs, world)
    if dist is not None:
        device = wl_dist.rank_device(device, dist)
    if cfg.needs_motion_lib and motions is None and cfg.env.prior.reference == "library":
        raise ValueError(f"preset {cfg.preset!r} needs a motion library (--motions lib.npz): its prior reads one")
    if motions is not None and not Path(motions).is_file():
        raise FileNotFoundError(f"--motions {motions}: no such file")
    if init is not None and resume:
        raise ValueError("--init and --resume exclude each other (a resumed run already holds its actor)")
    start = None
    if resume:
        start = ckpt_mod.load_checkpoint(latest_checkpoint(run_dir), device="cpu")
        ckpt_mod.check_compatible(start, cfg)
    elif run_dir.exists() and any(run_dir.glob("model_*.pt")):
        raise FileExistsError(f"{run_dir} already holds a run; use --resume to continue it or another --out")
    lib = MotionLibrary.load(motions) if motions is not None else None
    if lib is not None and cfg.env.prior.reference != "library":
        log.info(
            "--motions given: the motion prior reads the library (prior.reference 'library', not %r)",
            cfg.env.prior.reference,
        )
        cfg.env.prior.reference = "library"
    cfg.env.seed = seed
    torch.manual_seed(seed + rank)
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
    vec_env = build_env(dataclasses.replace(cfg, num_envs=n_local), device=device, motion_lib=lib)
    if dist is not None:
        wl_dist.restream_env(vec_env.env, seed=seed, first=rank * n_local, total=cfg.num_envs)
    run_init = init if start is None else start.meta.get("init")
    log_dir = run_dir if main else None
    runner = build_runner(cfg, vec_env, log_dir=log_dir, motions=motions, init=run_init, dist=dist)
    if start is not None:
        runner.load(str(start.path), map_location=str(vec_env.device))
        runner.load_training_state(start.state)
        if start.meta.get("init"):  # a run started from a pretrained actor keeps its normaliser frozen
            from warploco.rl.init import freeze_actor_normalizer

            freeze_actor_normalizer(runner)
        if main:
            _truncate_csv(runner.csv_path, runner.updates)
        log.info("resumed %s at %d PPO updates (%d env steps)", start.path, runner.updates, start.env_steps)
    else:
        info = {"motions": str(motions) if motions else None, "init": str(init) if init else None}
        info.update(world_size=world, num_envs_per_rank=n_local)
        if main:
            _write_json(run_dir / "config.json", {"train": to_dict(cfg), "seed": seed, "device": device, **info})
        if init is not None:
            from warploco.rl.init import apply_pretrained_actor

            apply_pretrained_actor(runner, init, init_std=cfg.init_std)
    total = cfg.iterations_for_budget
    chunk = chunk_iterations or cfg.runner.save_interval
    t_start, u_start = time.perf_counter(), runner.updates
    first = start is None
    if first and init is not None and cfg.critic_warmup_iterations > 0:
        _critic_warmup(runner, min(cfg.critic_warmup_iterations, total))
        first = False
    while runner.updates < total:
        n = min(chunk, total - runner.updates)
        runner.learn(n, init_at_random_ep_len=first)
        first = False
        late = time_limit_s is not None and time.perf_counter() - t_start >= time_limit_s
        if wl_dist.any_rank(late) and runner.updates < total:  # every rank stops at the same chunk
            log.info("time limit %.0f s reached after %d updates; resume with --resume", time_limit_s, runner.updates)
            break
    wall_call = time.perf_counter() - t_start
    path = Path(run_dir) / f"model_{runner.updates}.pt"
    # the final state: written by the last learn() call's own save (or, when no update ran, the
    # checkpoint this call resumed from)
    steps_call = (runner.updates - u_start) * cfg.num_envs * cfg.runner.num_steps_per_env
    result = TrainResult(
        run_dir=run_dir,
        checkpoint=path,
        iterations=runner.updates,
        env_steps=runner.updates * cfg.num_envs * cfg.runner.num_steps_per_env,
        wall_s=runner.wall_s,
        steps_per_s=steps_call / wall_call if wall_call > 0 else math.nan,
        collect_s=runner.collect_s,
        learn_s=runner.learn_s,
        world_size=world,
    )
    if main:
        _write_json(
            run_dir / "report.json",
            {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(result).items()},
        )
    return result


def _critic_warmup(runner: WarplocoRunner, iterations: int) -> None:
    """PPO iterations with the actor frozen (value function only)."""
    actor = runner.alg.get_policy()
    flags = [p.requires_grad for p in actor.parameters()]
    for p in actor.parameters():
        p.requires_grad_(False)
    try:
        runner.learn(iterations, init_at_random_ep_len=True)
    finally:
        for p, f in zip(actor.parameters(), flags, strict=True):
            p.requires_grad_(f)


def _truncate_csv(path: Path | None, updates: int) -> None:
    """Drop CSV rows past the checkpoint (a job that died after its last checkpoint)."""
    if path is None or not path.exists():
        return
    with open(path, newline="") as f:
        keep = [r for r in csv.DictReader(f) if int(r["iteration"]) <= updates]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=CSV_COLUMNS)
        w.writeheader()
        w.writerows(keep)


def _write_json(path: Path, data: dict) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, default=str) + "\n")
