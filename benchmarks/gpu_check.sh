#!/usr/bin/env bash
# The paper preset on one GPU in at most 5 minutes, one JSON (benchmarks/gpu_check.py says what it measures):
#   bash benchmarks/gpu_check.sh                                  # -> benchmarks/results/gpu_check_<card>.json
#   bash benchmarks/gpu_check.sh --reduced --device cpu --out /tmp/gpu_check.json   # the script itself, on CPU
# PYTHON: the interpreter with this package installed (default: the repo's .venv, else python3).
set -euo pipefail
cd "$(dirname "$0")/.."
PY="${PYTHON:-}"
if [ -z "$PY" ]; then
  if [ -x .venv/bin/python ]; then PY=.venv/bin/python; else PY=python3; fi
fi
# 300 s is the check's budget; timeout stops a hung run with the sections written so far printed above.
exec timeout --signal=INT 300 "$PY" benchmarks/gpu_check.py "$@"
