#!/usr/bin/env python
"""Variants of the library methods on the frames benchmark (what docs/benchmarks.md reports as tried).

    PYTHONPATH=. .venv/bin/python scripts/frames_library_variants.py [--repetitions 4]

For each target demo k the library is the other 8 (as in ``pt bench frames``); all 8 maps are
fitted (``rank_sources(top_k=0)``). Selection variants choose one transported demo, fusion
variants combine all 8. In distribution: the 9 target frame pairs (exactly the benchmark's 9
trials); out of distribution: ``--repetitions`` x 9 new frame pairs drawn like the benchmark's
(its first repetitions; the benchmark runs 20). Prints the medians per variant. About 20 s.
"""

from __future__ import annotations

import argparse

import numpy as np

from ptcore.affine import AffineMap
from ptcore.bench import frames as F
from ptcore.bench._report import default_reference_dir
from ptcore.library import _dtw_path, fuse, leave_one_out_errors, rank_sources

COLUMNS = ["frechet", "area", "dtw", "final_position", "final_angle", "ood_final_position", "ood_final_angle"]


def resample(x: np.ndarray, n: int) -> np.ndarray:
    g, p = np.linspace(0, 1, n), np.linspace(0, 1, len(x))
    return np.column_stack([np.interp(g, p, x[:, a]) for a in range(x.shape[1])])


def dba(sets, rounds: int = 3):
    """Fusion with every set re-timed by DTW onto the current fused mean, ``rounds`` times."""
    f = fuse(sets, fit_policy=False)
    for _ in range(rounds):
        phases = []
        for s in sets:
            ph = _dtw_path(np.asarray(s.positions), f.positions) / (len(f.positions) - 1)
            ph = np.maximum.accumulate(ph + 1e-9 * np.arange(len(ph)))
            phases.append((ph - ph[0]) / max(ph[-1] - ph[0], 1e-12))
        f = fuse(sets, phases=phases, fit_policy=False)
    return f


class Variants:
    def __init__(self, demos):
        self.demos = demos
        self.loo: dict[tuple, np.ndarray] = {}

    def kp(self, A, b):
        return F.frame_keypoints(A, b, 5, 5.0)

    def sources(self, lib):
        return [
            {"keypoints": self.kp(self.demos[j]["A"], self.demos[j]["b"]), "positions": self.demos[j]["x"]} for j in lib
        ]

    def __call__(self, target: int, frames) -> dict[str, np.ndarray]:
        lib = [j for j in range(len(self.demos)) if j != target]
        srcs = self.sources(lib)
        Tk = self.kp(*frames)
        r = rank_sources(srcs, Tk, top_k=0, map_options={"scale": False})
        tr = {c.index: r.transports[c.index][1] for c in r.candidates}  # index into lib
        score = {c.index: c.score for c in r.candidates}
        if tuple(lib) not in self.loo:
            self.loo[tuple(lib)] = leave_one_out_errors(srcs, map_options={"scale": False})
        loo = self.loo[tuple(lib)]

        def goal_residual(i):
            S = srcs[i]["keypoints"]
            g = AffineMap(rotation=True, scale=False).fit(S, Tk)
            return float(np.sqrt(np.mean(np.sum((g(S)[5:] - Tk[5:]) ** 2, 1))))  # the goal frame's 5 keypoints

        gr = {i: goal_residual(i) for i in tr}
        out = {
            "select: map score (before)": tr[r.best].positions,
            "select: leave-one-out end error (now)": tr[min(tr, key=lambda i: loo[i])].positions,
            "select: leave-one-out end error + map score": tr[min(tr, key=lambda i: loo[i] + score[i])].positions,
            "select: goal frame's gamma residual": tr[min(tr, key=lambda i: gr[i])].positions,
            "select: goal frame's gamma residual + map score": tr[min(tr, key=lambda i: gr[i] + score[i])].positions,
        }
        sets = [tr[i] for i in r.order]
        f = fuse(sets, fit_policy=False)
        out["fuse: product of Gaussians, normalised time (kept)"] = f.positions
        out["fuse: DTW onto the best"] = fuse(sets, align="dtw", fit_policy=False).positions
        out["fuse: DTW onto the fused mean, 3 rounds"] = dba(sets).positions
        Xs = np.stack([a["positions"] for a in f.aligned])
        V = np.stack([a["position_std"] for a in f.aligned]) ** 2
        total = (V + Xs.var(0)).sum(2)  # one precision per label, over the axes
        w = (1 / total) / (1 / total).sum(0)
        out["fuse: product of Gaussians, one weight per label"] = (w[..., None] * Xs).sum(0)
        out["fuse: uniform mean"] = Xs.mean(0)
        out["fuse: median per phase"] = np.median(Xs, 0)
        lw = 1.0 / np.array([loo[i] for i in r.order]) ** 2
        out["fuse: mean weighted by 1/leave-one-out error^2"] = (lw[:, None, None] * Xs).sum(0) / lw.sum()
        return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--repetitions", type=int, default=4)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    demos = F.load_reach_target(default_reference_dir() / "frames2d" / "reach_target.npz")
    n = len(demos)
    run = Variants(demos)
    res: dict[str, dict[str, list]] = {}

    def add(name, values):
        for k, v in values.items():
            res.setdefault(name, {}).setdefault(k, []).append(v)

    for k in range(n):
        frames = (demos[k]["A"], demos[k]["b"])
        for name, traj in run(k, frames).items():
            add(name, F._scores(traj, demos[k], frames, True))
    rng = np.random.default_rng([args.seed, 2])
    for _ in range(args.repetitions):
        new = F.random_frames(demos, rng)
        rng.integers(0, n)  # the benchmark draws a source here: keep its frames
        for k in range(n):
            for name, traj in run(k, new[k]).items():
                add(name, {"ood_" + key: v for key, v in F._scores(traj, demos[k], new[k], False).items()})
    print("| variant | " + " | ".join(COLUMNS) + " |\n|---|" + "---|" * len(COLUMNS))
    for name, per in res.items():
        print(f"| {name} | " + " | ".join(f"{np.median(per[c]):.4g}" for c in COLUMNS) + " |")


if __name__ == "__main__":
    main()
