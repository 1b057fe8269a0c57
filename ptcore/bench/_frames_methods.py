"""The methods ``pt bench frames`` compares: the single-demonstration rollouts (our maps, LE, reshaped
KMP, DMP, the goal-frame carry) and the library methods (``gp_select``, ``gp_fused``) over the other
demonstrations."""

from __future__ import annotations

import numpy as np

from ptcore.bench._frames_data import frame_keypoints

MAP_METHODS = ("gp", "svgp", "lwt", "enn", "affine")
LIBRARY_METHODS = ("gp_select", "gp_fused")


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
