#!/usr/bin/env bash
# Creates .venv inside the checkout with a Python >= 3.12 and installs the project (editable, test extras).
# Idempotent: a second call with an unchanged pyproject.toml installs nothing.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
VENV="$ROOT/.venv"
STAMP="$VENV/.evoscene-install-stamp"

is_ok_python() { "$1" -c 'import sys; sys.exit(0 if sys.version_info >= (3, 12) else 1)' >/dev/null 2>&1; }

find_python() {
    local c
    for c in python3 python3.12 python3.13 python3.14 python; do  # PATH first
        if command -v "$c" >/dev/null 2>&1 && is_ok_python "$c"; then command -v "$c"; return 0; fi
    done
    if command -v pyenv >/dev/null 2>&1; then  # then pyenv's installed versions, oldest >= 3.12 first
        local root v
        root="$(pyenv root)"
        for v in $(ls "$root/versions" 2>/dev/null | grep -E '^3\.[0-9]+\.[0-9]+$' | sort -t. -k1,1n -k2,2n -k3,3n); do
            if [ -x "$root/versions/$v/bin/python3" ] && is_ok_python "$root/versions/$v/bin/python3"; then
                echo "$root/versions/$v/bin/python3"; return 0
            fi
        done
    fi
    return 1
}

if [ ! -x "$VENV/bin/python" ]; then
    if ! PY="$(find_python)"; then
        echo "error: no Python >= 3.12 found on PATH or among pyenv's versions (LeRobot 0.6.1 needs >= 3.12)." >&2
        echo "       Install one (e.g. 'pyenv install 3.12' or your OS package 'python3.12') and rerun." >&2
        exit 1
    fi
    echo "[setup] creating $VENV with $PY ($("$PY" --version))"
    "$PY" -m venv "$VENV"
fi

WANT="$(cat "$ROOT/pyproject.toml" | sha256sum | cut -d' ' -f1)"
if [ -f "$STAMP" ] && [ "$(cat "$STAMP")" = "$WANT" ]; then
    echo "[setup] .venv is up to date ($("$VENV/bin/python" --version))"
else
    echo "[setup] installing the project and its test extras into .venv (first time: a few minutes, torch is large)"
    "$VENV/bin/python" -m pip install --quiet --upgrade pip
    "$VENV/bin/python" -m pip install --quiet -e "$ROOT[test]"
    echo "$WANT" > "$STAMP"
    echo "[setup] done"
fi
