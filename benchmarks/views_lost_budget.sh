#!/bin/bash
# The camera-failure recipe's training from scratch, timed stage by stage, to set it against the 45-minute
# budget of a memory-task cell (issue 44). Run it alone on the machine: the three lerobot-train commands are
# the recipe's (docs/notebook/views_lost.md, variants 7 and 8), on the runner's recording.
#
#   bash benchmarks/views_lost_budget.sh <recording root> <out dir> [seed]
#
# Writes <out dir>/budget.json: each stage's command, steps and wall seconds, and their sum.
set -euo pipefail
DATA=$(realpath "$1")
OUT=$(realpath -m "$2")
SEED=${3:-0}
REPO=$(cd "$(dirname "$0")/.." && pwd)
BIN=$(dirname "$(command -v lerobot-train)")
mkdir -p "$OUT"
COMMON=(--config_path="$REPO/policy_configs/ablation_full.json" --dataset.repo_id=local/uncovered_reach
        --dataset.root="$DATA" --batch_size=8 --seed="$SEED" --wandb.enable=false --log_freq=25
        --policy.chunk_size=16 --policy.n_action_steps=4 --policy.scratch.keypoint_presence=true)
UNROLL=(--policy.train_prior_mode=bptt --policy.memory.bptt_chunks=6 --policy.memory.scene_noise_scale=0.0
        --policy.loss_hooks=[] --policy.memory.prior_carry=gated --policy.memory.scene_to_state=true
        --policy.memory.scene_to_keypoints=true --policy.memory.lost_view_recall_weight=1.0
        --policy.memory.hold_prior_when_blind=true --policy.memory.train_views_lost=1.0)
last() { echo "$OUT/$1/checkpoints/last/pretrained_model"; }

stage() {  # name, steps, arguments...: one timed lerobot-train, its wall seconds appended to stages.tsv
  local name=$1 steps=$2
  shift 2
  local t0=$SECONDS
  "$BIN/lerobot-train" "${COMMON[@]}" --output_dir="$OUT/$name" --steps="$steps" --save_freq="$steps" "$@" \
      > "$OUT/$name.log" 2>&1
  printf '%s\t%s\t%s\t%s\n' "$name" "$steps" "$((SECONDS - t0))" "$*" >> "$OUT/stages.tsv"
  echo "$(date -u +%H:%M:%S) $name: $steps steps done" >&2
}

rm -f "$OUT/stages.tsv"
stage ceiling 3600 --policy.train_prior_mode=cold --policy.memory.scene_to_state=true
stage unroll 400 --policy.path="$(last ceiling)" "${UNROLL[@]}"
stage unroll_more 400 --policy.path="$(last unroll)" "${UNROLL[@]}" --policy.memory.one_step_write_back=true

python - "$OUT" <<'EOF'
import json, os, sys, torch
out = sys.argv[1]
rows = [line.rstrip("\n").split("\t") for line in open(os.path.join(out, "stages.tsv"))]
stages = [{"stage": n, "steps": int(s), "wall_s": round(float(w), 1), "args": a} for n, s, w, a in rows]
total = sum(r["wall_s"] for r in stages)
result = {"stages": stages, "total_min": round(total / 60, 1), "budget_min": 45, "within_budget": total <= 45 * 60,
          "cpus": os.cpu_count(), "torch_threads": torch.get_num_threads(), "torch": torch.__version__}
json.dump(result, open(os.path.join(out, "budget.json"), "w"), indent=2)
print(json.dumps(result, indent=2))
EOF
