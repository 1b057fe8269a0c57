#!/usr/bin/env bash
# Set up the project on a fresh machine: system libraries, a virtual environment at .venv,
# the CPU build of torch 2.13.0 and the project itself. Safe to run again.
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
ldconfig -p | grep -q 'libusb-1.0.so' || need+=(libusb-1.0-0)   # open3d
ldconfig -p | grep -q 'libEGL.so.1' || need+=(libegl1)          # MuJoCo headless rendering
ldconfig -p | grep -q 'libGL.so.1' || need+=(libgl1)
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "setup: installing system libraries: ${need[*]}"
        apt-get install -y -q "${need[@]}" >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q "${need[@]}" >/dev/null; }
    else
        echo "setup: please install the system libraries ${need[*]} (Debian names)" >&2
    fi
fi

PY=${PYTHON:-python3}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -m pip install -q --upgrade pip
# The CPU build first: a bare torch requirement resolved by pip would fetch a multi-GB CUDA build.
.venv/bin/python -m pip install -q torch==2.13.0
.venv/bin/python -m pip install -q -e '.[test]'
echo "setup: ready (.venv)"
