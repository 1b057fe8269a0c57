"""gamma's uncertainty in keypoint selection: its parameters as the GP's linear mean with a Gaussian prior.

The map is phi = gamma + psi with gamma a point estimate (Kabsch / Umeyama on the keypoints). The
GP posterior of psi has no term for how much gamma would still move if more keypoints were
observed, and far from the keypoints (where phi -> gamma) that is most of the error of a map
fitted on a subset. Here gamma's parameters beta enter the model as explicit basis functions
(Rasmussen & Williams 2006, sec. 2.7): the target at source x is

    y(x) = gamma0(x) + G(x) beta + psi(u(x)),   psi ~ GP(0, k),   beta ~ N(b, B)

with gamma0 the fitted gamma and G(x) (d, p) the derivative of gamma in its p parameters at
gamma0 (psi's input u(x) = frame(gamma0(x)) is kept: the change of psi's input with gamma is a
second-order term). With every output sharing the kernel, ``K_y = K + sn2 I`` and ``G_i`` (N, p)
the rows of output i at the keypoints, the posterior covariance of y at x* gains

    R^T (B^-1 + sum_i G_i^T K_y^-1 G_i)^-1 R,   R_i = G_i(x*) - G_i^T K_y^-1 k(X, x*)   (R&W eq. 2.42)

whose trace over the outputs, divided by d, is added to the per-output variance of psi. The prior
is the vague one R&W discuss (B^-1 -> 0, ``precision=None``): the term then does not depend on
how beta is scaled, and needs keypoints that determine gamma (``sum_i G_i^T K_y^-1 G_i`` positive
definite: at least 3 non-collinear keypoints in 3-D with the rotation, 2 in 2-D).

The basis functions, for each gamma the project fits (:class:`ptcore.affine.AffineMap`, gamma(x) =
c R (x - mean S) + mean T), with a = gamma0(x) - mean T (the target-side offset of x) scaled by the
residual frame's spread s:

- translation (``rotation=False``): d columns, the unit vectors e_j (gamma is exactly linear in them);
- rotation (Kabsch): linearised about the fitted rotation R0, small angles w applied on the target
  side, R = exp([w]_x) R0 ~ (I + [w]_x) R0: delta gamma = w x a, the 3 columns ``-[a / s]_x`` in 3-D
  (one column ``J a / s``, J the 90-degree turn, in 2-D);
- isotropic scale (Umeyama, ``scale=True``): c = c0 (1 + eps), delta gamma = eps a: one column
  ``a / s`` (exact).

So p = d (translation), d + 3 (3-D rigid), d + 1 (2-D rigid), one more with the scale.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotrf, dpotri


class GammaBasis:
    """The basis functions G(x) of a fitted :class:`~ptcore.affine.AffineMap`'s parameters.

    Called on points g (M, d) in gamma's image (g = gamma0(x)) -> (M, d, p): ``G[m, i, j]`` the
    derivative of output i of gamma at x_m in parameter j (translation, then rotation, then scale)."""

    def __init__(self, dim: int, rotation: bool, scale: bool, centre: np.ndarray, unit: float = 1.0):
        if dim not in (2, 3):
            raise ValueError(f"dim: gamma's basis functions are for 2-D or 3-D maps, got {dim}")
        self.dim = dim
        self.rotation = bool(rotation)
        self.scale = bool(scale)
        self.centre = np.asarray(centre, dtype=np.float64)
        self.unit = float(unit) if unit > 0 else 1.0

    @classmethod
    def from_affine(cls, affine, unit: float = 1.0) -> GammaBasis:
        """The basis of a fitted AffineMap (its rotation and scale choice, its target mean)."""
        return cls(len(affine.target_mean_), affine.rotation, affine.scale, affine.target_mean_, unit)

    @property
    def n_params(self) -> int:
        d = self.dim
        return d + (0 if not self.rotation else (3 if d == 3 else 1)) + int(self.scale)

    def __call__(self, g: np.ndarray) -> np.ndarray:
        g = np.asarray(g, dtype=np.float64)
        m, d = g.shape
        a = (g - self.centre) / self.unit
        cols = [np.broadcast_to(np.eye(d), (m, d, d))]
        if self.rotation:
            if d == 3:
                skew = np.zeros((m, 3, 3))  # -[a]_x: column j is e_j x a
                skew[:, 0, 1], skew[:, 0, 2] = a[:, 2], -a[:, 1]
                skew[:, 1, 0], skew[:, 1, 2] = -a[:, 2], a[:, 0]
                skew[:, 2, 0], skew[:, 2, 1] = a[:, 1], -a[:, 0]
                cols.append(skew)
            else:
                cols.append(np.stack([-a[:, 1], a[:, 0]], axis=1)[:, :, None])
        if self.scale:
            cols.append(a[:, :, None])
        return np.concatenate(cols, axis=2)


class BasisTerm:
    """The (p x p) part of the greedy selection's state: the basis-function term of the posterior
    variance, its change for every candidate, and its rank-one updates as keypoints are added.

    Notation as :mod:`ptcore.maps.selection` (normalised units): L the factor of K_y, W = L^-1 k(X, c),
    V = L^-1 k(X, r), C (rows, C) the conditional covariances, s (C,) the candidates' conditional
    variances. Kept: M = B^-1 + sum_i Q_i^T Q_i (Q_i = L^-1 G_i), R (rows, d, p), the candidates'
    D_c = G(c) - Q^T w_c (C, d, p), T_c = sum_r C_rc R_r (C, d, p) and S = sum_r R_r^T R_r (p, p).
    Adding candidate c* borders L by one row: Q gains the row g = D_c* / sqrt(s_c*), so M <- M + g^T g
    (a rank-d update, one per output: d <= 3), R <- R - f g, D <- D - e g, with f, e the
    selection's new factor entries of the rows and of the candidates."""

    def __init__(self, Gx, Gc, Gr, L, W, V, C0, precision=None):
        n, d, p = Gx.shape
        self.d = d
        Q = solve_triangular(L, Gx.reshape(n, d * p), lower=True, check_finite=False)  # (N, d p)
        Qs = Q.reshape(n * d, p)
        self.M = Qs.T @ Qs
        if precision is not None:
            self.M = self.M + np.asarray(precision, dtype=np.float64)
        self.R = Gr - (V.T @ Q).reshape(-1, d, p)
        self.D = Gc - (W.T @ Q).reshape(-1, d, p)
        self.T = (C0.T @ self.R.reshape(-1, d * p)).reshape(-1, d, p)
        Rs = self.R.reshape(-1, p)
        self.S = Rs.T @ Rs
        self._invert()

    def _invert(self):
        # LAPACK's Cholesky and inverse directly: numpy.linalg's checks cost more than a 7 x 7 factor
        chol, info = dpotrf(self.M, lower=1, clean=1)
        if info == 0:
            inv, info = dpotri(chol, lower=1)
        if info != 0:
            raise ValueError(
                "gamma_uncertainty: the observed keypoints do not determine gamma's parameters (too few or "
                "collinear for its rotation); observe more, or leave gamma_uncertainty off"
            )
        self.P = np.tril(inv) + np.tril(inv, -1).T

    def row_variance(self) -> np.ndarray:
        """(rows,) the term's variance per row, the mean over the outputs: trace(R_r^T P R_r) / d."""
        r, d, p = self.R.shape
        flat = self.R.reshape(r * d, p)
        return np.sum((flat @ self.P) * flat, axis=1).reshape(r, d).sum(axis=1) / d

    def gains(self, norm: np.ndarray, s: np.ndarray) -> np.ndarray:
        """(C,) how much adding each candidate lowers the term's variance summed over the rows
        (norm = sum_r C_rc^2, s: the candidates' conditional variances)."""
        P, D, T, S = self.P, self.D, self.T, self.S
        nc, d, p = D.shape
        s = np.maximum(s, 1e-300)
        E = (D.reshape(nc * d, p) @ P).reshape(nc, d, p)  # D_c P
        Z = E @ np.swapaxes(D, 1, 2)  # D P D^T (C, d, d)
        Y = E @ np.swapaxes(T, 1, 2)  # D P T^T
        ese = (E.reshape(nc * d, p) @ S).reshape(nc, d, p) @ np.swapaxes(E, 1, 2)  # D P S P D^T
        a2 = norm / (s * s)  # sum_r (C_rc / s_c)^2
        tr_z, tr_y = np.trace(Z, axis1=1, axis2=2), np.trace(Y, axis1=1, axis2=2)
        tr_ps = float(np.sum(P * S))
        # S_c = sum_r (R_r - D_c C_rc / s_c)^T (...) = S - (T_c^T D_c + D_c^T T_c) / s_c + a2_c D_c^T D_c
        tr_psc = tr_ps - 2.0 * tr_y / s + a2 * tr_z
        # (M + D_c^T D_c / s_c)^-1 = P - E_c^T W_c^-1 E_c, W_c = s_c I + Z_c (Woodbury), so the change of
        # the trace is tr(W^-1 E S_c E^T) = tr(W^-1 (DPSPD^T - (Y Z + Z Y^T) / s + a2 Z Z)); W^-1 and Z
        # commute (Z = W - s I): tr(W^-1 Y Z) = tr Y - s tr(W^-1 Y), tr(W^-1 Z Z) = tr Z - s d + s^2 tr W^-1
        winv = _inverse(Z + s[:, None, None] * np.eye(d))
        tr_wy = np.sum(winv * np.swapaxes(Y, 1, 2), axis=(1, 2))
        woodbury = (
            np.sum(winv * ese, axis=(1, 2))
            - 2.0 * (tr_y / s - tr_wy)
            + a2 * (tr_z - s * d + s * s * np.trace(winv, axis1=1, axis2=2))
        )
        return (tr_ps - (tr_psc - woodbury)) / d

    def add(self, c: int, root: float, f: np.ndarray, e: np.ndarray, ctf: np.ndarray) -> None:
        """Candidate c joins (root = sqrt(s_c), f (rows,) and e (C,) the new factor entries, ctf = C^T f
        with C before the step)."""
        r, d, p = self.R.shape
        g = self.D[c] / root  # (d, p): the new row of Q_i, per output
        fr = (f @ self.R.reshape(r, d * p)).reshape(d, p)
        ff = float(f @ f)
        self.T -= e[:, None, None] * fr[None] + (ctf - e * ff)[:, None, None] * g[None]
        cross = fr.T @ g
        gg = g.T @ g
        self.S = self.S - cross - cross.T + ff * gg
        self.R -= f[:, None, None] * g[None]
        self.D -= e[:, None, None] * g[None]
        self.M = self.M + gg
        self._invert()


def _inverse(A: np.ndarray) -> np.ndarray:
    """(C, d, d) inverses of a stack of symmetric d x d matrices, d in {2, 3}, by the adjugate (a
    batched LAPACK solve of so many small systems costs more than the rest of the step)."""
    if A.shape[1] == 2:
        det = A[:, 0, 0] * A[:, 1, 1] - A[:, 0, 1] * A[:, 1, 0]
        adj = np.stack([np.stack([A[:, 1, 1], -A[:, 0, 1]], 1), np.stack([-A[:, 1, 0], A[:, 0, 0]], 1)], 1)
        return adj / det[:, None, None]
    a, b, c = A[:, 0, 0], A[:, 0, 1], A[:, 0, 2]
    e, f, i = A[:, 1, 1], A[:, 1, 2], A[:, 2, 2]
    c00, c01, c02 = e * i - f * f, c * f - b * i, b * f - c * e
    c11, c12, c22 = a * i - c * c, b * c - a * f, a * e - b * b
    det = a * c00 + b * c01 + c * c02
    adj = np.stack([c00, c01, c02, c01, c11, c12, c02, c12, c22], axis=1).reshape(-1, 3, 3)
    return adj / det[:, None, None]
