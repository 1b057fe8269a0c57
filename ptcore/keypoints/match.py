"""Pair two unordered point sets: Coherent Point Drift (non-rigid) or optimal assignment after an affine CPD.

The paper assumes paired source and target keypoints and names the pairing as its main limitation
(Sec. "Limitations": optimal transport, ICP or Coherent Point Drift). :func:`match` registers the
source onto the target, then pairs points one-to-one by a minimum-cost assignment
(``scipy.optimize.linear_sum_assignment``) on the registered distances, and drops pairs farther
apart than an outlier threshold.

CPD (Myronenko & Song, "Point Set Registration: Coherent Point Drift", TPAMI 2010) is written here
in numpy (about 80 lines): the PyPI package ``pycpd`` has had no release since 2020, and the
algorithm is short enough to own and test (affine and non-rigid EM updates, eqs. of Figs. 3 and 4
of the paper, dense Gaussian kernel: fine up to a few thousand points).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.optimize import linear_sum_assignment
from scipy.spatial import cKDTree
from threadpoolctl import threadpool_limits

__all__ = ["MatchResult", "match", "cpd_affine", "cpd_nonrigid"]

METHODS = ("cpd", "assignment")


@dataclass
class MatchResult:
    """Paired points; unpacks as ``source, target = match(...)``.

    source, target: (k, d) paired points (row r of one matches row r of the other), in the order of
    the source set; source_index, target_index: (k,) their rows in the inputs; residual: RMS
    distance (input units) between the registered source points and their partners, the
    number that says how good the match is (0 for an exact deformation); registered: (M, d) all
    source points after registration; rejected: source rows left unpaired (outliers or surplus).
    """

    source: np.ndarray
    target: np.ndarray
    source_index: np.ndarray
    target_index: np.ndarray
    residual: float
    registered: np.ndarray
    rejected: np.ndarray
    method: str
    info: dict = field(default_factory=dict)

    def __iter__(self):
        yield self.source
        yield self.target

    def __len__(self) -> int:
        return len(self.source)


def _check(name: str, pts) -> np.ndarray:
    a = np.asarray(pts, dtype=np.float64)
    if a.ndim != 2 or a.shape[1] not in (2, 3) or len(a) < 3:
        raise ValueError(f"match: {name} must be (n, 2) or (n, 3) with n >= 3, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"match: {name} has NaN or inf coordinates")
    # the affine CPD step solves with the points' scatter matrix: it must have full rank
    sv = np.linalg.svd(a - a.mean(axis=0), compute_uv=False)
    spread = 1e-12 * np.sqrt(len(a)) * max(float(np.abs(a).max()), 1e-300)
    rank = int(np.sum(sv > 1e-9 * sv[0])) if sv[0] > spread else 0
    if rank == 0:
        raise ValueError(f"match: {name} are all identical: there is no shape to register")
    if rank < a.shape[1]:
        shape = "collinear" if rank == 1 else "coplanar"
        raise ValueError(
            f"match: {name} are {shape} in {a.shape[1]}-D: affine CPD needs points that span every "
            f"axis; give them in {rank}-D coordinates of their {'line' if rank == 1 else 'plane'}"
        )
    return a


def _sqdist(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    return np.maximum((A * A).sum(1)[:, None] + (B * B).sum(1)[None, :] - 2.0 * A @ B.T, 0.0)


def _posterior(X: np.ndarray, TY: np.ndarray, sigma2: float, w: float) -> np.ndarray:
    """(M, N) CPD posterior P[m, n] of source m generating target n (with a uniform outlier term)."""
    M, D = TY.shape
    N = len(X)
    d2 = _sqdist(TY, X)
    P = np.exp(-(d2 - d2.min(axis=0, keepdims=True)) / (2.0 * sigma2))  # stabilised; scale restored below
    scale = np.exp(-d2.min(axis=0) / (2.0 * sigma2))
    c = (2.0 * np.pi * sigma2) ** (D / 2.0) * w / (1.0 - w) * M / N
    den = P.sum(axis=0) * scale + c
    return P * (scale / np.maximum(den, 1e-300))[None, :]


def _initial_sigma2(X: np.ndarray, Y: np.ndarray) -> float:
    M, D = Y.shape
    return float(_sqdist(Y, X).sum() / (D * M * len(X)))


def cpd_affine(X, Y, w: float = 0.0, max_iter: int = 200, tol: float = 1e-8):
    """Affine CPD of source Y (M, D) onto target X (N, D): returns (B (D, D), t (D,), sigma2)."""
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    D = X.shape[1]
    B, t = np.eye(D), np.zeros(D)
    sigma2 = _initial_sigma2(X, Y)
    prev = np.inf
    for _ in range(max_iter):
        P = _posterior(X, Y @ B.T + t, sigma2, w)
        P1, Pt1 = P.sum(1), P.sum(0)
        Np = P1.sum()
        mu_x, mu_y = Pt1 @ X / Np, P1 @ Y / Np
        Xh, Yh = X - mu_x, Y - mu_y
        A = Xh.T @ P.T @ Yh
        YPY = (Yh * P1[:, None]).T @ Yh
        B = np.linalg.solve(YPY.T, A.T).T
        t = mu_x - B @ mu_y
        sigma2 = max(float((np.sum(Pt1 * (Xh * Xh).sum(1)) - np.trace(A @ B.T)) / (Np * D)), 1e-12)
        if abs(prev - sigma2) < tol * max(sigma2, 1e-12) or sigma2 <= 1e-10:
            break
        prev = sigma2
    return B, t, sigma2


def cpd_nonrigid(X, Y, beta: float = 2.0, lam: float = 2.0, w: float = 0.0, max_iter: int = 300, tol: float = 1e-7):
    """Non-rigid CPD of source Y (M, D) onto target X (N, D): returns (registered Y (M, D), sigma2).

    beta: Gaussian kernel width of the displacement field (in the units of the inputs: call it on
    normalised sets); lam: smoothness weight (larger = smoother, closer to rigid).
    """
    X, Y = np.asarray(X, float), np.asarray(Y, float)
    M, D = Y.shape
    G = np.exp(-_sqdist(Y, Y) / (2.0 * beta**2))
    W = np.zeros((M, D))
    sigma2 = _initial_sigma2(X, Y)
    TY = Y
    prev = np.inf
    for _ in range(max_iter):
        P = _posterior(X, TY, sigma2, w)
        P1, Pt1 = P.sum(1), P.sum(0)
        Np = P1.sum()
        PX = P @ X
        W = np.linalg.solve(P1[:, None] * G + lam * sigma2 * np.eye(M), PX - P1[:, None] * Y)
        TY = Y + G @ W
        sigma2 = max(
            float((np.sum(Pt1 * (X * X).sum(1)) - 2.0 * np.sum(PX * TY) + np.sum(P1 * (TY * TY).sum(1))) / (Np * D)),
            1e-12,
        )
        if abs(prev - sigma2) < tol * max(sigma2, 1e-12) or sigma2 <= 1e-10:
            break
        prev = sigma2
    return TY, sigma2


def match(
    source_points,
    target_points,
    method: str = "cpd",
    *,
    beta: float = 2.0,
    lam: float = 2.0,
    w: float | None = None,
    reject: bool = True,
    outlier_factor: float = 3.0,
) -> MatchResult:
    """Pair unordered sets: ``source, target = match(S (M, d), T (N, d))`` (see :class:`MatchResult`).

    method: ``"cpd"`` (affine CPD, then non-rigid CPD, then assignment) or ``"assignment"`` (affine
    CPD, then assignment; for sets related by an affine map plus small noise). beta, lam: non-rigid
    CPD kernel width and smoothness, on sets normalised to zero mean and unit RMS radius.
    w: CPD outlier weight in [0, 1); None = 0.1 when the counts differ, else 0.02.
    reject: pairs farther apart after registration than a threshold tau are dropped, and the
    assignment treats them as unpaired (cost capped at tau^2); tau = median + ``outlier_factor``
    robust deviations of the registered source's nearest-target distances, at least half the
    target's median point spacing.
    """
    if method not in METHODS:
        raise ValueError(f"match: method must be one of {METHODS}, got {method!r}")
    S, T = _check("source_points", source_points), _check("target_points", target_points)
    if S.shape[1] != T.shape[1]:
        raise ValueError(f"match: source is {S.shape[1]}-D and target {T.shape[1]}-D")
    if w is None:
        w = 0.1 if len(S) != len(T) else 0.02
    if not 0.0 <= w < 1.0:
        raise ValueError(f"match: w must be in [0, 1), got {w}")
    # normalise each set to zero mean and unit RMS radius (the scale CPD's beta and lam refer to)
    ms, mt = S.mean(0), T.mean(0)
    ss = np.sqrt(((S - ms) ** 2).sum(1).mean()) or 1.0
    st = np.sqrt(((T - mt) ** 2).sum(1).mean()) or 1.0
    Sn, Tn = (S - ms) / ss, (T - mt) / st
    with threadpool_limits(1):
        B, t, s2_aff = cpd_affine(Tn, Sn, w=w)
        Y = Sn @ B.T + t
        info = {"affine": (B * st / ss).tolist(), "sigma2_affine": s2_aff * st**2}
        if method == "cpd":
            Y, s2 = cpd_nonrigid(Tn, Y, beta=beta, lam=lam, w=w)
            info["sigma2"] = s2 * st**2
        registered = Y * st + mt
        d2 = _sqdist(registered, T)
        if reject:
            # a pair farther apart than tau costs the same as leaving the point unpaired, so an
            # outlier does not push a chain of good pairs one step along (as squared costs would)
            spacing = float(np.median(cKDTree(T).query(T, k=2)[0][:, 1]))
            nn = np.sqrt(d2.min(axis=1))
            med = float(np.median(nn))
            mad = 1.4826 * float(np.median(np.abs(nn - med)))
            tau = max(med + outlier_factor * mad, 0.5 * spacing)
            rows, cols = linear_sum_assignment(np.minimum(d2, tau**2))
            keep = d2[rows, cols] <= tau**2
            info["threshold"] = tau
        else:
            rows, cols = linear_sum_assignment(d2)
            keep = np.ones(len(rows), dtype=bool)
    d = np.sqrt(d2[rows, cols])
    order = np.argsort(rows[keep])
    si, ti = rows[keep][order], cols[keep][order]
    residual = float(np.sqrt(np.mean(d[keep] ** 2))) if keep.any() else float("inf")
    rejected = np.setdiff1d(np.arange(len(S)), si)
    return MatchResult(
        source=S[si],
        target=T[ti],
        source_index=si,
        target_index=ti,
        residual=residual,
        registered=registered,
        rejected=rejected,
        method=method,
        info=info,
    )
