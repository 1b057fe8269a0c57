"""``pt bench suggest``: uncertainty-driven keypoint selection on the real data, against random and
uniform choices (docs/selection.md).

Per case (the real cleaning targets' 400-point grids, the ten 2-D surfaces resampled to 100 points
by arc length, the dressing arm's tag centres and cube corners): start from ``n0`` well-spread
keypoints (:func:`ptcore.maps.selection.farthest_points`), add the others in an order:

- ``suggest``: :meth:`PolicyTransport.suggest_keypoints` (criterion ``position``) of the map fitted on
  the ``n0`` start points, its hyperparameters fixed for the whole order;
- ``suggest-reopt``: the same, the map re-fitted (hyperparameters re-optimised) on the keypoints so far
  each time their number doubles (the rule docs/selection.md gives);
- ``suggest-gamma``: as ``suggest-reopt``, with gamma's uncertainty in the criterion
  (``gamma_uncertainty=True``: gamma's parameters as the GP's linear mean, :mod:`ptcore.maps.gamma_basis`);
- ``uniform``: farthest-point order (every prefix spread evenly over the keypoints);
- ``random``: seeded permutations after the start points (``--seeds``; medians over them).

Each prefix of n keypoints is scored against the transport with all of them, by the max over the
demonstration's labels of the position error and by the mean transported std, in two ways:
``refit`` (the map fitted on the n keypoints as a user fits it: its own hyperparameters and gamma)
and ``fixed`` (the full set's gamma, frame and hyperparameters, conditioned on the n keypoints: the
GP posterior that the selection reasons about); also ``own_gamma`` (the full set's hyperparameters,
the subset's gamma) and ``full_hyper`` (the map fitted on the subset with the full set's
hyperparameters: with ``--gamma-fit gls`` its gamma is the GLS estimate given them; with Kabsch it
is ``own_gamma``). "n to 1 mm": the smallest n from which the error stays at or below ``--tol`` for
every larger n evaluated.

``--gamma-fit gls``: every map, the subsets' and the full set's, with ``gamma_fit="gls"``
(:mod:`ptcore.maps.gamma_gls`).

``--timing``: median time of choosing 50 of the 400 cleaning grid nodes for the 263 labels (both criteria, and
``position`` with gamma's uncertainty). ``--orders``: which orders to run (default all).
"""

from __future__ import annotations

import copy
import json
import os
import time
import warnings
from pathlib import Path

import numpy as np

NAME = "suggest"
HELP = "keypoint suggestion vs random and uniform choices on the real data (keypoints to reach 1 mm; figure)"

FAMILIES = ("cleaning", "surfaces2d", "dressing")
ORDERS = ("suggest", "suggest-reopt", "suggest-gamma", "uniform", "random")
MODES = ("fixed", "own_gamma", "full_hyper", "refit", "refit_near")
GAMMA_FITS = ("kabsch", "gls")


def add_arguments(p):
    p.add_argument("--data", type=Path, default=None, help="reference data folder (default ../shared/reference-data)")
    p.add_argument("--families", default=",".join(FAMILIES), help=f"comma list of {', '.join(FAMILIES)}")
    p.add_argument("--seeds", type=int, default=5, help="random orders per case")
    p.add_argument("--tol", type=float, default=1e-3, help="position error to reach, metres (default 1 mm)")
    p.add_argument("--orders", default=",".join(ORDERS), help=f"comma list of {', '.join(ORDERS)}")
    p.add_argument(
        "--gamma-fit",
        default="kabsch",
        choices=GAMMA_FITS,
        help="the map's gamma in every fit, the subsets' and the full set's (the gp option gamma_fit; default kabsch)",
    )
    p.add_argument("--timing", action="store_true", help="also time 50 of 400 candidates for 263 labels")
    p.add_argument("--repeat", type=int, default=21, help="timed runs (median reported)")
    p.add_argument("--out", type=Path, default=Path("out/bench/suggest"), help="folder for the figures and the JSON")
    p.add_argument("--overwrite", action="store_true", help="replace existing outputs in --out")


# ----------------------------------------------------------------------------- cases
def cleaning_cases(data: Path) -> list[dict]:
    folder = Path(data) / "robot" / "cleaning"
    src = np.load(folder / "source.npz")
    cases = []
    for path in sorted(folder.glob("target_*.npz")):
        T = np.load(path)["target_points"]
        cases.append(
            {
                "family": "cleaning",
                "name": f"cleaning {path.stem[7:]}",
                "source": src["source_points"],
                "target": T,
                "labels": src["demo_position"],
                "n0": 16,
                "options": {"method": "gp"},
            }
        )
    return cases


