"""``pt bench svgp-scaling``: fit time against keypoint count for the exact GP and the SVGP.

Keypoints: the real-robot cleaning case (a 20 x 20 grid on the source surface and on target
``--target``), resampled to n x n grids by bicubic interpolation over the grid indices, so every
size describes the same surface pair. Each size is fitted with ``PolicyTransport(method="gp")``
(exact GP, hyperparameters by marginal likelihood, O(N^3) per iteration) and ``method="svgp"``
(100 inducing points, minibatches of 512, O(B M^2) per step); the table gives the median fit time
(``--repeat`` runs) and the keypoint RMSE of each. The exact GP is skipped above ``--max-exact``
keypoints (memory and time grow as N^2 and N^3). Both run their algebra on one BLAS/torch thread
(ptcore's default on this shared 2-core machine).
"""

from __future__ import annotations

import json
import time
from pathlib import Path

import numpy as np
from scipy.interpolate import RectBivariateSpline

NAME = "svgp-scaling"
HELP = "fit time vs keypoint count (100 .. 10,000) for the exact GP and the SVGP, cleaning surfaces"


def dense_grid(points: np.ndarray, side: int, n: int) -> np.ndarray:
    """(side * side, 3) row-major grid -> (n * n, 3) bicubic resampling over the grid indices."""
    if points.shape != (side * side, 3):
        raise ValueError(f"points: expected a ({side * side}, 3) row-major grid, got {points.shape}")
    grid = points.reshape(side, side, 3)
    u = np.arange(side, dtype=np.float64)
    q = np.linspace(0.0, side - 1.0, n)
    out = np.empty((n, n, 3))
    for c in range(3):
        out[:, :, c] = RectBivariateSpline(u, u, grid[:, :, c], kx=3, ky=3)(q, q)
    return out.reshape(-1, 3)


def add_arguments(p):
    p.add_argument("--data", type=Path, default=None, help="reference data folder (default ../shared/reference-data)")
    p.add_argument("--target", type=int, default=0, help="cleaning target index (target_<k>.npz)")
    p.add_argument(
        "--sides", default="10,14,20,26,32,45,55,71,100", help="grid sides n (N = n^2 keypoints; default 100 .. 10,000)"
    )
    p.add_argument("--max-exact", type=int, default=3100, help="largest N fitted with the exact GP")
    p.add_argument("--repeat", type=int, default=1, help="timed fits per size (median reported)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("out/bench/svgp_scaling"), help="folder for the figure")
    p.add_argument("--json", type=Path, default=None, help="write the timings as JSON")
    p.add_argument("--no-figures", action="store_true")


def run(args) -> int:
    from ptcore.bench._common import print_machine
    from ptcore.bench._report import default_reference_dir

    data = args.data or default_reference_dir()
    folder = data / "robot" / "cleaning"
    if not (folder / "source.npz").is_file() or not (folder / f"target_{args.target}.npz").is_file():
        raise FileNotFoundError(f"{folder}: cleaning source.npz / target_{args.target}.npz not found")
    src = np.load(folder / "source.npz")["source_points"]
    tgt = np.load(folder / f"target_{args.target}.npz")["target_points"]
    try:
        sides = [int(v) for v in args.sides.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"--sides: expected comma-separated integers, got {args.sides!r}") from None
    if any(s < 2 for s in sides):
        raise ValueError("--sides: every side must be >= 2")

    print_machine()
    print(
        f"svgp-scaling: cleaning target_{args.target}, grids {sides}, exact GP up to {args.max_exact} keypoints, "
        f"repeat {args.repeat}, seed {args.seed}"
    )
    rows = _fit_times(src, tgt, sides, args)
    _print_table(rows)

    if not args.no_figures:
        _plot(rows, args.out)
    if args.json:
        from ptcore.io import atomic_write_text

        atomic_write_text(args.json, json.dumps({"rows": rows}, indent=2))
        print(f"wrote {args.json}")
    return 0


def _fit_times(src: np.ndarray, tgt: np.ndarray, sides: list[int], args) -> list[dict]:
    """Per grid side: the median fit time and the keypoint RMSE of the exact GP (up to ``--max-exact``) and the SVGP."""
    from ptcore import PolicyTransport
    from ptcore.bench._report import fmt

    PolicyTransport(method="svgp", n_iter=2).fit(src[:50], tgt[:50])  # warm-up: imports, first calls
    PolicyTransport(method="gp").fit(src[:50], tgt[:50])
    rows = []
    for side in sides:
        s, t = dense_grid(src, 20, side), dense_grid(tgt, 20, side)
        row = {"n": len(s)}
        for method in ("gp", "svgp"):
            if method == "gp" and len(s) > args.max_exact:
                row[method] = None
                continue
            times = []
            for _ in range(max(args.repeat, 1)):
                t0 = time.perf_counter()
                tp = PolicyTransport(method=method, seed=args.seed).fit(s, t)
                times.append(time.perf_counter() - t0)
            row[method] = {"seconds": float(np.median(times)), "keypoint_rmse": float(tp.keypoint_rmse)}
        rows.append(row)
        print(
            f"  N={len(s):6d}  gp {fmt(row['gp']['seconds']) + ' s' if row['gp'] else 'skipped'}  "
            f"svgp {fmt(row['svgp']['seconds'])} s",
            flush=True,
        )
    return rows


def _print_table(rows: list[dict]) -> None:
    from ptcore.bench._report import fmt, markdown_table

    def cell(r, c):
        row = next(x for x in rows if str(x["n"]) == r)
        method, key = c.split(" ")
        return fmt(row[method][key]) if row[method] else "skipped"

    print("\nfit time [s] and keypoint RMSE [m] (PolicyTransport.fit, median of repeats):")
    print(
        markdown_table(
            [str(r["n"]) for r in rows], ["gp seconds", "svgp seconds", "gp keypoint_rmse", "svgp keypoint_rmse"], cell
        )
    )
    both = [r for r in rows if r["gp"] and r["svgp"]]
    faster = [r["n"] for r in both if r["svgp"]["seconds"] < r["gp"]["seconds"]]
    print(
        f"SVGP faster than the exact GP from N = {min(faster)}" if faster else "SVGP never faster in the fitted range"
    )


def _plot(rows: list[dict], out: Path) -> None:
    """Fit time and keypoint RMSE against N, log-log, for both methods."""
    from ptcore.bench._report import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(1, 2, figsize=(11, 4))
    for method, color in (("gp", "tab:blue"), ("svgp", "tab:orange")):
        pts = [(r["n"], r[method]["seconds"], r[method]["keypoint_rmse"]) for r in rows if r[method]]
        if pts:
            n, sec, rmse = map(np.array, zip(*pts, strict=False))
            axes[0].loglog(n, sec, "o-", color=color, label="exact GP" if method == "gp" else "SVGP (100 inducing)")
            axes[1].loglog(n, rmse, "o-", color=color)
    axes[0].set_xlabel("keypoints N")
    axes[0].set_ylabel("fit time [s]")
    axes[0].legend()
    axes[0].grid(True, which="both", alpha=0.3)
    axes[1].set_xlabel("keypoints N")
    axes[1].set_ylabel("keypoint RMSE [m]")
    axes[1].grid(True, which="both", alpha=0.3)
    out.mkdir(parents=True, exist_ok=True)
    save_figure(fig, out / "svgp_scaling.png")
    print(f"figure in {out}/svgp_scaling.png")
