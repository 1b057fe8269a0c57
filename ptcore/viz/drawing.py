"""Colours and small geometry for the Rerun views: colour maps, marker sizes, ellipsoids, frames,
the deformation lattice, peaks of a thinned plot, a table cell."""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from ptcore.rotations import matrix_to_quat, quat_to_matrix

SOURCE_RGB = (66, 133, 244)  # demonstration scene
TARGET_RGB = (244, 160, 0)  # new scene
DEMO_RGB = (120, 144, 156)
REPLAY_RGB = (52, 168, 83)
SELECTED_RGB = (229, 57, 53)  # the library's rank-1 source
FUSED_RGB = (255, 255, 255)
# the library's score components, as bar series (the score is their sum)
SCORE_BARS = (
    ("score", (158, 158, 158)),
    ("keypoint_rmse", (66, 133, 244)),
    ("position_std", (244, 160, 0)),
    ("displacement_std", (171, 71, 188)),
    ("affine_rmse", (0, 172, 193)),
)
ONLINE_RGB = (229, 57, 53)  # the online policy's map


def _colormap(values: np.ndarray, vmax: float | None = None) -> np.ndarray:
    """(n,) non-negative -> (n, 3) uint8 viridis colours, 0 -> dark blue, vmax -> yellow."""
    from matplotlib import colormaps

    v = np.asarray(values, float)
    top = float(vmax if vmax is not None else (np.max(v) if v.size else 1.0))
    x = np.clip(v / top, 0.0, 1.0) if top > 0 else np.zeros_like(v)
    return (colormaps["viridis"](x)[:, :3] * 255).astype(np.uint8)


def _marker_radius(points: np.ndarray, largest: float = 0.006) -> float:
    """Sphere radius for keypoints: a quarter of the median nearest-neighbour spacing, at most ``largest``."""
    if len(points) < 2:
        return largest

    d, _ = cKDTree(points).query(points, k=2)
    return float(min(largest, max(0.25 * np.median(d[:, 1]), 5e-4)))


def _subsample(n: int, k: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int)) if n else np.zeros(0, int)


def _peaks(t: np.ndarray, values: np.ndarray, rate: float | None) -> np.ndarray:
    """Indices of one sample per 1/``rate`` s bin of the sorted times ``t``: the bin's largest
    ``values`` (so a short spike survives the thinning), plus the last sample. ``rate`` None or
    inf: every sample."""
    n = len(t)
    if rate is None or not np.isfinite(rate) or n == 0:
        return np.arange(n)
    bins = np.floor((np.asarray(t, float) - t[0]) * float(rate) + 1e-6).astype(np.int64)
    order = np.lexsort((-np.nan_to_num(np.asarray(values, float), nan=-np.inf), bins))
    first = order[np.r_[True, np.diff(bins[order]) > 0]]
    return np.unique(np.r_[first, n - 1])


def _quat_from_matrix(R: np.ndarray) -> np.ndarray:
    return matrix_to_quat(R)


def _ellipsoids(K: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """(M, 3, 3) SPD -> half sizes (M, 3) scaled so the largest axis overall is ``size``, quats xyzw (M, 4)."""
    w, V = np.linalg.eigh(0.5 * (K + np.swapaxes(K, 1, 2)))
    V[np.linalg.det(V) < 0, :, 2] *= -1  # eigenvectors as a rotation (det +1)
    w = np.maximum(w, 0.0)
    top = w.max() if w.size and w.max() > 0 else 1.0
    return size * np.maximum(w / top, 0.05), _quat_from_matrix(V)


def _frames(positions: np.ndarray, quats: np.ndarray, length: float):
    R = quat_to_matrix(quats)
    origins = np.repeat(positions, 3, axis=0)
    vectors = np.concatenate([R[:, :, k : k + 1].transpose(0, 2, 1) for k in range(3)], axis=1).reshape(-1, 3) * length
    colors = np.tile(np.array([[230, 60, 60], [60, 200, 60], [60, 90, 230]], np.uint8), (len(positions), 1))
    return origins, vectors, colors


def _lattice(points: np.ndarray, n: int = 7, samples: int = 24, pad: float = 0.15) -> list[np.ndarray]:
    """Lines of a 3-D lattice filling the padded bounding box of ``points``; flat axes get fewer lines."""
    lo, hi = points.min(0), points.max(0)
    ext = hi - lo
    big = max(float(ext.max()), 1e-3)
    ext = np.maximum(ext, 0.05 * big)
    mid = 0.5 * (lo + hi)
    lo, hi = mid - (0.5 + pad) * ext, mid + (0.5 + pad) * ext
    counts = [int(np.clip(round(n * e / big), 2, n)) for e in ext]
    axes = [np.linspace(lo[k], hi[k], counts[k]) for k in range(3)]
    t = np.linspace(0.0, 1.0, samples)
    lines = []
    for a in range(3):
        b, c = [k for k in range(3) if k != a]
        for vb in axes[b]:
            for vc in axes[c]:
                seg = np.zeros((samples, 3))
                seg[:, a] = lo[a] + t * (hi[a] - lo[a])
                seg[:, b], seg[:, c] = vb, vc
                lines.append(seg)
    return lines


def _cell(v) -> str:
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v).replace("|", "\\|")