def surface_cases(data: Path, n_curve: int = 100) -> list[dict]:
    from ptcore.bench.surfaces import load_cases

    cases = []
    for c in load_cases(Path(data) / "surfaces2d", n_curve=n_curve):
        cases.append(
            {
                "family": "surfaces2d",
                "name": c["name"],
                "source": c["source"],
                "target": c["target"],
                "labels": c["demo"],
                "n0": 16,
                "options": {"method": "gp"},
            }
        )
    return cases


def dressing_cases(data: Path) -> list[dict]:
    """The dressing targets: per tag its centre and the 8 corners of a 5 cm cube; the start is the
    tag centres (one per tag), the candidates the corners; the task's map options."""
    from ptcore.bench.robot import load_case, n_targets
    from ptcore.tasks import get_task

    opts = dict(get_task("dressing").map.options)
    cases = []
    for k in range(n_targets(data, "dressing")):
        S, T, X, _, _, _, groups = load_case(data, "dressing", k, "default", True)
        centres = np.array([groups.index(g) for g in dict.fromkeys(groups)])  # each tag's first keypoint: its centre
        cases.append(
            {
                "family": "dressing",
                "name": f"dressing {k}",
                "source": S,
                "target": T,
                "labels": X,
                "n0": len(centres),
                "start": centres,
                "options": {"method": "gp", **opts},
            }
        )
    return cases


# ----------------------------------------------------------------------------- scoring
def _fit(case, idx):
    from ptcore import PolicyTransport

    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return PolicyTransport(**case["options"]).fit(case["source"][idx], case["target"][idx])


def _conditioned(full, S, T, idx, X, affine=None, own_gls=False):
    """Positions and std at X of the full map's plain GP (its frame, hyperparameters and, unless
    ``affine`` is given, its gamma) conditioned on the keypoints idx only. ``own_gls``: gamma is the
    subset's GLS estimate given the full map's kernel and noise (from the subset's Kabsch gamma)."""
    from ptcore.affine import AffineMap
    from ptcore.maps.gamma_gls import gls_affine
    from ptcore.maps.selection import exact_gp

    affine = full.affine_ if affine is None else affine
    model = copy.copy(exact_gp(full.residual_))
    if own_gls:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            kabsch = AffineMap(rotation=full.rotation_used_, scale=full.scale)
            full_k, affine = kabsch.fit(S, T), copy.copy(kabsch).fit(S[idx], T[idx])
        # the kernel was fitted in the frame of the full set's Kabsch gamma; the full map's frame has
        # followed its GLS step since: take it back (x -> M^-1 (x - b) + a undoes x -> M (x - a) + b)
        back = np.linalg.inv(full.affine_.A_ @ np.linalg.inv(full_k.A_))
        model.frame_ = model.frame_.moved((back, full.affine_.target_mean_, full_k.target_mean_))
        g = affine(S[idx])
        chol, _ = model._factor(model.frame_.training_inputs(g), np.zeros_like(g))
        new = gls_affine(affine, chol, model.x_scale_, S[idx], T[idx])
        # the frame follows gamma's change (a similarity): the same normalised inputs, the same kernel matrix
        model.frame_ = model.frame_.moved((new.A_ @ np.linalg.inv(affine.A_), affine.target_mean_, new.target_mean_))
        affine = new
    g = affine(S[idx])
    u = model.frame_.training_inputs(g)
    model.train_u_ = u
    model.chol_, model.alpha_ = model._factor(u, (T[idx] - g) / model.y_scale_)
    model.constrained_, model.steps_ = False, None  # the GP's posterior, without the invertibility steps
    gx = affine(X)
    mean, std = model.predict(gx, return_std=True)
    return gx + mean, std[:, 0]


def reoptimised_order(case, start, gamma_uncertainty: bool = False) -> np.ndarray:
    """The suggested order with the map re-fitted (hyperparameters re-optimised) each time the set doubles."""
    S, X = case["source"], case["labels"]
    n = len(S)
    chosen = list(start)
    while len(chosen) < n:
        left = np.setdiff1d(np.arange(n), chosen)
        step = min(len(chosen), len(left))
        tp = _fit(case, np.array(chosen))
        sug = tp.suggest_keypoints(S[left], step, along=X, gamma_uncertainty=gamma_uncertainty)
        chosen += list(left[sug.order])
    return np.array(chosen)


