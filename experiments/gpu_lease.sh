#!/usr/bin/env bash
# The GPU jobs of one lease, each a single `run` command of the device tool (<= 10 min), run from a
# snapshot of a commit (`git archive HEAD` into .snap/, so uncommitted edits never travel into a
# measurement). Each job writes its files into one tarball under $OUT (the tool returns <= 8 files).
#
#   bash experiments/gpu_lease.sh train SEED [TIME_LIMIT_S]   PRESET (default paper) from scratch, periodic strict eval
#                                                             every 10 M steps, final eval in MuJoCo Warp
#                                                             and C MuJoCo (held-out seed); TRAIN_ROBUST=ENVS: + the
#                                                             robustness table in MuJoCo Warp; TRAIN_ARGS: more
#                                                             gpu_train.py options, e.g. "--set
#                                                             env.commands.pure_backward_prob=0.3" (a config field)
#                                                             -> $OUT/train_PRESET_sSEED.tgz
#   bash experiments/gpu_lease.sh committed                   the committed seed-0 ONNX policy in both engines
#   bash experiments/gpu_lease.sh ppo_fast                    experiments/ppo_fast.py -> $OUT/ppo_fast.tgz
#   bash experiments/gpu_lease.sh capture_modes                 issue 18: why FastPPO's CUDA-graph capture fails:
#                                                             experiments/capture_probe.py (each capture alone, no
#                                                             env; PROBE_STAGES, PROBE_MODES), then the fast path at
#                                                             8192 envs, 3 iterations, per mode in CAPTURE_MODES
#                                                             (default "global relaxed") -> $OUT/capture_modes.tgz
#   bash experiments/gpu_lease.sh fig2 [LIMIT_S] [ACTOR]     issue 20: experiments/fig2.py (amass_init vs scratch, 3 seeds)
#                                                             one job of its chain (a second call on the same machine
#                                                             continues); amass_init's actor: ACTOR (default the
#                                                             committed tracking-PPO actor; FIG2_ARGS: more options,
#                                                             e.g. "--budget 60e6 --eval-every 10e6 --arms
#                                                             amass_init,scratch,amass_std1") -> $OUT/fig2.tgz,
#                                                             FIG2_CKPT=1: $OUT/fig2_checkpoints.tgz (each run's newest
#                                                             model_*.pt; too large to come back for 6 runs), the gait table
#                                                             (gait.json / .png); FIG2_MUJOCO=ENVS: + C MuJoCo strict
#                                                             evaluation of each run's newest checkpoint.
#                                                             LIMIT_S >= 240: a worker keeps two evaluations
#                                                             (60 s each until measured) and 20 s of start-up in
#                                                             reserve, and a fresh machine compiles for ~50 s first
#   bash experiments/gpu_lease.sh retarget [CLIPS]            experiments/retarget_bench.py -> $OUT/retarget.tgz
#   bash experiments/gpu_lease.sh pretrain                    experiments/gpu_pretrain.py -> $OUT/pretrain.tgz
#   bash experiments/gpu_lease.sh mpc_dagger [LIMIT_S]        experiments/mpc_dagger.py (MPC on MuJoCo Warp) -> $OUT/mpc_dagger.tgz
#                                                             (resumes the labels of an earlier call on this machine)
#   bash experiments/gpu_lease.sh mpc_eval [ENVS]             its actor's closed-loop table, both engines -> $OUT/mpc_eval.tgz
#   bash experiments/gpu_lease.sh mpc_expert [ENVS]          the expert's own held-out rows (MPC_ARGS) -> $OUT/mpc_expert.tgz
#   bash experiments/gpu_lease.sh mpc_priv                    goal-only vs reference-observing students on its labels
#                                                             (experiments/mpc_privileged.py) -> $OUT/mpc_priv.tgz;
#                                                             PRIV_LABELS="N ...": + fits of the first rounds' labels
#   bash experiments/gpu_lease.sh mpc_ppo [LIMIT_S] [ENVS]  issue 17: PPO on the tracking reward in MuJoCo Warp
#                                                             (experiments/mpc_ppo.py --engine warp) from a pretrained
#                                                             goal actor, then its held-out table in MuJoCo Warp at
#                                                             4096 envs -> $OUT/mpc_ppo.tgz (a second call on the
#                                                             same machine resumes; PPO_INIT=FILE: start from it)
#
# Prerequisite on the machine: the staged site (. /tmp/site/env.sh). The motion set goes once per machine
# into /tmp/lib/default.npz: copied from lib_default.npz at the snapshot's root when there is one (build it on
# the CPU: warploco demo --device cpu ..., its motion_lib.npz; the minimal GPU site has no Warp CPU compiler, and
# the AMASS loader's resampling is a Warp CPU kernel), else built on the machine.
set -uo pipefail
job=${1:?usage: gpu_lease.sh train SEED | ppo_fast | retarget | pretrain}
root=$(cd "$(dirname "$0")/.." && pwd)
cd "$root"
export PYTHONPATH=$root${PYTHONPATH:+:$PYTHONPATH} PYTHONUNBUFFERED=1 WARPLOCO_WARP_CACHE=/tmp/warp-cache
: "${OUT:?OUT is not set (run this through the device tool)}"
nvidia-smi --query-gpu=name,driver_version,memory.total --format=csv,noheader
git_rev=$(cat "$root/.snap_rev" 2>/dev/null || echo unknown)
echo "tree: $git_rev"

