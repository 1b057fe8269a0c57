"""Small input checks shared by the residual models of issue 7 (svgp, lwt, enn)."""

from __future__ import annotations

import numpy as np


def check_training(inputs, targets) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``inputs`` (N, d) and ``targets`` (N, d); return float64 copies."""
    x = np.array(inputs, dtype=np.float64, copy=True)
    y = np.array(targets, dtype=np.float64, copy=True)
    if x.ndim != 2 or y.ndim != 2:
        raise ValueError(f"inputs/targets: expected (N, d) arrays, got shapes {x.shape} and {y.shape}")
    if x.shape != y.shape:
        raise ValueError(f"inputs/targets: shapes differ, {x.shape} vs {y.shape}")
    if x.shape[0] == 0:
        raise ValueError("inputs: no training points (N = 0)")
    if not (np.all(np.isfinite(x)) and np.all(np.isfinite(y))):
        raise ValueError("inputs/targets: contain NaN or inf")
    return x, y


def check_query(x, dim: int, name: str = "x") -> np.ndarray:
    """Validate a query array (M, dim); return it as float64."""
    q = np.asarray(x, dtype=np.float64)
    if q.ndim != 2 or q.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (M, {dim}), got {q.shape}")
    if not np.all(np.isfinite(q)):
        raise ValueError(f"{name}: contains NaN or inf")
    return q


def check_fitted(model, attr: str) -> None:
    if not hasattr(model, attr):
        raise ValueError(f"{type(model).__name__}: not fitted; call fit() first")
