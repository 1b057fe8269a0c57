"""``pt bench frames``: the paper's multiple-reference-frame comparison (Sec. 2-D simulations).

Data: ``frames2d/reach_target.npz``, 9 reaching demonstrations, each with a start and a goal frame.

In distribution (the paper's protocol, 20 repetitions): the single-demonstration methods (our maps,
LE, reshaped KMP, DMP) take one random demonstration and transport it to each of the 8 other
recorded frame pairs; TP-GMM (``tpgmm_<m>``) is trained on m random demonstrations and tested on the
other 9 - m. Metrics against the demonstration recorded in that frame pair: Frechet distance, area
between the curves, DTW (similaritymeasures), final position error in the goal frame, final
approach-angle error. Out of distribution: every frame of the 9 demonstrations is rotated by
U(-pi/2, pi/2) and shifted by N(-10, 20^2) per axis (as the authors' script), one random source demo
is transported to all 9 new frame pairs (TP-GMM trained on all 9, ``tpgmm_9``), and the final
position and angle are compared with the demonstration of that index, in its goal frame.

Keypoints: the map methods see ``--keypoints`` points per frame (default 5: the origin and the
points at +-size along both axes, mapped by A_i, b_i), LE and KMP 2 per frame (the origin and one
axis point), as the paper did ("the redundancy of extracted points led to ambiguity in the
assignment"). Methods are ranked by one-sided Mann-Whitney U tests (p < 0.05), the paper's way,
and the medians are printed beside the paper's own per-trial results
(``frames2d/published_results``).
"""

from __future__ import annotations

import functools
import json
import time
from pathlib import Path

import numpy as np

# the data and the methods, importable from here as before
from ptcore.bench._frames_data import _read_npz_safely as _read_npz_safely
from ptcore.bench._frames_data import frame_keypoints, load_published, load_reach_target, random_frames
from ptcore.bench._frames_methods import LIBRARY_METHODS, MAP_METHODS, LibraryMethods, single_demo_methods

NAME = "frames"
HELP = "multi-reference-frame comparison (paper protocol, Mann-Whitney ranking, published results side by side)"

METRICS_IN = ["frechet", "area", "dtw", "final_position", "final_angle"]
METRICS_OOD = ["ood_final_position", "ood_final_angle"]
TITLES = {
    "frechet": "Frechet",
    "area": "area between curves",
    "dtw": "DTW",
    "final_position": "final position",
    "final_angle": "final angle [rad]",
    "ood_final_position": "final position (o.o.d.)",
    "ood_final_angle": "final angle [rad] (o.o.d.)",
}
DEFAULT_METHODS = "gp,gp_select,gp_fused,lwt,affine,le,kmp,tpgmm,dmp"


def _scores(traj: np.ndarray, ref: dict, frames, with_curves: bool) -> dict[str, float]:
    from ptcore import metrics

    A, b = frames
    out = {
        "final_position": metrics.final_position_error(traj, ref["final_local"], A[1], b[1]),
        "final_angle": metrics.final_angle_error(traj, ref["final_angle"], A[1], lag=4),
    }
    if with_curves:
        out["frechet"] = metrics.frechet(ref["x"], traj)
        out["area"] = metrics.area(ref["x"], traj)
        out["dtw"] = metrics.dtw(ref["x"], traj)
    return out


def _gmm_trajectory(model, ref: dict, frames, mode: str) -> np.ndarray:
    """TP-GMM output for frame pair ``frames``: the GMR mean ("gmr"), or the paper's execution
    ("tracking"): a spring-damper tracking it from the reference demonstration's start, carried to
    the new start frame."""
    A, b = frames
    n = len(ref["x"])
    if mode == "gmr":
        return model.reproduce(A, b, n_points=n)[0]
    start = A[0] @ np.linalg.solve(ref["A"][0], ref["x"][0] - ref["b"][0]) + b[0]
    return model.rollout(A, b, start, n_points=n)


