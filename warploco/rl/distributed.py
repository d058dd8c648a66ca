"""Training on several processes (GPUs) with ``torch.distributed``: rsl-rl's data-parallel PPO.

Each rank steps its own share of the envs on its own device (``cuda:LOCAL_RANK``, or the CPU with
the gloo backend, which is how the tests run it), PPO all-reduces the gradients (rsl-rl), and the
ranks hold identical networks. What this module adds to rsl-rl's multi-GPU support:

* :func:`from_env` / :func:`init_process_group`: the rank from torchrun's ``WORLD_SIZE``/``RANK``/
  ``LOCAL_RANK``; NCCL on ``cuda:LOCAL_RANK`` or gloo on the CPU (rsl-rl insists on NCCL + CUDA).
* :func:`split_envs`: ``--num-envs`` is the TOTAL over the ranks; each rank gets ``total / N``.
* :func:`restream_env`: rank ``r``'s envs get the per-env random streams of envs
  ``[r n, (r + 1) n)`` of a single-process run with the total env count (``rand_init(seed, global
  env index)``), so the N ranks together step the same envs as one process would; the torch seed
  (action noise, minibatch shuffles, random initial episode lengths) is ``seed + rank``.
* :func:`normalize_advantages_globally`: rsl-rl normalises the advantages with the mean/std of each
  rank's own batch; this uses the mean/std over all ranks, as one process with the total batch does.
* :func:`gather_objects` / :func:`all_reduce_sum`: rank 0's CSV and report hold totals over the ranks
  (episodes, falls, mean errors, env steps) and its checkpoints the other ranks' training state.

What stays different from one process with the total batch: PPO's minibatches. rsl-rl shuffles
each rank's batch and takes minibatch ``k`` of every rank; the all-reduced gradient is the mean over
their union, which is a minibatch of the total batch drawn with a per-rank stratification instead of
a uniform shuffle. With one minibatch (``num_mini_batches=1``) the update is that of one process up
to float summation order; the test checks both cases.

Environment of the spawned processes: :data:`NO_MULTICAST_ENV` (NVLink multicast off).
"""

from __future__ import annotations

import datetime
import logging
import os
from dataclasses import dataclass

import torch

log = logging.getLogger(__name__)

NO_MULTICAST_ENV = {"NCCL_NVLS_ENABLE": "0", "TORCH_SYMM_MEM_DISABLE_MULTICAST": "1", "NVSHMEM_DISABLE_NVLS": "1"}
"""Environment variables that keep NVLink multicast (NVLS / symmetric memory) off in every rank."""


@dataclass(frozen=True)
class RankInfo:
    """Where this process sits in a distributed run."""

    rank: int
    """Global rank (0 writes the logs, CSV, checkpoints and report)."""
    local_rank: int
    """Rank on this host (the CUDA device index)."""
    world_size: int
    """Number of processes."""

    @property
    def is_main(self) -> bool:
        return self.rank == 0


def from_env(environ: dict | None = None) -> RankInfo | None:
    """The rank torchrun describes in ``WORLD_SIZE``/``RANK``/``LOCAL_RANK``; None for a single process.

    Raises ``ValueError`` naming the variable when one is not an integer or out of range.
    """
    env = os.environ if environ is None else environ

    def _int(name: str, default: str) -> int:
        raw = env.get(name, default)
        try:
            return int(raw)
        except ValueError:
            raise ValueError(f"environment variable {name}={raw!r}: expected an integer") from None

    world = _int("WORLD_SIZE", "1")
    if world < 1:
        raise ValueError(f"environment variable WORLD_SIZE={world}: expected >= 1")
    if world == 1:
        return None
    rank, local = _int("RANK", "0"), _int("LOCAL_RANK", "0")
    for name, v in (("RANK", rank), ("LOCAL_RANK", local)):
        if not 0 <= v < world:
            raise ValueError(f"environment variable {name}={v}: expected 0 <= {name} < WORLD_SIZE={world}")
    return RankInfo(rank=rank, local_rank=local, world_size=world)


