#!/usr/bin/env bash
# Sets up .venv if needed, then runs the main job end to end on this machine's CPU:
# record demonstrations -> lerobot-train -> lerobot-eval (trained and untrained) -> export -> reload -> figures.
# Arguments go to `python -m lerobot_evoscene.tools.demo` (see --help); e.g. --out runs/demo --steps 1500.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_env.sh"
cd "$ROOT"
export HF_HUB_OFFLINE=1 MUJOCO_GL="${MUJOCO_GL:-egl}" WANDB_MODE="${WANDB_MODE:-disabled}"
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
exec "$ROOT/.venv/bin/python" -m lerobot_evoscene.tools.demo "$@"
