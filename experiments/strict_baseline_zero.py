"""Parameter-free baseline of the strict gate in C MuJoCo: zero action (PD to the default pose, i.e. a
policy that only stands), on exactly the schedule, seed and initial states of the seed-0 evaluation.

    python experiments/strict_baseline_zero.py OUT.json   # ~40 s on one CPU core
"""

import sys
import time
from pathlib import Path

from warploco.export.deployed import DeployedPolicy
from warploco.export.policy import strict_json
from warploco.rl import engine_mujoco as em
from warploco.rl import evaluate as ev
from warploco.rl import gate as g

pol = DeployedPolicy.from_onnx("experiments/results/2026-12-15-h100-paper-scratch/policy_seed0.onnx")
seed, E = ev.eval_seed_for(pol.train_seed), 320
dt = pol.spec.policy_dt
T = int(round(20.0 / dt))
sched = ev.build_schedule(E, T, dt, seed, ev.reach_targets(64, seed))
t0 = time.perf_counter()
arr = em.rollout(em.ZeroActionPolicy(pol.spec), sched.command, dt_policy=dt, seed=seed)
trace = g.Trace(dt=dt, scenario=sched.scenario, segment=sched.segment, command=sched.command, names=sched.names, **arr)
table = g.compute_table(trace)
res = g.check_gate(table)
out = Path(sys.argv[1])
out.write_text(
    strict_json(
        {
            "policy": "zero action (PD to the default pose)",
            "engine": "mujoco",
            "seed": seed,
            "num_envs": E,
            "horizon_s": 20.0,
            "table": table,
            "gate_summary": res.summary(),
            "wall_s": time.perf_counter() - t0,
        }
    )
)
print(g.format_table(table))
print(res.summary())
