#!/usr/bin/env bash
# Resume an interrupted lerobot-train run from its last checkpoint (optimizer, scheduler, RNG and the
# policy's training-noise stream are restored, so losses continue exactly).
#   RUN=outputs/evoscene_tiny STEPS=4000 bash examples/resume.sh
set -euo pipefail
cd "$(dirname "$0")/.."
: "${RUN:?set RUN to the --output_dir of the interrupted run}"
.venv/bin/lerobot-train --config_path="$RUN/checkpoints/last/pretrained_model/train_config.json" --resume=true \
  ${STEPS:+--steps="$STEPS"} "$@"