def orders_for(case, seeds: int, names=ORDERS) -> dict[str, list[np.ndarray]]:
    from ptcore.maps.selection import farthest_points

    S, X = case["source"], case["labels"]
    n = len(S)
    start = np.asarray(case.get("start", farthest_points(S, case["n0"])[: case["n0"]]))
    rest = np.setdiff1d(np.arange(n), start)
    tp0 = _fit(case, start)
    sug = tp0.suggest_keypoints(S[rest], len(rest), along=X)
    out = {"suggest": [np.r_[start, rest[sug.order]]]}
    if "suggest-reopt" in names:
        out["suggest-reopt"] = [reoptimised_order(case, start)]
    if "suggest-gamma" in names:
        out["suggest-gamma"] = [reoptimised_order(case, start, gamma_uncertainty=True)]
    if "start" in case:  # given start points: the rest spread by farthest points from them
        fps = list(start)
        dist = np.min(np.sum((S[:, None] - S[start][None]) ** 2, axis=2), axis=1)
        while len(fps) < n:
            j = int(np.argmax(np.where(np.isin(np.arange(n), fps), -1.0, dist)))
            fps.append(j)
            dist = np.minimum(dist, np.sum((S - S[j]) ** 2, axis=1))
        out["uniform"] = [np.array(fps)]
    else:
        out["uniform"] = [farthest_points(S, n)]
    out["random"] = [np.r_[start, np.random.default_rng(s).permutation(rest)] for s in range(seeds)]
    out = {k: v for k, v in out.items() if k in names}
    out["_expected_std"] = sug.query_std.mean(axis=1)  # the mean over the labels, as the transported std is shown
    return out


def n_grid(n0: int, n: int) -> np.ndarray:
    """Prefix sizes evaluated: every size up to 64 keypoints, then steps of 4 up to 128 and of 16."""
    small = np.arange(n0, min(n, 64) + 1)
    mid = np.arange(68, min(n, 128) + 1, 4)
    big = np.arange(144, n + 1, 16)
    return np.unique(np.r_[small, mid, big, n]).astype(int)


def tolerance(case, tol: float) -> float:
    """The error to reach in the case's units: ``tol`` metres, or for the unitless 2-D drawings the same
    fraction of the source curve's extent as ``tol`` is of the cleaning grid's (0.44 m diagonal)."""
    if case["family"] != "surfaces2d":
        return tol
    S = case["source"]
    return tol * float(np.linalg.norm(S.max(0) - S.min(0))) / CLEANING_EXTENT


CLEANING_EXTENT = 0.44  # m, bounding-box diagonal of the real cleaning grid (source.npz)


def evaluate_case(case, seeds: int, tol: float = 1e-3, names=ORDERS) -> dict:
    S, T, X = case["source"], case["target"], case["labels"]
    n = len(S)
    gls = case["options"].get("gamma_fit", "kabsch") == "gls"
    full = _fit(case, np.arange(n))
    full_out = full.transport(X)
    ref_refit = full_out.positions
    near = ~full_out.far_from_keypoints  # labels within the keypoints' RMS radius of one (the wiping, not the approach)
    ref_fixed, _ = _conditioned(full, S, T, np.arange(n), X)
    orders = orders_for(case, seeds, names)
    expected = orders.pop("_expected_std")
    grid = n_grid(case["n0"], n)
    tol = tolerance(case, tol)
    res = {
        "name": case["name"],
        "family": case["family"],
        "n": grid.tolist(),
        "n_keypoints": n,
        "n_labels": len(X),
        "n_near_labels": int(near.sum()),
        "tol": tol,
        "expected_std": expected[grid - case["n0"]].tolist(),
        "curves": {},
    }
    for name, runs in orders.items():
        per = {
            "refit_error": [],
            "refit_near_error": [],
            "refit_std": [],
            "fixed_error": [],
            "fixed_std": [],
            "own_gamma_error": [],
            "full_hyper_error": [],
        }
        for order in runs:
            cur = {k: [] for k in per}
            for m in grid:
                idx = order[:m]
                tp = _fit(case, idx)
                out = tp.transport(X)
                err = np.linalg.norm(out.positions - ref_refit, axis=1)
                cur["refit_error"].append(float(err.max()))
                cur["refit_near_error"].append(float(err[near].max(initial=0.0)))
                cur["refit_std"].append(float(out.position_std[:, 0].mean()))
                pos, std = _conditioned(full, S, T, idx, X)
                cur["fixed_error"].append(float(np.linalg.norm(pos - ref_fixed, axis=1).max()))
                cur["fixed_std"].append(float(std.mean()))
                pos, _ = _conditioned(full, S, T, idx, X, affine=tp.affine_)
                cur["own_gamma_error"].append(float(np.linalg.norm(pos - ref_fixed, axis=1).max()))
                if gls:  # the subset's own gamma given the full set's hyperparameters
                    pos, _ = _conditioned(full, S, T, idx, X, own_gls=True)
                cur["full_hyper_error"].append(float(np.linalg.norm(pos - ref_fixed, axis=1).max()))
            for k in per:
                per[k].append(cur[k])
        res["curves"][name] = {k: np.median(np.array(v), axis=0).tolist() for k, v in per.items()}
        res["curves"][name]["runs"] = len(runs)
        res["curves"][name]["reach_runs"] = {
            mode: [reach(grid, np.array(v), tol) for v in per[f"{mode}_error"]] for mode in MODES
        }
    return res


