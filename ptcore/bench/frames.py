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
import io
import json
import pickle
import time
import zipfile
from pathlib import Path

import numpy as np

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
MAP_METHODS = ("gp", "svgp", "lwt", "enn", "affine")
LIBRARY_METHODS = ("gp_select", "gp_fused")
DEFAULT_METHODS = "gp,gp_select,gp_fused,lwt,affine,le,kmp,tpgmm,dmp"

# published file -> our method keys
_PUBLISHED_NAMES = {"GPT": "gp", "LA": "le", "DMP": "dmp"}
_PUBLISHED_METRICS = {
    "results_df": "frechet",
    "results_area": "area",
    "results_dtw": "dtw",
    "results_fde": "final_position",
    "results_fad": "final_angle",
}


# ----------------------------------------------------------------------------- data
def load_reach_target(path: Path) -> list[dict]:
    """-> one dict per demonstration: x (T, 2), A (2, 2, 2) start/goal axes, b (2, 2) origins."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: frames2d data not found (set --data or PT_REFERENCE_DATA)")
    with np.load(path, allow_pickle=False) as d:
        try:
            n = int(d["n_demos"])
            demos = [
                {
                    "x": d[f"x_{i}"].astype(np.float64),
                    "A": d[f"A_{i}"][0].astype(np.float64),
                    "b": d[f"b_{i}"][0].astype(np.float64),
                }
                for i in range(n)
            ]
        except KeyError as exc:
            raise ValueError(f"{path}: missing array {exc.args[0]!r}") from None
    for _i, demo in enumerate(demos):
        demo["final_local"] = np.linalg.solve(demo["A"][1], demo["x"][-1] - demo["b"][1])
        v = np.linalg.solve(demo["A"][1], demo["x"][-1] - demo["x"][-2])
        demo["final_angle"] = float(np.arctan2(v[1], v[0]))
    return demos


def frame_keypoints(A: np.ndarray, b: np.ndarray, per_frame: int = 5, size: float = 5.0) -> np.ndarray:
    """Keypoints of P frames (A (P, 2, 2), b (P, 2)) -> (P * per_frame, 2).

    1: the origin; 2: origin and one axis point (+y for the start frame, -y for the goal, as the
    paper's LE set); 3: origin, +x, +y; 5: origin and +-size along both axes."""
    offsets = {
        1: [[0, 0]],
        3: [[0, 0], [size, 0], [0, size]],
        5: [[0, 0], [0, size], [0, -size], [size, 0], [-size, 0]],
    }
    pts = []
    for j, (a, o) in enumerate(zip(A, b, strict=False)):
        if per_frame == 2:
            off = np.array([[0, 0], [0, size if j == 0 else -size]], dtype=np.float64)
        elif per_frame in offsets:
            off = np.array(offsets[per_frame], dtype=np.float64)
        else:
            raise ValueError(f"keypoints: per-frame count must be 1, 2, 3 or 5, got {per_frame}")
        pts.append(o + off @ a.T)
    return np.vstack(pts)


def random_frames(demos: list[dict], rng: np.random.Generator, offset: float = 20.0, magnitude: float = 0.5):
    """New (A, b) per demonstration: each frame rotated by U(-magnitude pi, magnitude pi) and moved
    by offset * N(0, 1) - offset / 2 per axis (the authors' generator)."""
    out = []
    for demo in demos:
        A, b = demo["A"].copy(), demo["b"].copy()
        for j in range(len(A)):
            shift = offset * rng.standard_normal(2) - offset / 2
            th = rng.uniform(-magnitude * np.pi, magnitude * np.pi)
            R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            A[j] = R @ A[j]
            b[j] = b[j] + shift
        out.append((A, b))
    return out


# --------------------------------------------------------------------- published results
class _NumpyOnlyUnpickler(pickle.Unpickler):
    """The published per-trial results of variable length are numpy object arrays (pickled lists of
    floats). Load them without running arbitrary code: only numpy's array rebuild is allowed."""

    _ALLOWED = {
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
    }

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def _read_npz_safely(path: Path) -> dict[str, np.ndarray]:
    out = {}
    with zipfile.ZipFile(path) as z:
        for member in z.namelist():
            raw = io.BytesIO(z.read(member))
            version = np.lib.format.read_magic(raw)
            read_header = (
                np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = read_header(raw)
            key = member[:-4] if member.endswith(".npy") else member
            if dtype.hasobject:
                arr = _NumpyOnlyUnpickler(raw).load()
            else:
                raw.seek(0)
                arr = np.lib.format.read_array(raw, allow_pickle=False)
            out[key] = np.asarray(arr) if not isinstance(arr, np.ndarray) else arr
    return out


def load_published(folder: Path) -> dict[str, dict[str, np.ndarray]]:
    """The paper's per-trial results -> results[method][metric] with our keys (gp = their GPT)."""
    results: dict[str, dict[str, np.ndarray]] = {}
    if not folder.is_dir():
        return results
    for path in sorted(folder.glob("*.npz")):
        ood = path.stem.endswith("_out_distribution")
        data = _read_npz_safely(path)
        names = [str(n) for n in np.atleast_1d(data.get("name", np.array([path.stem.split("_")[0].upper()])))]
        for key, metric in _PUBLISHED_METRICS.items():
            if key not in data:
                continue
            rows = data[key]
            rows = [
                np.asarray(r, dtype=np.float64).ravel() for r in (rows if rows.dtype == object else np.atleast_2d(rows))
            ]
            for name, row in zip(names, rows, strict=False):
                method = _published_key(name)
                results.setdefault(method, {})[("ood_" if ood else "") + metric] = row
    return results


def _published_key(name: str) -> str:
    if name in _PUBLISHED_NAMES:
        return _PUBLISHED_NAMES[name]
    for prefix, key in (("TP-GMM", "tpgmm"), ("HMM", "hmm")):
        if name.startswith(prefix):
            return f"{key}_{name[len(prefix) :].lstrip('_')}"
    return name.lower()


# -------------------------------------------------------------------------- methods
def _map_rollout(method, options, scale, seed):
    from ptcore import PolicyTransport

    def rollout(src: dict, frames, per_frame, size):
        A, b = frames
        tp = PolicyTransport(method=method, scale=scale, rotation=True, seed=seed, **options)
        tp.fit(frame_keypoints(src["A"], src["b"], per_frame, size), frame_keypoints(A, b, per_frame, size))
        return tp.predict(src["x"])

    return rollout


def _reshape_rollout(cls, options):
    def rollout(src: dict, frames, per_frame, size):
        A, b = frames
        model = cls(**options).fit(
            frame_keypoints(src["A"], src["b"], 2, size), frame_keypoints(A, b, 2, size), src["x"]
        )
        return model.trajectory_

    return rollout


def _dmp_rollout(options):
    from ptcore.baselines import DMP

    def rollout(src: dict, frames, per_frame, size):
        A, b = frames
        x = src["x"]
        start = A[0] @ np.linalg.solve(src["A"][0], x[0] - src["b"][0]) + b[0]
        goal = A[1] @ np.linalg.solve(src["A"][1], x[-1] - src["b"][1]) + b[1]
        return DMP(**options).fit(x).rollout(start, goal, len(x))

    return rollout


def _goal_carry_rollout(src: dict, frames, per_frame, size):
    """The source demonstration moved rigidly with its goal frame: what a transport that fits the goal
    frame's keypoints exactly carries to the end. Its final position and angle errors are the
    single-demonstration floor of a draw of sources and frames (the recorded demos end at different
    points and angles of their goal frames), against which a map's end metrics are read."""
    A, b = frames
    local = np.linalg.solve(src["A"][1], (src["x"] - src["b"][1]).T).T
    return local @ A[1].T + b[1]


def single_demo_methods(methods, map_options, scale, seed):
    from ptcore.baselines import LaplacianEditing, ReshapedKMP

    table = {}
    for m in methods:
        if m in MAP_METHODS:
            table[m] = _map_rollout(m, map_options.get(m, {}), scale, seed)
        elif m == "le":
            table[m] = _reshape_rollout(LaplacianEditing, {"graph": "chain", **map_options.get("le", {})})
        elif m == "kmp":
            table[m] = _reshape_rollout(ReshapedKMP, map_options.get("kmp", {}))
        elif m == "dmp":
            table[m] = _dmp_rollout(map_options.get("dmp", {}))
        elif m == "carry":
            table[m] = _goal_carry_rollout
    return table


# ------------------------------------------------------------------ library methods
class LibraryMethods:
    """``gp_select`` and ``gp_fused`` for target index k: the library is the other demos (with their
    recorded frames); gp_select transports the source ranked first by :func:`ptcore.library.rank_sources`
    ordered by each source's leave-one-out error inside the library (:func:`ptcore.library.leave_one_out_errors`:
    where its end lands when transported to the other library demos' frames; never the target's),
    gp_fused fuses the ``k_fused`` best (:func:`ptcore.library.fuse`). k_fused=None chooses it per
    library by leave-one-out inside the library (never looking at the target demonstration): each
    library demo in turn is the target of the others, and the k with the smallest mean error
    (phase-matched distance + final position error in the goal frame) is taken; when that is all of
    the inner library (7), all 8 are fused."""

    def __init__(self, demos, per_frame, size, gp_options, scale, seed, k_fused=None, align="time"):
        self.demos, self.per_frame, self.size = demos, per_frame, size
        self.options = dict(gp_options or {})
        self.scale, self.seed, self.align = scale, seed, align
        self.k_fused = k_fused
        self.chosen_k: dict[int, int] = {}
        self.loo_error: dict[int, list] = {}
        self.source_errors: dict[tuple, np.ndarray] = {}

    def _kp(self, A, b):
        return frame_keypoints(A, b, self.per_frame, self.size)

    def _rank(self, library, frames, by_library_error: bool = False):
        from ptcore.library import leave_one_out_errors, rank_sources

        A, b = frames
        opts = {"scale": self.scale, **self.options}
        srcs = [
            {"keypoints": self._kp(self.demos[j]["A"], self.demos[j]["b"]), "positions": self.demos[j]["x"]}
            for j in library
        ]
        errors = None
        if by_library_error:
            key = tuple(library)
            if key not in self.source_errors:
                self.source_errors[key] = leave_one_out_errors(srcs, map_options=opts, seed=self.seed)
            errors = self.source_errors[key]
        return rank_sources(
            srcs,
            self._kp(A, b),
            top_k=0,
            map_options=opts,
            names=[str(j) for j in library],
            seed=self.seed,
            source_error=errors,
        )

    def _fused(self, ranking, k):
        from ptcore.library import fuse

        sets = [ranking.transports[i][1] for i in ranking.order[:k]]
        return fuse(sets, align=self.align, fit_policy=False).positions

    def choose_k(self, exclude: int) -> int:
        from ptcore import metrics

        if self.k_fused is not None:
            return self.k_fused
        if exclude in self.chosen_k:
            return self.chosen_k[exclude]
        library = [j for j in range(len(self.demos)) if j != exclude]
        ks = list(range(1, len(library)))  # 1 .. size of the inner library
        err = np.zeros(len(ks))
        for j in library:
            ref = self.demos[j]
            frames = (ref["A"], ref["b"])
            ranking = self._rank([i for i in library if i != j], frames)
            for n, k in enumerate(ks):
                traj = self._fused(ranking, k)
                grid = np.linspace(0, 1, len(traj))
                refx = np.column_stack(
                    [np.interp(grid, np.linspace(0, 1, len(ref["x"])), ref["x"][:, a]) for a in range(2)]
                )
                err[n] += np.mean(np.linalg.norm(traj - refx, axis=1)) + metrics.final_position_error(
                    traj, ref["final_local"], *frames
                )
        self.loo_error[exclude] = (err / len(library)).tolist()
        best = ks[int(np.argmin(err))]
        # "all of the inner library" carries over as all of the library
        self.chosen_k[exclude] = len(library) if best == ks[-1] else best
        return self.chosen_k[exclude]

    def trajectories(self, target: int, frames) -> dict[str, np.ndarray]:
        """target: index of the demonstration whose frames these are (left out of the library)."""
        library = [j for j in range(len(self.demos)) if j != target]
        ranking = self._rank(library, frames)
        selected = self._rank(library, frames, by_library_error=True)
        k = self.choose_k(target)
        return {"gp_select": selected.transports[selected.best][1].positions, "gp_fused": self._fused(ranking, k)}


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
    from ptcore.baselines import TPGMM

    map_options = map_options or {}
    n = len(demos)
    single = single_demo_methods(methods, map_options, scale, seed)
    library = None
    lib_methods = [m for m in LIBRARY_METHODS if m in methods]
    if lib_methods:
        library = LibraryMethods(demos, per_frame, size, map_options.get("gp", {}), scale, seed, k_fused)
    results: dict[str, dict[str, list]] = {}
    seconds: dict[str, float] = {}

    def add(method, scores):
        per = results.setdefault(method, {})
        for k, v in scores.items():
            per.setdefault(k, []).append(v)

    def timed(method, fn):
        t0 = time.perf_counter()
        value = fn()
        seconds[method] = seconds.get(method, 0.0) + time.perf_counter() - t0
        return value

    rng_src = np.random.default_rng([seed, 0])
    sources = rng_src.integers(0, n, size=repetitions)
    for rep, src in enumerate(sources):
        for k in range(n):
            if k == src:
                continue
            frames = (demos[k]["A"], demos[k]["b"])
            for m, rollout in single.items():
                traj = timed(m, functools.partial(rollout, demos[src], frames, per_frame, size))
                add(m, _scores(traj, demos[k], frames, with_curves=True))
        if progress:
            progress(f"in distribution: repetition {rep + 1}/{repetitions}")
    if library is not None:
        for k in range(n):
            frames = (demos[k]["A"], demos[k]["b"])
            t0 = time.perf_counter()
            trajs = library.trajectories(k, frames)
            for m in lib_methods:
                seconds[m] = seconds.get(m, 0.0) + (time.perf_counter() - t0) / len(lib_methods)
                add(m, _scores(trajs[m], demos[k], frames, with_curves=True))
    if "tpgmm" in methods:
        for mm in m_values:
            rng = np.random.default_rng([seed, 1, mm])
            for _ in range(repetitions):
                train = np.sort(rng.choice(n, size=mm, replace=False))
                model = timed(
                    f"tpgmm_{mm}",
                    functools.partial(
                        TPGMM(n_components=gmm_components).fit,
                        [demos[i]["x"] for i in train],
                        [(demos[i]["A"], demos[i]["b"]) for i in train],
                    ),
                )
                for k in sorted(set(range(n)) - set(train)):
                    frames = (demos[k]["A"], demos[k]["b"])
                    traj = _gmm_trajectory(model, demos[k], frames, gmm_mode)
                    add(f"tpgmm_{mm}", _scores(traj, demos[k], frames, with_curves=True))
    if ood:
        rng = np.random.default_rng([seed, 2])
        full = None
        if "tpgmm" in methods:
            full = TPGMM(n_components=gmm_components).fit([d["x"] for d in demos], [(d["A"], d["b"]) for d in demos])
        for rep in range(repetitions):
            new = random_frames(demos, rng)
            src = int(rng.integers(0, n))
            for k in range(n):
                for m, rollout in single.items():
                    traj = rollout(demos[src], new[k], per_frame, size)
                    s = _scores(traj, demos[k], new[k], with_curves=False)
                    add(m, {"ood_" + key: v for key, v in s.items()})
                if library is not None:
                    trajs = library.trajectories(k, new[k])
                    for m in lib_methods:
                        s = _scores(trajs[m], demos[k], new[k], with_curves=False)
                        add(m, {"ood_" + key: v for key, v in s.items()})
                if full is not None:
                    traj = _gmm_trajectory(full, demos[k], new[k], gmm_mode)
                    s = _scores(traj, demos[k], new[k], with_curves=False)
                    add(f"tpgmm_{n}", {"ood_" + key: v for key, v in s.items()})
            if progress:
                progress(f"out of distribution: repetition {rep + 1}/{repetitions}")
    arrays = {m: {k: np.asarray(v, dtype=np.float64) for k, v in per.items()} for m, per in results.items()}
    if info is not None and library is not None:
        info["fused_k"] = dict(library.chosen_k) if k_fused is None else {j: k_fused for j in range(n)}
        info["loo_error"] = dict(library.loo_error)
    return arrays, seconds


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
    from ptcore.bench._report import (
        box_plots,
        default_reference_dir,
        fmt,
        markdown_table,
        summarize,
        write_json,
        write_trials,
    )

    data = args.data or default_reference_dir()
    demos = load_reach_target(data / "frames2d" / "reach_target.npz")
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
    return 0
