#!/usr/bin/env bash
# Multi-GPU training the way LeRobot documents it: accelerate launch around lerobot-train.
# --batch_size is per process; the global batch is num_processes x batch_size (lerobot-train has no gradient
# accumulation). The defaults reach the paper's global batch of 256 with the paper preset's per-process 128 (what
# fits one 80 GB GPU in bf16 with gradient checkpointing: benchmarks/results/paper_memory.json) on 2 GPUs.
# Precision comes from the policy's dtype, which lerobot-train hands to accelerate, not from a launcher flag.
#   DATASET_REPO_ID=you/ds DATASET_ROOT=/data/ds BACKBONE=/models/Qwen2.5-VL-3B-Instruct bash examples/multi_gpu.sh
set -euo pipefail
cd "$(dirname "$0")/.."
: "${DATASET_REPO_ID:?set DATASET_REPO_ID}"
.venv/bin/accelerate launch --multi_gpu --num_processes="${NUM_GPUS:-2}" \
  .venv/bin/lerobot-train --config_path="${PRESET:-policy_configs/evoscene_paper.json}" \
  --dataset.repo_id="$DATASET_REPO_ID" ${DATASET_ROOT:+--dataset.root="$DATASET_ROOT"} \
  ${BACKBONE:+--policy.pretrained_backbone_path="$BACKBONE"} \
  --batch_size="${PER_GPU_BATCH:-128}" --output_dir="${OUTPUT_DIR:-outputs/evoscene_multi_gpu}" "$@"
# On CPU (a check of the distributed path): accelerate launch --multi_gpu --num_processes 2 lerobot-train with the
# tiny preset and --policy.device=cpu runs two processes over gloo (accelerate's --cpu flag starts only one).
