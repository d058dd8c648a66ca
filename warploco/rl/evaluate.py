"""Evaluation of a policy on a fixed, seeded goal schedule, judged by the strict gate (DESIGN.md: Evaluation).

Every env runs one episode of ``horizon`` policy steps from its own initial state, deterministic
actions (the Gaussian's mean). Its goals follow a schedule of segments, each 1-2 s long (a whole
number of policy steps, seeded), cycling through :data:`~warploco.rl.gate.SCENARIOS`::

    stand                 standing still, default-pose hands
    walk_0.5 / walk_1.0   forward walking at 0.5 / 1.0 m/s
    backward              -0.4 m/s
    side_left / side_right  +-0.3 m/s lateral
    turn_left / turn_right  +-0.6 rad/s in place
    walk_reach            0.5 m/s forward with hand targets from the held-out reach set
    stand_reach           standing, hand targets from the held-out reach set

Outside the reaching scenarios the hand targets are the default pose's hand positions. The goal of
step ``t`` is in the observation the policy acts on at step ``t`` (no one-step lag). The episode of
an env ends at its first fall (or non-finite state) or at the horizon; only that first episode is
measured. The metrics and the gate are :mod:`warploco.rl.gate`'s, the same for both engines:

    engine "warp"    the batched MuJoCo Warp env (:class:`~warploco.envs.h1_goal.H1GoalEnv`)
    engine "mujoco"  plain C MuJoCo on the CPU (:mod:`warploco.rl.engine_mujoco`)

**Held out from training.** The eval seed (schedule, initial states, reach targets) is derived from
the training seed (:func:`eval_seed_for`) and an explicit seed equal to the training seed is refused.
The reach targets are drawn from the documented reachable workspace (:func:`reach_targets`), not from
the motion-library rows the policy trained on. Scenario commands outside the training command ranges
are marked in the result (``outside_training``).
"""

from __future__ import annotations

import dataclasses
import logging
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from warploco.rl.gate import (
    GATE,
    SCENARIOS,
    TABLE_COLUMNS,
    GateResult,
    Trace,
    check_gate,
    compute_table,
    format_table,
)

log = logging.getLogger(__name__)

__all__ = [
    "SCENARIOS",
    "EVAL_SEED_OFFSET",
    "REACH_MIN_DISTANCE",
    "EvalResult",
    "Schedule",
    "build_schedule",
    "check_eval_seed",
    "eval_seed_for",
    "evaluate",
    "format_table",
    "goal_schedule",
    "reach_targets",
    "write_table_csv",
]

EVAL_SEED_OFFSET = 1_000_003
"""Eval seed = training seed + this (:func:`eval_seed_for`): never a training seed of this project's runs."""
REACH_MIN_DISTANCE = 0.10
"""Held-out reach targets move the hands at least this far from the default pose (mean over both
hands) [m], twice the gate's 5 cm: a policy that leaves its hands at the default pose fails."""
REACH_MAX_DISTANCE = 0.35
"""... and at most this far [m] (the workspace's near part, where the H1 can reach while walking)."""
REACH_JOINT_RADIUS = 0.8
"""Reach workspace: each arm joint within its default angle +- this [rad] (clipped to the joint range)."""
CURVE_THRESHOLDS = {"vel_error": 0.25, "yaw_error": 0.3, "fall_rate": 0.05, "episode_fraction": 0.9}
"""Reference lines drawn on *training* curves (plot_runs / plot_fig2): the old pooled thresholds.
Not a claim about tracking: "walks on command" is :func:`warploco.rl.gate.check_gate` in both engines."""


def eval_seed_for(train_seed: int) -> int:
    """The held-out eval seed of a policy trained with ``train_seed``."""
    return int(train_seed) + EVAL_SEED_OFFSET


def check_eval_seed(seed: int, train_seed: int | None, where: str) -> None:
    """``ValueError`` when an eval seed equals the policy's training seed (its initial states and
    goals would be the ones it trained on)."""
    if train_seed is not None and int(seed) == int(train_seed):
        raise ValueError(
            f"{where}: eval seed {seed} equals the policy's training seed; leave --seed out "
            f"(held-out default {eval_seed_for(train_seed)}) or pick another"
        )


