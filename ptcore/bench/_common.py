"""Helpers shared by the benchmarks: machine description, BLAS thread info, median timing."""

from __future__ import annotations

import os
import platform
import statistics
import time
from collections.abc import Callable

from threadpoolctl import threadpool_info


def machine_info() -> dict:
    """What the numbers were measured on: CPU, cores, Python, BLAS and its thread count."""
    info = {
        "machine": platform.machine(),
        "processor": _cpu_model(),
        "cores": os.cpu_count(),
        "python": platform.python_version(),
    }
    info["blas"] = [
        f"{p.get('internal_api')} {p.get('version')} threads={p.get('num_threads')}" for p in threadpool_info()
    ]
    return info


def _cpu_model() -> str:
    try:
        with open("/proc/cpuinfo") as f:
            for line in f:
                if line.startswith("model name"):
                    return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def median_time(fn: Callable[[], object], repeat: int = 7, warmup: int = 1) -> tuple[float, list[float]]:
    """Run ``fn`` ``warmup`` times untimed, then ``repeat`` times; return (median seconds, all times)."""
    for _ in range(warmup):
        fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return statistics.median(times), times


def print_machine(console=None) -> None:
    info = machine_info()
    line = f"machine: {info['processor']} ({info['cores']} cores, {info['machine']}), python {info['python']}"
    if console is None:
        print(line)
        for b in info.get("blas", []):
            print(f"  blas: {b}")
    else:
        console.print(line)
        for b in info.get("blas", []):
            console.print(f"  blas: {b}")


def print_load(when: str = "before") -> tuple[float, float, float]:
    """Print and return the 1/5/15-minute load average (the machines are shared: every table says it)."""
    load = os.getloadavg()
    print(f"load average {when}: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} (1/5/15 min) on {os.cpu_count()} cores")
    return load
