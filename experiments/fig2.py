"""Fig. 2 of the paper (AMASS-initialised PPO vs PPO from scratch) over seeds, and its ablations.

    python experiments/fig2.py --out runs/fig2 --time-limit-s 540   # one job of the chain; the same command continues
    python experiments/fig2.py --out runs/fig2 --arms no_prior,no_fk,bc,bc_dagger,eq4   # ablations, same protocol
    python experiments/fig2.py --out runs/fig2c --measure-concurrency 1,2,3,4 --bench-envs 4096,8192
    python experiments/fig2.py --out /tmp/f2 --tiny --device cpu             # the whole thing at smoke size
    python experiments/plot_fig2.py runs/fig2                                # Fig. 2 PNG + summary CSV

Arms (:data:`ARMS`; every arm: the same env and PPO settings, the ``paper`` preset unless named,
the same env-step budget, seeds ``0..--seeds-1``)::

    amass_init  paper preset, actor pretrained on the training motions (eq. 1 + DAgger rounds)
    scratch     paper preset, random actor
    no_prior    amass_init with lambda_prior = 0
    no_fk       amass_init, pretrained without the end-effector (FK) term (w_e = 0)
    bc          actor pretrained on reference pairs only (behaviour cloning, no DAgger)
    bc_dagger   BC + DAgger: the amass_init configuration (it shares amass_init's runs)
    eq4         amass_init with the ``eq4`` preset (quadratic eq. 4 terms) instead of ``paper``
    amass_std1  amass_init with the initial action std of scratch (1.0, not 0.3): at 0.3 rsl-rl's adaptive
                learning rate sat at its 1e-5 floor for 60 M steps on the H100 (the KL of a 0.3-std policy
                is ~11x that of a 1.0-std one for the same change of the mean)
    amass_warmup amass_init whose first 20 PPO iterations (3.9 M env steps at 8192 envs) train the critic
                alone, the actor frozen: on the H100 the pretrained actor, fine-tuned from a random critic, went
                from an action rate of 0.7 to 11-46 within its first 10 M steps
    amass_lowlr amass_init whose PPO starts at the adaptive schedule's floor learning rate (1e-5, not 1e-3; the
                schedule raises it x1.5 per minibatch while the KL stays under half its target): rsl-rl adapts the
                rate after each minibatch step, and on the H100 the first actor update of amass_warmup took it from
                1e-3 to the floor (>= 12 of its 20 minibatch steps saw the KL above twice its target) while the
                mean episode fell from 118 to 20 steps: that one update undid the pretraining
    amass_warmup_lowlr  both: 20 critic-only iterations, then PPO from the 1e-5 learning rate

The experiment folder ``--out``::

    fig2.json              manifest: arms -> run group, seeds, budget, eval interval, jobs (card, commit)
    motions.npz            training motions: --motions, or --amass retargeted, or the repo's set (synthetic + CMU)
    pretrain/actor_*.pt    pretrained actors (bc, bc_dagger, no_fk; or --actor carried in)
    runs/<group>/s<seed>/  rl/train.py's run folder (train.csv, model_<updates>.pt) + fig2_run.json, worker.log,
                           eval/evals.csv (a row per evaluated checkpoint), eval/eval_<updates>.csv (its table),
                           eval/rollout_<updates>.npz (the last checkpoint's evaluation, first 16 envs recorded:
                           experiments/gait_table.py measures how human-like the gait is)

Each run is a worker process (this script with ``--worker``); ``--concurrent`` of them share the GPU.
A job ends by ``--time-limit-s``: workers stop at a chunk boundary with a checkpoint (killed at the
deadline + grace if one overruns; the CSV is truncated to the checkpoint on resume), evaluate their
pending milestone checkpoints (every ``--eval-every`` env steps, rounded to whole chunks), and the
next job resumes every unfinished run exactly. ``--measure-concurrency``: :func:`measure`.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import os
import re
import shutil
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

from plot_fig2 import read_csv, stops_rising, window_rate, write_csv  # experiments/ is this script's folder

from warploco.atomic import write_text_atomic
from warploco.rl.run_folder import code_version  # an exported tree's own commit (.snap_rev)

log = logging.getLogger("fig2")


@dataclass(frozen=True)
class Arm:
    """One arm of the experiment."""

    preset: str
    """Training preset (``paper`` or ``eq4``; ``--tiny`` maps both onto the tiny env)."""
    init: str | None
    """Pretrained actor: ``bc`` (reference pairs), ``bc_dagger`` (+ DAgger), ``no_fk`` (w_e = 0), None: scratch."""
    prior_weight: float | None = None
    """Override of lambda_prior (None: the preset's)."""
    init_std: float | None = None
    """Override of the pretrained actor's initial action std (None: the preset's ``init_std``, 0.3)."""
    critic_warmup: int | None = None
    """PPO iterations that train the critic alone, the pretrained actor frozen (None: the preset's, 0)."""
    learning_rate: float | None = None
    """Initial PPO learning rate (None: the preset's, 1e-3); the adaptive KL schedule still moves it."""


ARMS: dict[str, Arm] = {
    "amass_init": Arm("paper", "bc_dagger"),
    "scratch": Arm("paper", None),
    "no_prior": Arm("paper", "bc_dagger", prior_weight=0.0),
    "no_fk": Arm("paper", "no_fk"),
    "bc": Arm("paper", "bc"),
    "bc_dagger": Arm("paper", "bc_dagger"),
    "eq4": Arm("eq4", "bc_dagger"),
    "amass_std1": Arm("paper", "bc_dagger", init_std=1.0),
    "amass_warmup": Arm("paper", "bc_dagger", critic_warmup=20),
    "amass_lowlr": Arm("paper", "bc_dagger", learning_rate=1e-5),
    "amass_warmup_lowlr": Arm("paper", "bc_dagger", critic_warmup=20, learning_rate=1e-5),
}
"""Arm name -> configuration (see the module docstring). Arms with equal configurations share runs."""
PROTOCOL_KEYS = ("tiny", "budget", "num_envs", "eval_iters", "chunk_iters", "eval_envs", "device_kind")
"""Manifest fields a later job must agree with (else the runs would not be one experiment)."""


def run_groups(arms: list[str], existing: dict[str, str] | None = None) -> dict[str, str]:
    """Arm -> the run group whose runs it uses: the group of an arm with the same configuration that
    already ran (``existing``: the manifest's arm -> group), else the first listed such arm."""
    unknown = [a for a in arms if a not in ARMS]
    if unknown:
        raise ValueError(f"--arms: unknown arm(s) {unknown} (known: {', '.join(ARMS)})")
    first: dict[Arm, str] = {ARMS[g]: g for g in (existing or {}).values()}
    return {a: first.setdefault(ARMS[a], a) for a in arms}


def checkpoints(run: Path) -> dict[int, Path]:
    """PPO updates -> checkpoint (``model_<updates>.pt``) of a run folder."""
    return {int(m.group(1)): p for p in run.glob("model_*.pt") if (m := re.fullmatch(r"model_(\d+)\.pt", p.name))}


def write_json(path: Path, data: dict) -> None:
    write_text_atomic(path, json.dumps(data, indent=2, default=str) + "\n")


# ------------------------------------------------------------------------------------------------
# One run (the worker process)


def make_cfg(spec: dict):
    """The run's :class:`~warploco.rl.presets.TrainCfg` from its ``fig2_run.json``."""
    from warploco.rl import presets

    cfg = presets.get_preset("tiny" if spec["tiny"] else spec["preset"])
    if spec["tiny"] and spec["preset"] == "eq4":
        cfg.env.rewards = presets.env_preset("eq4").rewards  # eq. 4's terms on the tiny env
    cfg.num_envs = int(spec["num_envs"])
    cfg.max_env_steps = int(spec["budget"])
    if spec["prior_weight"] is not None:
        cfg.env.rewards.prior.weight = float(spec["prior_weight"])
    if spec.get("init_std") is not None:  # manifests before these fields: the preset's
        cfg.init_std = float(spec["init_std"])
    if spec.get("critic_warmup") is not None:
        cfg.critic_warmup_iterations = int(spec["critic_warmup"])
    if spec.get("learning_rate") is not None:
        cfg.runner.algorithm.learning_rate = float(spec["learning_rate"])

    return cfg


def total_iterations(spec: dict) -> int:
    return make_cfg(spec).iterations_for_budget


def milestones(spec: dict) -> list[int]:
    """PPO updates at which checkpoints are evaluated: every ``eval_iters`` and the last."""
    total = total_iterations(spec)
    return sorted({*range(spec["eval_iters"], total + 1, spec["eval_iters"]), total})


EVAL_FIELDS = ["updates", "env_steps", "walks_on_command", "gate_pass_frac", "horizon_s", "vel_error",
               "yaw_error", "hand_error", "fall_rate", "episode_length_s", "foot_slip", "action_rate", "prior",
               "eval_s"]  # fmt: skip
"""Columns of ``eval/evals.csv``: the overall row of each evaluated checkpoint's table, the strict gate
(``walks_on_command``) and the fraction of its rows (every gate scenario and ``all``; a missing one
fails) that pass the gate (``gate_pass_frac``)."""
RECORD_ENVS = 16
"""Envs recorded in the last checkpoint's evaluation rollout (the gait measures)."""


def worker(run: Path, deadline: float) -> None:
    """Train the run in ``run`` (fresh or resumed) until its budget or ``deadline`` (unix time), then
    evaluate its pending milestone checkpoints while time is left, then prune old checkpoints."""
    from warploco.rl import evaluate as ev
    from warploco.rl import train as tr

    spec = json.loads((run / "fig2_run.json").read_text())
    for k in ("motions", "init"):  # stored relative to the run folder: the experiment folder can move
        spec[k] = run / spec[k] if spec[k] else None
    cfg = make_cfg(spec)
    total = cfg.iterations_for_budget
    have = checkpoints(run)
    done = max(have, default=0)
    evals = read_csv(run / "eval" / "evals.csv")
    eval_s = max((float(r["eval_s"]) for r in evals), default=spec["eval_reserve_s"])
    if done < total:
        rows = read_csv(run / "train.csv")
        it_s = sorted(float(r["collect_s"]) + float(r["learn_s"]) for r in rows[-10:])
        per_chunk = it_s[len(it_s) // 2] * spec["chunk_iters"] if it_s else 0.0
        limit = deadline - time.time() - eval_s * (1 + spec["eval"]) - per_chunk - spec["startup_s"]
        if limit > 0 or not rows:  # a fresh run always gets its first chunk
            t_start = time.time()
            res = tr.train(cfg, run_dir=run, motions=spec["motions"], init=None if done else spec["init"],
                           resume=done > 0, device=spec["device"], seed=spec["seed"], time_limit_s=max(limit, 1.0),
                           chunk_iterations=spec["chunk_iters"])  # fmt: skip
            log.info("%s: %d/%d updates, %.0f env steps/s this job", run, res.iterations, total, res.steps_per_s)
            write_json(run / "worker_times.json", {"t_start": t_start, "t_end": time.time(), "updates": res.iterations})
    if spec["eval"]:
        seen = {int(r["updates"]) for r in evals}
        for u in [m for m in milestones(spec) if m not in seen and m in checkpoints(run)]:
            if time.time() + eval_s > deadline:
                log.info("%s: no time left to evaluate update %d (next job)", run, u)
                break
            t0 = time.time()
            csv_out = run / "eval" / f"eval_{u}.csv"
            last = u == milestones(spec)[-1]
            e = ev.evaluate(checkpoints(run)[u], num_envs=spec["eval_envs"],  # held-out eval seed
                            device=spec["device"], motions=spec["motions"], out_csv=csv_out,
                            record=run / "eval" / f"rollout_{u}.npz" if last else None,
                            record_envs=min(RECORD_ENVS, spec["eval_envs"]))  # fmt: skip
            overall = next(r for r in e.table if r["scenario"] == "all")
            passed = {r["scenario"] for r in e.table if r["pass"]}  # every scenario and "all"; missing ones fail
            gate_frac = len(passed & {*ev.SCENARIOS, "all"}) / (len(ev.SCENARIOS) + 1)
            eval_s = time.time() - t0
            per_it = cfg.num_envs * cfg.runner.num_steps_per_env
            evals.append({**overall, "updates": u, "env_steps": u * per_it, "walks_on_command": int(e.walks_on_command),
                          "gate_pass_frac": round(gate_frac, 4), "horizon_s": e.horizon_s,
                          "eval_s": round(eval_s, 2)})  # fmt: skip
            write_csv(run / "eval" / "evals.csv", sorted(evals, key=lambda r: int(r["updates"])), EVAL_FIELDS)
            log.info("%s: update %d evaluated (walks on command: %s)", run, u, e.walks_on_command)
    if not spec["keep_checkpoints"]:
        seen = {int(r["updates"]) for r in evals} if spec["eval"] else set(milestones(spec))
        have = checkpoints(run)
        for u, p in have.items():  # keep the newest (resume) and milestones not yet evaluated
            if u != max(have) and (u in seen or u not in milestones(spec)):
                p.unlink()


# ------------------------------------------------------------------------------------------------
# Preparation (motions, pretrained actors) and the scheduler


def prepare_motions(a, out: Path) -> Path:
    """``OUT/motions.npz``: carried in, retargeted from ``--amass``, or the repo's default set."""
    dst = out / "motions.npz"
    if dst.exists():
        return dst
    if a.motions is not None:
        if not a.motions.is_file():
            raise FileNotFoundError(f"--motions {a.motions}: no such file")
        shutil.copy(a.motions, dst)
    elif a.amass is not None:
        from warploco.imitation import amass, retarget

        paths = amass.select_clips(a.amass, ["**/*_poses.npz", "**/*_stageii.npz", "**/*.bvh"])
        res = retarget.retarget_files(paths, amass_root=a.amass, device=a.device)
        if res.library is None:
            raise ValueError(f"--amass {a.amass}: no clip could be retargeted")
        res.save(dst)
    else:
        from warploco.imitation.default_set import build_default_library

        build_default_library(dst, device=a.device)
    return dst


def prepare_actors(a, out: Path, motions: Path, kinds: set[str]) -> dict[str, Path]:
    """Pretrained actors ``OUT/pretrain/actor_<kind>.pt`` for the init kinds the arms use."""
    from warploco.config import EnvCfg
    from warploco.imitation import dagger as D
    from warploco.imitation import pretrain as P
    from warploco.rl import presets

    pre = out / "pretrain"
    paths = {k: pre / f"actor_{k}.pt" for k in kinds}
    if a.actor is not None:
        if kinds - {"bc_dagger"}:
            raise ValueError(f"--actor gives the amass_init actor only; arms with init {sorted(kinds - {'bc_dagger'})} "
                             "need pretraining inside the experiment: drop --actor")  # fmt: skip
        if not a.actor.is_file():
            raise FileNotFoundError(f"--actor {a.actor}: no such file")
        if not paths["bc_dagger"].exists():
            pre.mkdir(parents=True, exist_ok=True)
            shutil.copy(a.actor, paths["bc_dagger"])
        return paths
    lib = P.load_library(motions)
    policy_cfg = presets.get_preset("tiny" if a.tiny else "paper").runner.policy
    env_cfg = EnvCfg()  # what `warploco pretrain` uses; presets share its observation layout and action scale
    small = {"epochs": 2, "dagger": D.DaggerCfg(rounds=1, num_envs=4, horizon_s=0.2, epochs=1)} if a.tiny else {}
    dcfg = small.get("dagger") or D.DaggerCfg(rounds=a.dagger_rounds, num_envs=a.dagger_envs, epochs=20)
    for fk_term, wanted in ((True, {"bc", "bc_dagger"} & kinds), (False, {"no_fk"} & kinds)):
        if not wanted or all(paths[k].exists() for k in wanted):
            continue
        cfg = P.PretrainCfg(epochs=small.get("epochs", a.pretrain_epochs), w_e=1.0 if fk_term else 0.0)
        res = D.pretrain(lib, cfg, dcfg, env_cfg=env_cfg, policy_cfg=policy_cfg, device=a.device, progress=False)
        final = res.actor
        meta = {"motions": str(motions), "w_e": cfg.w_e, "dagger_rounds": dcfg.rounds, "history": res.log.history}
        for k in wanted:
            actor = res.actor_reference if k == "bc" else final
            P.save_actor(paths[k], actor, policy_cfg=policy_cfg, env_cfg=env_cfg, meta={**meta, "kind": k})
        log.info("pretrained %s in %.0f s", sorted(wanted), res.wall_s)
    return paths


def protocol(a, device: str) -> dict:
    """The settings every run of the experiment shares (checked against the manifest on resume)."""
    from warploco.rl import presets

    cfg = presets.get_preset("tiny" if a.tiny else "paper")
    num_envs = a.num_envs or cfg.num_envs
    per_it = num_envs * cfg.runner.num_steps_per_env
    budget = int(a.budget) if a.budget else cfg.max_env_steps
    raw = max(1, round((a.eval_every or (2 * per_it if a.tiny else 10_000_000)) / per_it))
    chunk = min(raw, cfg.runner.save_interval if a.tiny else 10)
    eval_iters = max(1, round(raw / chunk)) * chunk  # whole chunks: every milestone is a checkpoint
    return {"tiny": a.tiny, "budget": budget, "num_envs": num_envs, "eval_iters": eval_iters, "chunk_iters": chunk,
            "eval_envs": a.eval_envs or (9 if a.tiny else 1152), "device_kind": device.split(":")[0],
            "env_steps_per_iteration": per_it, "eval_every_env_steps": eval_iters * per_it}  # fmt: skip


def load_manifest(out: Path, proto: dict) -> dict:
    path = out / "fig2.json"
    if not path.exists():
        return {**proto, "arms": {}, "seeds": [], "jobs": []}
    man = json.loads(path.read_text())
    diff = [f"{k}: folder {man.get(k)!r}, this command {proto[k]!r}" for k in PROTOCOL_KEYS if man.get(k) != proto[k]]
    if diff:
        raise ValueError(f"{path}: field(s) differ from this command ({'; '.join(diff)}); use another --out")
    return man


def launch(run: Path, deadline: float) -> subprocess.Popen:
    cmd = [sys.executable, str(Path(__file__).resolve()), "--worker", str(run), "--deadline", repr(deadline)]
    logf = open(run / "worker.log", "a")  # noqa: SIM115 (kept open for the child's lifetime)
    return subprocess.Popen(cmd, stdout=logf, stderr=subprocess.STDOUT, cwd=Path(__file__).resolve().parents[1])


def schedule(runs: list[Path], concurrent: int, deadline: float, grace_s: float, min_job_s: float) -> dict[Path, int]:
    """Run worker processes, ``concurrent`` at a time, until all finished or ``deadline``; return codes."""
    pending, running, codes = list(runs), {}, {}
    while pending or running:
        while pending and len(running) < concurrent and deadline - time.time() > min_job_s:
            run = pending.pop(0)
            running[run] = launch(run, deadline)
            log.info("started %s (pid %d)", run, running[run].pid)
        if not running:
            break
        for run, p in list(running.items()):
            if p.poll() is not None:
                codes[run] = p.returncode
                del running[run]
                if p.returncode:
                    log.error("%s: worker failed (exit %d); see %s", run, p.returncode, run / "worker.log")
        if time.time() > deadline + grace_s:
            for run, p in running.items():
                log.warning("%s: past the deadline; stopping pid %d (resumes from its last checkpoint)", run, p.pid)
                p.terminate()
                try:
                    p.wait(30)
                except subprocess.TimeoutExpired:
                    p.kill()
                    p.wait()
                codes[run] = p.returncode
            running.clear()
        time.sleep(0.5)
    return codes


def run_state(run: Path) -> dict:
    spec = json.loads((run / "fig2_run.json").read_text())
    total = total_iterations(spec)
    have = checkpoints(run)
    seen = {int(r["updates"]) for r in read_csv(run / "eval" / "evals.csv")}
    done_updates = max(have, default=0)
    pending = [m for m in milestones(spec) if m <= done_updates and m not in seen] if spec["eval"] else []
    return {"updates": done_updates, "total": total, "env_steps": done_updates * spec["env_steps_per_iteration"],
            "evaluated": len(seen), "finished": done_updates >= total and not pending}  # fmt: skip


def experiment(a) -> int:
    from warploco.envs.bench import device_name
    from warploco.warp_setup import resolve_device

    t0 = time.time()
    deadline = t0 + a.time_limit_s
    device = a.device = resolve_device(a.device)
    out = a.out
    out.mkdir(parents=True, exist_ok=True)
    proto = protocol(a, device)
    man = load_manifest(out, proto)
    groups = run_groups(a.arms, man["arms"])
    seeds = list(range(a.seeds))
    motions = prepare_motions(a, out)
    kinds = {ARMS[g].init for g in groups.values()} - {None}
    actors = prepare_actors(a, out, motions, kinds)
    runs = []  # seed-major (s0 of every arm, then s1, ...): a job cut short leaves comparable arms
    for s in seeds:
        for g in dict.fromkeys(groups.values()):
            arm = ARMS[g]
            run = out / "runs" / g / f"s{s}"
            run.mkdir(parents=True, exist_ok=True)
            if not (run / "fig2_run.json").exists():
                spec = {**proto, "group": g, "seed": s, "preset": arm.preset, "prior_weight": arm.prior_weight,
                        "init_std": arm.init_std, "critic_warmup": arm.critic_warmup,
                        "learning_rate": arm.learning_rate,
                        "init": os.path.relpath(actors[arm.init], run) if arm.init else None,
                        "motions": os.path.relpath(motions, run),
                        "device": device, "eval": True, "eval_reserve_s": 5.0 if a.tiny else 60.0,
                        "startup_s": 0.0 if a.tiny else 20.0, "keep_checkpoints": a.keep_checkpoints}  # fmt: skip
                write_json(run / "fig2_run.json", spec)
            runs.append(run)
    man["arms"].update(groups)
    man["seeds"] = sorted(set(man["seeds"]) | set(seeds))
    before = {r: run_state(r) for r in runs}
    todo = [r for r in runs if not before[r]["finished"]]
    t_sched = time.time()
    codes = schedule(todo, a.concurrent, deadline, grace_s=a.grace_s, min_job_s=a.min_job_s)
    wall = time.time() - t_sched
    after = {r: run_state(r) for r in runs}
    gained = sum(after[r]["env_steps"] - before[r]["env_steps"] for r in runs)
    job = {"start": t0, "wall_s": time.time() - t0, "card": device_name(device), "commit": code_version(),
           "concurrent": a.concurrent, "env_steps_gained": gained,
           "aggregate_env_steps_per_s": gained / wall if wall > 0 else math.nan,
           "failed": [str(r) for r, c in codes.items() if c]}  # fmt: skip
    man["jobs"].append(job)
    write_json(out / "fig2.json", man)
    print(f"\n=== fig2 job on {job['card']}: {job['wall_s']:.0f} s, {gained:,} env steps "
          f"({job['aggregate_env_steps_per_s']:,.0f} env steps/s aggregate, {a.concurrent} at a time) ===")  # fmt: skip
    print(f"{'run':<24} {'updates':>12} {'env steps':>14} {'evals':>6}  state")
    for r in runs:
        s = after[r]
        state = "done" if s["finished"] else ("FAILED" if codes.get(r) else "to resume")
        print(f"{r.parent.name + '/' + r.name:<24} {s['updates']:>5}/{s['total']:<6} {s['env_steps']:>14,} "
              f"{s['evaluated']:>6}  {state}")  # fmt: skip
    left = sum(not after[r]["finished"] for r in runs)
    print("all runs finished" if not left else f"{left} run(s) unfinished: re-run the same command to continue")
    return 1 if job["failed"] else 0


def measure(a) -> int:
    """``--measure-concurrency``: N concurrent scratch runs of the experiment's preset and size, each
    ``--probe-iterations`` PPO iterations; aggregate env steps/s over the window all N trained
    (:func:`window_rate`), and the N after which it stops rising (< 5 % gain). ``--bench-envs``: env
    steps/s of the preset's env alone (standing-pose prior, no library) and of one PPO run, per size."""
    from warploco.envs.bench import bench_one, device_name
    from warploco.rl import presets
    from warploco.warp_setup import resolve_device

    device = a.device = resolve_device(a.device)
    a.out.mkdir(parents=True, exist_ok=True)
    proto, motions = protocol(a, device), prepare_motions(a, a.out)
    iters = a.probe_iterations or (4 if a.tiny else 30)
    res = {"card": device_name(device), "commit": code_version(), "probe_iterations": iters, "concurrency": [],
           "env_alone": [], "ppo_single": []}  # fmt: skip

    def probe(n: int, num_envs: int, tag: str) -> dict:
        per_it = num_envs * presets.get_preset("tiny" if a.tiny else "paper").runner.num_steps_per_env
        runs = []
        for i in range(n):
            run = a.out / "probe" / f"{tag}_{i}"
            shutil.rmtree(run, ignore_errors=True)
            run.mkdir(parents=True)
            write_json(run / "fig2_run.json", {**proto, "num_envs": num_envs, "env_steps_per_iteration": per_it,
                       "budget": iters * per_it, "chunk_iters": iters, "eval_iters": iters, "group": tag, "seed": i,
                       "preset": "paper", "prior_weight": None, "init": None, "motions": os.path.relpath(motions, run),
                       "device": device, "eval": False, "eval_reserve_s": 0.0, "startup_s": 0.0,
                       "keep_checkpoints": False})  # fmt: skip
            runs.append(run)
        codes = schedule(runs, n, time.time() + a.time_limit_s, a.grace_s, 0.0)
        ok = all(c == 0 for c in codes.values()) and len(codes) == n
        data = [(read_csv(r / "train.csv"), json.loads((r / "worker_times.json").read_text())["t_end"])
                for r in runs if (r / "worker_times.json").exists()]  # fmt: skip
        rate, window = window_rate(data, warmup=min(3, max(iters - 2, 0))) if ok and data else (math.nan, 0.0)
        row = {"runs": n, "num_envs": num_envs, "aggregate_env_steps_per_s": rate, "window_s": window, "ok": ok}
        log.info("probe %s: %s", tag, row)
        return row

    for n in [int(x) for x in (a.measure_concurrency or "").split(",") if x]:
        res["concurrency"].append(probe(n, proto["num_envs"], f"c{n}"))
        if not res["concurrency"][-1]["ok"]:
            break  # out of memory or a failure: more runs will not fit either
    res["best_concurrent"] = stops_rising([(r["runs"], r["aggregate_env_steps_per_s"]) for r in res["concurrency"]
                                           if r["ok"]])  # fmt: skip
    for n in [int(x) for x in (a.bench_envs or "").split(",") if x]:
        env_cfg = presets.env_preset("tiny" if a.tiny else "paper")
        env_cfg.prior.reference = "standing_pose"
        b = bench_one(n, device, reps=20, blocks=3, cfg=env_cfg)
        res["env_alone"].append({"num_envs": n, "env_steps_per_s": b.env_steps_per_s})
        res["ppo_single"].append(probe(1, n, f"ppo{n}"))
    write_json(a.out / "throughput.json", res)
    print(f"\n=== throughput on {res['card']} ===")
    for r in res["concurrency"]:
        print(f"{r['runs']} concurrent x {r['num_envs']} envs: {r['aggregate_env_steps_per_s']:>12,.0f} env steps/s "
              f"aggregate (window {r['window_s']:.0f} s){'' if r['ok'] else '  FAILED'}")  # fmt: skip
    if res["concurrency"]:
        print(f"aggregate stops rising after {res['best_concurrent']} concurrent run(s)")
    for e, r in zip(res["env_alone"], res["ppo_single"], strict=True):
        print(f"{e['num_envs']} envs: env alone {e['env_steps_per_s']:>12,.0f} env steps/s, "
              f"PPO end to end {r['aggregate_env_steps_per_s']:>12,.0f} env steps/s")  # fmt: skip
    return 0 if all(r["ok"] for r in res["concurrency"] + res["ppo_single"]) else 1


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--out", type=Path, help="experiment folder (created; an existing one is continued)")
    p.add_argument("--arms", type=lambda s: [x for x in s.split(",") if x], default=["amass_init", "scratch"])
    p.add_argument("--seeds", type=int, default=3, help="seeds 0..N-1 per arm")
    p.add_argument("--budget", type=float, default=None, help="env steps per run (default: the preset's)")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--concurrent", type=int, default=1,
                   help="runs at once on the device (H100, paper preset: 3 at once trained at 211 k env steps/s each, "
                   "633 k in all, below one alone on the CUDA-graph path, 725 k)")  # fmt: skip
    p.add_argument("--time-limit-s", type=float, default=540.0, help="wall time of this job")
    p.add_argument("--grace-s", type=float, default=45.0, help="after the limit, workers are stopped")
    p.add_argument("--min-job-s", type=float, default=None, help="start no worker with less time left")
    p.add_argument("--eval-every", type=float, default=None, help="env steps between evaluated checkpoints")
    p.add_argument("--eval-envs", type=int, default=None)
    p.add_argument("--motions", type=Path, default=None, help="training motions (.npz) carried in")
    p.add_argument("--amass", type=Path, default=None, help="a user's AMASS/BVH folder to retarget instead")
    p.add_argument("--actor", type=Path, default=None, help="amass_init's pretrained actor carried in")
    p.add_argument("--pretrain-epochs", type=int, default=60)
    p.add_argument("--dagger-rounds", type=int, default=2)
    p.add_argument("--dagger-envs", type=int, default=1024)
    p.add_argument("--keep-checkpoints", action="store_true", help="keep every checkpoint (default: newest only)")
    p.add_argument("--tiny", action="store_true", help="smoke size (tiny preset, seconds per run)")
    p.add_argument("--device", default=None)
    p.add_argument("--measure-concurrency", default=None, help="e.g. 1,2,3,4: aggregate env steps/s per count")
    p.add_argument("--bench-envs", default=None, help="e.g. 4096,8192: env alone and one PPO run per size")
    p.add_argument("--probe-iterations", type=int, default=None, help="PPO iterations per probe run")
    p.add_argument("--worker", type=Path, default=None, help=argparse.SUPPRESS)
    p.add_argument("--deadline", type=float, default=None, help=argparse.SUPPRESS)
    a = p.parse_args()
    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    if a.worker is not None:
        worker(a.worker, a.deadline)
        return
    if a.out is None:
        p.error("--out is required")
    if a.seeds < 1 or a.concurrent < 1:
        p.error(f"--seeds and --concurrent must be >= 1, got {a.seeds} and {a.concurrent}")
    a.min_job_s = a.min_job_s if a.min_job_s is not None else (10.0 if a.tiny else 90.0)
    try:
        sys.exit(measure(a) if a.measure_concurrency or a.bench_envs else experiment(a))
    except (ValueError, FileNotFoundError) as exc:  # bad input: one line, exit 2
        log.error("%s", exc)
        sys.exit(2)


if __name__ == "__main__":
    main()
