"""A run folder is one run: its manifest (``run.json``), its lock, and the checks of ``--resume``.

``run.json`` (written atomically when the run starts, updated when ``--max-steps`` extends it)::

    format, format_version  "warploco-run", 1
    preset, seed, num_envs  what the run trains (num_envs: the total over ranks)
    max_env_steps           the budget; budget_history lists every change ([old, new, utc time])
    motions                 {"path", "sha256"} of the motion library, or null
    init                    the pretrained actor the run started from, or null
    world_size              processes that train it
    code_version            ``git describe --always --dirty`` of the code (else the package version)
    created                 UTC time

:func:`check_resume` compares a resumed run's settings with it and raises ``ValueError`` naming the
flag that contradicts it; :class:`RunLock` (``fcntl.flock`` on ``RUN/.lock``, released by the
kernel when the process ends, crash included) refuses a second writer; :func:`remove_stale_temp_files`
deletes the hidden temp files (``.model_12.k3j_x9ab.pt``) of :mod:`warploco.atomic` that a killed
writer left.
"""

from __future__ import annotations

import datetime
import fcntl
import hashlib
import json
import logging
import os
import re
import subprocess
from pathlib import Path

from warploco.atomic import write_text_atomic

log = logging.getLogger(__name__)

RUN_JSON = "run.json"
LOCK = ".lock"
FORMAT = "warploco-run"
FORMAT_VERSION = 1
_TEMP = re.compile(r"^\..+\.[a-z0-9_]{8}\.[A-Za-z0-9]+$")
"""Names of warploco.atomic's temp files: ``.<stem>.<8 random chars><suffix>``."""


def sha256(path: str | os.PathLike) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


SNAPSHOT_REV_FILE = ".snap_rev"
"""A file at the root of an exported source tree (``git archive`` of a commit, e.g. the tree a GPU
job runs) that names the commit it was exported from: read before git, because such a tree can sit
inside another checkout whose HEAD is not the exported commit."""


def code_version() -> str:
    """The exported tree's commit (:data:`SNAPSHOT_REV_FILE`), else ``git describe --always --dirty``
    of the source tree, else the installed package version."""
    here = Path(__file__).resolve().parent
    snap = here.parents[1] / SNAPSHOT_REV_FILE
    if snap.is_file() and snap.read_text().strip():
        return f"{snap.read_text().strip()} (exported tree)"
    try:
        out = subprocess.run(
            ["git", "describe", "--always", "--dirty", "--tags"],
            cwd=here,
            capture_output=True,
            text=True,
            timeout=10,
            check=False,
        )
        if out.returncode == 0 and out.stdout.strip():
            return out.stdout.strip()
    except (OSError, subprocess.SubprocessError):
        pass
    from importlib.metadata import PackageNotFoundError, version

    try:
        return f"warploco {version('warploco')}"
    except PackageNotFoundError:
        return "unknown"


def _now() -> str:
    return datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%dT%H:%M:%SZ")


def _motions_record(motions: Path | None) -> dict | None:
    """The motion library's absolute path (a resume from another folder still finds it) and sha256."""
    if motions is None:
        return None
    return {"path": str(Path(motions).resolve()), "sha256": sha256(motions)}


def make_manifest(cfg, *, seed: int, motions: Path | None, init: Path | None, world_size: int = 1) -> dict:
    """The ``run.json`` of a new run of ``cfg`` (a ``TrainCfg``)."""
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "preset": cfg.preset,
        "seed": int(seed),
        "num_envs": int(cfg.num_envs),
        "max_env_steps": int(cfg.max_env_steps),
        "budget_history": [],
        "motions": _motions_record(motions),
        "init": str(init) if init is not None else None,
        "world_size": int(world_size),
        "code_version": code_version(),
        "created": _now(),
    }


def manifest_from_checkpoint(ckpt, *, seed: int, motions: Path | None) -> dict:
    """A ``run.json`` for a run folder without one (a checkpoint copied into a new folder, or a run of
    an older warploco): what the checkpoint records, plus the caller's seed and motions."""
    m = ckpt.meta
    rc = m["runner_cfg"]
    updates = int(ckpt.state["updates"]) if ckpt.state else 0
    return {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "preset": m.get("preset"),
        "seed": int(seed),
        "num_envs": int(m["num_envs"]),
        "max_env_steps": updates * int(m["num_envs"]) * int(rc["num_steps_per_env"]),
        "budget_history": [],
        "motions": _motions_record(motions),
        "init": m.get("init"),
        "world_size": int((ckpt.state or {}).get("world_size", 1)),
        "code_version": code_version(),
        "created": _now(),
        "note": f"recorded at resume from {ckpt.path.name} (the folder had no {RUN_JSON})",
    }


