"""gamma by generalised least squares: the posterior mean of gamma's parameters as the GP's linear mean.

With ``gamma_fit="kabsch"`` (the default) gamma is Kabsch / Umeyama on the keypoints: ordinary
least squares, every keypoint weighted alike. The GP residual is then fitted on what is left. With
``gamma_fit="gls"`` (an option of the map with the exact GP residual: ``PolicyTransport(method="gp",
gamma_fit="gls")``, ``MapConfig("gp", options={"gamma_fit": "gls"})``, ``-M gamma_fit=gls``) gamma's
parameters beta are instead the GP's linear mean with a vague prior
(Rasmussen & Williams 2006, sec. 2.7), the model that :mod:`ptcore.maps.gamma_basis` gives the
keypoint selection::

    y(x) = gamma(x) + psi(u(x)),   psi ~ GP(0, k),   gamma's parameters beta ~ N(b, B), B^-1 -> 0

whose posterior mean of beta is the GLS estimate (R&W eq. 2.42's beta-bar, vague prior)::

    beta = (H K_y^-1 H^T)^-1 H K_y^-1 y,     K_y = K + sn2 I

(keypoints weighted by K_y^-1: neighbours that the kernel correlates count less than isolated
ones), and whose posterior mean of y is gamma_beta + the GP fitted on the residual y - gamma_beta(S)
with the same kernel (R&W eq. 2.41). So the map is that gamma and the residual refitted on it.

gamma is linear in its translation and scale but not in its rotation. The map's estimate is the
formula linearised about the Kabsch fit, as the selection's :class:`~ptcore.maps.gamma_basis.GammaBasis`
linearises it (H the derivative of gamma in translation, small angles on the target side, scale),
one step, applied exactly (R <- exp([w]_x) R, c <- c (1 + eps)): exact for a translation and a
scale, first order in the angles. Iterating the step to its fixed point (the similarity minimising
sum_i (y_i - gamma(S)_i)^T K_y^-1 (y_i - gamma(S)_i), :func:`stationary_gls_affine`) is not the
map's estimate: the weighted residual is not convex in the rotation and is flat along the smooth
motions the kernel already explains, and on the real 2-D surfaces the iteration runs 8-29 deg
from Kabsch (the step: 1-19 deg), on one of them 175 deg (docs/selection.md).

The kernel and noise are those of the residual fitted on the Kabsch residual (its likelihood search
runs once; the GLS estimate is computed with them held, not alternated with the search: see
docs/selection.md). K_y is unchanged by the step: the residual's input frame follows gamma(S),
which moves by a similarity, so the normalised inputs, the kernel matrix and its Cholesky factor
stay those of the fit (the residual's refit is a triangular solve). As the noise dominates the
kernel (K_y -> sn2 I) the estimate tends to ordinary least squares, i.e. Kabsch / Umeyama.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.linalg import solve_triangular
from scipy.linalg.lapack import dpotrf, dpotrs

from ptcore._threads import single_threaded
from ptcore.affine import AffineMap
from ptcore.maps.gamma_basis import GammaBasis

GAMMA_FITS = ("kabsch", "gls")

#: :func:`stationary_gls_affine` stops when a step moves gamma at the keypoints by less than this x their spread
STEP_TOL = 1e-10
#: ... or after this many (with a warning); each costs O(N d p)
MAX_STEPS = 200
#: a step that does not lower the weighted residual is halved up to this many times
HALVINGS = 40


def check_gamma_fit(value) -> str:
    """The option's value, or a one-line ValueError naming ``gamma_fit``."""
    if value not in GAMMA_FITS:
        raise ValueError(f"gamma_fit: expected one of {', '.join(map(repr, GAMMA_FITS))}, got {value!r}")
    return value


