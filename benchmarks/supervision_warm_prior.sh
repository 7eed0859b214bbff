#!/usr/bin/env bash
# Cold versus warm prior during training (train_prior_mode), tiny preset, one suite task. Each trained policy is
# evaluated three ways: recurrent prior (deployment), recurrent prior with per-view sensor dropout DROPOUT (where
# the carried prior has to stand in for a missing view), and cold prior with the same dropout (the prior's
# contribution), plus every view dropped at every step (does the policy use its cameras at all?). Usage: benchmarks/supervision_warm_prior.sh [STEPS] [EPISODES] [EVAL_EPISODES]
# Writes benchmarks/results/supervision_warm_prior.txt. EXTRA: more lerobot-train flags for both runs, e.g.
#   TASK=reach DROPOUT=0.5 EXTRA="--policy.n_action_steps=4" bash benchmarks/supervision_warm_prior.sh 600 60 20
set -euo pipefail
STEPS=${1:-200}; EPISODES=${2:-30}; EVAL=${3:-10}
TASK=${TASK:-pick_place}; WORK=${WORK:-/tmp/evoscene_warm_prior}; DROPOUT=${DROPOUT:-0.5}
BIN=$(dirname "$(command -v python)"); [ -x .venv/bin/python ] && BIN=.venv/bin
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl} OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-PASSIVE}
OUT=benchmarks/results/supervision_warm_prior.txt
[ -f "$WORK/data/meta/info.json" ] || "$BIN/python" -m lerobot_evoscene.data.record_suite --root "$WORK/data" \
    --repo-id local/warm_prior --task "$TASK" --episodes "$EPISODES" --seed 0
echo "command: TASK=$TASK DROPOUT=$DROPOUT EXTRA=\"${EXTRA:-}\" bash benchmarks/supervision_warm_prior.sh $STEPS $EPISODES $EVAL" > "$OUT"
echo "task=$TASK episodes=$EPISODES steps=$STEPS eval_episodes=$EVAL (eval seeds differ from the recording's)" >> "$OUT"

evaluate() {  # MODE NAME EXTRA_EVAL_FLAGS... -> success rate in %
  local mode=$1 name=$2; shift 2
  rm -rf "$WORK/eval_${mode}_$name"
  "$BIN/lerobot-eval" --policy.path="$WORK/$mode/checkpoints/last/pretrained_model" --policy.device=cpu \
      --env.type=evoscene_fetch --env.task="$TASK" --eval.n_episodes="$EVAL" --eval.batch_size=5 \
      --eval.use_async_envs=false --seed=100000 --output_dir="$WORK/eval_${mode}_$name" "$@" \
      > "$WORK/eval_${mode}_$name.log" 2>&1
  "$BIN/python" -c "import json;print(json.load(open('$WORK/eval_${mode}_$name/eval_info.json'))['overall']['pc_success'])"
}

for MODE in cold warm; do
  rm -rf "$WORK/$MODE"
  START=$(date +%s)
  "$BIN/lerobot-train" --config_path=policy_configs/evoscene_tiny.json --dataset.repo_id=local/warm_prior \
      --dataset.root="$WORK/data" --policy.train_prior_mode=$MODE --steps="$STEPS" --save_freq="$STEPS" \
      --log_freq=25 --output_dir="$WORK/$MODE" ${EXTRA:-} > "$WORK/train_$MODE.log" 2>&1
  TRAIN_S=$(( $(date +%s) - START ))
  LOSS=$(grep -o "loss:[0-9.]*" "$WORK/train_$MODE.log" | tail -1)
  FULL=$(evaluate "$MODE" recurrent)
  DROP=$(evaluate "$MODE" recurrent_dropout --env.view_dropout="$DROPOUT")
  DROP_COLD=$(evaluate "$MODE" cold_dropout --env.view_dropout="$DROPOUT" --policy.prior_mode=cold)
  BLIND=$(evaluate "$MODE" blind --env.view_dropout=1.0)
  echo "$MODE: train ${TRAIN_S}s, last logged $LOSS; success over $EVAL episodes: recurrent prior ${FULL}%," \
       "recurrent prior + view dropout $DROPOUT ${DROP}%, cold prior + view dropout $DROPOUT ${DROP_COLD}%," \
       "every view dropped ${BLIND}%" | tee -a "$OUT"
done
