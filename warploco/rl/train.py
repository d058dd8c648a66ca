"""PPO training (stage 2): rsl-rl's ``OnPolicyRunner`` and PPO as shipped, on :class:`H1GoalEnv`.

:func:`train` builds everything from a typed :class:`~warploco.rl.presets.TrainCfg` and writes a run
folder::

    RUN/run.json            the run: budget, preset, seed, envs, motions (path + sha256), code version
                            (:mod:`warploco.rl.run_folder`; ``--resume`` continues exactly that)
    RUN/.lock               flock of the process writing the folder (one writer at a time)
    RUN/config.json         the full config (preset, env, runner, sizes, seed, device, command line)
    RUN/train.csv           one row per PPO update (:data:`CSV_COLUMNS`)
    RUN/model_<it>.pt       checkpoints (atomic: temp file + rename) named by PPO updates done, one per
                            ``save_interval`` updates and at the end; ``latest_checkpoint(RUN)``
    RUN/events.*            TensorBoard logs, one file per call, steps = PPO updates done
    RUN/report.json         summary of the last call (env steps, wall time, throughput)

One rsl-rl ``learn()`` per call: checkpoints, the CSV row, callbacks (``WarplocoRunner.on_update``)
and the stop checks (time limit, Ctrl-C) run in the runner's per-update hook, so the CSV's
``iteration``, TensorBoard's step, the checkpoint's ``iter`` and its file name count the same updates.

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
    stopped: str | None = None
    """Why the call stopped before the budget (time limit, Ctrl-C), or None."""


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
        import contextlib
        import io

        printed = io.StringIO()
        with contextlib.redirect_stdout(printed):  # rsl-rl prints the observation sets and both networks
            super().__init__(env, to_rsl_rl(cfg.runner), log_dir=str(log_dir) if log_dir else None, device=device)
        log.debug("%s", printed.getvalue())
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
        # One learn() per run: checkpoints come from the per-update hook (_after_update), every
        # ``save_every`` updates, at the end of the learn() call and when a stop is asked for; rsl-rl's
        # own saves inside learn() are ignored (save() while _in_learn and not _saving).
        self.save_every = int(cfg.runner.save_interval)
        self.writes_checkpoints = log_dir is not None and dist is None
        """Checkpoints from the per-update hook (train() turns it on for every rank of a distributed run,
        whose rank 0 alone writes); off for a runner without a log folder."""
        self.on_update: list = []
        """Per-update callbacks ``fn(runner, row)`` after the update's CSV row (and its checkpoint,
        if due) are written; ``runner.checkpoint_path`` names the newest checkpoint."""
        self.stop_check = None
        """``fn() -> str | None``: a reason to stop after this update (time limit, Ctrl-C); checked
        every update (at checkpoint boundaries only in a distributed run, where it is collective)."""
        self.progress = None
        """``fn(runner, row)`` printing a progress line (None: silent; rsl-rl's banner is never printed)."""
        self.freeze_actor_until = 0
        """Critic warm-up: the actor's parameters stay frozen while ``updates`` is below this."""
        self.stopped: str | None = None
        self.checkpoint_path: Path | None = None
        self._in_learn = False
        self._saving = False
        self._learn_end = 0
        self._learn_t0 = 0.0
        self._learn_u0 = 0
        self._purge_step: int | None = None
        self._actor_flags: list[bool] | None = None
        self.logger.process_env_step = self._process_env_step  # sync-free replacement
        self._rsl_log = self.logger.log
        self.logger.log = self._log
        self.logger.init_logging_writer = self._init_logging_writer

    # -- the learning loop -------------------------------------------------------------------------

    def learn(self, num_learning_iterations: int, init_at_random_ep_len: bool = False) -> None:
        """rsl-rl's ``learn`` for ``num_learning_iterations`` PPO updates, numbered by the updates done
        (rsl-rl's ``it`` = this runner's ``updates`` after the update: the console, TensorBoard, the
        CSV and the checkpoints count the same). Returns early (``self.stopped`` set, a checkpoint
        written) when ``stop_check`` asks for it."""
        self._learn_end = self.updates + int(num_learning_iterations)
        self._learn_t0, self._learn_u0 = time.perf_counter(), self.updates
        self.current_learning_iteration = self.updates + 1  # rsl-rl's first ``it`` of this call
        self.stopped = None
        if self.updates < self.freeze_actor_until:
            self._freeze_actor(True)
        self._in_learn = True
        try:
            super().learn(int(num_learning_iterations), init_at_random_ep_len=init_at_random_ep_len)
        except _StopRun:
            pass
        finally:
            self._in_learn = False
            self._freeze_actor(False)
            self.current_learning_iteration = self.updates
            if self.logger.writer is not None:
                self.logger.writer.flush()

    def close(self) -> None:
        """Close the TensorBoard writer (one event file per ``train`` call)."""
        if self.logger.writer is not None:
            self.logger.writer.close()
            self.logger.writer = None

    def _init_logging_writer(self) -> None:
        """One TensorBoard writer for the runner's life (rsl-rl makes a new event file per learn());
        a resumed run purges the events a killed job logged past its checkpoint."""
        if self.logger.writer is not None or self.logger.log_dir is None or self.logger.disable_logs:
            return
        import contextlib
        import io

        from torch.utils.tensorboard import SummaryWriter

        purge = self.updates + 1 if self.updates > 0 else None
        self.logger.writer = SummaryWriter(log_dir=self.logger.log_dir, flush_secs=10, purge_step=purge)
        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl prints "Storing git diff ..."
            self.logger._store_code_state()

    def _freeze_actor(self, on: bool) -> None:
        actor = self.alg.get_policy()
        if on and self._actor_flags is None:
            self._actor_flags = [p.requires_grad for p in actor.parameters()]
            for p in actor.parameters():
                p.requires_grad_(False)
        elif not on and self._actor_flags is not None:
            for p, f in zip(actor.parameters(), self._actor_flags, strict=True):
                p.requires_grad_(f)
            self._actor_flags = None

    def _after_update(self, row: dict) -> None:
        """The per-update hook: checkpoint when due, callbacks, progress line, stop."""
        if self._actor_flags is not None and self.updates >= self.freeze_actor_until:
            self._freeze_actor(False)
        due = self.updates % self.save_every == 0 or self.updates >= self._learn_end
        reason = None
        if self.stop_check is not None and self.updates < self._learn_end:
            if self.dist is None:
                reason = self.stop_check()
            elif due:
                from warploco.rl.distributed import any_rank

                r = self.stop_check()
                reason = (r or "stop asked on another rank") if any_rank(r is not None) else None
        if (due or reason) and self.writes_checkpoints:
            self.write_checkpoint()
        for fn in self.on_update:
            fn(self, row)
        if self.progress is not None:
            self.progress(self, row)
        if reason:
            self.stopped = reason
            raise _StopRun(reason)

    def write_checkpoint(self) -> Path:
        """``RUN/model_<updates>.pt`` now (every rank calls it in a distributed run; rank 0 writes)."""
        if self.dist is not None:
            from warploco.rl.distributed import gather_to_main

            self._rank_states = (self.updates, gather_to_main(self.training_state()))
        path = Path(self.logger.log_dir or ".") / f"model_{self.updates}.pt"
        self._saving = True
        try:
            self.save(str(path))
        finally:
            self._saving = False
        self.checkpoint_path = path
        return path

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
        import contextlib
        import io

        with contextlib.redirect_stdout(io.StringIO()):  # rsl-rl's 45-line banner: TensorBoard only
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
        self._after_update(row)

    # -- checkpoints -------------------------------------------------------------------------------

    def save(self, path: str, infos: dict | None = None) -> None:
        """Atomic rsl-rl checkpoint with ``infos["warploco"]`` = metadata + training state.

        Distributed: rank 0 writes, with ``state["world_size"]`` and ``state["rank_states"]`` (ranks
        1.., gathered by :meth:`write_checkpoint`); the other ranks write nothing."""
        if (self._in_learn and not self._saving) or (self.dist is not None and not self.dist.is_main):
            return  # rsl-rl's own saves inside learn() (ours come from _after_update), or not rank 0
        path = str(Path(path).with_name(f"model_{self.updates}.pt"))  # named by PPO updates done
        saved = self.alg.save()
        saved["iter"] = self.updates  # PPO updates done (what the policy sidecar reports)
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


class ProgressLine:
    """A compact progress line per PPO update (instead of rsl-rl's 45-line banner)::

        update 12/500  98,304 env steps  return 3.21  length 45  falls 0.10  12,345 steps/s  ETA 0:04:10

    ``every``: print every n-th update (and the last of the call); ``stream``: where to (stdout)."""

    def __init__(self, *, total: int, every: int = 1, stream=None) -> None:
        self.total, self.every, self.stream = int(total), max(1, int(every)), stream

    def __call__(self, runner: WarplocoRunner, row: dict) -> None:
        import datetime
        import sys

        u = runner.updates
        if u % self.every and u < runner._learn_end and runner.stopped is None:
            return
        done = u - runner._learn_u0
        el = time.perf_counter() - runner._learn_t0
        eta = el / done * max(0, self.total - u) if done else math.nan
        rate = done * runner.env.num_envs * runner.world_size * runner.cfg["num_steps_per_env"] / el if el > 0 else 0
        ret = row["mean_return"]
        line = (
            f"update {u}/{self.total}  {row['env_steps']:,} env steps  "
            + (f"return {ret:.3g}  length {row['mean_episode_length']:.0f}  " if ret == ret else "")
            + f"falls {row['fall_rate']:.2f}  {rate:,.0f} steps/s  "
            + (f"ETA {datetime.timedelta(seconds=int(eta))}" if eta == eta else "")
        )
        print(line, file=self.stream or sys.stdout, flush=True)


class _StopRun(Exception):
    """Raised by the per-update hook to leave rsl-rl's learn() after a checkpoint."""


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
    progress=None,
    on_update=(),
) -> TrainResult:
    """Train (or continue training) a policy; see the module docstring for what ``run_dir`` holds.

    One rsl-rl ``learn()`` per call: checkpoints every ``chunk_iterations`` updates (default
    ``runner.save_interval``) and at the end, from the runner's per-update hook.

    Args:
        cfg: The preset and its overrides (``cfg.max_env_steps`` is the run's total budget).
        run_dir: Run folder (created; with ``resume``, the folder of the run to continue).
        motions: Motion library (.npz) for the prior / hand goals / reference states.
        init: Pretrained actor (``warploco pretrain``'s ``actor.pt``) to start from.
        resume: Continue the run in ``run_dir`` exactly: from its newest checkpoint, or from the start
            (its CSV and events cleared) when it has none yet. Its ``run.json`` must agree with
            ``cfg.preset``, ``cfg.num_envs``, ``seed`` and ``motions`` (``ValueError`` naming the flag);
            a different ``cfg.max_env_steps`` changes the budget (logged, recorded).
        device: ``cpu`` or ``cuda:N`` (distributed: ``cpu`` or ``cuda:LOCAL_RANK``).
        seed: Seed of torch and of the env's random streams.
        time_limit_s: Stop (with a checkpoint) at the first checkpoint boundary after this many seconds.
        chunk_iterations: Updates between checkpoints (and time checks in a distributed run).
        progress: ``fn(runner, row)`` called after every update (a progress line), or None.
        on_update: More per-update callbacks ``fn(runner, row)`` (:attr:`WarplocoRunner.on_update`).

    Ctrl-C (SIGINT) stops after the current update with a checkpoint (``TrainResult.stopped``); a
    second Ctrl-C interrupts at once.
    """
    from warploco.imitation.motion_lib import MotionLibrary
    from warploco.rl import distributed as wl_dist
    from warploco.rl import resources
    from warploco.rl import run_folder as rf

    run_dir = Path(run_dir)
    # under torchrun: one rank; cfg.num_envs is the total, the env streams those of the total-env run,
    # the torch seed seed + rank, rank 0 alone writes the run folder (warploco.rl.distributed)
    dist = wl_dist.from_env()
    world, rank = (dist.world_size, dist.rank) if dist is not None else (1, 0)
    main = rank == 0
    n_local = wl_dist.split_envs(cfg.num_envs, world)
    if dist is not None:
        device = wl_dist.rank_device(device, dist)
    if time_limit_s is not None and not time_limit_s > 0:
        raise ValueError(f"--time-limit-s must be > 0 s, got {time_limit_s}")
    if resume and (early := rf.read_manifest(run_dir)) is not None:  # a contradicting flag: the first error
        rf.check_resume(early, cfg, seed=seed, motions=motions, run_dir=run_dir, env_steps_done=0)
    if chunk_iterations is not None and chunk_iterations < 1:
        raise ValueError(f"chunk_iterations must be >= 1, got {chunk_iterations}")
    if cfg.needs_motion_lib and motions is None and cfg.env.prior.reference == "library":
        raise ValueError(f"preset {cfg.preset!r} needs a motion library (--motions lib.npz): its prior reads one")
    if motions is not None and not Path(motions).is_file():
        raise FileNotFoundError(f"--motions {motions}: no such file")
    if init is not None and resume:
        raise ValueError("--init and --resume exclude each other (a resumed run already holds its actor)")
    if init is not None:
        check_init_file(init, cfg)
    resources.check_memory(cfg, n_local, device)
    resources.check_output_dir(run_dir, what="--resume" if resume else "--out")
    if resume and not (run_dir / rf.RUN_JSON).is_file() and not any(run_dir.glob("model_*.pt")):
        raise FileNotFoundError(f"{run_dir}: no checkpoint (model_<iteration>.pt) and no {rf.RUN_JSON} to resume from")
    if not resume and run_dir.exists():
        held = [n for n in (rf.RUN_JSON, "train.csv") if (run_dir / n).exists()] + [
            p.name for p in run_dir.glob("model_*.pt")
        ]
        if held:
            raise FileExistsError(
                f"{run_dir} already holds a run ({', '.join(sorted(held)[:3])}); continue it with --resume {run_dir} "
                "or use another --out"
            )

    if dist is not None and torch.distributed.is_initialized():
        torch.distributed.barrier()  # every rank has checked the folder before rank 0 writes to it
    created = main and not run_dir.exists()
    lock = None
    written: list[Path] = []
    if main:
        run_dir.mkdir(parents=True, exist_ok=True)
        lock = rf.RunLock(run_dir).acquire()
    try:
        if main:
            rf.remove_stale_temp_files(run_dir)
        start = None
        manifest = rf.read_manifest(run_dir) if resume else None
        if resume:
            found = [p for p in run_dir.glob("model_*.pt") if re.fullmatch(r"model_(\d+)\.pt", p.name)]
            if found:
                start = ckpt_mod.load_checkpoint(latest_checkpoint(run_dir), device="cpu")
                ckpt_mod.check_compatible(start, cfg)
            if manifest is None:  # a folder seeded with a copied checkpoint, or an older warploco's run
                manifest = rf.manifest_from_checkpoint(start, seed=seed, motions=motions)
                if start.meta.get("preset") not in (None, cfg.preset):
                    raise ValueError(
                        f"--preset {cfg.preset} contradicts the checkpoint's preset {start.meta['preset']!r}"
                    )
                if main:
                    rf.write_manifest(run_dir, manifest)
            done = start.env_steps if start is not None else 0
            budget = rf.check_resume(manifest, cfg, seed=seed, motions=motions, run_dir=run_dir, env_steps_done=done)
            if start is not None and budget <= done:
                raise ValueError(
                    f"{run_dir}: the run is complete ({done} of its {budget} env steps); pass --max-steps above "
                    f"{done} to extend it"
                )
            if main:
                manifest = rf.extend_budget(run_dir, manifest, budget)
            if start is None:  # killed before its first checkpoint: start over, same settings
                log.info("%s has no checkpoint yet: training it from the start", run_dir)
                init = Path(manifest["init"]) if manifest.get("init") else None
                if init is not None:
                    check_init_file(init, cfg)
                if main:
                    for p in [run_dir / "train.csv", run_dir / "report.json", *run_dir.glob("events.out.tfevents.*")]:
                        p.unlink(missing_ok=True)
        lib = MotionLibrary.load(motions) if motions is not None else None
        if lib is not None and cfg.env.prior.reference != "library":
            log.info(
                "--motions given: the motion prior reads the library (prior.reference 'library', not %r)",
                cfg.env.prior.reference,
            )
            cfg.env.prior.reference = "library"
        cfg.env.seed = seed
        torch.manual_seed(seed + rank)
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
        elif init is not None:
            from warploco.rl.init import apply_pretrained_actor

            apply_pretrained_actor(runner, init, init_std=cfg.init_std)
        if start is None and main:
            if manifest is None:
                manifest = rf.make_manifest(cfg, seed=seed, motions=motions, init=init, world_size=world)
                written.append(rf.write_manifest(run_dir, manifest))
            info = {"motions": str(motions) if motions else None, "init": str(init) if init else None}
            info.update(world_size=world, num_envs_per_rank=n_local)
            written.append(
                _write_json(run_dir / "config.json", {"train": to_dict(cfg), "seed": seed, "device": device, **info})
            )
    except BaseException:
        if lock is not None:
            for p in written:
                p.unlink(missing_ok=True)
            lock.release(remove=created)
            if created:
                _remove_if_empty(run_dir)
        raise

    total = cfg.iterations_for_budget
    runner.writes_checkpoints = True  # rank 0 writes them; every rank gathers its state for them
    if chunk_iterations is not None:
        runner.save_every = chunk_iterations
    runner.progress = progress
    runner.on_update.extend(on_update)
    if start is None and init is not None and cfg.critic_warmup_iterations > 0:
        runner.freeze_actor_until = min(cfg.critic_warmup_iterations, total)
    elif start is not None and start.meta.get("init") and runner.updates < cfg.critic_warmup_iterations:
        runner.freeze_actor_until = min(cfg.critic_warmup_iterations, total)
    t_start, u_start = time.perf_counter(), runner.updates
    interrupted: list[str] = []

    def stop_check() -> str | None:
        if interrupted:
            return "interrupted (Ctrl-C)"
        if time_limit_s is not None and time.perf_counter() - t_start >= time_limit_s:
            return f"time limit {time_limit_s:g} s reached"
        return None

    runner.stop_check = stop_check
    try:
        with _sigint_stops(interrupted):
            try:
                runner.learn(total - runner.updates, init_at_random_ep_len=start is None)
            finally:
                runner.close()
        if runner.stopped:
            log.warning("%s after %d updates; continue with --resume %s", runner.stopped, runner.updates, run_dir)
        wall_call = time.perf_counter() - t_start
        steps_call = (runner.updates - u_start) * cfg.num_envs * cfg.runner.num_steps_per_env
        result = TrainResult(
            run_dir=run_dir,
            checkpoint=runner.checkpoint_path or Path(run_dir) / f"model_{runner.updates}.pt",
            iterations=runner.updates,
            env_steps=runner.updates * cfg.num_envs * cfg.runner.num_steps_per_env,
            wall_s=runner.wall_s,
            steps_per_s=steps_call / wall_call if wall_call > 0 else math.nan,
            collect_s=runner.collect_s,
            learn_s=runner.learn_s,
            world_size=world,
            stopped=runner.stopped,
        )
        if main:
            _write_json(
                run_dir / "report.json",
                {k: str(v) if isinstance(v, Path) else v for k, v in dataclasses.asdict(result).items()},
            )
    finally:
        if lock is not None:
            lock.release()
    return result


