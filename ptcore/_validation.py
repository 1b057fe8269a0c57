"""Input checks that turn bad arrays into one-line ValueErrors naming the argument."""

from __future__ import annotations

import numpy as np


class NotFittedError(ValueError, AttributeError):
    """A fitted-state method was called before ``fit`` (a ValueError, as scikit-learn's is)."""


def check_fitted(model, attr: str, hint: str = "fit()") -> None:
    """Raise :class:`NotFittedError` unless ``model`` has the fitted attribute ``attr``."""
    if not hasattr(model, attr):
        raise NotFittedError(f"{type(model).__name__}: not fitted; call {hint} first")


def as_count(name: str, n, minimum: int = 1) -> int:
    """An integer >= ``minimum`` (bool and non-integral floats refused)."""
    integral = isinstance(n, (int, np.integer)) or (
        isinstance(n, (float, np.floating)) and np.isfinite(n) and n == int(n)
    )
    if isinstance(n, (bool, np.bool_)) or not integral or int(n) < minimum:
        raise ValueError(f"{name}: expected an integer >= {minimum}, got {n!r}")
    return int(n)


def as_number(name: str, v, lower: float = 0.0, strict: bool = True, allow_none: bool = False) -> float | None:
    """A finite real number > ``lower`` (``strict``) or >= ``lower``; None passes with ``allow_none``."""
    if v is None and allow_none:
        return None
    ok = isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, (bool, np.bool_))
    if ok:
        v = float(v)
        ok = np.isfinite(v) and (v > lower if strict else v >= lower)
    if not ok:
        bound = f"> {lower:g}" if strict else f">= {lower:g}"
        raise ValueError(f"{name}: expected a finite number {bound}{' or None' if allow_none else ''}, got {v!r}")
    return v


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
        raise ValueError(
            f"{name}: quaternion {i} has norm {norms[i]:.6f}, expected unit norm (x, y, z, w) within {atol}"
        )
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
