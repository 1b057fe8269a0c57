"""Input checks that turn bad arrays into one-line ValueErrors naming the argument."""

from __future__ import annotations

import numpy as np


def as_points(name: str, x, dim: int | None = None, min_rows: int = 0) -> np.ndarray:
    """(M, d) float64 array with d in {2, 3} (or == dim), finite values, at least ``min_rows`` rows."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if a.ndim == 1 and dim is not None and a.shape[0] == dim:
        a = a[None, :]
    if a.ndim != 2:
        raise ValueError(f"{name}: expected shape (M, d), got {a.shape}")
    if dim is None and a.shape[1] not in (2, 3):
        raise ValueError(f"{name}: dimension d must be 2 or 3, got shape {a.shape}")
    if dim is not None and a.shape[1] != dim:
        raise ValueError(f"{name}: expected {dim} columns to match the fitted map, got shape {a.shape}")
    if a.shape[0] < min_rows:
        raise ValueError(f"{name}: needs at least {min_rows} point(s), got {a.shape[0]}")
    check_finite(name, a)
    return a


def check_finite(name: str, a: np.ndarray) -> None:
    bad = ~np.isfinite(a)
    if bad.any():
        first = np.argwhere(bad)[0]
        raise ValueError(f"{name}: contains NaN or inf (first at index {tuple(int(i) for i in first)})")


def as_rows(name: str, x, m: int, tail: tuple[int, ...], broadcast: bool = False) -> np.ndarray:
    """(m, *tail) float64 array; with ``broadcast`` a single (*tail) array is repeated m times."""
    try:
        a = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({exc})") from None
    if broadcast and a.shape == tail:
        a = np.broadcast_to(a, (m, *tail))
    if a.shape != (m, *tail):
        expect = f"({m}, {', '.join(map(str, tail))})" + (f" or {tail}" if broadcast else "")
        raise ValueError(f"{name}: expected shape {expect}, got {a.shape}")
    check_finite(name, a)
    return a


def as_quaternions(name: str, q, m: int, atol: float = 1e-3) -> np.ndarray:
    a = as_rows(name, q, m, (4,))
    norms = np.linalg.norm(a, axis=1)
    off = np.abs(norms - 1.0) > atol
    if off.any():
        i = int(np.argmax(off))
        raise ValueError(f"{name}: quaternion {i} has norm {norms[i]:.6f}, expected unit norm (x, y, z, w) within {atol}")
    return a / norms[:, None]


def as_spd_matrices(name: str, k, m: int, dim: int = 3, atol: float = 1e-8) -> np.ndarray:
    """(m, dim, dim) symmetric positive semi-definite matrices (a single matrix is broadcast)."""
    a = as_rows(name, k, m, (dim, dim), broadcast=True)
    scale = np.maximum(np.abs(a).max(axis=(1, 2)), 1.0)
    asym = np.abs(a - np.swapaxes(a, 1, 2)).max(axis=(1, 2)) / scale
    if (asym > 1e-6).any():
        i = int(np.argmax(asym))
        raise ValueError(f"{name}: matrix {i} is not symmetric (max |K - K^T| / max|K| = {asym[i]:.2e})")
    eig_min = np.linalg.eigvalsh(0.5 * (a + np.swapaxes(a, 1, 2))).min(axis=1)
    if (eig_min < -atol * scale).any():
        i = int(np.argmin(eig_min / scale))
        raise ValueError(f"{name}: matrix {i} is not positive semi-definite (smallest eigenvalue {eig_min[i]:.3g})")
    return a