def evaluate(
    demos: list[dict],
    methods: list[str],
    repetitions: int = 20,
    m_values=(5, 6, 7),
    seed: int = 0,
    per_frame: int = 5,
    size: float = 5.0,
    map_options: dict | None = None,
    scale: bool = False,
    ood: bool = True,
    gmm_components: int = 6,
    gmm_mode: str = "tracking",
    progress=None,
    k_fused: int | None = None,
    info: dict | None = None,
):
    """Run the protocol -> (results[method][metric] per-trial arrays, seconds per method).

    gp_select / gp_fused (library methods) have one in-distribution trial per target frame pair
    (9: the library of the other 8 demos is fixed, so repetitions would repeat the same values)
    and one per new frame pair out of distribution (the library again excludes that index).
    ``info`` (a dict) receives the fused k chosen per left-out demo."""
    map_options = map_options or {}
    n = len(demos)
    single = single_demo_methods(methods, map_options, scale, seed)
    library = None
    lib_methods = [m for m in LIBRARY_METHODS if m in methods]
    if lib_methods:
        library = LibraryMethods(demos, per_frame, size, map_options.get("gp", {}), scale, seed, k_fused)
    trials = _Trials()
    _in_distribution(trials, demos, single, repetitions, seed, per_frame, size, progress)
    if library is not None:
        _library_in_distribution(trials, demos, library, lib_methods)
    if "tpgmm" in methods:
        _tpgmm_in_distribution(trials, demos, m_values, repetitions, seed, gmm_components, gmm_mode)
    if ood:
        tpgmm = _tpgmm_fit(demos, gmm_components) if "tpgmm" in methods else None
        rollouts = (single, library, lib_methods, tpgmm, gmm_mode)
        _out_of_distribution(trials, demos, rollouts, repetitions, seed, per_frame, size, progress)
    arrays = {m: {k: np.asarray(v, dtype=np.float64) for k, v in per.items()} for m, per in trials.results.items()}
    if info is not None and library is not None:
        info["fused_k"] = dict(library.chosen_k) if k_fused is None else {j: k_fused for j in range(n)}
        info["loo_error"] = dict(library.loo_error)
    return arrays, trials.seconds


class _Trials:
    """The per-trial scores of every method (``results[method][metric]``, lists) and its seconds."""

    def __init__(self):
        self.results: dict[str, dict[str, list]] = {}
        self.seconds: dict[str, float] = {}

    def add(self, method, scores):
        per = self.results.setdefault(method, {})
        for k, v in scores.items():
            per.setdefault(k, []).append(v)

    def add_ood(self, method, scores):
        self.add(method, {"ood_" + key: v for key, v in scores.items()})

    def timed(self, method, fn):
        t0 = time.perf_counter()
        value = fn()
        self.seconds[method] = self.seconds.get(method, 0.0) + time.perf_counter() - t0
        return value


def _in_distribution(trials: _Trials, demos, single, repetitions, seed, per_frame, size, progress) -> None:
    """The single-demonstration methods: a random source demo transported to each other recorded frame pair."""
    n = len(demos)
    rng_src = np.random.default_rng([seed, 0])
    sources = rng_src.integers(0, n, size=repetitions)
    for rep, src in enumerate(sources):
        for k in range(n):
            if k == src:
                continue
            frames = (demos[k]["A"], demos[k]["b"])
            for m, rollout in single.items():
                traj = trials.timed(m, functools.partial(rollout, demos[src], frames, per_frame, size))
                trials.add(m, _scores(traj, demos[k], frames, with_curves=True))
        if progress:
            progress(f"in distribution: repetition {rep + 1}/{repetitions}")


def _library_in_distribution(trials: _Trials, demos, library: LibraryMethods, lib_methods) -> None:
    """gp_select / gp_fused: one trial per recorded frame pair, the library being the other demos."""
    for k in range(len(demos)):
        frames = (demos[k]["A"], demos[k]["b"])
        t0 = time.perf_counter()
        trajs = library.trajectories(k, frames)
        for m in lib_methods:
            trials.seconds[m] = trials.seconds.get(m, 0.0) + (time.perf_counter() - t0) / len(lib_methods)
            trials.add(m, _scores(trajs[m], demos[k], frames, with_curves=True))


def _tpgmm_fit(demos, gmm_components: int, train=None):
    from ptcore.baselines import TPGMM

    train = range(len(demos)) if train is None else train
    return TPGMM(n_components=gmm_components).fit(
        [demos[i]["x"] for i in train], [(demos[i]["A"], demos[i]["b"]) for i in train]
    )


