#!/usr/bin/env bash
# Run the test suite as other x86-64 machines would compute: each stand-in selects other OpenBLAS
# kernels (OPENBLAS_CORETYPE, numpy's and scipy's BLAS/LAPACK), other MKL code paths and ATen kernels
# (torch, gpytorch) and, for the oldest, numpy's baseline SIMD loops only (NPY_DISABLE_CPU_FEATURES).
# MuJoCo has no such switch (one build for every x86-64 CPU). Not part of CI: the whole suite takes
# ~9 min per stand-in on the 2-core machine.
#
#   bash scripts/test_standins.sh                          # every stand-in, the whole suite
#   bash scripts/test_standins.sh --only haswell,prescott  # some stand-ins
#   bash scripts/test_standins.sh --sensitive              # only the numerically sensitive test files
#   bash scripts/test_standins.sh -- tests/test_maps_svgp.py -k variance   # any pytest arguments
#
# Each stand-in's pytest output goes to out/standins/<name>.log; a summary table comes last, with the
# kernels each run really used (OpenBLAS core, numpy's SIMD targets, torch's CPU capability). The
# exit status is non-zero when any stand-in fails.
set -uo pipefail
cd "$(dirname "$0")/.."
PY=.venv/bin/python
[ -x "$PY" ] || { echo "run bash scripts/setup.sh first" >&2; exit 2; }

NPY_BASELINE="X86_V3 X86_V4 AVX512_ICL AVX512_SPR"   # numpy: no AVX2 / AVX-512 loops, x86-64-v2 only
# name -> the variables it sets, separated by ";" (the machine: its environment as it is)
declare -A STANDIN=(
    [machine]=""
    [haswell]="OPENBLAS_CORETYPE=Haswell;MKL_ENABLE_INSTRUCTIONS=AVX2;ATEN_CPU_CAPABILITY=avx2"
    [skylakex]="OPENBLAS_CORETYPE=SkylakeX;MKL_ENABLE_INSTRUCTIONS=AVX512;ATEN_CPU_CAPABILITY=avx512"
    [zen]="OPENBLAS_CORETYPE=Zen;MKL_ENABLE_INSTRUCTIONS=AVX2;ATEN_CPU_CAPABILITY=avx2"
    [sandybridge]="OPENBLAS_CORETYPE=Sandybridge;MKL_ENABLE_INSTRUCTIONS=AVX;ATEN_CPU_CAPABILITY=default"
    [numpy-baseline]="NPY_DISABLE_CPU_FEATURES=$NPY_BASELINE"
    [oldest]="OPENBLAS_CORETYPE=Prescott;MKL_ENABLE_INSTRUCTIONS=SSE4_2;ATEN_CPU_CAPABILITY=default;NPY_DISABLE_CPU_FEATURES=$NPY_BASELINE"
)
ORDER=(machine haswell skylakex zen sandybridge numpy-baseline oldest)
# the files whose assertions go through BLAS/LAPACK, SIMD math or optimisers with tight bounds (the
# replays in MuJoCo, which has no kernel switch, are left to the whole-suite runs)
SENSITIVE=(tests/test_episodes_sample_data.py tests/test_maps_svgp.py tests/test_maps_transport.py
           tests/test_maps_density.py tests/test_maps_lwt.py tests/test_maps_enn.py tests/test_maps_invertible.py
           tests/test_contract_maps.py tests/test_transport.py tests/test_rotation_choice.py tests/test_policy.py
           tests/test_policy_one_query.py tests/test_online.py tests/test_robot_reference.py)

only="" pytest_args=()
while [ $# -gt 0 ]; do
    case "$1" in
        --only) only="$2"; shift 2 ;;
        --sensitive) pytest_args+=("${SENSITIVE[@]}"); shift ;;
        --) shift; pytest_args+=("$@"); break ;;
        *) pytest_args+=("$1"); shift ;;
    esac
done
names=("${ORDER[@]}")
[ -z "$only" ] || IFS=, read -r -a names <<< "$only"

mkdir -p out/standins
probe='import numpy, threadpoolctl, torch
from numpy._core._multiarray_umath import __cpu_features__ as f
core = ",".join(sorted({i.get("architecture", "?") for i in threadpoolctl.threadpool_info() if i["internal_api"] == "openblas"}))
simd = "AVX512" if f.get("X86_V4") else "AVX2" if f.get("X86_V3") else "SSE4.2"
print(f"openblas={core} numpy={simd} torch={torch.backends.cpu.get_cpu_capability()}")'
summary=()
status=0
for name in "${names[@]}"; do
    [ -n "${STANDIN[$name]+x}" ] || { echo "unknown stand-in $name (${ORDER[*]})" >&2; exit 2; }
    IFS=';' read -r -a envs <<< "${STANDIN[$name]}"
    envs=(PT_STANDIN="$name" "${envs[@]}")
    kernels=$(env "${envs[@]}" "$PY" -c "$probe" 2>/dev/null | tail -1)
    echo "== $name: ${STANDIN[$name]:-as the machine is} -> $kernels"
    start=$(date +%s)
    env "${envs[@]}" nice -n 10 "$PY" -m pytest -q -p no:cacheprovider ${pytest_args[@]+"${pytest_args[@]}"} \
        > "out/standins/$name.log" 2>&1
    rc=$?
    [ $rc = 0 ] || status=1
    last=$(grep -E '^[=]* ?[0-9]+ (passed|failed|error)|no tests ran' "out/standins/$name.log" | tail -1 | tr -d '=')
    summary+=("$(printf '%-15s %-45s %5ss  rc=%s %s' "$name" "$kernels" $(( $(date +%s) - start )) "$rc" "$last")")
    echo "${summary[-1]}"
    grep -E '^(FAILED|ERROR) ' "out/standins/$name.log" | head -20
done
echo
echo "stand-in        kernels used                                   wall   result   ($(uptime | sed 's/.*load/load/'))"
printf '%s\n' "${summary[@]}"
exit $status
