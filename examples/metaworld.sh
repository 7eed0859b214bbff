#!/usr/bin/env bash
# Record Meta-World expert demonstrations, train the tiny preset on them, evaluate with LeRobot's own
# --env.type=metaworld (same keys: observation.image, observation.state, action; no rename map).
set -euo pipefail
cd "$(dirname "$0")/.."
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=1
TASK=${TASK:-door-open-v3}
OUT=${OUT:-outputs/metaworld_$TASK}
.venv/bin/python -m lerobot_evoscene.data.record_metaworld --root "$OUT/data" --repo-id "local/mw_$TASK" \
  --tasks "$TASK" --episodes "${EPISODES:-20}"
.venv/bin/lerobot-train --config_path=policy_configs/evoscene_tiny.json --dataset.repo_id="local/mw_$TASK" \
  --dataset.root="$OUT/data" --output_dir="$OUT/train" --steps="${STEPS:-2000}"
.venv/bin/lerobot-eval --policy.path="$OUT/train/checkpoints/last/pretrained_model" --env.type=metaworld \
  --env.task="$TASK" --eval.n_episodes="${EVAL_EPISODES:-5}" --eval.batch_size=1 --policy.device=cpu \
  --output_dir="$OUT/eval"
