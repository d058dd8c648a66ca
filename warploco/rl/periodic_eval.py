"""Periodic evaluation during training (``warploco train --eval-every STEPS``): steps-to-gate.

Every ``every`` env steps (checked after each PPO update), a side copy of the current policy
(deterministic mean, observation normaliser frozen) runs the evaluation schedule of
:mod:`warploco.rl.evaluate` in its own MuJoCo Warp env on the training device, with the held-out eval
seed (:func:`~warploco.rl.evaluate.eval_seed_for` of the training seed) and the held-out reach set,
and is judged by the strict gate (:mod:`warploco.rl.gate`). One row per evaluation goes to
``RUN/eval_periodic.csv`` (:data:`COLUMNS`). The run **reaches the gate** at the first evaluation
that passes and whose next evaluation passes too (:func:`steps_to_gate`); a single pass is not
enough. The evaluation's own time is measured (``eval_s``) and is not in the training wall time
(``wall_s`` is the runner's collection + update time, which excludes the per-update hook).

The eval env is built once (first evaluation) and re-seeded before every evaluation, so every
checkpoint is judged on the same initial states and goals.
"""

from __future__ import annotations

import copy
import csv
import logging
import time
from pathlib import Path

import numpy as np

log = logging.getLogger(__name__)

COLUMNS = (
    "updates",
    "env_steps",
    "wall_s",
    "eval_s",
    "passed",
    "num_failures",
    "failures",
    "fall_rate",
    "fall_ub95",
    "worst_track_rel_err",
    "max_drift_lin",
    "max_drift_yaw",
    "max_hand_err_ss",
    "vel_error",
    "yaw_error",
    "episode_length_s",
)
"""Columns of ``eval_periodic.csv``: the PPO updates and env steps at the evaluation, the training
wall time then [s] (evaluations excluded), this evaluation's time [s], whether the strict gate
passed, the number and names of the failing (scenario:metric) checks, the episode fall rate and its
95 % bound, the worst steady-state tracking error over the moving scenarios, the worst standing
drifts [m/s, rad/s] and reach hand error [m], the transient-inclusive mean errors and episode length."""