def rank_device(requested: str | None, info: RankInfo, *, cuda_available: bool | None = None) -> str:
    """The device of this rank: ``cpu`` if asked for, else ``cuda:LOCAL_RANK``.

    ``requested`` ``None`` means CUDA when present, else the CPU; ``cuda`` means ``cuda:LOCAL_RANK``;
    ``cuda:K`` with ``K != LOCAL_RANK`` is a ``ValueError`` (each rank owns the GPU of its local rank).
    """
    if cuda_available is None:
        cuda_available = torch.cuda.is_available()
    if requested == "cpu" or (requested in (None, "") and not cuda_available):
        return "cpu"
    mine = f"cuda:{info.local_rank}"
    if requested not in (None, "", "cuda", mine):
        raise ValueError(
            f"--device {requested}: in a distributed run each rank uses its own GPU (rank {info.rank} -> {mine}); "
            "pass --device cuda or cpu"
        )
    if not cuda_available:
        raise ValueError(f"--device {requested}: no CUDA device in this process")
    return mine


def backend_for(device: str) -> str:
    """``nccl`` for a CUDA device, ``gloo`` for the CPU."""
    return "nccl" if torch.device(device).type == "cuda" else "gloo"


def init_process_group(info: RankInfo, device: str, *, timeout_s: float = 600.0) -> None:
    """Join the process group (torchrun's rendezvous in ``MASTER_ADDR``/``MASTER_PORT``) on ``device``'s backend.

    A group already initialised by the caller is kept (it must have this world size and rank).
    """
    dist = torch.distributed
    if torch.device(device).type == "cuda":
        torch.cuda.set_device(torch.device(device))
    if dist.is_initialized():
        if dist.get_world_size() != info.world_size or dist.get_rank() != info.rank:
            raise ValueError(
                f"torch.distributed is initialised as rank {dist.get_rank()} of {dist.get_world_size()}, "
                f"the environment says rank {info.rank} of {info.world_size}"
            )
        return
    backend = backend_for(device)
    kw = {"device_id": torch.device(device)} if backend == "nccl" else {}
    dist.init_process_group(
        backend=backend,
        rank=info.rank,
        world_size=info.world_size,
        timeout=datetime.timedelta(seconds=timeout_s),
        **kw,
    )
    log.info("rank %d/%d on %s (%s)", info.rank, info.world_size, device, backend)


def destroy_process_group() -> None:
    """Leave the process group (no-op when none is initialised)."""
    if torch.distributed.is_initialized():
        torch.distributed.destroy_process_group()


def split_envs(total: int, world_size: int) -> int:
    """Envs per rank for ``total`` envs over ``world_size`` ranks; ``ValueError`` unless it divides evenly."""
    if world_size < 1:
        raise ValueError(f"--nproc must be >= 1, got {world_size}")
    if total < world_size or total % world_size:
        raise ValueError(
            f"--num-envs {total} (the total over all ranks) must be a positive multiple of --nproc {world_size}"
        )
    return total // world_size


def restream_env(env, *, seed: int, first: int, total: int) -> None:
    """Give the ``n`` envs of ``env`` (an ``H1GoalEnv``) the random streams of envs ``[first, first + n)``
    of a ``total``-env run with ``seed``, then reset them all (new initial states and goals from
    those streams: the states a single process with ``total`` envs starts its envs ``first..`` in)."""
    from warploco.kernels import resets as k_reset
    from warploco.warp_setup import init_warp

    wp = init_warp()
    n = env.num_envs
    if not 0 <= first <= total - n:
        raise ValueError(f"envs [{first}, {first + n}) do not fit in a run of {total} envs")
    with wp.ScopedDevice(env.device):
        full = wp.zeros(total, dtype=wp.uint32)
        k_reset.seed_rng(seed, full)
        wp.copy(env.rng_state, full, dest_offset=0, src_offset=first, count=n)
    env.reset()


