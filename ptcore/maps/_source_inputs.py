"""What the exact GP map's fit computes from the source keypoints alone, computed once per process.

phi maps source to target keypoints, phi = gamma + psi, and psi is fitted on gamma(S). gamma differs
between the scenes of a batch (one demonstration, many scenes), but it is a similarity, and the
residual's input frame (:mod:`ptcore.maps._frame`: centred, scaled, turned onto the principal axes)
takes a similarity out: the training inputs u = P^T (gamma(S) - c) / s are the source keypoints' own
normalised principal coordinates. Computed from S (the frame fitted on S, carried by gamma with
:meth:`PrincipalFrame.moved`), they are the same to the bit for every pair of one demonstration, and
so are what depends on them alone: the frame, the keypoint spacing, the per-axis squared distances
of the likelihood's gradient and the pairwise distances of the search's start. Only the residuals
(the targets) change between pairs.

A lone pair computes the same numbers by the same function of S, so sharing them between the pairs
of a batch changes no result (unlike a warm start, :mod:`ptcore.maps._warm_start`): a batch's map
is the map of its pair alone, to the bit.
"""

from __future__ import annotations

import threading

import numpy as np

from ptcore.kernels import SEKernel, pairwise_sq
from ptcore.maps._checks import check_query
from ptcore.maps._frame import PrincipalFrame, spacing

SIZE = 2  # source keypoint sets kept (a batch of one demonstration needs one)
MAX_SHARED_BYTES = 32 * 2**20  # distances of larger sets (above ~1,150 keypoints in 3-D) are not kept
_MOTION_TOL = 1e-9  # normalised units: gamma(S) in the moved frame against the frame of S, rounding only


class SourceInputs:
    """The frame fitted on the source keypoints S (N, d), their normalised training inputs ``u``
    (N, d), their ``spacing`` in those units, and on first use their per-axis squared distances
    ``sq_axes`` (d, N N) and pairwise squared distances ``sq`` (N, N) (read-only, shared)."""

    def __init__(self, source: np.ndarray, flat_tol: float, principal_axes: bool):
        self.frame = PrincipalFrame(flat_tol, principal_axes).fit(source)
        self.u = self.frame.training_inputs(source)
        self.u.setflags(write=False)
        self.spacing = spacing(self.u)
        self._sq_axes = self._sq = None
        self._lock = threading.Lock()

    def _kept(self, a: np.ndarray) -> np.ndarray:
        a.setflags(write=False)
        return a

    @property
    def sq_axes(self) -> np.ndarray:
        with self._lock:
            if self._sq_axes is None:
                self._sq_axes = self._kept(SEKernel.sq_axes(np.ascontiguousarray(self.u)))
            return self._sq_axes

    @property
    def sq(self) -> np.ndarray:
        with self._lock:
            if self._sq is None:
                self._sq = self._kept(pairwise_sq(self.u, self.u))
            return self._sq

    def frame_for(self, inputs: np.ndarray, motion) -> PrincipalFrame | None:
        """The frame of ``inputs`` = motion(S) for a similarity ``motion = (M, a, b)`` (x -> M (x - a) + b):
        this frame carried by it, in which ``inputs`` have the coordinates ``u``; None where they do not
        (``inputs`` are not that motion of S)."""
        frame = self.frame.moved(motion)
        if np.max(np.abs(frame.training_inputs(inputs) - self.u), initial=0.0) > _MOTION_TOL:
            return None
        return frame


class SourceInputsCache:
    """The :class:`SourceInputs` of the last :data:`SIZE` source keypoint sets, by their bytes and the frame options."""

    def __init__(self, size: int = SIZE):
        self.size = size
        self._entries: list[tuple[tuple, SourceInputs]] = []
        self._lock = threading.Lock()
        self.hits = 0

    def __call__(self, source: np.ndarray, flat_tol: float, principal_axes: bool) -> SourceInputs:
        source = np.ascontiguousarray(source, dtype=np.float64)
        key = (source.shape, source.tobytes(), float(flat_tol), bool(principal_axes))
        with self._lock:
            for k, entry in self._entries:
                if k == key:
                    self.hits += 1
                    return entry
        entry = SourceInputs(source, flat_tol, principal_axes)
        if 8 * source.size * len(source) > MAX_SHARED_BYTES:  # too large to keep between fits
            return entry
        with self._lock:  # another thread may have made the same meanwhile: keep one
            kept = [e for e in self._entries if e[0] != key]
            self._entries = kept[max(0, len(kept) - self.size + 1) :] + [(key, entry)]
        return entry

    def clear(self) -> None:
        with self._lock:
            self._entries.clear()
            self.hits = 0


def source_inputs(inputs: np.ndarray, source, flat_tol: float, principal_axes: bool):
    """(the shared :class:`SourceInputs` of ``source = (S, motion)``, the frame of ``inputs``) when
    ``inputs`` are that similarity of S, else (None, None); None for ``source``: (None, None)."""
    if source is None:
        return None, None
    S, motion = source
    S = check_query(S, inputs.shape[1], "source")
    if S.shape != inputs.shape:
        raise ValueError(f"source: {S.shape[0]} keypoints do not pair with the {inputs.shape[0]} inputs")
    shared = SOURCE_INPUTS(S, flat_tol, principal_axes)
    frame = shared.frame_for(inputs, motion)
    return (shared, frame) if frame is not None else (None, None)


#: The process's source inputs, shared by every ExactGPResidual fitted with its source keypoints.
SOURCE_INPUTS = SourceInputsCache()
