#!/usr/bin/env bash
# Sets up .venv if needed, then runs the whole test suite (extra arguments go to pytest,
# e.g. `bash scripts/test.sh -m "not slow"` for the fast tests only).
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_env.sh"
cd "$ROOT"
export HF_HUB_OFFLINE=1 HF_DATASETS_OFFLINE=1 TRANSFORMERS_OFFLINE=1
export MUJOCO_GL="${MUJOCO_GL:-egl}"
# Idle OpenMP threads sleep instead of spinning: with 2 cores shared by envs, loaders and torch, spinning
# threads slow training steps by an order of magnitude.
export OMP_WAIT_POLICY="${OMP_WAIT_POLICY:-PASSIVE}"
# Two workers, one test file each at a time (a file's shared fixtures are built once): most slow tests wait on
# subprocess start-up and I/O, so the two cores overlap them. `-n 0` (or any -n of yours) overrides this.
WORKERS=(-n 2 --dist loadfile)
for a in "$@"; do case "$a" in -n|-n*|--numprocesses*) WORKERS=() ;; esac; done
exec "$ROOT/.venv/bin/python" -m pytest "${WORKERS[@]}" "$@"