def normalize_advantages_globally(alg) -> None:
    """Make ``alg`` (rsl-rl ``PPO``) normalise advantages with the mean and std over all ranks.

    rsl-rl's ``compute_returns`` normalises each rank's advantages by that rank's mean/std; this wraps
    it so that the local normalisation is skipped and the global one (float64 sums all-reduced) is
    applied instead. Per-minibatch normalisation (``normalize_advantage_per_mini_batch``) is left as is.
    """
    if alg.normalize_advantage_per_mini_batch or getattr(alg, "_wl_global_adv", False):
        return
    original = alg.compute_returns

    def compute_returns(obs) -> None:
        alg.normalize_advantage_per_mini_batch = True  # rsl-rl skips its per-rank normalisation
        try:
            original(obs)
        finally:
            alg.normalize_advantage_per_mini_batch = False
        adv = alg.storage.advantages
        a64 = adv.double()
        stats = torch.stack(
            [a64.sum(), a64.square().sum(), torch.tensor(float(adv.numel()), dtype=torch.float64, device=adv.device)]
        )
        torch.distributed.all_reduce(stats, op=torch.distributed.ReduceOp.SUM)
        count = stats[2]
        mean = stats[0] / count
        var = ((stats[1] - count * mean * mean) / (count - 1)).clamp_min(0.0)  # unbiased, as torch.std
        alg.storage.advantages = ((a64 - mean) / (var.sqrt() + 1e-8)).to(adv.dtype)

    alg.compute_returns = compute_returns
    alg._wl_global_adv = True


def all_reduce_sum(values: torch.Tensor) -> torch.Tensor:
    """Sum of ``values`` over the ranks (a new tensor; ``values`` itself when not distributed)."""
    if not torch.distributed.is_initialized():
        return values
    out = values.clone()
    torch.distributed.all_reduce(out, op=torch.distributed.ReduceOp.SUM)
    return out


def any_rank(flag: bool) -> bool:
    """True on every rank when ``flag`` is true on any (a collective decision, e.g. a time limit)."""
    if not torch.distributed.is_initialized():
        return bool(flag)
    dev = "cuda" if torch.distributed.get_backend() == "nccl" else "cpu"
    t = torch.tensor([1.0 if flag else 0.0], device=dev)
    torch.distributed.all_reduce(t, op=torch.distributed.ReduceOp.MAX)
    return bool(t.item() > 0)


def gather_objects(obj) -> list:
    """``[obj of rank 0, obj of rank 1, ...]`` on every rank (picklable objects; ``[obj]`` when not distributed)."""
    if not torch.distributed.is_initialized():
        return [obj]
    out = [None] * torch.distributed.get_world_size()
    torch.distributed.all_gather_object(out, obj)
    return out


def gather_to_main(obj) -> list | None:
    """``[obj of rank 0, obj of rank 1, ...]`` on rank 0, None on the others (``[obj]`` when not distributed)."""
    if not torch.distributed.is_initialized():
        return [obj]
    main = torch.distributed.get_rank() == 0
    out = [None] * torch.distributed.get_world_size() if main else None
    torch.distributed.gather_object(obj, out, dst=0)
    return out


def interleave_recent(lists: list[list[float]], keep: int = 100) -> list[float]:
    """The ``keep`` most recent items of per-rank lists (each oldest first), taken round-robin from the
    ends so that every rank contributes equally; oldest first."""
    out: list[float] = []
    longest = max((len(x) for x in lists), default=0)
    for i in range(1, longest + 1):
        for x in lists:
            if i <= len(x):
                out.append(x[-i])
    return out[:keep][::-1]


def torchrun_command(nproc: int, module_args: list[str], *, python: str) -> list[str]:
    """The ``torchrun`` command line (as ``python -m torch.distributed.run``) that runs
    ``python -m warploco.cli <module_args>`` on ``nproc`` local processes."""
    if nproc < 2:
        raise ValueError(f"--nproc must be >= 2 to spawn ranks, got {nproc}")
    return [
        python,
        "-m",
        "torch.distributed.run",
        "--standalone",
        f"--nproc_per_node={nproc}",
        "-m",
        "warploco.cli",
        *module_args,
    ]