def _tpgmm_in_distribution(trials: _Trials, demos, m_values, repetitions, seed, gmm_components, gmm_mode) -> None:
    """TP-GMM trained on m random demonstrations (``tpgmm_<m>``), tested on the other n - m."""
    n = len(demos)
    for mm in m_values:
        rng = np.random.default_rng([seed, 1, mm])
        for _ in range(repetitions):
            train = np.sort(rng.choice(n, size=mm, replace=False))
            model = trials.timed(f"tpgmm_{mm}", functools.partial(_tpgmm_fit, demos, gmm_components, train))
            for k in sorted(set(range(n)) - set(train)):
                frames = (demos[k]["A"], demos[k]["b"])
                traj = _gmm_trajectory(model, demos[k], frames, gmm_mode)
                trials.add(f"tpgmm_{mm}", _scores(traj, demos[k], frames, with_curves=True))


def _out_of_distribution(trials: _Trials, demos, rollouts, repetitions, seed, per_frame, size, progress) -> None:
    """Every frame randomly moved: one random source demo (or the library, or TP-GMM on all demos) carried to
    each new frame pair, its end compared with the demonstration of that index in its goal frame."""
    single, library, lib_methods, tpgmm, gmm_mode = rollouts
    n = len(demos)
    rng = np.random.default_rng([seed, 2])
    for rep in range(repetitions):
        new = random_frames(demos, rng)
        src = int(rng.integers(0, n))
        for k in range(n):
            for m, rollout in single.items():
                traj = rollout(demos[src], new[k], per_frame, size)
                trials.add_ood(m, _scores(traj, demos[k], new[k], with_curves=False))
            if library is not None:
                trajs = library.trajectories(k, new[k])
                for m in lib_methods:
                    trials.add_ood(m, _scores(trajs[m], demos[k], new[k], with_curves=False))
            if tpgmm is not None:
                traj = _gmm_trajectory(tpgmm, demos[k], new[k], gmm_mode)
                trials.add_ood(f"tpgmm_{n}", _scores(traj, demos[k], new[k], with_curves=False))
        if progress:
            progress(f"out of distribution: repetition {rep + 1}/{repetitions}")


# ---------------------------------------------------------------------------- figures
def plot_examples(demos, path: Path, per_frame: int, size: float, seed: int, map_options: dict, scale: bool):
    """The paper's qualitative figure for GP transport: the central demonstration transported to
    every recorded frame pair (top) and to random frame pairs (bottom), with 2-sigma bands."""
    from ptcore import PolicyTransport
    from ptcore.bench._report import pyplot, save_figure

    plt = pyplot()
    src = len(demos) // 2
    new = random_frames(demos, np.random.default_rng([seed, 3]))
    fig, axes = plt.subplots(1, 2, figsize=(13, 6))
    for ax, frames_list, title in (
        (axes[0], [(d["A"], d["b"]) for d in demos], "recorded frame pairs"),
        (axes[1], new, "random frame pairs (o.o.d.)"),
    ):
        for k, (A, b) in enumerate(frames_list):
            kt = frame_keypoints(A, b, per_frame, size)
            tp = PolicyTransport(method="gp", scale=scale, seed=seed, **map_options.get("gp", {}))
            tp.fit(frame_keypoints(demos[src]["A"], demos[src]["b"], per_frame, size), kt)
            mean, std = tp.predict(demos[src]["x"], return_std=True)
            ax.fill_between(
                mean[:, 0], mean[:, 1] - 2 * std[:, 1], mean[:, 1] + 2 * std[:, 1], color="orange", alpha=0.25, lw=0
            )
            ax.fill_betweenx(
                mean[:, 1], mean[:, 0] - 2 * std[:, 0], mean[:, 0] + 2 * std[:, 0], color="orange", alpha=0.25, lw=0
            )
            ax.plot(mean[:, 0], mean[:, 1], color="deeppink", lw=1.5)
            if frames_list is not new:
                ax.plot(demos[k]["x"][:, 0], demos[k]["x"][:, 1], "k--", lw=0.8)
            for j, color in ((0, "gold" if k == src else "green"), (1, "tab:blue")):
                o, a = b[j], A[j]
                ax.plot([o[0], o[0] + size * a[0, 0]], [o[1], o[1] + size * a[1, 0]], color=color, lw=3)
                ax.plot([o[0], o[0] + size * a[0, 1]], [o[1], o[1] + size * a[1, 1]], color=color, lw=3, alpha=0.5)
            ax.plot(kt[:, 0], kt[:, 1], "b*", ms=4)
        ax.set_title(f"GP transport of demo {src}: {title}")
        ax.set_aspect("equal")
    return save_figure(fig, path)