def reach_targets(num: int, seed: int) -> np.ndarray:
    """The held-out reach set: ``num`` (left, right) hand targets, pelvis-relative heading frame [m].

    The documented reachable workspace: forward kinematics of the H1 standing upright at the default
    leg and torso pose with each of the 8 arm joints uniform in default +- :data:`REACH_JOINT_RADIUS`
    (clipped to its range), hands outside the torso box (+5 cm), above the pelvis and >= 10 cm apart
    (:func:`warploco.kernels.commands.default_hand_targets`), keeping the pairs whose mean hand
    displacement from the default pose is in [:data:`REACH_MIN_DISTANCE`, :data:`REACH_MAX_DISTANCE`].
    Reachable by construction; deterministic for a seed; drawn with the eval seed, so disjoint in
    practice from any training set (library rows or the default set of ``hand_target_seed``).

    Returns:
        Shape: (num, 2, 3) float32.
    """
    from warploco.kernels.commands import default_hand_positions, default_hand_targets

    rest = default_hand_positions()
    out: list[np.ndarray] = []
    draw = max(4 * num, 64)
    for attempt in range(8):
        cand = default_hand_targets(draw, seed=seed + 7919 * attempt, joint_radius=REACH_JOINT_RADIUS)
        d = np.linalg.norm(cand - rest[None], axis=-1).mean(axis=1)
        out.extend(cand[(d >= REACH_MIN_DISTANCE) & (d <= REACH_MAX_DISTANCE)])
        if len(out) >= num:
            rng = np.random.default_rng(seed)
            pick = rng.permutation(len(out))[:num]
            return np.asarray(out, np.float32)[pick]
    raise RuntimeError(f"reach_targets: only {len(out)} of {num} targets in the workspace band")


@dataclass
class Schedule:
    """The goals of an evaluation: per step and env."""

    dt: float
    scenario: np.ndarray
    """(T, E) int index into ``names``."""
    segment: np.ndarray
    """(T, E) int segment counter."""
    command: np.ndarray
    """(T, E, 9) float32: vx*, vy*, yaw*, left hand xyz, right hand xyz."""
    names: tuple[str, ...] = field(default_factory=lambda: tuple(SCENARIOS))