lib() {
  if [[ ! -f /tmp/lib/default.npz && -f $root/lib_default.npz ]]; then
    mkdir -p /tmp/lib && cp "$root/lib_default.npz" /tmp/lib/default.npz
    echo "motion set: $root/lib_default.npz ($(sha256sum /tmp/lib/default.npz | cut -c1-16))"
  fi
  [[ -f /tmp/lib/default.npz ]] || python -c "
from warploco.imitation.default_set import build_default_library
build_default_library('/tmp/lib/default.npz', device='cuda:0')"
}

# issue 17's held-out clips (pretraining, DAgger, PPO and the tables leave them out)
hold="cmu_02_01_walk Synthetic/walk_turn_right_poses Synthetic/sidestep_right_poses"

actor0() {  # DIR/actor0.pt: warploco pretrain on the training clips, once per machine and folder
  [[ -f $1/actor0.pt ]] || timeout 120 python -m warploco.cli pretrain --motions /tmp/lib/default.npz \
    --out "$1/actor0.pt" --device cuda:0 --no-progress --holdout $hold 2>&1 | tail -12 | tee -a "$1/log.txt"
}

pack() {  # pack a folder into $OUT/NAME.tgz (always, also after a failure)
  local dir=$1 name=$2
  echo "$git_rev" > "$dir/tree_rev.txt"
  tar czf "$OUT/$name.tgz" -C "$dir" .
  ls -la "$dir"
}

