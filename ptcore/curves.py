"""Curve utilities."""

from __future__ import annotations

import numpy as np


def resample_by_arc_length(points: np.ndarray, n: int, closed: bool = False) -> np.ndarray:
    """Resample a polyline (T, d) to ``n`` points equally spaced in arc length (ends kept).

    With ``closed`` the segment from the last point back to the first is part of the curve and
    the n points are spread over the whole loop (the first is kept, the closing copy is not)."""
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or len(pts) < 2:
        raise ValueError(f"points: expected a polyline of shape (T >= 2, d), got {pts.shape}")
    if closed:
        pts = np.vstack([pts, pts[:1]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s = np.concatenate([[0.0], np.cumsum(seg)])
    if s[-1] <= 0:
        raise ValueError("points: the curve has zero length")
    targets = np.linspace(0.0, s[-1], n + 1 if closed else n)[:n]
    keep = np.concatenate([[True], seg > 0])  # drop repeated points so s is strictly increasing
    s, pts = s[keep], pts[keep]
    return np.stack([np.interp(targets, s, pts[:, j]) for j in range(pts.shape[1])], axis=1)
