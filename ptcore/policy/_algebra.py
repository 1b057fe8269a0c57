"""The policy's small algebra: symmetric positive definite 3 x 3 matrices from their upper
triangles (the stiffness and damping channels) and unit quaternions (xyzw) kept sign-continuous
and interpolated by slerp; each in a batched form and a one-query form on scalars (the replay's
per-tick path)."""

from __future__ import annotations

import math

import numpy as np
from scipy.linalg.lapack import dsyevd as _syevd

TRIU = np.triu_indices(3)


def _sym_from_triu(v: np.ndarray) -> np.ndarray:
    """(..., 6) upper-triangle entries -> (..., 3, 3) symmetric matrices."""
    out = np.zeros(v.shape[:-1] + (3, 3))
    out[..., TRIU[0], TRIU[1]] = v
    out[..., TRIU[1], TRIU[0]] = v
    return out


def _spd(Ms: np.ndarray, min_eig: float) -> np.ndarray:
    """Symmetrise and clip eigenvalues from below (a GP mean of SPD labels need not be SPD)."""
    Ms = 0.5 * (Ms + np.swapaxes(Ms, -1, -2))
    w, V = np.linalg.eigh(Ms)
    return (V * np.maximum(w, min_eig)[..., None, :]) @ np.swapaxes(V, -1, -2)


def _continuous_quats(q: np.ndarray) -> np.ndarray:
    q = np.array(q, dtype=np.float64)
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    for i in range(1, len(q)):
        if q[i] @ q[i - 1] < 0:
            q[i] *= -1.0
    return q


def slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Row-wise slerp between unit quaternions q0, q1 (M, 4) xyzw with fractions t (M,)."""
    q0 = np.atleast_2d(q0)
    q1 = np.atleast_2d(q1).copy()
    t = np.broadcast_to(np.asarray(t, dtype=np.float64), (len(q0),))
    dot = np.einsum("mi,mi->m", q0, q1)
    q1[dot < 0] *= -1.0
    dot = np.abs(dot).clip(-1.0, 1.0)
    theta = np.arccos(dot)
    sin = np.sin(theta)
    small = sin < 1e-8
    w0 = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / np.where(small, 1.0, sin))
    w1 = np.where(small, t, np.sin(t * theta) / np.where(small, 1.0, sin))
    q = w0[:, None] * q0 + w1[:, None] * q1
    return q / np.linalg.norm(q, axis=1, keepdims=True)


def _size(v) -> int:
    """np.size without its dispatch for the common per-tick arguments (a float, an array)."""
    if isinstance(v, float):
        return 1
    return v.size if isinstance(v, np.ndarray) else np.size(v)


def _spd_one(triu: list, min_eig: float) -> list:
    """:func:`_spd` of one matrix given by its upper triangle (6 floats), as 3 x 3 nested lists: the
    symmetric matrix itself when no eigenvalue lies below ``min_eig`` by more than rounding
    (Sylvester's criterion on M - (min_eig - tol) I: the clipping would change it by less than
    tol), else the eigen-decomposition. A mean of constant labels sits at min_eig itself."""
    a, b, c, d, e, f = triu  # [[a b c] [b d e] [c e f]]
    shift = min_eig - 1e-14 * (abs(a) + abs(d) + abs(f))
    A, Dd, F = a - shift, d - shift, f - shift
    M = [[a, b, c], [b, d, e], [c, e, f]]
    if A > 0.0 and A * Dd - b * b > 0.0 and A * (Dd * F - e * e) - b * (b * F - e * c) + c * (b * e - Dd * c) > 0.0:
        return M
    w, V, _ = _syevd(
        np.array(M), compute_v=1, lower=1
    )  # LAPACK's eigh (lower triangle, as numpy's), without numpy's wrapper
    return ((V * np.maximum(w, min_eig)) @ V.T).tolist()


def _solve_spd3(K: list, r) -> list:
    """K^-1 r for one symmetric positive definite 3 x 3 K (nested lists) and r (3 floats): Cholesky on scalars."""
    (k00, k01, k02), (_, k11, k12), (_, _, k22) = K
    l00 = math.sqrt(k00)
    l10, l20 = k01 / l00, k02 / l00
    l11 = math.sqrt(k11 - l10 * l10)
    l21 = (k12 - l20 * l10) / l11
    l22 = math.sqrt(k22 - l20 * l20 - l21 * l21)
    r0, r1, r2 = r
    z0 = r0 / l00
    z1 = (r1 - l10 * z0) / l11
    z2 = (r2 - l20 * z0 - l21 * z1) / l22
    x2 = z2 / l22
    x1 = (z1 - l21 * x2) / l11
    x0 = (z0 - l10 * x1 - l20 * x2) / l00
    return [x0, x1, x2]


def _slerp_one(q0: list, q1: list, t: float) -> list:
    """:func:`slerp` of one pair of xyzw quaternions (4 floats each) with fraction t."""
    dot = q0[0] * q1[0] + q0[1] * q1[1] + q0[2] * q1[2] + q0[3] * q1[3]
    if dot < 0:
        q1 = [-v for v in q1]
    theta = math.acos(min(abs(dot), 1.0))
    sin = math.sin(theta)
    if sin < 1e-8:
        w0, w1 = 1.0 - t, t
    else:
        w0, w1 = math.sin((1.0 - t) * theta) / sin, math.sin(t * theta) / sin
    q = [w0 * a + w1 * b for a, b in zip(q0, q1, strict=True)]
    norm = math.sqrt(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3])
    return [v / norm for v in q]
