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

# torchcodec (the faster video decoder, chosen by lerobot_evoscene.data.video) needs FFmpeg's shared libraries
# at runtime; without them LeRobot falls back to pyav. Install them where we can (root on Debian/Ubuntu, as in
# CI), otherwise say how. Never fails the setup.
has_ffmpeg_libs() {
    local ldc
    ldc="$(command -v ldconfig || echo /sbin/ldconfig)"
    if [ -x "$ldc" ]; then
        "$ldc" -p 2>/dev/null | grep 'libavutil\.so' >/dev/null  # no grep -q: with pipefail, SIGPIPE fails it
    else
        compgen -G '/usr/lib/*/libavutil.so.*' >/dev/null || compgen -G '/usr/lib/libavutil.so.*' >/dev/null
    fi
}
if ! has_ffmpeg_libs; then
    if [ -f /etc/debian_version ] && [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "[setup] FFmpeg's shared libraries are missing (torchcodec needs them): apt-get install -y -q ffmpeg"
        export DEBIAN_FRONTEND=noninteractive
        if apt-get install -y -q ffmpeg >/dev/null 2>&1 \
            || { apt-get update -q >/dev/null 2>&1 && apt-get install -y -q ffmpeg >/dev/null 2>&1; }; then
            echo "[setup] installed ffmpeg: dataset videos decode with torchcodec"
        else
            echo "[setup] could not install ffmpeg with apt-get; torchcodec needs FFmpeg's libraries, pyav is used meanwhile"
        fi
    else
        echo "[setup] torchcodec needs FFmpeg's shared libraries (sudo apt-get install ffmpeg, or conda's ffmpeg);" \
             "pyav is used meanwhile"
    fi
fi
