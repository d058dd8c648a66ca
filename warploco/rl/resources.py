"""Fail fast on resources: the device memory a training run of ``num_envs`` envs needs, checked
against what the device has before anything is allocated (:func:`check_memory`), and output paths
checked before the work that writes them (:func:`check_output_file`, :func:`check_output_dir`).

Memory model: ``fixed + num_envs * (ENV_BYTES_PER_ENV + storage_bytes_per_env(cfg) + update_bytes_per_env(cfg))``.
``ENV_BYTES_PER_ENV`` is the H1 env's own memory per env (MuJoCo Warp's ``Data`` with the preset's
``nconmax``/``njmax``, our buffers, graph workspaces), measured on the CPU device by
:func:`measure_env_bytes_per_env` (resident memory of the process at two env counts; the slope);
the PPO rollout storage is counted from its tensor shapes; the PPO update's working memory
(activations and gradients of the batch) is ``UPDATE_BYTES_PER_STEP_UNIT`` per rollout step and hidden
unit, fitted to ``experiments/measure_env_memory.py --device cpu --sizes 64 512`` (paper preset: 258 KiB
per env for env + one PPO update, 2 CPU cores, 2026-12-20; 255 KiB at 32 -> 256 envs). The GPU keeps
the same arrays, so the same count is used there (an estimate; the experiment measures it on a GPU).
"""

from __future__ import annotations

import os
from pathlib import Path

ENV_BYTES_PER_ENV = 85_714
"""H1 env memory per env [bytes], ``paper`` env config (leg collisions), measured on the CPU with
``python -m warploco.rl.resources 64 512`` (2 CPU cores, 2026-12-20: resident set +13.2 MB for 64
envs, +51.6 MB for 512 envs; 256 -> 2048 envs gave 82,697 B/env)."""

UPDATE_BYTES_PER_STEP_UNIT = 3.62
"""PPO update memory per env, per rollout step and per hidden unit of actor + critic [bytes]: from the
paper-preset measurement (258 KiB/env) minus the env (ENV_BYTES_PER_ENV) and the rollout storage, over
24 steps x 1792 hidden units."""

FIXED_BYTES = 2 * 1024**3
"""Allowance for everything that does not grow with the env count (model, kernels, torch) [bytes]."""


def storage_bytes_per_env(cfg) -> int:
    """PPO rollout storage per env [bytes]: per step the policy and critic observations, actions, the
    policy's mean and std, log-prob, value, return, advantage, reward and done (float32), plus the
    env's observation buffers handed to torch."""
    from warploco.kernels import observations as k_obs
    from warploco.robot import NUM_JOINTS

    per_step = k_obs.POLICY_OBS_DIM + k_obs.CRITIC_OBS_DIM + 3 * NUM_JOINTS + 6
    return 4 * (cfg.runner.num_steps_per_env * per_step + 2 * (k_obs.POLICY_OBS_DIM + k_obs.CRITIC_OBS_DIM))


def update_bytes_per_env(cfg) -> int:
    """PPO update working memory per env [bytes] (:data:`UPDATE_BYTES_PER_STEP_UNIT`)."""
    p = cfg.runner.policy
    units = sum(p.actor_hidden_dims) + sum(p.critic_hidden_dims)
    return int(UPDATE_BYTES_PER_STEP_UNIT * cfg.runner.num_steps_per_env * units)


def bytes_per_env(cfg) -> int:
    return ENV_BYTES_PER_ENV + storage_bytes_per_env(cfg) + update_bytes_per_env(cfg)


def estimate_bytes(cfg, num_envs: int) -> int:
    """Device memory [bytes] a training run of ``cfg`` with ``num_envs`` envs on one device needs."""
    return int(FIXED_BYTES + num_envs * bytes_per_env(cfg))


def available_bytes(device: str) -> tuple[int, str]:
    """Memory the device can still give [bytes] and what was read: CUDA's free memory, else the host's
    ``MemAvailable`` (/proc/meminfo) or, without it, the physical memory."""
    if str(device).startswith("cuda"):
        import torch

        free, _ = torch.cuda.mem_get_info(torch.device(device))
        return int(free), f"free on {device}"
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024, "available host memory (MemAvailable)"
    except OSError:
        pass
    return os.sysconf("SC_PHYS_PAGES") * os.sysconf("SC_PAGE_SIZE"), "host memory"


def _gb(n: float) -> str:
    return f"{n / 1024**3:.1f} GiB"