def gls_step(affine: AffineMap, factor: np.ndarray, inputs_unit: float, source: np.ndarray, target: np.ndarray):
    """One GLS step about ``affine``: (beta (p,), basis) with beta = (H K_y^-1 H^T)^-1 H K_y^-1 y.

    factor: the lower Cholesky factor L of K_y at the keypoints (N, N); y (N d) the residuals
    target - affine(source) stacked per output, H^T (N d, p) the basis functions at affine(source)
    in the frame's units (``inputs_unit``: the rotation and scale columns are a / unit). Raises
    numpy's LinAlgError where the keypoints do not determine gamma's parameters."""
    g = affine(source)
    basis = GammaBasis.from_affine(affine, inputs_unit)
    G = basis(g)  # (N, d, p)
    n, d, p = G.shape
    Q = solve_triangular(factor, G.reshape(n, d * p), lower=True, check_finite=False).reshape(n * d, p)
    z = solve_triangular(factor, target - g, lower=True, check_finite=False).reshape(n * d)
    beta = _normal_solve(Q, z)  # (H K_y^-1 H^T)^-1 H K_y^-1 y, summed over the outputs
    return beta, basis


def apply_step(affine: AffineMap, beta: np.ndarray, basis: GammaBasis) -> AffineMap:
    """gamma with the parameters beta (translation, small angles, scale; the basis's units) applied
    exactly: A <- (1 + eps) exp([w]_x) A, target mean <- target mean + t."""
    d = basis.dim
    t = beta[:d]
    R = np.eye(d)
    k = d
    if basis.rotation:
        if d == 3:
            w = beta[3:6] / basis.unit
            R = _rotation(w)
            k = 6
        else:
            a = float(beta[2]) / basis.unit
            R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
            k = 3
    c = 1.0 + float(beta[k]) / basis.unit if basis.scale else 1.0
    out = AffineMap(rotation=affine.rotation, scale=affine.scale, rank_tol=affine.rank_tol)
    out.rotation_ = R @ affine.rotation_
    out.scale_ = affine.scale_ * c
    out.A_ = out.scale_ * out.rotation_
    out.source_mean_ = affine.source_mean_
    out.target_mean_ = affine.target_mean_ + t  # gamma(mean S): no longer the targets' mean
    out.rank_ = affine.rank_
    return out


def _rotation(w: np.ndarray) -> np.ndarray:
    """exp([w]_x) by Rodrigues' formula (scipy's expm costs ~1000x more on a 3 x 3 here)."""
    theta = float(np.linalg.norm(w))
    W = np.array([[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]])
    if theta < 1e-8:  # the series to second order: the next term is below 1e-24
        return np.eye(3) + W + 0.5 * W @ W
    return np.eye(3) + (np.sin(theta) / theta) * W + ((1.0 - np.cos(theta)) / theta**2) * (W @ W)


def gls_affine(affine: AffineMap, factor: np.ndarray, inputs_unit: float, source, target) -> AffineMap:
    """The map's GLS gamma: one step of R&W's formula linearised about ``affine`` (the Kabsch fit)."""
    beta, basis = gls_step(affine, factor, inputs_unit, source, target)
    return apply_step(affine, beta, basis)


