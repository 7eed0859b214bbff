#!/usr/bin/env bash
# Train the paper preset (Qwen2.5-VL-3B backbone, Appendix A settings: heads rep/pred/geo, warm training prior)
# on any LeRobotDataset, on a GPU. First the teacher features the heads need, then lerobot-train.
# One process at the preset's per-process batch 128, bf16 VLM storage, gradient checkpointing: planned to peak at
# about 53 GiB of an 80 GB card (benchmarks/results/paper_memory_preset.json). The paper's global batch 256 needs
# two such processes: examples/multi_gpu.sh.
# BACKBONE: a local folder with the Qwen2.5-VL-3B-Instruct weights (or a repo id already in the HF cache).
# DEPTH_MODEL: a local transformers depth-estimation model for real-robot data; unset for suite recordings,
#   whose rendered depth is the teacher (sim_geometry).
#   DATASET_REPO_ID=you/your_dataset DATASET_ROOT=/data/your_dataset BACKBONE=/models/Qwen2.5-VL-3B-Instruct \
#   DEPTH_MODEL=/models/depth-anything bash examples/train_paper_preset.sh
set -euo pipefail
cd "$(dirname "$0")/.."
: "${DATASET_REPO_ID:?set DATASET_REPO_ID}"
: "${DATASET_ROOT:?set DATASET_ROOT (the teacher features are written next to the dataset)}"
TEACHER=(--policy.teacher=sim_geometry)
PRECOMPUTE=(--teacher sim_geometry)
if [ -n "${DEPTH_MODEL:-}" ]; then
  TEACHER=(--policy.teacher=hf_depth --policy.teacher_model_path="$DEPTH_MODEL")
  PRECOMPUTE=(--teacher hf_depth --teacher-model-path "$DEPTH_MODEL")
fi
.venv/bin/python -m lerobot_evoscene.data.precompute_teachers --root "$DATASET_ROOT" --repo-id "$DATASET_REPO_ID" \
  --image-size 224 "${PRECOMPUTE[@]}"
.venv/bin/lerobot-train --config_path=policy_configs/evoscene_paper.json \
  --dataset.repo_id="$DATASET_REPO_ID" --dataset.root="$DATASET_ROOT" \
  --policy.pretrained_backbone_path="${BACKBONE:-Qwen/Qwen2.5-VL-3B-Instruct}" "${TEACHER[@]}" \
  --output_dir="${OUTPUT_DIR:-outputs/evoscene_paper}" "$@"
# Cameras: every VISUAL feature of the dataset, in dataset order; pick some with --policy.views='[head,left_wrist]'.