# -------------------------------------------------------------------------------- CLI
def add_arguments(p):
    p.add_argument("--data", type=Path, default=None, help="reference data folder (default ../shared/reference-data)")
    p.add_argument("--repetitions", type=int, default=20, help="random repetitions (paper: 20)")
    p.add_argument(
        "--methods",
        default=DEFAULT_METHODS,
        help=f"comma list from gp,svgp,lwt,enn,affine,le,kmp,tpgmm,dmp,carry (carry: the source demo moved "
        f"rigidly with its goal frame, the floor of the end metrics; default {DEFAULT_METHODS})",
    )
    p.add_argument("--m", default="5,6,7", help="TP-GMM training-set sizes (default 5,6,7)")
    p.add_argument("--keypoints", type=int, default=5, choices=(1, 2, 3, 5), help="keypoints per frame for the maps")
    p.add_argument("--size", type=float, default=5.0, help="distance of the axis keypoints from the frame origin")
    p.add_argument("--scale", action="store_true", help="fit an isotropic scale in gamma")
    p.add_argument("--gp-options", default="{}", help="JSON options of the gp residual, e.g. '{\"lengthscale\": 20}'")
    p.add_argument("--components", type=int, default=6, help="TP-GMM components")
    p.add_argument(
        "--tpgmm-rollout",
        choices=("tracking", "gmr"),
        default="tracking",
        help="TP-GMM output: the paper's execution, a spring-damper tracking the GMR reference "
        "(default), or the GMR mean itself",
    )
    p.add_argument("--no-ood", action="store_true", help="skip the out-of-distribution part")
    p.add_argument(
        "--fused-k",
        type=int,
        default=None,
        help="gp_fused: fuse this many of the best-ranked sources (default: chosen by leave-one-out "
        "inside the library)",
    )
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", type=Path, default=Path("out/bench/frames"), help="folder for figures and per-trial values")
    p.add_argument("--json", type=Path, default=None, help="write {medians, rank} as JSON")
    p.add_argument("--no-figures", action="store_true")


def run(args) -> int:
    from ptcore.bench._common import print_machine
    from ptcore.bench._report import default_reference_dir, summarize

    data = args.data or default_reference_dir()
    demos = load_reach_target(data / "frames2d" / "reach_target.npz")
    methods, gp_options, m_values = _checked_arguments(args, demos)

    print_machine()
    print(
        f"frames: {len(demos)} demonstrations, {args.repetitions} repetitions, seed {args.seed}, "
        f"{args.keypoints} keypoints/frame for the maps (2 for le/kmp), scale={args.scale}, gp options {gp_options}, "
        f"TP-GMM {args.components} components, rollout {args.tpgmm_rollout}"
    )
    t0 = time.perf_counter()
    info: dict = {}
    results, seconds = evaluate(
        demos,
        methods,
        args.repetitions,
        m_values,
        args.seed,
        args.keypoints,
        args.size,
        {"gp": gp_options},
        args.scale,
        not args.no_ood,
        args.components,
        args.tpgmm_rollout,
        progress=None,
        k_fused=args.fused_k,
        info=info,
    )
    summary = summarize(results)
    published = load_published(data / "frames2d" / "published_results")
    _print_tables(results, summary, published)
    if info.get("fused_k"):
        print(
            "\ngp_fused: k chosen by leave-one-out inside each library (left-out demo: k): "
            + ", ".join(f"{j}: {k}" for j, k in sorted(info["fused_k"].items()))
        )
    print(
        "\nseconds per method (all in-distribution fits and rollouts): "
        + ", ".join(f"{m} {s:.1f}" for m, s in seconds.items())
    )
    print(f"total {time.perf_counter() - t0:.1f} s")
    _write_outputs(args, demos, results, summary, gp_options)
    return 0


