"""The affine part gamma of the transportation map: gamma(x) = A (x - mean(S)) + mean(T)."""

from __future__ import annotations

import warnings

import numpy as np


class AffineMap:
    """Best rotation (Kabsch, det +1) and optional isotropic scale (Umeyama) from source to target.

    Follows the paper's Sec. "Affine transformation": with ``U S V^T = (S - S_mean)^T (T - T_mean)``
    the rotation is ``V U^T``, with the last column of V flipped when the determinant is negative.
    The rotation is unique when the cross-covariance has rank >= d - 1; below that (a single
    keypoint, collinear keypoints in 3D, all keypoints coincident) it is set to the identity with a
    warning, as the paper prescribes for the non-unique case. (A planar keypoint set in 3D has rank
    2 and a unique proper rotation, so it keeps it.)

    Fitted attributes: ``A_`` (d, d) = scale * rotation, ``rotation_`` (d, d), ``scale_`` float,
    ``source_mean_`` (d,), ``target_mean_`` (d,), ``rank_`` int.
    """

    def __init__(self, rotation: bool = True, scale: bool = False, rank_tol: float = 1e-9):
        self.rotation = rotation
        self.scale = scale
        self.rank_tol = rank_tol

    def fit(self, source: np.ndarray, target: np.ndarray) -> "AffineMap":
        """source, target: (N, d) paired keypoints -> self."""
        d = source.shape[1]
        self.source_mean_ = source.mean(axis=0)
        self.target_mean_ = target.mean(axis=0)
        sc = source - self.source_mean_
        tc = target - self.target_mean_
        U, sigma, Vt = np.linalg.svd(sc.T @ tc)
        extent = max(np.abs(sc).max(initial=0.0), np.abs(tc).max(initial=0.0), 1e-300)
        self.rank_ = int(np.sum(sigma > self.rank_tol * extent * extent * len(source)))
        R = np.eye(d)
        if self.rotation:
            if self.rank_ >= d - 1:
                V = Vt.T
                if np.linalg.det(V @ U.T) < 0:
                    V[:, -1] *= -1.0
                R = V @ U.T
            else:
                warnings.warn(
                    f"AffineMap: keypoint cross-covariance has rank {self.rank_} < {d - 1} "
                    f"({len(source)} keypoint(s), collinear or coincident); rotation set to identity",
                    RuntimeWarning,
                    stacklevel=3,
                )
        c = 1.0
        if self.scale:
            spread = float(np.sum(sc * sc))
            c = float(np.sum(tc * (sc @ R.T))) / spread if spread > 0 else 0.0
            if not c > 0:
                warnings.warn(
                    "AffineMap: scale is undefined for these keypoints (no spread or negative fit); scale set to 1",
                    RuntimeWarning,
                    stacklevel=3,
                )
                c = 1.0
        self.rotation_ = R
        self.scale_ = c
        self.A_ = c * R
        return self

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x (M, d) -> gamma(x) (M, d)."""
        return (x - self.source_mean_) @ self.A_.T + self.target_mean_

    def get_state(self) -> dict[str, np.ndarray]:
        return {
            "A": self.A_,
            "rotation": self.rotation_,
            "scale": np.array(self.scale_),
            "source_mean": self.source_mean_,
            "target_mean": self.target_mean_,
            "rank": np.array(self.rank_),
        }

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], rotation: bool, scale: bool) -> "AffineMap":
        m = cls(rotation=rotation, scale=scale)
        m.A_ = arrays["A"]
        m.rotation_ = arrays["rotation"]
        m.scale_ = float(arrays["scale"])
        m.source_mean_ = arrays["source_mean"]
        m.target_mean_ = arrays["target_mean"]
        m.rank_ = int(arrays["rank"])
        return m