def _policy_dims(d: dict) -> tuple:
    return (list(d.get("actor_hidden_dims", [])), d.get("activation"))


def preset_for_init(init: Path) -> str | None:
    """The preset whose actor network a pretrained ``actor.pt`` has (``tiny`` first), or None (an
    unreadable file: :func:`check_init_file` names the problem)."""
    from warploco.imitation import pretrain as P
    from warploco.rl import presets

    try:
        theirs = P.load_actor_checkpoint(init).get("policy_cfg", {})
    except (ValueError, OSError):
        return None
    fits = [
        n
        for n in presets.PRESETS
        if _policy_dims(dataclasses.asdict(presets.get_preset(n).runner.policy)) == _policy_dims(theirs)
    ]
    return fits[0] if fits else None


def check_init_file(init: Path, cfg: TrainCfg) -> None:
    """Refuse an ``--init`` file that is not a pretrained actor for ``cfg``'s network, before anything is
    built: a PPO checkpoint, or an actor of other sizes (naming the preset that fits)."""
    from warploco.imitation import pretrain as P
    from warploco.rl import presets

    init = Path(init)
    if not init.is_file():
        raise FileNotFoundError(f"--init {init}: no such file")
    try:
        ck = P.load_actor_checkpoint(init)
    except ValueError:
        try:
            ckpt_mod.load_checkpoint(init)
        except ValueError:
            pass
        else:
            raise ValueError(
                f"--init {init}: a PPO training checkpoint, not a pretrained actor (`warploco pretrain --out "
                "actor.pt`); continue its run with --resume RUN"
            ) from None
        raise ValueError(
            f"--init {init}: not a pretrained actor (expected `warploco pretrain --out actor.pt`'s file)"
        ) from None
    theirs = ck.get("policy_cfg", {})
    dims = _policy_dims
    mine = dataclasses.asdict(cfg.runner.policy)
    if dims(theirs) != dims(mine):
        fits = [
            n for n in presets.PRESETS if dims(dataclasses.asdict(presets.get_preset(n).runner.policy)) == dims(theirs)
        ]
        fix = f"; train it with --preset {fits[0]}" if fits else ""
        raise ValueError(
            f"--init {init}: actor hidden dims {dims(theirs)[0]} ({theirs.get('activation')}), preset "
            f"{cfg.preset!r} builds {dims(mine)[0]} ({mine.get('activation')}){fix}"
        )


class _sigint_stops:
    """While active, the first SIGINT appends to ``flag`` (the run stops after the update, with a
    checkpoint); a second one raises ``KeyboardInterrupt``. A no-op outside the main thread."""

    def __init__(self, flag: list) -> None:
        self.flag, self.old = flag, None

    def __enter__(self):
        import signal
        import threading

        if threading.current_thread() is not threading.main_thread():
            return self

        def handler(signum, frame):
            if self.flag:
                raise KeyboardInterrupt
            self.flag.append(signum)
            log.warning("Ctrl-C: stopping after this PPO update with a checkpoint (press again to abort)")

        self.old = signal.signal(signal.SIGINT, handler)
        return self

    def __exit__(self, *exc):
        import signal

        if self.old is not None:
            signal.signal(signal.SIGINT, self.old)
        return False


def _remove_if_empty(path: Path) -> None:
    try:
        path.rmdir()
    except OSError:
        pass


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


def _write_json(path: Path, data: dict) -> Path:
    return write_text_atomic(path, json.dumps(data, indent=2, default=str) + "\n")
