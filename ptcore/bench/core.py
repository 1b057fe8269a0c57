"""``pt bench core``: fit + transport time of the transportation map on the paper's data.

Cases: the real-robot cleaning set (400 gridded keypoints, 263 labels with velocities,
orientations, stiffness and damping; every target surface) and the ten 2-D ``surfaces2d`` cases
(demo resampled to 200 points, curves to 20). Each timing is the median of ``--repeat`` runs,
each a cold fit; the cleaning cases are timed a second time warm-started
(:mod:`ptcore.maps._warm_start`), after an untimed fit on the previous target of the same
source, as a batch's next pair. ptcore runs its small dense algebra on one BLAS thread; ``--compare-threads``
also times the same work with the BLAS pool left at its default size, in the same run.
``--profile`` prints where the cleaning cases' time goes: the affine map and frame, the start of
the likelihood search, the search (its evaluations and milliseconds each beside the LAPACK floor
of one evaluation, a Cholesky factorisation and the inverse from it), the factorisation, the
invertibility check and the transport.
"""

from __future__ import annotations

import json
import os
import time
from pathlib import Path

import numpy as np
from scipy.linalg.lapack import dpotrf, dpotri

from ptcore._threads import blas_guard, single_threaded
from ptcore.bench._common import machine_info, median_time, print_machine
from ptcore.maps._source_inputs import SOURCE_INPUTS
from ptcore.maps._warm_start import SHARED_DISTANCES, WARM_STARTS

NAME = "core"
HELP = "fit + transport time of the transportation map (cleaning 400 keypoints, surfaces2d)"


def add_arguments(p):
    p.add_argument("--data", type=Path, default=None, help="reference data folder (default ../shared/reference-data)")
    p.add_argument("--method", default="gp", help="transport method (default gp)")
    p.add_argument("--repeat", type=int, default=7, help="timed runs per case (median reported)")
    p.add_argument("--compare-threads", action="store_true", help="also time with the default BLAS thread count")
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    p.add_argument(
        "--profile", action="store_true", help="also print where the time of the cleaning cases goes, stage by stage"
    )


def default_reference_dir() -> Path:
    env = os.environ.get("PT_REFERENCE_DATA")
    if env:
        return Path(env)
    repo = Path(__file__).resolve().parents[2]
    return repo.parent / "shared" / "reference-data"


def cleaning_cases(data: Path):
    src = np.load(data / "robot/cleaning/source.npz")
    x, q, s = src["demo_position"], src["demo_quaternion"], src["source_points"]
    v = np.gradient(x, axis=0) * 20.0  # 20 Hz recording
    stiffness = np.diag([600.0, 600.0, 200.0])
    damping = 2.0 * np.sqrt(stiffness)
    for path in sorted((data / "robot/cleaning").glob("target_*.npz")):
        tgt = np.load(path)
        yield (
            path.stem,
            s,
            tgt["target_points"],
            dict(positions=x, velocities=v, orientations=q, stiffness=stiffness, damping=damping),
            (tgt["rollout_position"], tgt["rollout_quaternion"]),
        )  # quaternions x, y, z, w


def surface_cases(data: Path):
    from ptcore.curves import resample_by_arc_length

    for path in sorted((data / "surfaces2d").glob("example*.npz"), key=lambda p: int(p.stem[7:])):
        d = np.load(path)
        demo = resample_by_arc_length(d["demo"], 200)
        s = resample_by_arc_length(d["source_surface"], 20)
        t = resample_by_arc_length(d["target_surface"], 20)
        yield path.stem, s, t, dict(positions=demo, velocities=np.gradient(demo, axis=0)), None


def forget_warm_starts() -> None:
    """Empty the process's warm starts, shared distances and source inputs: the next fit is a cold one."""
    WARM_STARTS.clear()
    SHARED_DISTANCES.clear()
    SOURCE_INPUTS.clear()


def run_case(method, s, t, labels, repeat, warm_from=None):
    """(median seconds, map, result) of fit + transport, each run cold; with ``warm_from`` (another
    target of the same source) each timed fit is warm-started after an untimed fit on it, as in a
    batch (``warm_start=True``, what the pipeline's map cache fits with)."""
    from ptcore import PolicyTransport

    options = {"warm_start": True} if warm_from is not None and method in ("gp", "auto") else {}

    def prepare():
        forget_warm_starts()
        if warm_from is not None:
            PolicyTransport(method=method, **options).fit(s, warm_from)

    def work():
        tp = PolicyTransport(method=method, **options).fit(s, t)
        return tp, tp.transport(**labels)

    times = []
    for _ in range(repeat + 1):  # the first run untimed (imports, caches)
        prepare()
        t0 = time.perf_counter()
        work()
        times.append(time.perf_counter() - t0)
    prepare()
    tp, out = work()
    return float(np.median(times[1:])), tp, out


def lapack_floor_seconds(n: int, repeat: int = 15) -> float:
    """Median seconds of one Cholesky factorisation and one inverse from it (dpotrf + dpotri) of an
    n x n SPD matrix: what one evaluation of the exact GP's likelihood and gradient cannot go below."""
    x = np.random.default_rng(0).normal(size=(n, 3))
    K = np.asfortranarray(np.exp(-0.5 * np.sum((x[:, None] - x[None]) ** 2, axis=-1)) + 1e-6 * np.eye(n))

    def once():
        L, _ = dpotrf(K, lower=1, clean=1)
        dpotri(L, lower=1, overwrite_c=1)

    with single_threaded():
        return median_time(once, repeat=repeat)[0]