class PeriodicEval:
    """A per-update callback (``WarplocoRunner.on_update``) that evaluates every ``every`` env steps."""

    def __init__(
        self,
        *,
        every: int,
        env_cfg,
        runner_cfg,
        train_seed: int,
        out_csv: Path | None,
        num_envs: int = 1152,
        horizon_s: float = 20.0,
        device: str = "cpu",
        motion_lib=None,
        num_reach_targets: int = 64,
        at_end: bool = True,
    ) -> None:
        if every < 1:
            raise ValueError(f"--eval-every must be >= 1 env step, got {every}")
        if num_envs < 1 or not horizon_s > 0:
            raise ValueError(f"periodic eval: num_envs {num_envs} and horizon_s {horizon_s} must be > 0")
        from warploco.rl import evaluate as ev

        self.every = int(every)
        self.env_cfg = copy.deepcopy(env_cfg)
        self.runner_cfg = runner_cfg
        self.seed = ev.eval_seed_for(train_seed)
        self.out_csv = Path(out_csv) if out_csv is not None else None
        self.num_envs, self.horizon_s, self.device = int(num_envs), float(horizon_s), device
        self.motion_lib = motion_lib
        self.num_reach_targets = num_reach_targets
        self.at_end = at_end
        self.rows: list[dict] = []
        self._env = None
        self._schedule = None
        self._actor = None
        self.table: list[dict] | None = None
        """The newest evaluation's table."""
        self._next = self.every
        self.eval_s = 0.0
        """Seconds spent evaluating so far."""
        if self.out_csv is not None and self.out_csv.exists():  # a resumed run: keep the earlier rows
            with open(self.out_csv, newline="") as f:
                self.rows = [dict(r) for r in csv.DictReader(f)]
            if self.rows:
                self._next = (int(float(self.rows[-1]["env_steps"])) // self.every + 1) * self.every

    def __call__(self, runner, row: dict) -> None:
        steps = int(row["env_steps"])
        last = self.at_end and runner.updates >= getattr(runner, "_learn_end", float("inf"))
        if steps < self._next and not last:
            return
        if self.rows and int(float(self.rows[-1]["env_steps"])) == steps:
            return
        self._next = (steps // self.every + 1) * self.every
        self.evaluate(runner.alg.get_policy(), updates=runner.updates, env_steps=steps, wall_s=float(row["wall_s"]))

    def evaluate(self, policy, *, updates: int, env_steps: int, wall_s: float) -> dict:
        """Evaluate a copy of ``policy`` now; append and return the row."""
        from warploco.rl import evaluate as ev
        from warploco.rl import gate as g

        t0 = time.perf_counter()
        dt = self.env_cfg.policy_dt
        horizon = int(round(self.horizon_s / dt))
        if self._env is None:
            self._env = ev.make_eval_env(self.env_cfg, self.num_envs, horizon, self.seed, self.device, self.motion_lib)
            targets = ev.reach_targets(self.num_reach_targets, self.seed)
            self._schedule = ev.build_schedule(self.num_envs, horizon, dt, self.seed, targets)
            from warploco.rl.checkpoint import make_actor

            self._actor = make_actor(self.runner_cfg, device=str(self._env.torch_device)).eval()  # the side copy
        self._actor.load_state_dict(policy.state_dict())
        self._env.reset(seed=self.seed)
        trace, _ = ev.warp_trace(self._env, ev.actor_callable(self._actor, self.num_envs), self._schedule)
        table = g.compute_table(trace)
        res = g.check_gate(table)
        el = time.perf_counter() - t0
        self.eval_s += el
        sc = [r for r in table if r["scenario"] != "all"]
        a = table[-1]

        def worst(key):
            v = [r[key] for r in sc if r.get(key) is not None]
            return float(np.max(v)) if v else None

        out = {
            "updates": updates,
            "env_steps": env_steps,
            "wall_s": round(wall_s, 3),
            "eval_s": round(el, 3),
            "passed": int(res.passed),
            "num_failures": len(res.failures) + len(res.missing),
            "failures": ";".join(f"{s}:{m}" for s, m in res.failures),
            "fall_rate": a["fall_rate"],
            "fall_ub95": a["fall_ub95"],
            "worst_track_rel_err": worst("track_rel_err"),
            "max_drift_lin": worst("drift_lin"),
            "max_drift_yaw": worst("drift_yaw"),
            "max_hand_err_ss": worst("hand_err_ss"),
            "vel_error": a["vel_error"],
            "yaw_error": a["yaw_error"],
            "episode_length_s": a["episode_length_s"],
        }
        self.rows.append(out)
        self.table = table
        if self.out_csv is not None:
            self._write()
        log.info(
            "periodic eval at %d env steps: %s (%d failing checks; %.1f s)",
            env_steps,
            "PASS" if res.passed else "fail",
            out["num_failures"],
            el,
        )
        return out

    def _write(self) -> None:
        from warploco.atomic import atomic_path

        with atomic_path(self.out_csv) as tmp, open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=COLUMNS)
            w.writeheader()
            w.writerows(self.rows)


def steps_to_gate(rows: list[dict]) -> dict:
    """The first evaluation that passes the gate and whose next evaluation passes too.

    Returns:
        ``{"env_steps", "wall_s", "updates"}`` of that evaluation, or ``None`` values with
        ``"censored": True`` when no such pair exists (then ``"last_env_steps"`` says how far it got).
    """
    passed = [int(float(r["passed"])) == 1 for r in rows]
    for i in range(len(rows) - 1):
        if passed[i] and passed[i + 1]:
            r = rows[i]
            return {
                "env_steps": int(float(r["env_steps"])),
                "wall_s": float(r["wall_s"]),
                "updates": int(float(r["updates"])),
                "confirmed_at_env_steps": int(float(rows[i + 1]["env_steps"])),
                "censored": False,
            }
    return {
        "env_steps": None,
        "wall_s": None,
        "updates": None,
        "censored": True,
        "last_env_steps": int(float(rows[-1]["env_steps"])) if rows else 0,
        "single_pass_unconfirmed": bool(passed and passed[-1]),
    }