def _checked_arguments(args, demos) -> tuple[list[str], dict, list[int]]:
    """(methods, gp options, TP-GMM training-set sizes) from the command line, or a one-line ValueError."""
    methods = [m.strip() for m in args.methods.split(",") if m.strip()]
    known = set(MAP_METHODS) | set(LIBRARY_METHODS) | {"le", "kmp", "tpgmm", "dmp", "carry"}
    bad = [m for m in methods if m not in known]
    if bad:
        raise ValueError(f"--methods: unknown {bad}; choose from {sorted(known)}")
    try:
        gp_options = json.loads(args.gp_options)
    except json.JSONDecodeError as exc:
        raise ValueError(f"--gp-options: not JSON ({exc})") from None
    m_values = [int(v) for v in args.m.split(",") if v.strip()]
    if any(not 1 <= v < len(demos) for v in m_values):
        raise ValueError(f"--m: training-set sizes must be in [1, {len(demos) - 1}]")
    if args.repetitions < 1:
        raise ValueError("--repetitions: must be >= 1")
    if args.fused_k is not None and not 1 <= args.fused_k <= len(demos) - 1:
        raise ValueError(f"--fused-k: must be in [1, {len(demos) - 1}]")
    return methods, gp_options, m_values


def _print_tables(results, summary, published) -> None:
    """Our medians and ranks beside the published ones, our gp among the published baselines, and every
    method of ours among every published one (when a library method ran)."""
    from ptcore.bench._report import fmt, markdown_table, summarize

    pub_summary = summarize(published) if published else {"medians": {}, "rank": {}}
    order = [m for m in results] + [m for m in published if m not in results]
    cols = METRICS_IN + METRICS_OOD

    def cell(method, metric):
        ours = summary["medians"].get(method, {}).get(metric)
        theirs = pub_summary["medians"].get(method, {}).get(metric)
        r = summary["rank"].get(metric, {}).get(method)
        left = f"{fmt(ours)} ({r})" if ours is not None else "-"
        return f"{left} / {fmt(theirs)}"

    print("\nmedians, ours (Mann-Whitney rank among ours) / published:")
    print(markdown_table(order, cols, cell))
    print("\nrank within the published results (their methods only):")
    print(markdown_table(list(published), cols, lambda m, c: str(pub_summary["rank"].get(c, {}).get(m, "-"))))
    if published and "gp" in results:
        # the paper's figure with our GP in place of theirs: our per-trial gp against their baselines
        mixed = {"gp (ours)": results["gp"], **{m: v for m, v in published.items() if m != "gp"}}
        mixed_summary = summarize(mixed)
        print("\nrank of our gp among the published baselines (their per-trial results):")
        print(
            markdown_table(
                list(mixed),
                cols,
                lambda m, c: f"{mixed_summary['rank'][c][m]}" if m in mixed_summary["rank"].get(c, {}) else "-",
            )
        )
    if published and any(m in results for m in LIBRARY_METHODS):
        # every method of ours against every published one (their GPT as "published gp")
        everyone = {**results, **{f"published {m}": v for m, v in published.items()}}
        everyone_summary = summarize(everyone)
        print("\nrank among all methods, ours and the published per-trial results:")
        print(
            markdown_table(
                list(everyone),
                cols,
                lambda m, c: (
                    f"{fmt(everyone_summary['medians'][m].get(c))} ({everyone_summary['rank'][c][m]})"
                    if m in everyone_summary["rank"].get(c, {})
                    else "-"
                ),
            )
        )


def _write_outputs(args, demos, results, summary, gp_options) -> None:
    """The per-trial values, the box plots and the examples figure under ``--out``, the summary as ``--json``."""
    from ptcore.bench._report import box_plots, write_json, write_trials

    args.out.mkdir(parents=True, exist_ok=True)
    write_trials(args.out / "frames_trials.npz", results)
    if not args.no_figures:
        box_plots(
            results,
            METRICS_IN,
            TITLES,
            summary["rank"],
            args.out / "frames_box_in_distribution.png",
            "in distribution (rank on top)",
        )
        if not args.no_ood:
            box_plots(
                results, METRICS_OOD, TITLES, summary["rank"], args.out / "frames_box_ood.png", "out of distribution"
            )
        plot_examples(
            demos,
            args.out / "frames_examples.png",
            args.keypoints,
            args.size,
            args.seed,
            {"gp": gp_options},
            args.scale,
        )
        print(f"figures and per-trial values in {args.out}/")
    if args.json:
        write_json(args.json, summary)
        print(f"wrote {args.json}")
