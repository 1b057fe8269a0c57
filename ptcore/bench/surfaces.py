"""``pt bench surfaces``: the paper's 2-D surface-cleaning comparison (Figs. "comparison" and
"comparisons using many more surfaces").

Data: ``surfaces2d/example0..9.npz``; the demonstration is resampled to 200 points and the source
and target curves to 20 points by arc length (the i-th source point pairs with the i-th target).
Methods: the transportation maps (``gp``, ``svgp``, ``lwt``, ``enn``, ``affine``) and the
trajectory-reshaping baselines (``le`` with a ring graph for the periodic demonstration, ``kmp``),
all after the same mean affine map. Per case: keypoint accuracy (maps: RMSE of phi(S) against T;
LE/KMP: RMSE of the matched nodes against their targets), fit + transport time (median of
``--repeat`` runs; maps transport positions and velocities), and the fraction of demonstration
labels with det J > 0 (maps only: LE and KMP have no Jacobian). Medians over the 10 cases,
one-sided Mann-Whitney ranks, and two figures: the transported demonstration with its 2-sigma band
and posterior samples for every method on one case, and every method on every case.
"""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

NAME = "surfaces"
HELP = "2-D surface-cleaning comparison of maps and baselines (accuracy, time, det J > 0; figures)"

MAP_METHODS = ("gp", "svgp", "lwt", "enn", "affine")
ALL_METHODS = "gp,svgp,lwt,enn,affine,le,kmp"
METRICS = ["keypoint_rmse", "seconds", "det_positive"]


def load_cases(folder: Path, n_demo: int = 200, n_curve: int = 20) -> list[dict]:
    from ptcore.curves import resample_by_arc_length

    paths = sorted(folder.glob("example*.npz"), key=lambda p: int(p.stem[7:]))
    if not paths:
        raise FileNotFoundError(f"{folder}: no example*.npz (set --data or PT_REFERENCE_DATA)")
    cases = []
    for path in paths:
        with np.load(path, allow_pickle=False) as d:
            try:
                demo, src, tgt = d["demo"], d["source_surface"], d["target_surface"]
            except KeyError as exc:
                raise ValueError(f"{path}: missing array {exc.args[0]!r}") from None
        cases.append(
            {
                "name": path.stem,
                "demo": resample_by_arc_length(demo, n_demo),
                "source": resample_by_arc_length(src, n_curve),
                "target": resample_by_arc_length(tgt, n_curve),
                "target_full": np.asarray(tgt, dtype=np.float64),
                "source_full": np.asarray(src, dtype=np.float64),
            }
        )
    return cases


def run_method(method: str, case: dict, seed: int = 0, options: dict | None = None, n_samples: int = 0) -> dict:
    """Fit + transport one case -> dict(trajectory, std, samples, keypoint_rmse, det_positive)."""
    options = options or {}
    demo, src, tgt = case["demo"], case["source"], case["target"]
    if method in MAP_METHODS:
        from ptcore import PolicyTransport

        tp = PolicyTransport(method=method, seed=seed, **options).fit(src, tgt)
        out = tp.transport(demo, velocities=np.gradient(demo, axis=0))
        res = {
            "trajectory": out.positions,
            "std": out.position_std,
            "keypoint_rmse": tp.keypoint_rmse,
            "det_positive": out.det_positive_fraction,
            "model": tp,
        }
        if n_samples:
            res["samples"] = tp.sample(demo, n=n_samples, seed=seed)
        return res
    from ptcore.baselines import LaplacianEditing, ReshapedKMP

    if method == "le":
        model = LaplacianEditing(**{"graph": "auto", **options}).fit(src, tgt, demo)
        std = None
    elif method == "kmp":
        model = ReshapedKMP(**options).fit(src, tgt, demo)
        std = model.std_
    else:
        raise ValueError(f"method: unknown surfaces method {method!r}")
    res = {
        "trajectory": model.trajectory_,
        "std": std,
        "keypoint_rmse": model.keypoint_rmse_,
        "det_positive": float("nan"),
        "model": model,
    }
    if n_samples and method == "kmp":
        res["samples"] = model.sample(n_samples, np.random.default_rng(seed))
    return res