def goal_schedule(
    num_envs: int, horizon: int, dt: float, seed: int, num_targets: int = 1
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The seeded schedule: ``(scenario, target, segment)``, each (horizon, num_envs) int.

    Segments last 1-2 s (whole policy steps, the training goals' rule); env ``e`` starts with
    scenario ``e % len(SCENARIOS)`` and cycles through all of them in its own seeded order.
    ``target`` is the row of the reach set used by the segment (one draw per segment).
    """
    from warploco.kernels.commands import interval_step_range

    rng = np.random.default_rng(seed)
    k = len(SCENARIOS)
    lo, hi = interval_step_range((1.0, 2.0), dt)
    scen = np.empty((horizon, num_envs), np.int64)
    target = np.empty((horizon, num_envs), np.int64)
    segment = np.empty((horizon, num_envs), np.int64)
    for e in range(num_envs):
        perm = rng.permutation(k)
        order = np.roll(perm, -int(np.flatnonzero(perm == e % k)[0]))
        t, j = 0, 0
        while t < horizon:
            n = int(rng.integers(lo, hi + 1))
            scen[t : t + n, e] = order[j % k]
            target[t : t + n, e] = rng.integers(0, num_targets)
            segment[t : t + n, e] = j
            t, j = t + n, j + 1
    return scen, target, segment


def build_schedule(num_envs: int, horizon: int, dt: float, seed: int, targets: np.ndarray) -> Schedule:
    """The goals of every step: scenario velocities, reach targets (``targets``, (K, 2, 3)) in the
    reaching scenarios and the default pose's hands elsewhere."""
    from warploco.kernels.commands import default_hand_positions

    targets = np.asarray(targets, np.float32).reshape(-1, 6)
    scen, tidx, seg = goal_schedule(num_envs, horizon, dt, seed, len(targets))
    names = tuple(SCENARIOS)
    vel = np.array([SCENARIOS[n][:3] for n in names], np.float32)
    reach = np.array([SCENARIOS[n][3] for n in names])
    rest = default_hand_positions().reshape(6).astype(np.float32)
    command = np.empty((horizon, num_envs, 9), np.float32)
    command[..., :3] = vel[scen]
    command[..., 3:] = np.where(reach[scen][..., None], targets[tidx], rest)
    return Schedule(dt=dt, scenario=scen, segment=seg, command=command, names=names)


def outside_training(cmd_cfg) -> list[str]:
    """Scenarios whose commanded velocities lie outside the training command ranges (``CommandCfg``)."""
    out = []
    for name, (vx, vy, yaw, _) in SCENARIOS.items():
        for v, (lo, hi), what in (
            (vx, cmd_cfg.lin_vel_x, "vx"),
            (vy, cmd_cfg.lin_vel_y, "vy"),
            (yaw, cmd_cfg.yaw_rate, "yaw"),
        ):
            if not lo - 1e-9 <= v <= hi + 1e-9:
                out.append(f"{name}: {what}*={v:g} outside training range [{lo:g}, {hi:g}]")
    return out


def reach_outside_training(targets: np.ndarray, hand_goals: dict | None) -> list[str]:
    """A note when reach targets lie outside the per-axis box of the training hand goals."""
    if not hand_goals or hand_goals.get("min") is None:
        src = (hand_goals or {}).get("source", "not recorded")
        return [f"reach targets: the training hand-goal distribution is unknown ({src})"]
    t = np.asarray(targets, np.float64).reshape(-1, 6)
    lo, hi = np.asarray(hand_goals["min"]), np.asarray(hand_goals["max"])
    out = np.any((t < lo - 1e-9) | (t > hi + 1e-9), axis=1)
    if not out.any():
        return []
    axes = hand_goals.get("axes") or [str(i) for i in range(6)]
    worst = [axes[i] for i in range(6) if np.any((t[:, i] < lo[i]) | (t[:, i] > hi[i]))]
    return [
        f"reach targets: {int(out.sum())} of {len(t)} lie outside the training hand-goal box "
        f"(axes {', '.join(worst)}; training set: {hand_goals.get('source')})"
    ]


@dataclass
class EvalResult:
    table: list[dict]
    gate: GateResult
    horizon_s: float
    engine: str
    seed: int
    train_seed: int | None
    num_envs: int
    outside_training: list[str]
    reach_set: dict
    policy: str
    csv_path: Path | None = None
    json_path: Path | None = None
    rollout_path: Path | None = None

    @property
    def walks_on_command(self) -> bool:
        """The strict gate in this engine (a claim needs it in both)."""
        return self.gate.passed

    def to_dict(self) -> dict:
        d = dataclasses.asdict(self)
        d["walks_on_command"] = self.walks_on_command
        d["gate_summary"] = self.gate.summary()
        d["gate_thresholds"] = dataclasses.asdict(GATE)
        return {k: str(v) if isinstance(v, Path) else v for k, v in d.items()}


def write_table_csv(table: list[dict], path: Path) -> Path:
    """The table as CSV (atomic); empty cells where a metric does not apply."""
    import csv

    from warploco.atomic import atomic_path

    path = Path(path)
    cols = [c for c, _ in TABLE_COLUMNS] + ["ss_steps", "falls", "trial_unit", "reach_frac", "cross_lin", "cross_yaw"]
    cols += ["failed"]
    with atomic_path(path) as tmp, open(tmp, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=cols, extrasaction="ignore")
        w.writeheader()
        for r in table:
            w.writerow({**r, "failed": ";".join(r.get("failed", []))})
    return path


def write_result_json(r: EvalResult, path: Path) -> Path:
    """The whole result as strict JSON (no NaN), atomic."""
    from warploco.atomic import write_text_atomic
    from warploco.export.policy import strict_json

    path = Path(path)
    write_text_atomic(path, strict_json(r.to_dict()))
    return path


def warp_trace(env, act, schedule: Schedule, record=None, record_envs: int = 4) -> tuple[Trace, dict | None]:
    """Run a schedule in the MuJoCo Warp env with ``act`` (obs dict of torch tensors -> actions)."""
    import torch

    from warploco.envs.h1_goal import wp

    T, E = schedule.scenario.shape
    dev = env.torch_device
    command_all = torch.as_tensor(schedule.command, device=dev)
    contact, ee_vel = wp.to_torch(env.foot_contact), wp.to_torch(env.ee_vel_w)
    prior, action = wp.to_torch(env.prior_phi), wp.to_torch(env.action)
    lin_h, yaw_rate, ee_h = wp.to_torch(env.base_lin_vel_h), wp.to_torch(env.yaw_rate), wp.to_torch(env.ee_pos_h)
    buf = {
        "base_vel": torch.zeros((T, E, 3), device=dev),
        "hand_pos": torch.zeros((T, E, 6), device=dev),
        **{k: torch.zeros((T, E), device=dev) for k in ("foot_slip", "action_rate", "prior", "fell")},
    }
    rec = {k: [] for k in ("qpos", "qvel", "command", "action", "done")} if record is not None else None
    n = min(record_envs, E)
    prev = torch.zeros_like(action)
    with torch.inference_mode():
        for t in range(T):
            obs = env.set_command(command_all[t])  # the goal of step t is in the observation it acts on
            a = act(obs)
            if rec is not None:  # frame t: the state the action of step t acts on
                rec["qpos"].append(env.qpos[:n].cpu().numpy().copy())
                rec["qvel"].append(env.qvel[:n].cpu().numpy().copy())
                rec["command"].append(command_all[t, :n].cpu().numpy().copy())
            _, _, terminated, _ = env.step(a)
            buf["base_vel"][t, :, :2] = lin_h[:, :2]
            buf["base_vel"][t, :, 2] = yaw_rate
            buf["hand_pos"][t] = ee_h[:, :2].reshape(E, 6)
            c = contact.float()
            speed = torch.linalg.norm(ee_vel[:, 2:4, :2], dim=-1)
            buf["foot_slip"][t] = (c * speed).sum(1) / c.sum(1)  # NaN with no foot down
            buf["action_rate"][t] = torch.linalg.norm(action - prev, dim=1)
            prev.copy_(action)
            buf["prior"][t] = prior
            buf["fell"][t] = terminated.float()
            if rec is not None:
                rec["action"].append(action[:n].cpu().numpy().copy())
                rec["done"].append(env.reset_t[:n].cpu().numpy().copy())
    host = {k: v.cpu().numpy() for k, v in buf.items()}
    trace = Trace(
        dt=schedule.dt,
        scenario=schedule.scenario,
        segment=schedule.segment,
        command=schedule.command,
        names=schedule.names,
        fell=host.pop("fell") > 0.5,
        **host,
    )
    return trace, rec


@dataclass
class _Loaded:
    """A policy to evaluate: its env config, training seed and how to run it in each engine."""

    label: str
    env_cfg: object
    train_seed: int | None
    torch_actor: object
    """device -> callable(TensorDict) -> actions (warp engine)."""
    deployed: object
    """() -> DeployedPolicy (mujoco engine)."""
    hand_goals: dict | None = None
    """The training hand-goal statistics (per-axis min / max), when the policy records them."""
    source: tuple = (None, None)
    """(checkpoint, policy_file): what a worker process loads again."""


def _load_policy(checkpoint: Path | None, policy_file: Path | None) -> _Loaded:
    """A checkpoint, or an exported ONNX + sidecar (what users deploy), behind one interface."""
    if (checkpoint is None) == (policy_file is None):
        raise ValueError("evaluate: give exactly one of --checkpoint or --policy (an exported .onnx with its sidecar)")
    if checkpoint is not None:
        from warploco.rl.checkpoint import build_actor, load_checkpoint

        ckpt = load_checkpoint(checkpoint, device="cpu")
        cfg = ckpt.env_cfg

        def deployed():
            from warploco.export.deployed import DeployedPolicy

            return DeployedPolicy.from_checkpoint(checkpoint)

        hands = (ckpt.meta.get("train_goals") or {}).get("hand_goals")
        return _Loaded(
            str(checkpoint),
            cfg,
            int(cfg.seed),
            lambda dev: build_actor(ckpt, device=dev),
            deployed,
            hands,
            (checkpoint, None),
        )
    from warploco.export.deployed import DeployedPolicy

    pol = DeployedPolicy.from_onnx(policy_file)
    cfg = pol.env_cfg()
    hands = (pol.spec.training or {}).get("hand_goals")
    return _Loaded(str(policy_file), cfg, pol.train_seed, pol.torch_callable, lambda: pol, hands, (None, policy_file))


def evaluate(
    checkpoint: Path | None = None,
    *,
    policy_file: Path | None = None,
    engine: str = "warp",
    num_envs: int = 256,
    horizon_s: float | None = None,
    seed: int | None = None,
    device: str = "cpu",
    motions: Path | None = None,
    out_csv: Path | None = None,
    out_json: Path | None = None,
    record: Path | None = None,
    record_envs: int = 4,
    num_reach_targets: int = 64,
    policy=None,
    workers: int = 1,
) -> EvalResult:
    """Run the evaluation schedule; print nothing, return the table and the gate.

    Args:
        checkpoint: A training checkpoint (``warploco train``), or
        policy_file: an exported ``policy.onnx`` with its sidecar ``policy.json`` beside it.
        engine: ``warp`` (MuJoCo Warp env on ``device``) or ``mujoco`` (C MuJoCo, CPU).
        num_envs: Envs (each runs the schedule from its own starting scenario).
        horizon_s: Episode horizon [s] (default: the training episode length).
        seed: Eval seed (schedule, initial states, reach targets); default :func:`eval_seed_for` of the
            training seed; equal to the training seed -> ``ValueError``.
        device: ``cpu`` / ``cuda:N`` (warp engine).
        motions: Motion library (needed when the policy's prior reads one; warp engine).
        out_csv, out_json: Write the table (CSV) / the whole result (strict JSON) here.
        record: Write a rollout (``warploco.export.rollout``) of the first ``record_envs`` envs (warp engine).
        num_reach_targets: Size of the held-out reach set.
        policy: Callable obs-dict -> actions replacing the loaded one (tests; warp engine).
        workers: Processes of the mujoco engine (envs split into contiguous shards; every env's
            initial state has its own stream, so the result does not depend on this).
    """
    if workers < 1:
        raise ValueError(f"--workers must be >= 1, got {workers}")
    if engine not in ("warp", "mujoco"):
        raise ValueError(f"--engine must be 'warp' or 'mujoco', got {engine!r}")
    if num_envs < 1:
        raise ValueError(f"--num-envs must be >= 1, got {num_envs}")
    loaded = _load_policy(checkpoint, policy_file)
    cfg, train_seed, where = loaded.env_cfg, loaded.train_seed, loaded.label
    if seed is None:
        seed = eval_seed_for(train_seed if train_seed is not None else 0)
    check_eval_seed(seed, train_seed, where)
    if record is not None and engine != "warp":
        raise ValueError("--record: only the warp engine records rollouts")
    horizon_s = horizon_s or cfg.terminations.episode_length_s
    if not horizon_s > 0:
        raise ValueError(f"--horizon-s must be > 0, got {horizon_s}")
    dt = cfg.policy_dt
    horizon = int(round(horizon_s / dt))
    targets = reach_targets(num_reach_targets, seed)
    schedule = build_schedule(num_envs, horizon, dt, seed, targets)
    outside = outside_training(cfg.commands) + reach_outside_training(targets, loaded.hand_goals)
    rollout_path = None
    if engine == "warp":
        trace, rec = _run_warp(loaded, cfg, schedule, seed, device, motions, record, record_envs, policy)
        if record is not None:
            from warploco.export.rollout import write_rollout

            arr = {k: np.stack(v) for k, v in rec.items()}
            rollout_path = write_rollout(
                record,
                qpos=arr["qpos"],
                qvel=arr["qvel"],
                command=arr["command"],
                action=arr["action"],
                done=arr["done"].astype(bool),
                env_ids=np.arange(arr["qpos"].shape[1]),
                fps=1.0 / dt,
            )
    else:
        arrays = _run_mujoco(loaded, schedule.command, dt, seed, workers)
        trace = Trace(
            dt=dt,
            scenario=schedule.scenario,
            segment=schedule.segment,
            command=schedule.command,
            names=schedule.names,
            **arrays,
        )
    table = compute_table(trace)
    result = EvalResult(
        table=table,
        gate=check_gate(table),
        horizon_s=horizon_s,
        engine=engine,
        seed=int(seed),
        train_seed=train_seed,
        num_envs=num_envs,
        outside_training=outside,
        reach_set={
            "num": int(len(targets)),
            "seed": int(seed),
            "min_distance_m": REACH_MIN_DISTANCE,
            "max_distance_m": REACH_MAX_DISTANCE,
            "joint_radius_rad": REACH_JOINT_RADIUS,
        },
        policy=where,
        rollout_path=rollout_path,
    )
    if out_csv is not None:
        result.csv_path = write_table_csv(table, out_csv)
    if out_json is not None:
        result.json_path = out_json
        write_result_json(result, out_json)
    return result


def make_eval_env(cfg, num_envs: int, horizon: int, seed: int, device: str, motion_lib=None, domain_rand=None):
    """The MuJoCo Warp env of an evaluation: ``cfg`` (a copy is changed) with the eval seed, no goal
    resampling (the schedule sets the goals) and no time-out inside ``horizon`` policy steps.
    ``domain_rand``: None (the gate) scores the nominal robot, no pushes, noise or latency; a
    ``DomainRandCfg`` replaces the policy's own (the robustness table's perturbations)."""
    import copy

    from warploco.envs.h1_goal import H1GoalEnv

    cfg = copy.deepcopy(cfg)
    cfg.seed = int(seed)
    cfg.commands.resample_interval = (1.0e6, 1.0e6)
    cfg.terminations.episode_length_s = horizon * cfg.policy_dt + 1.0
    if domain_rand is None:
        cfg.domain_rand.enabled = False
    else:
        cfg.domain_rand = copy.deepcopy(domain_rand)
    return H1GoalEnv(cfg, num_envs=num_envs, device=device, motion_lib=motion_lib)


def actor_callable(actor, num_envs: int):
    """obs dict -> deterministic actions of an rsl-rl actor (the Gaussian's mean)."""

    def act(obs):
        from tensordict import TensorDict

        td = TensorDict({"policy": obs["policy"], "critic": obs["critic"]}, batch_size=[num_envs])
        return actor(td)

    return act


def _run_warp(loaded: _Loaded, cfg, schedule, seed, device, motions, record, record_envs, policy):
    from warploco.imitation.motion_lib import MotionLibrary

    if cfg.prior.reference == "library" and motions is None:
        raise ValueError(f"{loaded.label}: its prior reads a motion library; pass --motions lib.npz")
    lib = MotionLibrary.load(motions) if motions is not None else None
    T, E = schedule.scenario.shape
    env = make_eval_env(cfg, E, T, seed, device, lib)
    if policy is None:
        policy = loaded.torch_actor(str(env.torch_device))
    return warp_trace(env, actor_callable(policy, E), schedule, record, record_envs)


def _mujoco_shard(source: tuple, command: np.ndarray, dt: float, seed: int, env_offset: int) -> dict:
    """One worker's share of a mujoco-engine evaluation (loads the policy itself)."""
    from warploco.export.deployed import DeployedPolicy
    from warploco.rl import engine_mujoco

    checkpoint, policy_file = source
    pol = (
        DeployedPolicy.from_checkpoint(checkpoint) if checkpoint is not None else DeployedPolicy.from_onnx(policy_file)
    )
    return engine_mujoco.rollout(pol, command, dt_policy=dt, seed=seed, env_offset=env_offset)


def _run_mujoco(loaded: _Loaded, command: np.ndarray, dt: float, seed: int, workers: int) -> dict:
    """The schedule in C MuJoCo, in ``workers`` processes over contiguous env shards."""
    from warploco.rl import engine_mujoco

    E = command.shape[1]
    workers = min(workers, E)
    if workers == 1:
        return engine_mujoco.rollout(loaded.deployed(), command, dt_policy=dt, seed=seed)
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor

    bounds = np.linspace(0, E, workers + 1).round().astype(int)
    ctx = mp.get_context("spawn")
    with ProcessPoolExecutor(max_workers=workers, mp_context=ctx) as pool:
        futs = [
            pool.submit(_mujoco_shard, loaded.source, command[:, a:b], dt, seed, int(a))
            for a, b in zip(bounds[:-1], bounds[1:], strict=True)
        ]
        parts = [f.result() for f in futs]
    return {k: np.concatenate([p[k] for p in parts], axis=1) for k in parts[0]}