def spawn_train(nproc: int, args: dict, *, python: str | None = None) -> None:
    """Run ``warploco train`` with ``args`` (option name -> value; None: left out) on ``nproc`` ranks
    through torchrun; ``SystemExit`` with torchrun's exit status when a rank fails."""
    import subprocess
    import sys

    flags = [x for k, v in args.items() if v is not None for x in (f"--{k.replace('_', '-')}", str(v))]
    cmd = torchrun_command(nproc, ["train", *flags], python=python or sys.executable)
    log.info("spawning %d ranks: %s", nproc, " ".join(cmd))
    rc = subprocess.call(cmd, env=spawn_env())
    if rc != 0:
        log.error("torchrun exited with status %d (a rank failed; see its log above)", rc)
        raise SystemExit(rc)


def spawn_env(environ: dict | None = None) -> dict:
    """The environment of the spawned ranks: ours plus :data:`NO_MULTICAST_ENV` (and one CPU thread per
    rank unless ``OMP_NUM_THREADS`` is set)."""
    env = dict(os.environ if environ is None else environ)
    env.update(NO_MULTICAST_ENV)
    env.setdefault("OMP_NUM_THREADS", "1")
    return env


def episode_stats(runner, mask: torch.Tensor, rets: torch.Tensor, lens: torch.Tensor) -> tuple[int, float, list]:
    """A ``WarplocoRunner`` iteration's episode statistics over all ranks (one host sync).

    Args:
        runner: The rank's runner (reads ``_falls``, ``_err_sum``, ``_steps_in_it``, ``world_size``).
        mask: Finished-episode flags of the iteration. Shape: (steps, envs), bool.
        rets, lens: Returns and lengths [steps] of this rank's finished episodes. Shape: (episodes,).

    Returns:
        Finished episodes (total), falls (total), mean goal errors over all ranks' envs and steps
        ``[lin vel m/s, yaw rate rad/s, hand m]``; the latest returns/lengths of every rank go into the
        runner's logger buffers, round-robin over the ranks (:func:`interleave_recent`).
    """
    local = torch.cat([mask.sum().reshape(1).double(), runner._falls.reshape(1).double(), runner._err_sum.double()])
    tot = all_reduce_sum(local).tolist()
    errs = [e / max(runner._steps_in_it, 1) / runner.world_size for e in tot[2:]]
    recent = gather_objects((rets[-100:].tolist(), lens[-100:].tolist()))
    runner.logger.rewbuffer.extend(interleave_recent([r for r, _ in recent]))
    runner.logger.lenbuffer.extend(interleave_recent([n for _, n in recent]))
    return int(tot[0]), tot[1], errs


def state_of_rank(state: dict, info: RankInfo | None) -> dict:
    """This rank's part of a checkpoint's training state (rank 0's is the state itself).

    Rank 0's checkpoint holds ``world_size`` and the other ranks' states in ``rank_states`` (env state
    and random streams, torch RNG, episode sums). An exact resume needs the world size the checkpoint
    was written with (``ValueError`` otherwise). A checkpoint without env state (``strip_env_state``)
    resumes on any world size: every rank takes rank 0's counters and buffers, and the ranks other than
    0 keep their own torch RNG (seeded ``seed + rank``)."""
    world = info.world_size if info is not None else 1
    saved_world = int(state.get("world_size", 1))
    if state.get("env") is None:
        if info is not None and not info.is_main:
            return {**state, "torch_rng": torch.get_rng_state(), "cuda_rng": None}
        return state
    if saved_world != world:
        raise ValueError(
            f"checkpoint written by {saved_world} rank(s) (--nproc {saved_world}); this run has {world}: "
            "an exact resume needs the same --nproc (or a checkpoint without env state)"
        )
    if info is None or info.is_main:
        return state
    return state["rank_states"][info.rank - 1]