def evaluate(cases: list[dict], methods: list[str], repeat: int = 3, seed: int = 0, options: dict | None = None):
    """-> (results[method][metric] arrays over cases, outputs[method][case index] of run_method)."""
    options = options or {}
    results = {m: {k: [] for k in METRICS} for m in methods}
    outputs: dict[str, list[dict]] = {m: [] for m in methods}
    for m in methods:  # untimed warm-up: imports and first-call costs are not fit time
        run_method(m, cases[0], seed, options.get(m))
    for case in cases:
        for m in methods:
            times, last = [], None
            for _ in range(max(int(repeat), 1)):
                t0 = time.perf_counter()
                last = run_method(m, case, seed, options.get(m))
                times.append(time.perf_counter() - t0)
            results[m]["keypoint_rmse"].append(last["keypoint_rmse"])
            results[m]["seconds"].append(float(np.median(times)))
            results[m]["det_positive"].append(last["det_positive"])
            outputs[m].append(last)
    arrays = {m: {k: np.asarray(v, dtype=np.float64) for k, v in per.items()} for m, per in results.items()}
    return arrays, outputs


# ---------------------------------------------------------------------------- figures
def draw_band(ax, curve: np.ndarray, std: np.ndarray, k: float = 2.0, **kw):
    """A band of k sigma around a 2-D curve, along its local normal, drawn as quadrilaterals."""
    from matplotlib.collections import PolyCollection  # heavy: only the figures need it

    tangent = np.gradient(curve, axis=0)
    tangent /= np.maximum(np.linalg.norm(tangent, axis=1, keepdims=True), 1e-12)
    normal = np.stack([-tangent[:, 1], tangent[:, 0]], axis=1)
    width = k * np.sqrt((normal[:, 0] * std[:, 0]) ** 2 + (normal[:, 1] * std[:, 1]) ** 2)
    left, right = curve + width[:, None] * normal, curve - width[:, None] * normal
    quads = [np.array([left[i], left[i + 1], right[i + 1], right[i]]) for i in range(len(curve) - 1)]
    ax.add_collection(PolyCollection(quads, **{"facecolor": "orange", "edgecolor": "none", "alpha": 0.5, **kw}))


def plot_comparison(case: dict, methods: list[str], seed: int, options: dict, path: Path, n_samples: int = 5) -> Path:
    """The paper's qualitative comparison: each method's transported demonstration on one case,
    with its samples and 2-sigma band (maps with uncertainty, and KMP)."""
    from ptcore.bench._report import pyplot, save_figure

    plt = pyplot()
    n = len(methods) + 1
    cols = min(n, 4)
    rows = int(np.ceil(n / cols))
    fig, axes = plt.subplots(rows, cols, figsize=(4.2 * cols, 3.8 * rows), squeeze=False)
    ax = axes[0, 0]
    ax.plot(case["source_full"][:, 0], case["source_full"][:, 1], "k-", lw=2)
    ax.plot(case["demo"][:, 0], case["demo"][:, 1], color="tab:red", lw=1)
    ax.set_title(f"{case['name']}: demonstration")
    for i, m in enumerate(methods, start=1):
        ax = axes.flat[i]
        res = run_method(m, case, seed, options.get(m), n_samples=n_samples)
        traj, std = res["trajectory"], res["std"]
        if std is not None and np.any(std > 0):
            draw_band(ax, traj, std)
        for s in res.get("samples", [])[:n_samples]:
            ax.plot(s[:, 0], s[:, 1], lw=0.6, alpha=0.8)
        ax.plot(traj[:, 0], traj[:, 1], color="tab:red", lw=1.2)
        ax.plot(case["target_full"][:, 0], case["target_full"][:, 1], "k-", lw=2)
        det = res["det_positive"]
        extra = f", det>0 {100 * det:.0f}%" if np.isfinite(det) else ""
        ax.set_title(f"{m}: rmse {res['keypoint_rmse']:.2g}{extra}", fontsize=9)
    for ax in axes.flat:
        ax.set_aspect("equal", adjustable="datalim")
        ax.tick_params(labelsize=7)
    for ax in list(axes.flat)[n:]:
        ax.set_visible(False)
    fig.tight_layout()
    return save_figure(fig, path)


