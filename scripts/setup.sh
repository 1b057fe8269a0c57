#!/usr/bin/env bash
# Set up the project on a fresh machine: system libraries, a virtual environment at .venv with the
# exact versions of requirements-lock.txt (the CPU build of torch 2.13.0 included) and the project
# itself (editable). Safe to run again: a second run installs nothing.
# The lock is refreshed by scripts/lock.sh (see the README, "Dependencies and the lock").
set -euo pipefail
cd "$(dirname "$0")/.."

need=()
# read the cache once: `ldconfig -p | grep -q` under pipefail fails when grep stops reading early
# (ldconfig gets SIGPIPE), which asked for installed libraries again on some runs
libs=$(ldconfig -p)
grep -q 'libusb-1.0.so' <<< "$libs" || need+=(libusb-1.0-0)   # open3d
grep -q 'libEGL.so.1' <<< "$libs" || need+=(libegl1)          # MuJoCo headless rendering
grep -q 'libGL.so.1' <<< "$libs" || need+=(libgl1)
if [ ${#need[@]} -gt 0 ]; then
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
        echo "setup: installing system libraries: ${need[*]}"
        apt-get install -y -q "${need[@]}" >/dev/null 2>&1 || { apt-get update -q >/dev/null && apt-get install -y -q "${need[@]}" >/dev/null; }
    else
        echo "setup: please install the system libraries ${need[*]} (Debian names)" >&2
    fi
fi

LOCK=requirements-lock.txt
# the lock is resolved for CPython 3.11 (scripts/lock.sh)
PY=${PYTHON:-$(command -v python3.11 || command -v python3)}
[ -x .venv/bin/python ] || "$PY" -m venv .venv
.venv/bin/python -c 'import sys; sys.exit(sys.version_info[:2] != (3, 11))' \
    || echo "setup: warning: .venv runs Python $(.venv/bin/python -V 2>&1 | cut -d' ' -f2); $LOCK is resolved for 3.11" >&2
pip() { .venv/bin/python -m pip "$@"; }
before=$(pip freeze --all 2>/dev/null)

# the locked pip first (a venv starts with whatever pip its Python bundles)
pip_pin=$(grep -m1 '^pip==' "$LOCK" | cut -d' ' -f1)
[ "pip==$(pip --version | cut -d' ' -f2)" = "$pip_pin" ] || pip install -q "$pip_pin"

# Everything at its locked version. torch is pinned to its CPU build (2.13.0+cpu): pip takes it from
# the wheel folder this machine's pip configuration names (find-links); where no such folder has it,
# from the PyTorch CPU index. PyPI's torch is the CUDA build: a bare `torch` must never be resolved.
if ! pip install -q -r "$LOCK"; then
    torch_pin=$(grep -m1 '^torch==' "$LOCK" | cut -d' ' -f1)
    echo "setup: retrying with the PyTorch CPU index for $torch_pin" >&2
    pip install -q -r "$LOCK" --extra-index-url https://download.pytorch.org/whl/cpu
fi

# The project itself, editable, built by the locked setuptools without fetching anything; again only
# when pyproject.toml changed (its entry points and metadata are what an editable install records).
stamp=.venv/.policy-transport-pyproject.sha256
if ! sha256sum -c --status "$stamp" 2>/dev/null || ! pip show -q policy-transport >/dev/null 2>&1; then
    log=$(pip install -q --no-deps --no-build-isolation -e . 2>&1) || { echo "$log" >&2; exit 1; }
    sha256sum pyproject.toml > "$stamp"
fi

after=$(pip freeze --all 2>/dev/null)
changed=$(diff <(echo "$before") <(echo "$after") | grep -c '^>' || true)
if [ "$changed" = 0 ]; then
    echo "setup: .venv already matches $LOCK (nothing installed)"
else
    echo "setup: installed or changed $changed packages to match $LOCK"
fi
extra=$(comm -13 <(grep -oE '^[A-Za-z0-9._-]+==' "$LOCK" | tr 'A-Z_.' 'a-z--' | sort -u) \
                 <(echo "$after" | grep -oE '^[A-Za-z0-9._-]+==' | tr 'A-Z_.' 'a-z--' | sort -u) | tr -d '=' | tr '\n' ' ')
[ -z "$extra" ] || echo "setup: in .venv but not in the lock (left alone): $extra"
pip check >/dev/null || { echo "setup: pip check found broken requirements:" >&2; pip check >&2; exit 1; }
echo "setup: ready (.venv)"
