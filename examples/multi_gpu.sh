#!/usr/bin/env bash
# Multi-GPU training the way LeRobot documents it: accelerate launch around lerobot-train.
# --batch_size is per process; the effective batch is num_processes x batch_size.
#   NUM_GPUS=8 DATASET_REPO_ID=you/ds DATASET_ROOT=/data/ds bash examples/multi_gpu.sh
set -euo pipefail
cd "$(dirname "$0")/.."
: "${DATASET_REPO_ID:?set DATASET_REPO_ID}"
.venv/bin/accelerate launch --multi_gpu --num_processes="${NUM_GPUS:-2}" --mixed_precision=bf16 \
  .venv/bin/lerobot-train --config_path="${PRESET:-policy_configs/evoscene_paper.json}" \
  --dataset.repo_id="$DATASET_REPO_ID" ${DATASET_ROOT:+--dataset.root="$DATASET_ROOT"} \
  --batch_size="${PER_GPU_BATCH:-32}" --output_dir="${OUTPUT_DIR:-outputs/evoscene_multi_gpu}" "$@"
# On CPU (a check of the distributed path): accelerate launch --multi_gpu --num_processes 2 lerobot-train with the
# tiny preset and --policy.device=cpu runs two processes over gloo (accelerate's --cpu flag starts only one).
