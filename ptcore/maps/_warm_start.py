"""Warm starts of the exact GP's hyperparameter search from the optima of recent fits.

A batch transports one demonstration to many scenes: each pair fits a map on the same source
keypoints, and in the keypoints' normalised principal frame (:mod:`ptcore.maps._frame`) the inputs
gamma(S) of every pair are the same points (gamma is a similarity: the frame takes out its
rotation, scale and shift), up to the sign of each principal axis. Only the residuals differ, so the
previous pair's optimum is a start a few L-BFGS steps from this pair's. It is used only where it is
the better start: the search begins from whichever of it and the coarse isotropic search has the
lower likelihood, so a scene whose residual is unlike the last one's starts as a cold fit would.
The optimum found from it equals the cold fit's within the optimiser's tolerance (the tests bound
the difference in the transported labels). Per process, the last few input sets (``SIZE``), keyed
also by the options that shape the search; the same data fitted again starts where it started the
first time (identical inputs and residuals give identical numbers).
"""

from __future__ import annotations

import threading

import numpy as np

from ptcore.kernels import SEKernel

SIZE = 8
DISTANCE_SETS = 2  # the per-axis squared distances of this many input sets (3.8 MB each at 400 keypoints in 3-D)
MAX_SHARED_BYTES = 32 * 2**20  # larger sets (above ~1,150 keypoints in 3-D) are not kept between fits
_INPUT_TOL = 1e-9  # normalised units: the same keypoints up to the rounding of gamma and the frame


class WarmStarts:
    """The starts and optima (theta) of the last :data:`SIZE` fits, by (options, inputs up to axis
    signs, residuals)."""

    def __init__(self, size: int = SIZE):
        self.size = size
        self._entries: list[tuple[tuple, np.ndarray, np.ndarray, np.ndarray | None, np.ndarray]] = []
        self._lock = threading.Lock()
        self.hits = 0

    @staticmethod
    def _same_inputs(u: np.ndarray, v: np.ndarray) -> bool:
        if u.shape != v.shape:
            return False
        signs = np.where(np.einsum("nj,nj->j", u, v) < 0, -1.0, 1.0)
        return bool(np.max(np.abs(u - v * signs), initial=0.0) <= _INPUT_TOL)

    def find(self, key: tuple, u: np.ndarray, z: np.ndarray) -> tuple[bool, np.ndarray | None]:
        """(found, start): the stored optimum for these options and inputs; for the same residuals
        too, the start that fit took (None: its own cold start), so that it repeats; (False, None)
        where nothing is stored."""
        with self._lock:
            for k, v, w, start, theta in reversed(self._entries):
                if k == key and self._same_inputs(u, v):
                    if w.shape == z.shape and np.array_equal(w, z):
                        return True, None if start is None else start.copy()
                    self.hits += 1
                    return True, theta.copy()
        return False, None

    def add(self, key: tuple, u: np.ndarray, z: np.ndarray, start: np.ndarray | None, theta: np.ndarray) -> None:
        """Store a fit's start (None: cold) and optimum, the latest per options and inputs."""
        with self._lock:
            self._entries = [e for e in self._entries if not (e[0] == key and self._same_inputs(u, e[1]))]
            start = None if start is None else np.array(start, dtype=np.float64)
            self._entries.append((key, u.copy(), z.copy(), start, np.array(theta, dtype=np.float64)))
            del self._entries[: -self.size]

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()


class SharedDistances:
    """The per-axis squared distances (:meth:`SEKernel.sq_axes`) of the last few input sets, for
    inputs equal to the bit: distances made from inputs that agree only to rounding (the next
    pair's) perturb the objective by rounding, and L-BFGS-B's path with it (24 or 40 evaluations
    for one cleaning target), so the search would depend on which fit came first."""

    def __init__(self, size: int = DISTANCE_SETS):
        self.size = size
        self._entries: list[tuple[np.ndarray, np.ndarray]] = []
        self._lock = threading.Lock()

    def __call__(self, u: np.ndarray) -> np.ndarray:
        with self._lock:
            for v, sq in self._entries:
                if v.shape == u.shape and np.array_equal(u, v):
                    return sq
        sq = SEKernel.sq_axes(u)
        if sq.nbytes > MAX_SHARED_BYTES:  # kept only while the fit runs
            return sq
        with self._lock:
            self._entries = [*self._entries[-(self.size - 1) :], (u.copy(), sq)] if self.size > 1 else [(u.copy(), sq)]
        return sq

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()


#: The process's warm starts and source distances, shared by every ExactGPResidual with ``warm_start=True``.
WARM_STARTS = WarmStarts()
SHARED_DISTANCES = SharedDistances()