def reach(grid, error, tol) -> int | None:
    """Smallest n from which the error stays <= tol for every larger n of the grid (None: never)."""
    ok = np.asarray(error) <= tol
    bad = np.flatnonzero(~ok)
    first = 0 if not len(bad) else bad[-1] + 1
    return int(grid[first]) if first < len(grid) else None


def reach_of(res, name, mode) -> float | None:
    """Keypoints to reach the tolerance: the order's (the median over random orders)."""
    values = res["curves"][name]["reach_runs"][mode]
    if any(v is None for v in values):
        vals = [res["n_keypoints"] if v is None else v for v in values]
        return float(np.median(vals)) if np.median(vals) < res["n_keypoints"] else None
    return float(np.median(values))


# ----------------------------------------------------------------------------- timing
def time_selection(data: Path, repeat: int) -> dict:
    from ptcore import PolicyTransport
    from ptcore.bench._common import median_time
    from ptcore.maps.selection import farthest_points

    case = cleaning_cases(data)[0]
    S, T, X = case["source"], case["target"], case["labels"]
    start = farthest_points(S, 16)
    tp = PolicyTransport(method="gp").fit(S[start], T[start])
    out = {}
    variants = {"position": ("position", False), "jacobian": ("jacobian", False), "position+gamma": ("position", True)}
    for name, (criterion, gamma) in variants.items():
        med, times = median_time(
            lambda c=criterion, g=gamma: tp.suggest_keypoints(S, 50, along=X, criterion=c, gamma_uncertainty=g),
            repeat=repeat,
        )
        out[name] = {"median_ms": 1e3 * med, "min_ms": 1e3 * min(times), "max_ms": 1e3 * max(times)}
    return out


# ----------------------------------------------------------------------------- figure
def plot_family(results: list[dict], path: Path, tol: float) -> None:
    # matplotlib is heavy: only the figure needs it
    import matplotlib

    matplotlib.use("Agg")
    # matplotlib is heavy: only the figure needs it
    import matplotlib.pyplot as plt

    colours = {
        "suggest": "tab:red",
        "suggest-reopt": "tab:orange",
        "suggest-gamma": "tab:green",
        "uniform": "tab:blue",
        "random": "tab:gray",
    }
    cols = len(results)
    fig, axes = plt.subplots(5, cols, figsize=(3.2 * cols, 13.5), squeeze=False, sharex="col")
    for j, res in enumerate(results):
        n = np.array(res["n"])
        for name, curve in res["curves"].items():
            axes[0, j].semilogy(
                n, np.maximum(1e3 * np.array(curve["refit_error"]), 1e-4), color=colours[name], label=name
            )
            axes[1, j].semilogy(n, np.maximum(1e3 * np.array(curve["refit_near_error"]), 1e-4), color=colours[name])
            axes[2, j].semilogy(
                n, np.maximum(1e3 * np.array(curve["fixed_error"]), 1e-4), color=colours[name], label=name
            )
            axes[3, j].semilogy(n, np.maximum(1e3 * np.array(curve["own_gamma_error"]), 1e-4), color=colours[name])
            axes[4, j].plot(n, 1e3 * np.array(curve["refit_std"]), color=colours[name], label=name)
        axes[4, j].plot(n, 1e3 * np.array(res["expected_std"]), "k--", lw=1, label="expected mean std (suggest)")
        for i in (0, 1, 2, 3):
            axes[i, j].axhline(1e3 * res["tol"], color="k", lw=0.6)
        axes[0, j].set_title(res["name"], fontsize=9)
        axes[4, j].set_xlabel("keypoints")
    unit = "units/1000" if results[0]["family"] == "surfaces2d" else "mm"
    axes[0, 0].set_ylabel(f"max error, all labels [{unit}]\n(map refitted per subset)")
    axes[1, 0].set_ylabel(f"max error, labels near keypoints [{unit}]\n(map refitted per subset)")
    axes[2, 0].set_ylabel(f"max error [{unit}]\n(full set's hyperparameters)")
    axes[3, 0].set_ylabel(f"max error [{unit}]\n(full set's hyperparameters,\nthe subset's gamma)")
    axes[4, 0].set_ylabel(f"mean transported std [{unit}]\n(map refitted per subset)")
    axes[0, 0].legend(fontsize=7)
    axes[4, 0].legend(fontsize=6)
    fig.tight_layout()
    fig.savefig(path, dpi=90 if cols <= 4 else 60)
    plt.close(fig)


