"""``pt bench density``: the same cleaning surfaces at growing keypoint density, gp / svgp / auto.

Each real cleaning target (20 x 20 grid on the source and the target surface) is resampled to
n x n grids by bicubic interpolation over the grid indices (N = 400, 1,024, 2,025, 4,096, 10,000
by default), so every N describes the same surface pair; the labels are the real demonstration
(263 positions, a wiping motion 1-20 mm above the surface). Per method and N: the fraction of
labels with det J > 0 and the smallest det J, the keypoint RMSE, the fit time and the peak
memory of the fit (resident set size sampled every 5 ms, above what the process held before),
and the invertibility constraint's line (``no fold`` or ``constrained: ...``). The exact GP is
skipped above ``--max-exact`` keypoints; above 2,000 its hyperparameters come from a 2,000-point
subsample and it is factorised once on all (about 1.5 minutes at 4,096 and at 10,000, 2.4 GiB).
"""

from __future__ import annotations

import json
import os
import threading
import time
import warnings
from pathlib import Path

import numpy as np

NAME = "density"
HELP = "cleaning surfaces resampled to N = 400 .. 10,000 keypoints: det J > 0, keypoint RMSE, fit time, peak memory"


def add_arguments(p):
    p.add_argument("--data", type=Path, default=None, help="reference data folder (default ../shared/reference-data)")
    p.add_argument("--targets", default="0,1,2", help="cleaning target indices")
    p.add_argument("--sides", default="20,32,45,64,100", help="grid sides n (N = n^2)")
    p.add_argument("--methods", default="gp,svgp,auto", help="transport methods")
    p.add_argument("--max-exact", type=int, default=10000, help="largest N fitted with method gp")
    p.add_argument("--json", type=Path, default=None, help="write the rows as JSON")


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


class PeakMemory:
    """Peak resident set size above the level at entry, sampled every ``interval`` seconds."""

    def __init__(self, interval: float = 0.005):
        self.interval = interval
        self.peak_bytes = 0

    def __enter__(self):
        self._base = _rss()
        self._peak = self._base
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._watch, daemon=True)
        self._thread.start()
        return self

    def _watch(self):
        while not self._stop.is_set():
            self._peak = max(self._peak, _rss())
            self._stop.wait(self.interval)

    def __exit__(self, *exc):
        self._stop.set()
        self._thread.join()
        self._peak = max(self._peak, _rss())
        self.peak_bytes = self._peak - self._base
        return False


def run_one(method: str, S: np.ndarray, T: np.ndarray, X: np.ndarray, seed: int = 0) -> dict:
    from ptcore import PolicyTransport

    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        with PeakMemory() as mem:
            t0 = time.perf_counter()
            tp = PolicyTransport(method=method, seed=seed).fit(S, T)
            seconds = time.perf_counter() - t0
        out = tp.transport(X)
    row = {
        "method": method,
        "n_keypoints": len(S),
        "fit_seconds": seconds,
        "peak_memory_mb": mem.peak_bytes / 2**20,
        "keypoint_rmse": tp.keypoint_rmse,
        "det_positive": out.det_positive_fraction,
        "min_det": float(out.jacobian_det.min()),
        "constraint": tp.constraint_,
    }
    if method == "auto":
        row["method_used"] = tp.residual_.method_used_
    return row


def run(args) -> int:
    from ptcore import PolicyTransport
    from ptcore.bench._common import machine_info, print_machine
    from ptcore.bench._report import default_reference_dir
    from ptcore.bench.svgp_scaling import dense_grid

    data = args.data or default_reference_dir()
    folder = Path(data) / "robot" / "cleaning"
    if not (folder / "source.npz").is_file():
        raise FileNotFoundError(f"{folder}: cleaning source.npz not found (pass --data)")
    try:
        targets = [int(v) for v in args.targets.split(",") if v.strip()]
        sides = [int(v) for v in args.sides.split(",") if v.strip()]
    except ValueError:
        raise ValueError("--targets, --sides: expected comma-separated integers") from None
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    for m in methods:
        PolicyTransport(method=m)  # unknown names fail here, in one line
    src = np.load(folder / "source.npz")
    X = src["demo_position"]
    print_machine()
    PolicyTransport(method="svgp", n_iter=2).fit(src["source_points"][:50], src["source_points"][:50] + 0.01)  # warm-up
    rows = []
    head = [
        "target",
        "N",
        "method",
        "det J>0",
        "min det J",
        "keypoint RMSE [m]",
        "fit [s]",
        "peak memory [MiB]",
        "constraint",
    ]
    print("| " + " | ".join(head) + " |\n|" + "---|" * len(head))
    for k in targets:
        tgt = np.load(folder / f"target_{k}.npz")["target_points"]
        for side in sides:
            S, T = dense_grid(src["source_points"], 20, side), dense_grid(tgt, 20, side)
            for m in methods:
                if m == "gp" and len(S) > args.max_exact:
                    continue
                row = {"target": k, **run_one(m, S, T, X)}
                rows.append(row)
                used = f" ({row['method_used']})" if "method_used" in row else ""
                print(
                    f"| {k} | {len(S)} | {m}{used} | {100 * row['det_positive']:.1f} % | {row['min_det']:.3f} | "
                    f"{row['keypoint_rmse']:.2e} | {row['fit_seconds']:.2f} | {row['peak_memory_mb']:.0f} | "
                    f"{row['constraint'].split(' (')[0]} |",
                    flush=True,
                )
    if args.json:
        from ptcore.io import atomic_write_text

        atomic_write_text(args.json, json.dumps({"machine": machine_info(), "rows": rows}, indent=2))
        print(f"wrote {args.json}")
    return 0
