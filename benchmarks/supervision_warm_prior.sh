#!/usr/bin/env bash
# Cold versus warm prior during training (train_prior_mode), tiny preset, one suite task; both evaluated with
# the recurrent prior at inference. Usage: benchmarks/supervision_warm_prior.sh [STEPS] [EPISODES] [EVAL_EPISODES]
# Writes benchmarks/results/supervision_warm_prior.txt. EXTRA: more lerobot-train flags for both runs, e.g.
#   TASK=reach EXTRA="--policy.n_action_steps=4" bash benchmarks/supervision_warm_prior.sh 800 60 20
set -euo pipefail
STEPS=${1:-200}; EPISODES=${2:-30}; EVAL=${3:-10}
TASK=${TASK:-pick_place}; WORK=${WORK:-/tmp/evoscene_warm_prior}
BIN=$(dirname "$(command -v python)"); [ -x .venv/bin/python ] && BIN=.venv/bin
export HF_HUB_OFFLINE=1 MUJOCO_GL=${MUJOCO_GL:-egl}
OUT=benchmarks/results/supervision_warm_prior.txt
[ -f "$WORK/data/meta/info.json" ] || "$BIN/python" -m lerobot_evoscene.data.record_suite --root "$WORK/data" \
    --repo-id local/warm_prior --task "$TASK" --episodes "$EPISODES" --seed 0
echo "command: TASK=$TASK EXTRA=\"${EXTRA:-}\" bash benchmarks/supervision_warm_prior.sh $STEPS $EPISODES $EVAL" > "$OUT"
echo "task=$TASK episodes=$EPISODES steps=$STEPS eval_episodes=$EVAL (eval seeds differ from the recording's)" >> "$OUT"
for MODE in cold warm; do
  rm -rf "$WORK/$MODE" "$WORK/eval_$MODE"
  START=$(date +%s)
  "$BIN/lerobot-train" --config_path=policy_configs/evoscene_tiny.json --dataset.repo_id=local/warm_prior \
      --dataset.root="$WORK/data" --policy.train_prior_mode=$MODE --steps="$STEPS" --save_freq="$STEPS" \
      --log_freq=25 --output_dir="$WORK/$MODE" ${EXTRA:-} > "$WORK/train_$MODE.log" 2>&1
  TRAIN_S=$(( $(date +%s) - START ))
  "$BIN/lerobot-eval" --policy.path="$WORK/$MODE/checkpoints/last/pretrained_model" --policy.device=cpu \
      --env.type=evoscene_fetch --env.task="$TASK" --eval.n_episodes="$EVAL" --eval.batch_size=5 --eval.use_async_envs=false --seed=100000 \
      --output_dir="$WORK/eval_$MODE" > "$WORK/eval_$MODE.log" 2>&1
  LOSS=$(grep -o "loss:[0-9.]*" "$WORK/train_$MODE.log" | tail -1)
  SUCCESS=$("$BIN/python" -c "import json;print(json.load(open('$WORK/eval_$MODE/eval_info.json'))['overall']['pc_success'])")
  echo "$MODE: train ${TRAIN_S}s, last logged $LOSS, success ${SUCCESS}% over $EVAL episodes" | tee -a "$OUT"
done
