#!/usr/bin/env bash
# Refresh requirements-lock.txt and run the tests against it: the one command after a change of
# dependencies (a line added to pyproject.toml, a bound raised). Usage:
#
#   bash scripts/lock.sh              # resolve what pyproject.toml asks for, keep every other pin as it is
#   bash scripts/lock.sh --upgrade    # every package to its newest allowed release
#   bash scripts/lock.sh --upgrade-package NAME   # only NAME (and what it needs) to its newest
#   bash scripts/lock.sh --no-test    # refresh and install, skip the tests
#
# The lock holds pyproject.toml's dependencies, its [test] extra and scripts/lock-inputs.txt (the CPU
# torch, pip, setuptools), resolved by `uv pip compile` (pinned below) for CPython 3.11 on Linux x86-64
# with glibc >= 2.35 (Debian 12, Ubuntu 22.04 and later). Only the resolution uses uv, from its own
# venv (.venv-lock); scripts/setup.sh installs the lock with pip. Then setup.sh brings .venv to the new
# lock and the README's test command runs.
set -euo pipefail
cd "$(dirname "$0")/.."
UV_VERSION=0.13.15
LOCK=requirements-lock.txt

test=1
args=()
for a in "$@"; do
    case "$a" in
        --no-test) test=0 ;;
        *) args+=("$a") ;;
    esac
done

PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
[ -x .venv-lock/bin/python ] || "$PY" -m venv .venv-lock
[ "$(.venv-lock/bin/uv --version 2>/dev/null | cut -d' ' -f2)" = "$UV_VERSION" ] \
    || .venv-lock/bin/python -m pip install -q "uv==$UV_VERSION"

# Where the CPU torch wheel comes from: the wheel folders pip is configured with here (find-links),
# else the PyTorch CPU index. PyPI has no +cpu builds.
sources=()
links=$( { .venv-lock/bin/python -m pip config get global.find-links 2>/dev/null || true; echo "${PIP_FIND_LINKS:-}"; } | tr ' ' '\n' | sort -u)
for d in $links; do
    ls "$d"/torch-2.13.0+cpu-*.whl >/dev/null 2>&1 && sources+=(--find-links "$d")
done
[ ${#sources[@]} -gt 0 ] || sources+=(--extra-index-url https://download.pytorch.org/whl/cpu)

.venv-lock/bin/uv pip compile pyproject.toml scripts/lock-inputs.txt --extra test \
    --python-version 3.11 --python-platform x86_64-manylinux_2_35 \
    "${sources[@]}" --no-emit-find-links --custom-compile-command "bash scripts/lock.sh" \
    --quiet -o "$LOCK" ${args[@]+"${args[@]}"}
echo "lock: $LOCK has $(grep -c '^[A-Za-z0-9]' "$LOCK") packages"
git diff --stat -- "$LOCK" 2>/dev/null || true

bash scripts/setup.sh
if [ "$test" = 1 ]; then
    .venv/bin/ruff check . && .venv/bin/ruff format --check . && .venv/bin/python -m pytest -q
fi