def print_profile(console, method, cases, repeat) -> list[dict]:
    """Stage by stage medians of the fit + transport of each case (the exact GP's ``fit_seconds_``)."""
    from rich.table import Table

    from ptcore import PolicyTransport

    table = Table(title=f"cleaning: where the time goes (method={method}, median of {repeat}, 1 BLAS thread, cold)")
    stages = ("affine + frame", "start", "search", "factor", "constraint", "transport", "total")
    for col in ("case", *stages, "evaluations", "ms / evaluation", "LAPACK floor / evaluation [ms]"):
        table.add_column(col, justify="right")
    rows = []
    for name, s, t, labels, _ in cases:
        runs = []
        for _ in range(repeat):
            forget_warm_starts()
            t0 = time.perf_counter()
            tp = PolicyTransport(method=method).fit(s, t)
            t1 = time.perf_counter()
            tp.transport(**labels)
            t2 = time.perf_counter()
            fit = dict(getattr(tp.residual_, "fit_seconds_", {}))
            fit["affine + frame"] = (t1 - t0) - sum(fit.values())
            fit.update(transport=t2 - t1, total=t2 - t0, evaluations=getattr(tp.residual_, "n_evaluations_", 0))
            runs.append(fit)
        row = {k: float(np.median([r.get(k, 0.0) for r in runs])) for k in (*stages, "evaluations")}
        row["ms_per_evaluation"] = 1e3 * row["search"] / max(row["evaluations"], 1)
        row["lapack_floor_ms"] = 1e3 * lapack_floor_seconds(len(s))
        rows.append({"case": name, **row})
        table.add_row(
            name,
            *[f"{row[k]:.4f}" for k in stages],
            f"{row['evaluations']:.0f}",
            f"{row['ms_per_evaluation']:.2f}",
            f"{row['lapack_floor_ms']:.2f}",
        )
    console.print(table)
    return rows


def run(args) -> int:
    from rich.console import Console
    from rich.table import Table

    console = Console(width=max(Console().width, 150))
    data = args.data or default_reference_dir()
    if not data.is_dir():
        raise FileNotFoundError(f"{data}: reference data not found (pass --data)")
    print_machine(console)
    results = {"machine": machine_info(), "method": args.method, "cases": []}
    modes = [("1 BLAS thread", lambda: blas_guard(True))]
    if args.compare_threads:
        modes.append(("default BLAS threads", lambda: blas_guard(False)))

    for group, cases in (("cleaning", list(cleaning_cases(data))), ("surfaces2d", surface_cases(data))):
        table = Table(title=f"{group}: fit + transport, method={args.method}, median of {args.repeat}, cold")
        warm_col = group == "cleaning"
        for col in (
            "case",
            "N",
            "M",
            *[f"seconds ({m})" for m, _ in modes],
            *(["warm-started (1 BLAS thread)"] if warm_col else []),
            "keypoint RMSE",
            "det J>0",
            "mean std",
            "dist to rollout",
            "angle to rollout [deg]",
        ):
            table.add_column(col, justify="right")
        for name, s, t, labels, rollout in cases:
            row = {"group": group, "case": name, "n_keypoints": len(s), "n_labels": len(labels["positions"])}
            timings = []
            for mode, ctx in modes:
                with ctx():
                    seconds, tp, out = run_case(args.method, s, t, labels, args.repeat)
                timings.append(seconds)
                row[f"seconds[{mode}]"] = seconds
            row["seconds"] = timings[0]
            if warm_col:  # after the previous target of the same source, as a batch's next pair
                previous = cases[[c[0] for c in cases].index(name) - 1][2]
                with blas_guard(True):
                    row["seconds_warm_started"] = run_case(args.method, s, t, labels, args.repeat, previous)[0]
                timings.append(row["seconds_warm_started"])
            row["keypoint_rmse"] = tp.keypoint_rmse
            row["det_positive"] = out.det_positive_fraction
            row["mean_position_std"] = float(out.position_std.mean())
            dist = angle = ""
            if rollout is not None:
                from ptcore.bench.robot import quat_angle_deg

                rollout_pos, rollout_quat = rollout
                row["mean_distance_to_rollout"] = float(np.mean(np.linalg.norm(out.positions - rollout_pos, axis=1)))
                row["median_angle_to_rollout_deg"] = float(np.median(quat_angle_deg(out.orientations, rollout_quat)))
                dist = f"{row['mean_distance_to_rollout']:.4f}"
                angle = f"{row['median_angle_to_rollout_deg']:.2f}"
            results["cases"].append(row)
            table.add_row(
                name,
                str(len(s)),
                str(len(labels["positions"])),
                *[f"{x:.4f}" for x in timings],
                f"{tp.keypoint_rmse:.2e}",
                f"{out.det_positive_fraction:.3f}",
                f"{row['mean_position_std']:.2e}",
                dist,
                angle,
            )
        console.print(table)
        group_rows = [r for r in results["cases"] if r["group"] == group]
        console.print(f"{group}: median seconds over cases {np.median([r['seconds'] for r in group_rows]):.4f}")
        if args.profile and group == "cleaning":
            with blas_guard(True):
                results["profile"] = print_profile(console, args.method, cleaning_cases(data), args.repeat)
    if args.json:
        from ptcore.io import atomic_write_text

        atomic_write_text(args.json, json.dumps(results, indent=2))
        console.print(f"wrote {args.json}")
    return 0