# ----------------------------------------------------------------------------- run
def run(args) -> int:
    from ptcore.bench._common import machine_info, print_load, print_machine
    from ptcore.bench._report import default_reference_dir
    from ptcore.io import OutputGuard

    data = args.data or default_reference_dir()
    families = [f.strip() for f in args.families.split(",") if f.strip()]
    for f in families:
        if f not in FAMILIES:
            raise ValueError(f"--families: unknown family {f!r}; choose from {', '.join(FAMILIES)}")
    names = [o.strip() for o in args.orders.split(",") if o.strip()]
    for o in names:
        if o not in ORDERS:
            raise ValueError(f"--orders: unknown order {o!r}; choose from {', '.join(ORDERS)}")
    if args.seeds < 1:
        raise ValueError(f"--seeds: expected an integer >= 1, got {args.seeds}")
    if not args.tol > 0:
        raise ValueError(f"--tol: expected a positive number of metres, got {args.tol}")
    guard = OutputGuard(overwrite=args.overwrite)
    guard.check_folder(args.out, "--out")
    figures = {f: args.out / f"suggest_{f}.png" for f in families}
    for p in [*figures.values(), args.out / "suggest.json"]:
        guard.check(p, option="--out")
    print_machine()
    load_before = print_load("before")
    timing = time_selection(data, args.repeat) if args.timing else None
    if timing:
        for c, t in timing.items():
            print(
                f"choose 50 of 400 for 263 labels, {c}: median {t['median_ms']:.1f} ms "
                f"(min {t['min_ms']:.1f}, max {t['max_ms']:.1f}, {args.repeat} runs)"
            )
    loaders = {"cleaning": cleaning_cases, "surfaces2d": surface_cases, "dressing": dressing_cases}
    results = {}
    t0 = time.perf_counter()
    for fam in families:
        results[fam] = []
        for case in loaders[fam](data):
            if args.gamma_fit != "kabsch":
                case["options"] = {**case["options"], "gamma_fit": args.gamma_fit}
            t1 = time.perf_counter()
            results[fam].append(evaluate_case(case, args.seeds, args.tol, names))
            print(f"  {case['name']}: {time.perf_counter() - t1:.1f} s", flush=True)
    load_after = print_load("after")
    lines = [
        f"keypoints to reach {1e3 * args.tol:g} mm max error against all keypoints (gamma_fit={args.gamma_fit}): "
        "fixed (the full set's gamma and hyperparameters) / own gamma (the subset's gamma, the full set's "
        "hyperparameters) / full hyper (the map fitted on the subset with the full set's hyperparameters: "
        "its gamma by gamma_fit given them) / refit (the map "
        f"fitted on the subset) / refit, labels near the keypoints; random: median of {args.seeds}; "
        "- : not even with all",
        "",
        "| case | keypoints | start | " + " | ".join(names) + " |",
        "|" + "---|" * (3 + len(names)),
    ]
    for fam in families:
        for res in results[fam]:
            cells = []
            for name in names:
                r = [reach_of(res, name, mode) for mode in MODES]
                cells.append(" / ".join("-" if v is None else f"{v:g}" for v in r))
            lines.append(f"| {res['name']} | {res['n_keypoints']} | {res['n'][0]} | " + " | ".join(cells) + " |")
    print("\n".join(lines))
    os.makedirs(args.out, exist_ok=True)
    for fam in families:
        with guard.file(figures[fam], suffix=".png") as tmp:
            plot_family(results[fam], tmp, args.tol)
    payload = {
        "machine": machine_info(),
        "load_before": load_before,
        "load_after": load_after,
        "tol": args.tol,
        "gamma_fit": args.gamma_fit,
        "seconds": time.perf_counter() - t0,
        "timing": timing,
        "results": results,
        "table": lines,
    }
    with guard.file(args.out / "suggest.json") as tmp:
        Path(tmp).write_text(json.dumps(payload, indent=1))
    print(f"figures and JSON in {args.out}/")
    return 0