def plot_all_cases(cases, outputs, results, methods, path: Path) -> Path:
    """Every method (rows) on every case (columns), with keypoint RMSE, seconds and det J > 0."""
    from ptcore.bench._report import pyplot, save_figure

    plt = pyplot()
    fig, axes = plt.subplots(len(methods), len(cases), figsize=(2.0 * len(cases), 2.0 * len(methods)), squeeze=False)
    for r, m in enumerate(methods):
        for c, case in enumerate(cases):
            ax = axes[r, c]
            traj = outputs[m][c]["trajectory"]
            ax.plot(case["target_full"][:, 0], case["target_full"][:, 1], "k-", lw=1.2)
            ax.plot(traj[:, 0], traj[:, 1], color="tab:red", lw=0.7)
            det = results[m]["det_positive"][c]
            info = f"{results[m]['keypoint_rmse'][c]:.1e} | {results[m]['seconds'][c]:.2f}s"
            if np.isfinite(det):
                info += f" | {100 * det:.0f}%"
            ax.set_title(info, fontsize=6)
            ax.set_xticks([])
            ax.set_yticks([])
            ax.set_aspect("equal", adjustable="datalim")
            if c == 0:
                ax.set_ylabel(m, fontsize=9)
    fig.suptitle("rows: methods; per case: keypoint RMSE | fit+transport s | det J > 0", fontsize=9)
    fig.tight_layout()
    return save_figure(fig, path)


# -------------------------------------------------------------------------------- CLI
def add_arguments(p):
    p.add_argument("--data", type=Path, default=None, help="reference data folder (default ../shared/reference-data)")
    p.add_argument("--methods", default=ALL_METHODS, help=f"comma list (default {ALL_METHODS})")
    p.add_argument("--cases", default=None, help="comma list of case indices (default all 10)")
    p.add_argument("--repeat", type=int, default=3, help="timed runs per case and method (median reported)")
    p.add_argument("--figure-case", type=int, default=0, help="case of the per-method comparison figure")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--out", type=Path, default=Path("out/bench/surfaces"), help="folder for figures and per-case values"
    )
    p.add_argument("--json", type=Path, default=None, help="write {medians, rank} as JSON")
    p.add_argument("--no-figures", action="store_true")


def run(args) -> int:
    from ptcore.bench._common import print_machine
    from ptcore.bench._report import default_reference_dir, fmt, markdown_table, summarize, write_json, write_trials

    data = args.data or default_reference_dir()
    cases = load_cases(data / "surfaces2d")
    if args.cases:
        try:
            idx = [int(v) for v in args.cases.split(",") if v.strip()]
            cases = [cases[i] for i in idx]
        except (ValueError, IndexError):
            raise ValueError(f"--cases: expected indices in 0..{len(cases) - 1}, got {args.cases!r}") from None
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    bad = [m for m in methods if m not in set(MAP_METHODS) | {"le", "kmp"}]
    if bad:
        raise ValueError(f"--methods: unknown {bad}; choose from {ALL_METHODS}")

    print_machine()
    print(f"surfaces: {len(cases)} cases, demo 200 points, curves 20 points, repeat {args.repeat}, seed {args.seed}")
    t0 = time.perf_counter()
    results, outputs = evaluate(cases, methods, args.repeat, args.seed)
    summary = summarize(results, higher_is_better=("det_positive",))

    print("\nmedians over the cases (Mann-Whitney rank):")
    print(
        markdown_table(
            methods,
            METRICS,
            lambda m, c: (
                f"{fmt(summary['medians'][m].get(c))} ({summary['rank'].get(c, {}).get(m, '-')})"
                if c in summary["medians"][m]
                else "n/a"
            ),
        )
    )
    print("\nper case, keypoint RMSE / seconds / det J > 0 fraction:")
    cols = [c["name"] for c in cases]
    print(
        markdown_table(
            methods,
            cols,
            lambda m, c: (
                f"{fmt(results[m]['keypoint_rmse'][cols.index(c)])} / {results[m]['seconds'][cols.index(c)]:.3f} / "
                + (
                    f"{results[m]['det_positive'][cols.index(c)]:.3f}"
                    if np.isfinite(results[m]["det_positive"][cols.index(c)])
                    else "n/a"
                )
            ),
        )
    )
    print(f"total {time.perf_counter() - t0:.1f} s")

    args.out.mkdir(parents=True, exist_ok=True)
    write_trials(args.out / "surfaces_cases.npz", results)
    if not args.no_figures:
        fc = min(max(args.figure_case, 0), len(cases) - 1)
        plot_comparison(cases[fc], methods, args.seed, {}, args.out / "surfaces_comparison.png")
        plot_all_cases(cases, outputs, results, methods, args.out / "surfaces_cases.png")
        print(f"figures and per-case values in {args.out}/")
    if args.json:
        write_json(args.json, summary)
        print(f"wrote {args.json}")
    return 0
