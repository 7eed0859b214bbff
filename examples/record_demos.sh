#!/usr/bin/env bash
# Record scripted-expert demonstrations of every EvoScene Fetch task (Clean and Rand settings) into
# local LeRobotDatasets under ${OUT:-data/demos}. EPISODES per task and setting (default 50).
set -euo pipefail
cd "$(dirname "$0")/.."
PY=${PY:-.venv/bin/python}
OUT=${OUT:-data/demos}
EPISODES=${EPISODES:-50}
RES=${RES:-96}
export MUJOCO_GL=${MUJOCO_GL:-egl} HF_HUB_OFFLINE=${HF_HUB_OFFLINE:-1}

for task in pick_place push stack cue_goal; do
  "$PY" -m lerobot_evoscene.data.record_suite --root "$OUT/${task}_clean" --repo-id "local/${task}_clean" \
    --task "$task" --episodes "$EPISODES" --seed 0 --resolution "$RES" ${OVERWRITE:+--overwrite}
  "$PY" -m lerobot_evoscene.data.record_suite --root "$OUT/${task}_rand" --repo-id "local/${task}_rand" \
    --task "$task" --episodes "$EPISODES" --seed 100000 --randomized --resolution "$RES" ${OVERWRITE:+--overwrite}
done

# Meta-World (LeRobot's --env.type=metaworld layout); slow here (~150 ms per rendered step).
if [[ -n "${METAWORLD:-}" ]]; then
  "$PY" -m lerobot_evoscene.data.record_metaworld --root "$OUT/metaworld" --repo-id local/metaworld \
    --tasks door-open-v3,drawer-open-v3,pick-place-v3 --episodes "${MW_EPISODES:-5}" ${OVERWRITE:+--overwrite}
fi
