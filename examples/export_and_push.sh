#!/usr/bin/env bash
# Export a deployment checkpoint (training-only heads left out) as a hub-style folder, optionally push it.
#   CKPT=outputs/run/checkpoints/last/pretrained_model DST=exports/evoscene REPO_ID=you/evoscene bash examples/export_and_push.sh
set -euo pipefail
cd "$(dirname "$0")/.."
: "${CKPT:?set CKPT to a pretrained_model folder}"
.venv/bin/evoscene-export "$CKPT" "${DST:-exports/evoscene}" ${OVERWRITE:+--overwrite} ${REPO_ID:+--push-to-hub "$REPO_ID"}
# The folder holds config.json, model.safetensors, policy_{pre,post}processor files, tokenizer/ and README.md;
# evaluate it with: lerobot-eval --policy.path=${DST:-exports/evoscene} --env.type=evoscene_fetch --env.task=push