case $job in
  train)
    seed=${2:?seed}
    limit=${3:-330}
    pre=${PRESET:-paper}
    o=/tmp/o_${pre}_s$seed
    mkdir -p "$o"
    lib
    timeout $((limit + 150)) python experiments/gpu_train.py --out "$o" --run /tmp/run_${pre}_s$seed --preset "$pre" \
      --seed "$seed" --motions /tmp/lib/default.npz --time-limit-s "$limit" --eval-every 10e6 ${TRAIN_ARGS:-} 2>&1 | tee "$o/log.txt"
    if [[ -f $o/checkpoint.pt ]]; then
      timeout 150 python -m warploco.cli eval --checkpoint "$o/checkpoint.pt" --engine mujoco --num-envs 320 \
        --workers 15 --out "$o/eval_mujoco.csv" 2>&1 | tail -16 | tee -a "$o/log.txt"
      if [[ -n ${TRAIN_ROBUST:-} ]]; then  # the robustness table in MuJoCo Warp (C MuJoCo's: on the CPU afterwards)
        timeout 240 python experiments/robustness_warp.py --checkpoint "$o/checkpoint.pt" --motions /tmp/lib/default.npz \
          --device cuda:0 --num-envs "${TRAIN_ROBUST}" --out "$o" 2>&1 | grep -v "nefc\|disable the print" | tail -16 | tee -a "$o/log.txt"
      fi
    fi
    pack "$o" "train_${pre}_s$seed"
    ;;
  committed)  # the committed seed-0 policy (ONNX + v2 sidecar) in both engines, held-out seed
    o=/tmp/o_committed
    mkdir -p "$o"
    lib
    pol=experiments/results/2026-12-15-h100-paper-scratch/policy_seed0.onnx
    timeout 200 python -m warploco.cli eval --policy $pol --engine warp --num-envs 1152 --device cuda:0 \
      --motions /tmp/lib/default.npz --out "$o/eval_warp.csv" 2>&1 | tail -16 | tee "$o/log.txt"
    timeout 200 python -m warploco.cli eval --policy $pol --engine mujoco --num-envs 320 --workers 15 \
      --out "$o/eval_mujoco.csv" 2>&1 | tail -16 | tee -a "$o/log.txt"
    pack "$o" committed
    ;;
  ppo_fast)
    o=/tmp/o_ppo
    mkdir -p "$o"
    lib
    # PPO_FAST_ARGS: more options, e.g. "--capture-error-mode relaxed --paths stock fast"
    timeout 540 python experiments/ppo_fast.py --device cuda:0 --out "$o" --motions /tmp/lib/default.npz ${PPO_FAST_ARGS:-} \
      2>&1 | grep -v "nefc\|disable the print" | tee "$o/log.txt"
    pack "$o" ppo_fast
    ;;
  capture_modes)
    o=/tmp/o_capture
    mkdir -p "$o"
    # each capture alone, no env (experiments/capture_probe.py), then the fast path with the env per mode
    timeout 300 python experiments/capture_probe.py --out "$o" --stages "${PROBE_STAGES:-mlp,randn,recover,act,update,warp}" \
      --modes "${PROBE_MODES:-global}" 2>&1 | tail -12 | tee "$o/probe_log.txt"
    for mode in ${CAPTURE_MODES:-global relaxed}; do
      timeout 200 python experiments/ppo_fast.py --device cuda:0 --num-envs 8192 --iters 3 --paths fast \
        --profile-envs 0 --no-library --bench-reps 5 --bench-blocks 2 --capture-error-mode "$mode" --out "$o/$mode" \
        > "$o/$mode.log" 2>&1
      echo "== $mode: rc $?"; grep -E "env steps/s|captur|Error|error" "$o/$mode.log" | grep -v "nefc" | head -12
    done
    pack "$o" capture_modes
    ;;
  fig2)
    lib
    actor=${3:-experiments/results/2026-12-21-h100-issue17-tracking-ppo/actor_ppo.pt}
    timeout $((${2:-480} + 90)) python experiments/fig2.py --out /tmp/fig2 --motions /tmp/lib/default.npz \
      --actor "$actor" --time-limit-s "${2:-480}" ${FIG2_ARGS:-} 2>&1 | grep -v "nefc\|disable the print" | tail -40
    python experiments/plot_fig2.py /tmp/fig2 2>&1 | tail -8
    mkdir -p /tmp/o_fig2
    # the gait table over the folder (each run's newest evaluation rollout; the rollouts stay on the machine)
    timeout 120 python experiments/gait_table.py --fig2 /tmp/fig2 --motions /tmp/lib/default.npz --out /tmp/o_fig2/gait.json \
      --plot 2>&1 | tail -24 || echo "gait table: failed"
    if [[ -n ${FIG2_MUJOCO:-} ]]; then  # C MuJoCo strict evaluation of every run's newest checkpoint (15 workers)
      for run in /tmp/fig2/runs/*/s*; do
        ck=$(ls "$run"/model_*.pt 2>/dev/null | sed 's/.*model_\([0-9]*\)\.pt$/\1 &/' | sort -n | tail -1 | cut -d' ' -f2)
        [[ -n $ck ]] || continue
        rel=${run#/tmp/fig2/}
        timeout 150 python -m warploco.cli eval --checkpoint "$ck" --engine mujoco --num-envs "${FIG2_MUJOCO}" --workers 15 \
          --out "$run/eval/eval_mujoco_$(basename "$ck" .pt).csv" 2>&1 | grep "strict gate" | sed "s|^|$rel: |"
      done
    fi
    (cd /tmp/fig2 && find . -name "*.csv" -o -name "*.json" -o -name "*.png" -o -name "*.log" \
      | tar cf - -T - | tar xf - -C /tmp/o_fig2)  # not the checkpoints or rollouts
    pack /tmp/o_fig2 fig2
    # the newest checkpoint of every run, apart (not for the repo): C MuJoCo evaluates them on the CPU
    [[ -z ${FIG2_CKPT:-} ]] || (cd /tmp/fig2 && find runs -name "model_*.pt" | tar czf "$OUT/fig2_checkpoints.tgz" -T -)
    ;;
  retarget)
    o=/tmp/o_rt
    mkdir -p "$o"
    timeout 540 python experiments/retarget_bench.py --device cuda:0 --clips "${2:-1000}" --out /tmp/rt_work 2>&1 \
      | tail -80 | tee "$o/log.txt"
    cp /tmp/rt_work/*.json "$o"/ 2>/dev/null  # bench.json and the report; not the clips or the library
    pack "$o" retarget
    ;;
  pretrain)
    o=/tmp/o_pre
    mkdir -p "$o"
    lib
    # PRETRAIN_ARGS: more options, e.g. "--sections train_throughput" (the training step's pairs/s only)
    timeout 540 python experiments/gpu_pretrain.py --out "$o" --motions /tmp/lib/default.npz ${PRETRAIN_ARGS:-} 2>&1 \
      | tee "$o/log.txt"
    pack "$o" pretrain
    ;;
  mpc_dagger)  # issue 17: the sampling-MPC expert on MuJoCo Warp (1024 envs x 64 plans), DAgger rounds until the
    # timeout (labels and actor saved after every round; a second call on the same machine resumes them).
    # MPC_ARGS: more expert options, e.g. MPC_ARGS="--no-warm-start --frame-noise --iterations 4" (a memoryless
    # expert whose label is a function of state and frame)
    o=/tmp/o_mpc
    mkdir -p "$o"
    lib
    actor0 "$o"
    resume=(); [[ -f $o/labels.npz ]] && resume=(--resume "$o")
    timeout "${2:-420}" python experiments/mpc_dagger.py --motions /tmp/lib/default.npz --init "$o/actor0.pt" \
      --holdout $hold --out "$o" "${resume[@]}" --backend warp --device cuda:0 --envs 1024 --steps 40 --rounds 8 \
      --epochs 30 --val-envs 64 --beta 0.5 --beta-decay 0.7 --temperature 0.1 --eval-envs 0 --expert-eval-envs 0 \
      ${MPC_ARGS:-} 2>&1 | tee -a "$o/log.txt"
    mkdir -p /tmp/o_mpc_pack && cp "$o"/*.pt "$o"/*.json "$o/log.txt" /tmp/o_mpc_pack/  # not the labels (tens of MB)
    pack /tmp/o_mpc_pack mpc_dagger
    ;;
  mpc_eval)  # issue 17: the closed-loop table of the mpc_dagger job's actor: 4096 envs in MuJoCo Warp, 256 in C MuJoCo
    o=/tmp/o_mpc
    timeout 330 python experiments/mpc_dagger.py --motions /tmp/lib/default.npz --init "$o/actor0.pt" --holdout $hold \
      --out /tmp/o_mpc_eval --resume "$o" --rounds 0 --device cuda:0 --eval-envs "${2:-4096}" --eval-horizon-s 4 \
      --expert-eval-envs 0 --engines warp 2>&1 | tee /tmp/o_mpc_eval_log.txt
    timeout 220 python experiments/mpc_dagger.py --motions /tmp/lib/default.npz --init "$o/actor0.pt" --holdout $hold \
      --out /tmp/o_mpc_eval_mj --resume "$o" --rounds 0 --eval-envs 256 --eval-horizon-s 4 --expert-eval-envs 16 \
      --engines mujoco 2>&1 | tee /tmp/o_mpc_eval_mj_log.txt
    mkdir -p /tmp/o_mpc_evpack && cp /tmp/o_mpc_eval/mpc_dagger.json /tmp/o_mpc_evpack/warp.json
    cp /tmp/o_mpc_eval_mj/mpc_dagger.json /tmp/o_mpc_evpack/mujoco.json; cp /tmp/o_mpc_eval*_log.txt /tmp/o_mpc_evpack/
    pack /tmp/o_mpc_evpack mpc_eval
    ;;
  mpc_expert)  # issue 17: the expert's own rows on the held-out clips (rollouts on MuJoCo Warp, closed loop in C
    # MuJoCo), 64 envs per kind; MPC_ARGS as for mpc_dagger (default: 4 planning rounds, warm start)
    o=/tmp/o_mpc_expert
    mkdir -p "$o"
    lib
    timeout 540 python experiments/mpc_expert_row.py --motions /tmp/lib/default.npz --clips cmu_02_01_walk \
      Synthetic/walk_turn_right_poses Synthetic/sidestep_right_poses --envs "${2:-64}" --backend warp --device cuda:0 \
      ${MPC_ARGS:---iterations 4} --out "$o/expert_row.json" 2>&1 | tee "$o/log.txt"
    pack "$o" mpc_expert
    ;;
  mpc_priv)  # issue 17: does the observation limit the distilled actor? (the mpc_dagger job's labels, same machine)
    # PRIV_LABELS="N1 N2 ...": also a learning curve, the students of the run's first rounds only (each N a label
    # count at the end of a round, rounds.json's "labels"), into labels_N/
    priv() {  # priv TIMEOUT ARGS...: the students of the mpc_dagger job's labels
      local t=$1; shift
      timeout "$t" python experiments/mpc_privileged.py --motions /tmp/lib/default.npz --run /tmp/o_mpc --holdout $hold \
        --val-envs 64 --device cuda:0 --epochs 30 --batch 4096 --eval-envs 256 --eval-horizon-s 4 "$@" 2>&1
    }
    mkdir -p /tmp/o_mpc_priv
    priv 400 --out /tmp/o_mpc_priv | tee /tmp/o_mpc_priv/log.txt
    for n in ${PRIV_LABELS:-}; do
      priv 300 --out "/tmp/o_mpc_priv/labels_$n" --labels "$n" | tail -20 | tee -a /tmp/o_mpc_priv/log.txt
    done
    pack /tmp/o_mpc_priv mpc_priv
    ;;
  mpc_ppo)
    o=/tmp/o_mpc_ppo
    mkdir -p "$o"
    lib
    limit=${2:-360}
    if [[ -n ${PPO_INIT:-} ]]; then cp "$PPO_INIT" "$o/actor0.pt"; fi
    actor0 "$o"
    resume=(); [[ -f $o/ppo.pt ]] && resume=(--resume "$o/ppo.pt")
    timeout $((limit + 120)) python experiments/mpc_ppo.py --motions /tmp/lib/default.npz --init-actor "$o/actor0.pt" \
      --holdout $hold --out "$o" "${resume[@]}" --observation goal --engine warp --device cuda:0 --envs "${3:-4096}" \
      --horizon 24 --minibatches 4 --time-limit-s "$limit" --checkpoint-every 20 --eval-engine warp \
      --eval-device cuda:0 --eval-envs 4096 --eval-horizon-s 4 >> "$o/log.txt" 2>&1
    grep -E "it +[0-9]*00:|resumed|init_actor|wrote" "$o/log.txt" | tail -30; tail -40 "$o/log.txt"
    pack "$o" mpc_ppo
    ;;
  *)
    echo "gpu_lease.sh: unknown job $job" >&2
    exit 2
    ;;
esac
