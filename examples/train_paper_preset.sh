#!/usr/bin/env bash
# Train the paper preset (Qwen2.5-VL-3B backbone, Appendix A settings) on any LeRobotDataset, on a GPU.
# BACKBONE: a local folder with the Qwen2.5-VL-3B-Instruct weights (or a repo id already in the HF cache).
#   DATASET_REPO_ID=you/your_dataset DATASET_ROOT=/data/your_dataset BACKBONE=/models/Qwen2.5-VL-3B-Instruct \
#   bash examples/train_paper_preset.sh
set -euo pipefail
cd "$(dirname "$0")/.."
: "${DATASET_REPO_ID:?set DATASET_REPO_ID}"
.venv/bin/lerobot-train --config_path=policy_configs/evoscene_paper.json \
  --dataset.repo_id="$DATASET_REPO_ID" ${DATASET_ROOT:+--dataset.root="$DATASET_ROOT"} \
  --policy.pretrained_backbone_path="${BACKBONE:-Qwen/Qwen2.5-VL-3B-Instruct}" \
  --output_dir="${OUTPUT_DIR:-outputs/evoscene_paper}" "$@"
# Cameras: every VISUAL feature of the dataset, in dataset order; pick some with --policy.views='[head,left_wrist]'.
# Training-only heads: add --policy.loss_hooks='["rep","pred","geo"]' after precomputing teacher features
# (python -m lerobot_evoscene.data.precompute_teachers --root $DATASET_ROOT --repo-id $DATASET_REPO_ID).
