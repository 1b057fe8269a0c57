"""The input frame shared by the GP residuals: centred, isotropically scaled, turned onto the
keypoints' principal axes, with the axes along which they do not spread flattened.

An axis-aligned ARD kernel on a flat keypoint set (every cleaning surface) lets the likelihood
use millimetre noise along the surface normal and, when the surface is tilted against the base
frame, gives the map a spurious derivative along the normal that folds it (det J < 0) right on
the surface. With the kernel axes on the principal axes and the near-zero-spread axes of the
training inputs flattened, the derivative along those axes vanishes on the keypoints (as for an
isotropic kernel) and the fit no longer depends on how the base frame is turned.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ptcore.kernels import pairwise_sq as pairwise_sq  # the kernels' distances, importable here too


def spacing(x: np.ndarray) -> float:
    """Median nearest-neighbour distance of the points x (N, d); 0 for a single point.

    By a k-d tree (O(N log N) time, O(N) memory: 10,000 keypoints would need 800 MB as a matrix)."""
    if len(x) < 2:
        return 0.0
    dist, _ = cKDTree(x).query(x, k=2)
    return float(np.median(dist[:, 1]))


#: An axis is also flat when the keypoints spread along it less than this fraction of their
#: spread along the widest axis: a bound set by the extent of the keypoints, not their density
#: (a denser grid of the same flat surface has a smaller spacing, so the spacing test alone stops
#: flattening the normal and the likelihood then shrinks the normal lengthscale until the map folds).
FLAT_EXTENT_TOL = 0.05


class PrincipalFrame:
    """Fitted on training inputs (N, d): ``center_`` (d,), ``scale_`` (RMS spread per axis),
    ``axes_`` (d, d) columns = principal directions, ``flat_`` (d,) bool: spread along the axis
    below ``flat_tol`` x the keypoint spacing or below ``extent_tol`` x the spread along the
    widest axis (:data:`FLAT_EXTENT_TOL`)."""

    def __init__(self, flat_tol: float = 0.25, principal_axes: bool = True, extent_tol: float = FLAT_EXTENT_TOL):
        self.flat_tol = flat_tol
        self.principal_axes = principal_axes
        self.extent_tol = extent_tol

    def fit(self, x: np.ndarray) -> PrincipalFrame:
        n, d = x.shape
        self.center_ = x.mean(axis=0)
        centred = x - self.center_
        spread = float(np.sqrt(np.mean(np.sum(centred**2, axis=1)) / d))
        self.scale_ = spread if spread > 0 else 1.0
        if self.principal_axes:
            # the full (d, d) basis; U only as (N, d) when N >= d (it would be (N, N): 800 MB at 10,000)
            _, sv, vt = np.linalg.svd(centred, full_matrices=n < d)
            self.axes_ = vt.T
            along = np.zeros(d)
            along[: len(sv)] = sv / np.sqrt(n)
        else:  # inputs already in a chosen frame: keep its axes
            self.axes_ = np.eye(d)
            along = np.sqrt(np.mean(centred**2, axis=0))
        self.spread_ = along  # RMS spread along each axis, base units (not saved: fitting only)
        self.flat_ = (along < self.flat_tol * spacing(x)) | (along < self.extent_tol * along.max(initial=0.0))
        return self

    @classmethod
    def identity(cls, d: int) -> PrincipalFrame:
        """The inputs as given: no centring, scaling, turning or flattening."""
        frame = cls(principal_axes=False)
        frame.center_, frame.scale_, frame.axes_ = np.zeros(d), 1.0, np.eye(d)
        frame.flat_ = np.zeros(d, dtype=bool)
        return frame

    def moved(self, motion) -> PrincipalFrame:
        """This frame carried along by a similarity ``motion = (M, a, b)``, x -> M (x - a) + b with
        M = c Q (c > 0, Q orthogonal): points moved by it have the same normalised coordinates in the
        moved frame as the original points in this one (so a kernel on them is unchanged)."""
        M, a, b = (np.asarray(v, dtype=np.float64) for v in motion)
        d = M.shape[0]
        c = float(abs(np.linalg.det(M))) ** (1.0 / d)
        if not c > 0:
            raise ValueError("motion: the matrix is singular, not a similarity")
        frame = PrincipalFrame(self.flat_tol, self.principal_axes, self.extent_tol)
        frame.center_ = M @ (self.center_ - a) + b
        frame.axes_ = (M / c) @ self.axes_
        frame.scale_ = self.scale_ * c
        frame.flat_ = self.flat_.copy()
        if hasattr(self, "spread_"):
            frame.spread_ = self.spread_ * c
        return frame

    def training_inputs(self, x: np.ndarray) -> np.ndarray:
        """The normalised training inputs, flat axes set to 0."""
        u = self(x)
        u[:, self.flat_] = 0.0
        return u

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """Points (M, d) in base coordinates -> normalised principal coordinates (M, d)."""
        return (x - self.center_) @ self.axes_ / self.scale_

    def jacobian_to_base(self, jac_u: np.ndarray, out_scale: float) -> np.ndarray:
        """d out/du (M, d_out, d) -> d out/dx (M, d_out, d), outputs multiplied by out_scale."""
        return jac_u @ self.axes_.T * (out_scale / self.scale_)

    def variance_to_base(self, cov_u: np.ndarray, out_scale: float) -> np.ndarray:
        """Covariance of the derivative directions (..., d, d) in u -> per-base-axis variances
        (..., d) of d out/dx_j."""
        cov_x = self.axes_ @ cov_u @ self.axes_.T
        return np.maximum(np.diagonal(cov_x, axis1=-2, axis2=-1), 0.0) * (out_scale / self.scale_) ** 2

    def get_state(self) -> dict[str, np.ndarray]:
        return {"center": self.center_, "scale": np.array(self.scale_), "axes": self.axes_, "flat": self.flat_}

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], flat_tol: float = 0.25) -> PrincipalFrame:
        frame = cls(flat_tol)  # principal_axes only matters to fit
        frame.center_ = arrays["center"]
        frame.scale_ = float(arrays["scale"])
        frame.axes_ = arrays["axes"]
        frame.flat_ = arrays["flat"].astype(bool)
        return frame
