#!/bin/bash
# Step rates of the recipe's two kinds of training step, alone on the machine, from short runs of its own
# lerobot-train commands (benchmarks/views_lost_budget.sh's stages, fewer steps).
#
#   bash benchmarks/views_lost_step_rate.sh <recording root> <out dir> <a ceiling checkpoint to unroll from>
#
# Prints each short stage's wall seconds (startup included); the rates are in the logs under <out dir>.
set -euo pipefail
DATA=$(realpath "${1:?recording root}")
OUT=$(realpath -m "${2:?out dir}")
CEILING=$(realpath "${3:?ceiling checkpoint}")
cd "$(dirname "$0")/.."
COMMON="--config_path=$PWD/policy_configs/ablation_full.json --dataset.repo_id=local/uncovered_reach --dataset.root=$DATA --batch_size=8 --seed=0 --wandb.enable=false --log_freq=25 --policy.chunk_size=16 --policy.n_action_steps=4 --policy.scratch.keypoint_presence=true"
UNROLL="--policy.train_prior_mode=bptt --policy.memory.bptt_chunks=6 --policy.memory.scene_noise_scale=0.0 --policy.loss_hooks=[] --policy.memory.prior_carry=gated --policy.memory.scene_to_state=true --policy.memory.scene_to_keypoints=true --policy.memory.lost_view_recall_weight=1.0 --policy.memory.hold_prior_when_blind=true --policy.memory.train_views_lost=1.0"
mkdir -p "$OUT"
t0=$SECONDS
.venv/bin/lerobot-train $COMMON --output_dir=$OUT/ceiling --steps=400 --save_freq=400 --policy.train_prior_mode=cold --policy.memory.scene_to_state=true > $OUT/ceiling.log 2>&1
echo "ceiling 400 steps: $((SECONDS - t0)) s"
t0=$SECONDS
.venv/bin/lerobot-train $COMMON --output_dir=$OUT/unroll --steps=100 --save_freq=100 --policy.path=$CEILING $UNROLL > $OUT/unroll.log 2>&1
echo "unroll 100 steps: $((SECONDS - t0)) s"
