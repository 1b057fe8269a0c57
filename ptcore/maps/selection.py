"""Which keypoint to observe next: greedy selection by the exact GP map's posterior variance.

A GP's posterior variance after observing the residual at a new input depends only on where the
input is, not on the value observed there. So for every candidate keypoint (a grid node not yet
used, a tag corner not yet seen) the reduction of the map's uncertainty along the demonstration's
positions can be computed before anything is measured, and the keypoints chosen greedily.

Everything is in the fitted :class:`~ptcore.maps.gp.ExactGPResidual`'s own normalised frame
(``u = frame_(x)``; a training input, here a candidate, has its flat axes set to 0 as in the fit,
queries keep theirs), with its kernel ``k(u, u') = sf2 exp(-|u - u'|^2_l / 2)``, its noise
``sn2`` (+ the fit's jitter) and its Cholesky factor ``L`` of ``K + sn2 I``. With
``w_c = L^-1 k(X, c)`` and ``v_q = L^-1 k(X, q)``:

    conditional variance of the candidate's observation   s_c    = k(c, c) + sn2 - |w_c|^2
    conditional covariance of a query row and candidate     C_rc   = k(r, c) - v_r . w_c
    variance of row r after adding c                        var_r  - C_rc^2 / s_c

A "row" is the value of psi at a query (criterion ``"position"``), or one direction of psi's
derivative at a query (``"jacobian"``: ``k(r, c)`` is then the kernel's derivative in the query,
the paper's ``K^10``). Adding the chosen candidate c* borders the Cholesky factor by one row
``[w_c*, sqrt(s_c*)]`` (the rank-one update: no refactorisation); its new row of ``L^-1 k(., c)``
is ``e_c = (k(c*, c) - w_c* . w_c) / sqrt(s_c*)``, and ``C <- C - C[:, c*] e / sqrt(s_c*)``,
``s <- s - e^2``: O(rows x candidates) per step (C is kept as C0 minus the steps' outer products,
and only its column norms, the scores, are updated: one matrix-vector product per step).

The criterion is the integrated posterior variance along the queries:

- ``"position"``: sum over queries of Var psi(q) (each output's; the outputs share the kernel), the
  square of :meth:`PolicyTransport.transport`'s ``position_std``;
- ``"jacobian"``: sum over queries of sum_j Var(J_phi)_ij (any output i), the element-wise variance
  :meth:`PolicyTransport.jacobian` returns with ``return_var=True``, ``Var(J_psi) (A * A)``: the
  derivative of psi along the rows of ``diag(|A_k.|) axes`` (the stiffness, damping and
  orientation follow J).

With ``gamma_basis`` (``suggest_keypoints(..., gamma_uncertainty=True)``, criterion ``"position"``)
the rows' variance also has gamma's term: gamma's parameters as the GP's linear mean with a vague
prior (:mod:`ptcore.maps.gamma_basis`, R&W 2006 sec. 2.7). Its (p x p) matrix and its candidates'
and rows' arrays are updated by the same bordered row (no refit per candidate); a step then costs
O(rows x p x d + candidates x p^2 x d) more. The criterion is then the mean over the outputs.

The hyperparameters stay fixed while choosing: the greedy order is what the current map's
posterior expects. After the chosen keypoints are measured, fit the map on them (which
re-optimises the hyperparameters) and, if the lengthscales moved, choose again.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.linalg import solve_triangular

from ptcore._threads import single_threaded
from ptcore._validation import as_count, as_points, check_fitted
from ptcore.kernels import SEKernel
from ptcore.maps.gamma_basis import BasisTerm, GammaBasis
from ptcore.maps.gp import _JITTER, ExactGPResidual

CRITERIA = ("position", "jacobian")


@dataclass
class KeypointSuggestion:
    """The greedy choice of k of C candidates along M query points.

    order (k,): indices into the candidates, in the order chosen; points (k, d) = candidates[order];
    std (k + 1,): the criterion's RMS std over the queries before (index 0) and after each addition
    (``"position"``: sqrt of the mean of position_std^2, metres; ``"jacobian"``: sqrt of the mean of
    sum_j Var(J)_ij, unitless); query_std (k + 1, M): the same per query; gain (C,): how much each
    candidate alone would lower ``std[0]`` (the first step's scores, as a std); criterion;
    cholesky (N + k, N + k): the map's factor bordered by the chosen keypoints (normalised units);
    gamma_uncertainty: whether std includes gamma's parameters' term (:mod:`ptcore.maps.gamma_basis`;
    then the RMS over the outputs, which that term couples); gamma_term: that term's
    :class:`~ptcore.maps.gamma_basis.BasisTerm` after the last step (normalised units).
    """

    order: np.ndarray
    points: np.ndarray
    std: np.ndarray
    query_std: np.ndarray
    gain: np.ndarray
    criterion: str
    cholesky: np.ndarray
    gamma_uncertainty: bool = False
    gamma_term: BasisTerm | None = field(default=None, repr=False)  # its state after the last step

    def to_json(self) -> dict:
        return {
            "criterion": self.criterion,
            "gamma_uncertainty": self.gamma_uncertainty,
            "order": self.order.tolist(),
            "points": self.points.tolist(),
            "std": self.std.tolist(),
            "gain": self.gain.tolist(),
        }


def exact_gp(residual):
    """The fitted :class:`~ptcore.maps.gp.ExactGPResidual` behind a residual ("gp", or "auto" when it
    chose the exact GP); a one-line ValueError for any other."""
    model = getattr(residual, "model_", residual)  # "auto": the model it chose
    if not isinstance(model, ExactGPResidual):
        name = getattr(model, "method", type(model).__name__) if model is not None else "affine"
        raise ValueError(
            f"method: keypoint suggestion needs the exact GP map (method 'gp', or 'auto' up to its "
            f"crossover), this map's residual is {name!r}"
        )
    check_fitted(model, "alpha_")
    return model


def _kernel(theta: np.ndarray, a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The map's kernel between normalised points a (A, d) and b (B, d): as ``ExactGPResidual._factor``."""
    return SEKernel.from_theta(theta, a.shape[1])(a, b)


def _rows(model, uq: np.ndarray, criterion: str, weights: np.ndarray | None):
    """Prior cross-covariance of the query rows with points, as a function, and the rows' weights:
    (R, B) matrices for points (B, d); R = M (position) or M d (jacobian, directions R_ of the derivative)."""
    d = uq.shape[1]
    theta = model.theta_
    ls2 = np.exp(2 * theta[:d])
    if criterion == "position":
        return lambda b: _kernel(theta, uq, b), np.full(len(uq), np.exp(theta[d]))
    # the derivative's directions in u: rows of R = diag(sqrt r) axes, as variance_to_base turns them
    axes = model.frame_.axes_
    r = np.ones(d) if weights is None else weights
    R = np.sqrt(r)[:, None] * axes  # (d base, d principal): base direction k of the derivative in u
    prior = np.einsum("kj,j,kj->k", R, np.exp(theta[d]) / ls2, R)  # diag(R diag(sf2 / l^2) R^T)

    def cross(b):
        k = _kernel(theta, uq, b)  # (M, B)
        dk = -k[:, None, :] * (uq[:, :, None] - b.T[None, :, :]) / ls2[None, :, None]  # (M, d principal, B)
        return np.matmul(R, dk).reshape(len(uq) * d, len(b))

    return cross, np.tile(prior, len(uq))


def _checked(model, candidates, along, k, criterion: str, gamma: bool):
    """The inputs of :func:`suggest` validated (one-line ValueErrors naming the argument)."""
    if criterion not in CRITERIA:
        raise ValueError(f"criterion: expected one of {list(CRITERIA)}, got {criterion!r}")
    if gamma and criterion != "position":
        raise ValueError(
            f"gamma_uncertainty: only with criterion 'position' (gamma's Jacobian term is not built), got {criterion!r}"
        )
    check_fitted(model, "alpha_")
    d = model.train_u_.shape[1]
    candidates = as_points("candidates", candidates, dim=d, min_rows=1)
    along = as_points("along", along, dim=d, min_rows=1)
    k = as_count("k", k)
    if k > len(candidates):
        raise ValueError(f"k: {k} keypoints asked for, but there are only {len(candidates)} candidates")
    return candidates, along, k


def suggest(
    model,
    candidates: np.ndarray,
    along: np.ndarray,
    k: int,
    criterion: str = "position",
    jacobian_weights: np.ndarray | None = None,
    gamma_basis: GammaBasis | None = None,
    keypoints: np.ndarray | None = None,
    gamma_precision: np.ndarray | None = None,
) -> KeypointSuggestion:
    """Greedy choice of k of the candidates for a fitted ExactGPResidual (see the module docstring).

    candidates (C, d), along (M, d): points in the residual's input space (gamma's image);
    jacobian_weights (d,): r_k = sum_j A_kj^2 of gamma's matrix (None: ones), for ``"jacobian"``.
    gamma_basis: gamma's parameters as the GP's linear mean (:mod:`ptcore.maps.gamma_basis`; criterion
    ``"position"``), with keypoints (N, d) the map's keypoints in gamma's image (the residual's
    training inputs before flattening) and gamma_precision (p, p) the prior's B^-1 (None: the vague
    prior, 0). Candidates already chosen are not chosen again; existing keypoints among them may be
    (they lower the variance by as much as a repeated noisy observation does: little)."""
    candidates, along, k = _checked(model, candidates, along, k, criterion, gamma_basis is not None)
    d = model.train_u_.shape[1]
    frame, theta = model.frame_, model.theta_
    sf2, noise = float(np.exp(theta[d])), float(np.exp(theta[d + 1])) + _JITTER
    X, L = model.train_u_, model.chol_
    n, m, nc = len(X), len(along), len(candidates)
    with single_threaded():
        uc = frame.training_inputs(candidates)
        uq = frame(along)
        cross, row_var = _rows(model, uq, criterion, jacobian_weights)
        W = np.empty((n + k, nc))  # L^-1 k(X, c), one row more per chosen keypoint
        W[:n] = solve_triangular(L, _kernel(theta, X, uc), lower=True, check_finite=False)
        V = solve_triangular(L, cross(X).T, lower=True, check_finite=False)  # (N, R)
        C0 = cross(uc) - V.T @ W[:n]  # (R, C) conditional covariances before any addition
        row_var = row_var - np.sum(V * V, axis=0)
        s = sf2 + noise - np.sum(W[:n] ** 2, axis=0)  # conditional variance of each candidate's observation
        term = None
        if gamma_basis is not None:  # gamma's parameters: a (p x p) term of its own, updated alongside
            g = as_points("keypoints", keypoints, dim=d, min_rows=1)
            if len(g) != n:
                raise ValueError(f"keypoints: {len(g)} points for the map's {n} keypoints")
            term = BasisTerm(
                gamma_basis(g), gamma_basis(candidates), gamma_basis(along), L, W[:n], V, C0, gamma_precision
            )
        norm = np.einsum("rc,rc->c", C0, C0)  # sum_r C_rc^2, kept up to date below
        F = np.empty((k, len(row_var)))  # the rows' new factor entries, one per step: C_t = C0 - F^T W[n:]
        chol = np.zeros((n + k, n + k))
        chol[:n, :n] = L
        per = d if criterion == "jacobian" else 1
        query_var = np.empty((k + 1, m))
        query_var[0] = _query_variance(row_var, term, m, per)
        order = np.empty(k, dtype=np.int64)
        free = np.ones(nc, dtype=bool)
        gain_var = None
        for t in range(k):
            score = np.maximum(norm, 0.0) / np.maximum(s, 1e-300)
            if term is not None:
                score = score + term.gains(norm, s)
            score = np.where(free, score, -np.inf)
            if gain_var is None:
                gain_var = np.where(free, score, 0.0)
            c = int(np.argmax(score))
            order[t], free[c] = c, False
            root = np.sqrt(s[c])
            chol[n + t, : n + t] = W[: n + t, c]
            chol[n + t, n + t] = root
            e = (_kernel(theta, uc[c : c + 1], uc)[0] - W[: n + t, c] @ W[: n + t]) / root
            f = (C0[:, c] - F[:t].T @ W[n : n + t, c]) / root
            # |C_t+1[:, j]|^2 = |C_t[:, j]|^2 - 2 e_j (C_t^T f)_j + e_j^2 |f|^2, without forming C_t+1:
            # one product with C0 per step instead of a rank-one update of the whole (R, C) matrix
            ctf = C0.T @ f - W[n : n + t].T @ (F[:t] @ f)
            if term is not None:
                term.add(c, root, f, e, ctf)
            norm = norm - 2.0 * e * ctf + e * e * (f @ f)
            W[n + t], F[t] = e, f
            s = s - e * e
            row_var = row_var - f * f
            query_var[t + 1] = _query_variance(row_var, term, m, per)
    scale = model.y_scale_ / (model.x_scale_ if criterion == "jacobian" else 1.0)
    total0 = float(query_var[0].mean())
    gain = (np.sqrt(total0) - np.sqrt(np.maximum(total0 - gain_var / m, 0.0))) * scale
    return KeypointSuggestion(
        order=order,
        points=candidates[order],
        std=np.sqrt(query_var.mean(axis=1)) * scale,
        query_std=np.sqrt(query_var) * scale,
        gain=gain,
        criterion=criterion,
        cholesky=chol,
        gamma_uncertainty=term is not None,
        gamma_term=term,
    )


def _query_variance(row_var, term, m: int, per: int) -> np.ndarray:
    """(M,) the criterion per query: psi's rows summed per query, plus gamma's term when there is one."""
    out = np.maximum(row_var, 0.0).reshape(m, per).sum(axis=1)
    if term is not None:
        out = out + np.maximum(term.row_variance(), 0.0)
    return out


def farthest_points(points, n: int) -> np.ndarray:
    """Indices (n,) of n well-spread points (N, d): farthest-point order from the point nearest the
    centroid (deterministic; the first n of the order for any larger n are the same)."""
    points = as_points("points", points, min_rows=1)
    n = as_count("n", n)
    if n > len(points):
        raise ValueError(f"n: {n} points asked for, but there are only {len(points)}")
    order = np.empty(n, dtype=np.int64)
    order[0] = int(np.argmin(np.sum((points - points.mean(axis=0)) ** 2, axis=1)))
    dist = np.sum((points - points[order[0]]) ** 2, axis=1)
    for i in range(1, n):
        order[i] = int(np.argmax(dist))
        dist = np.minimum(dist, np.sum((points - points[order[i]]) ** 2, axis=1))
    return order