def check_memory(cfg, num_envs: int, device: str, *, available: int | None = None) -> int:
    """``MemoryError`` (one line: the estimate, what is available, the largest env count that fits)
    when ``num_envs`` envs of ``cfg`` cannot fit on ``device``; returns the estimate [bytes]."""
    need = estimate_bytes(cfg, num_envs)
    what = "given"
    if available is None:
        available, what = available_bytes(device)
    if need > available:
        per_env = bytes_per_env(cfg)
        fits = max(0, int((available - FIXED_BYTES) // per_env))
        raise MemoryError(
            f"--num-envs {num_envs}: needs about {_gb(need)} on {device} ({per_env / 1024:.0f} KiB per env, "
            f"measured on the CPU, + {_gb(FIXED_BYTES)}), {_gb(available)} {what}; at most about {fits} envs fit"
        )
    return need


# -- output paths ------------------------------------------------------------------------------------


def _committed_assets() -> Path:
    from warploco.assets import ASSET_DIR

    return Path(ASSET_DIR).resolve().parent


def _first_existing(path: Path) -> Path:
    p = path.absolute()
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def _check_writable_parent(path: Path, what: str) -> None:
    base = _first_existing(path.parent if not path.is_dir() else path)
    if not base.is_dir():
        raise NotADirectoryError(f"{what} {path}: {base} is not a folder")
    if not os.access(base, os.W_OK | os.X_OK):
        ro = ""
        try:
            if os.statvfs(base).f_flag & os.ST_RDONLY:
                ro = " (read-only file system)"
        except OSError:
            pass
        raise PermissionError(f"{what} {path}: {base} is not writable{ro}")


def _check_not_assets(path: Path, what: str) -> None:
    assets = _committed_assets()
    try:
        path.resolve().relative_to(assets)
    except ValueError:
        return
    raise ValueError(f"{what} {path}: inside the committed assets ({assets}); write elsewhere")


def check_output_file(path: str | os.PathLike, *, what: str = "--out", suffixes: tuple[str, ...] = ()) -> Path:
    """Refuse an output file path before the work that writes it: a folder, a wrong suffix, inside the
    committed assets, or in a folder that cannot be created or written (one line naming the path)."""
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{what} {path}: is a folder, expected a file")
    if suffixes and path.suffix.lower() not in suffixes:
        raise ValueError(f"{what} {path}: expected a {' or '.join(suffixes)} file")
    _check_not_assets(path, what)
    _check_writable_parent(path, what)
    return path


def check_output_dir(path: str | os.PathLike, *, what: str = "--out") -> Path:
    """Refuse an output folder before the work: a file, inside the committed assets, not creatable or
    not writable."""
    path = Path(path)
    if path.exists() and not path.is_dir():
        raise NotADirectoryError(f"{what} {path}: is a file, expected a folder")
    _check_not_assets(path, what)
    if path.is_dir():
        if not os.access(path, os.W_OK | os.X_OK):
            raise PermissionError(f"{what} {path}: not writable")
    else:
        _check_writable_parent(path, what)
    return path


def _rss_bytes() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def measure_env_bytes_per_env(sizes: tuple[int, int] = (64, 512), preset: str = "paper") -> dict:
    """Resident-memory slope of the H1 env on the CPU between two env counts [bytes per env].

    Builds a 1-env warm-up env first (kernel modules, model), then ``sizes[0]`` and ``sizes[1]`` envs,
    each kept alive, and reads the process's resident set after each; one step each so that every
    lazily touched page counts."""
    import torch

    from warploco.envs.h1_goal import H1GoalEnv
    from warploco.rl.presets import env_preset
    from warploco.robot import NUM_JOINTS

    def build(n):
        cfg = env_preset(preset)
        cfg.prior.reference = "standing_pose"
        env = H1GoalEnv(cfg, num_envs=n, device="cpu")
        env.step(torch.zeros(n, NUM_JOINTS))
        return env

    keep = [build(1)]
    r0 = _rss_bytes()
    keep.append(build(sizes[0]))
    r1 = _rss_bytes()
    keep.append(build(sizes[1]))
    r2 = _rss_bytes()
    a, b = r1 - r0, r2 - r1  # fixed + n * per_env each
    per_env = (b - a) / (sizes[1] - sizes[0])
    return {"sizes": list(sizes), "rss_delta_bytes": [a, b], "bytes_per_env": per_env}


if __name__ == "__main__":
    import json
    import sys

    sizes = tuple(int(x) for x in sys.argv[1:3]) if len(sys.argv) > 2 else (64, 512)
    print(json.dumps(measure_env_bytes_per_env(sizes)))