def read_manifest(run_dir: Path) -> dict | None:
    """``RUN/run.json``, validated; None if the folder has none."""
    path = Path(run_dir) / RUN_JSON
    if not path.is_file():
        return None
    try:
        data = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as exc:
        raise ValueError(f"{path}: not a readable run manifest ({exc})") from None
    if not isinstance(data, dict) or data.get("format") != FORMAT:
        raise ValueError(f"{path}: field 'format': expected {FORMAT!r}")
    if data.get("format_version") != FORMAT_VERSION:
        raise ValueError(
            f"{path}: field 'format_version': expected {FORMAT_VERSION}, got {data.get('format_version')!r}"
        )
    for key in ("preset", "seed", "num_envs", "max_env_steps", "motions"):
        if key not in data:
            raise ValueError(f"{path}: field {key!r}: missing")
    return data


def write_manifest(run_dir: Path, data: dict) -> Path:
    return write_text_atomic(Path(run_dir) / RUN_JSON, json.dumps(data, indent=2) + "\n")


def check_resume(manifest: dict, cfg, *, seed: int, motions: Path | None, run_dir: Path, env_steps_done: int) -> int:
    """Refuse a resume whose settings contradict the run (``ValueError`` naming the flag); returns the
    budget [env steps] to train to: ``cfg.max_env_steps`` (an explicit ``--max-steps`` may extend or
    shorten the run, never below the env steps it has done)."""
    where = Path(run_dir) / RUN_JSON
    if cfg.preset != manifest["preset"]:
        raise ValueError(f"--preset {cfg.preset} contradicts the run's preset {manifest['preset']!r} ({where})")
    if int(seed) != int(manifest["seed"]):
        raise ValueError(f"--seed {seed} contradicts the run's seed {manifest['seed']} ({where})")
    if int(cfg.num_envs) != int(manifest["num_envs"]):
        raise ValueError(f"--num-envs {cfg.num_envs} contradicts the run's {manifest['num_envs']} envs ({where})")
    rec = manifest["motions"]
    if rec is None and motions is not None:
        raise ValueError(f"--motions {motions}: the run trains without a motion library ({where})")
    if rec is not None:
        if motions is None:
            raise ValueError(f"--motions: the run trains on {rec['path']} ({where}); pass it")
        if not Path(motions).is_file():
            raise FileNotFoundError(f"--motions {motions}: no such file (the run trains on {rec['path']})")
        digest = sha256(motions)
        if digest != rec["sha256"]:
            same = str(Path(motions).resolve()) == rec["path"]
            what = "has changed since the run started" if same else "differs from the run's"
            raise ValueError(
                f"--motions {motions}: content (sha256 {digest[:12]}) {what} {rec['path']} "
                f"(sha256 {rec['sha256'][:12]}, {where})"
            )
        if str(Path(motions).resolve()) != rec["path"]:
            log.info("--motions %s: same content as the run's %s", motions, rec["path"])
    budget = int(cfg.max_env_steps)
    if budget < env_steps_done:
        raise ValueError(f"--max-steps {budget}: below the {env_steps_done} env steps the run has done ({where})")
    return budget


def extend_budget(run_dir: Path, manifest: dict, budget: int) -> dict:
    """Record a changed budget in ``run.json`` (logged)."""
    old = int(manifest["max_env_steps"])
    if budget == old:
        return manifest
    log.info("budget of %s: %d -> %d env steps (--max-steps)", run_dir, old, budget)
    manifest = dict(manifest, max_env_steps=budget)
    manifest["budget_history"] = [*manifest.get("budget_history", []), [old, budget, _now()]]
    write_manifest(run_dir, manifest)
    return manifest


class RunLock:
    """Exclusive ``fcntl.flock`` on ``RUN/.lock`` (holds the writer's pid); ``FileExistsError`` naming
    the folder when another process holds it. The kernel releases it when the process ends."""

    def __init__(self, run_dir: Path) -> None:
        self.path = Path(run_dir) / LOCK
        self._fd: int | None = None

    def acquire(self) -> RunLock:
        fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            try:
                pid = os.read(fd, 32).decode(errors="replace").strip() or "?"
            finally:
                os.close(fd)
            raise FileExistsError(
                f"{self.path.parent}: another training (pid {pid}) is writing this run folder ({self.path} is locked)"
            ) from None
        os.ftruncate(fd, 0)
        os.write(fd, f"{os.getpid()}\n".encode())
        self._fd = fd
        return self

    def release(self, *, remove: bool = False) -> None:
        if self._fd is None:
            return
        if remove:
            self.path.unlink(missing_ok=True)
        fcntl.flock(self._fd, fcntl.LOCK_UN)
        os.close(self._fd)
        self._fd = None


def remove_stale_temp_files(run_dir: Path) -> list[Path]:
    """Delete the hidden temp files of :mod:`warploco.atomic` in ``run_dir`` (call with the lock held)."""
    gone = []
    for p in Path(run_dir).iterdir():
        if p.is_file() and p.name != LOCK and _TEMP.match(p.name):
            p.unlink(missing_ok=True)
            gone.append(p)
    if gone:
        log.info("removed %d stale temp file(s) of a killed writer: %s", len(gone), ", ".join(p.name for p in gone))
    return gone