def stationary_gls_affine(affine: AffineMap, factor: np.ndarray, inputs_unit: float, source, target):
    """The step iterated to its fixed point -> (gamma, steps taken): Gauss-Newton from ``affine``, each
    step halved until it lowers the weighted residual, K_y's factor L held. Not the map's estimate
    (see the module docstring): the diagnostic that measures how far the nonlinear GLS estimate runs.

    Every step's L^-1 H^T and L^-1 y come from one triangular solve made before the first: gamma(S)
    is a similarity of gamma0(S), and the basis functions are linear in (1, gamma(S)), so
    L^-1 of them is the same combination of L^-1 1 and L^-1 (gamma0(S) - gamma0(mean S)): a step
    costs O(N d p), not the O(N^2 d p) of :func:`gls_step`."""
    d = source.shape[1]
    g0 = affine(source)
    spread = max(float(np.sqrt(np.mean(np.sum((g0 - g0.mean(axis=0)) ** 2, axis=1)))), 1e-300)
    with single_threaded():
        solved = solve_triangular(
            factor, np.column_stack([np.ones(len(source)), g0 - affine.target_mean_, target]), lower=True
        )
    one, a0, yt = solved[:, 0], solved[:, 1 : 1 + d], solved[:, 1 + d :]
    A0inv, start = np.linalg.inv(affine.A_), affine

    def whitened(aff):
        """(L^-1 (gamma(S) - gamma(mean S)), L^-1 (y - gamma(S))), from A A0^-1 and gamma(mean S) alone."""
        a = a0 @ (aff.A_ @ A0inv).T
        return a, yt - a - one[:, None] * aff.target_mean_

    a, z = whitened(affine)
    objective = float(np.sum(z * z))  # (y - gamma(S))^T K_y^-1 (y - gamma(S)), summed over the outputs
    for step in range(1, MAX_STEPS + 1):
        basis = GammaBasis.from_affine(affine, inputs_unit)
        Q = basis(affine.target_mean_ + a)  # L^-1 H^T: the translation columns are L^-1 1 ...
        Q[:, :, :d] *= one[:, None, None]  # ... the others linear in gamma(S) - gamma(mean S)
        beta = _normal_solve(Q.reshape(-1, Q.shape[2]), z.reshape(-1))
        # halve a step that does not lower the weighted residual (the rotation makes it non-convex: a
        # full step can overshoot to another stationary point, on one 2-D surface 175 deg away)
        for _ in range(HALVINGS):
            new = apply_step(affine, beta, basis)
            a_new, z_new = whitened(new)
            # a step below 1e-6 of the spread is taken as it is: the objective's rounding cannot judge it
            small = float(np.max(np.abs(new(source) - affine(source)))) <= 1e-6 * spread
            if small or float(np.sum(z_new * z_new)) <= objective:
                break
            beta = 0.5 * beta
        else:
            return affine, step  # no step lowers it any more: a minimum, to rounding
        moved = float(np.max(np.abs(new(source) - affine(source))))
        affine, a, z, objective = new, a_new, z_new, float(np.sum(z_new * z_new))
        if moved <= STEP_TOL * spread:
            return affine, step
    warnings.warn(
        f"gamma_fit: the GLS estimate moved gamma by {moved:.3g} after {MAX_STEPS} Gauss-Newton steps "
        f"(from Kabsch by {float(np.max(np.abs(affine(source) - start(source)))):.3g}); kept the last",
        RuntimeWarning,
        stacklevel=3,
    )
    return affine, MAX_STEPS


def _normal_solve(Q: np.ndarray, z: np.ndarray) -> np.ndarray:
    """(Q^T Q)^-1 Q^T z by Cholesky; LinAlgError where Q^T Q is not positive definite."""
    chol, info = dpotrf(Q.T @ Q, lower=1, clean=1)
    if info != 0:
        raise np.linalg.LinAlgError("gamma_fit: H K_y^-1 H^T is not positive definite")
    beta, info = dpotrs(chol, Q.T @ z, lower=1)
    return beta


def fit_gamma(affine: AffineMap, residual, source: np.ndarray, target: np.ndarray, gamma_fit: str) -> AffineMap:
    """The map's gamma as ``gamma_fit`` asks: ``affine`` itself for ``"kabsch"`` (nothing computed:
    the default map is the one it always was); for ``"gls"`` the GLS gamma, with the residual
    refitted on it (its hyperparameters kept, its factor too: see the module docstring). A residual
    without an exact factor (the SVGP above "auto"'s crossover) keeps Kabsch, with a warning."""
    if check_gamma_fit(gamma_fit) == "kabsch":
        return affine
    model = getattr(residual, "model_", residual)  # "auto": the model it chose
    factor = getattr(model, "chol_", None)
    if factor is None or not hasattr(model, "x_scale_"):
        warnings.warn(
            f"gamma_fit: 'gls' needs the exact GP's factor; the {type(model).__name__} fitted here has none: "
            "gamma stays Kabsch",
            RuntimeWarning,
            stacklevel=3,
        )
        return affine
    try:
        new = gls_affine(affine, factor, model.x_scale_, source, target)
    except np.linalg.LinAlgError:
        warnings.warn(
            "gamma_fit: the keypoints do not determine gamma's parameters (too few or collinear for its "
            "rotation): gamma stays Kabsch",
            RuntimeWarning,
            stacklevel=3,
        )
        return affine
    gS = new(source)
    # gamma_new(gamma_old^-1(g)) = A_new A_old^-1 (g - gamma_old(mean S)) + gamma_new(mean S): a similarity
    motion = (new.A_ @ np.linalg.inv(affine.A_), affine.target_mean_, new.target_mean_)
    residual.refit(gS, target - gS, motion)
    return new
