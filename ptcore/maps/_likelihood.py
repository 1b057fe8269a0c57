"""The exact GP's Gaussian likelihood: its negative log marginal likelihood and gradient in the
log hyperparameters, for the residual map's L-BFGS search (and the same objective by GPyTorch's
autograd, ``backend="gpytorch"``).

theta = [log l_1..l_d, log sf2, log sn2]; the p outputs share the kernel, so one Cholesky factor of
K = k + (sn2 + jitter) I serves them all:

    NLL          = 0.5 sum_c z_c^T K^-1 z_c + p log|L| + 0.5 n p log 2 pi
    dNLL/dtheta  = -0.5 tr((alpha alpha^T - p K^-1) dK/dtheta),   alpha = K^-1 z

One evaluation is one Cholesky factorisation, one solve for alpha, K^-1 from the factor (LAPACK
``dpotri``, lower triangle only) and a few products: the traces for the lengthscales come from
:class:`ptcore.kernels.SEKernel` without an (N, N) array per hyperparameter, and those for sf2 and
sn2 from identities, dK/dlog sf2 = K - (sn2 + jitter) I (so tr(K^-1 dK) = n - (sn2 + jitter)
tr K^-1 and k alpha = z - (sn2 + jitter) alpha) and dK/dlog sn2 = sn2 I.
"""

from __future__ import annotations

import warnings

import numpy as np
from scipy.linalg import cho_solve
from scipy.linalg.lapack import dpotrf, dpotri

from ptcore._threads import torch_single_threaded
from ptcore.kernels import SEKernel

JITTER = 1e-10
_FAILED = 1e25  # the objective where K is not positive definite (L-BFGS-B backs off)


def nll_isotropic(log_l, log_sf2, log_sn2, sq_dist, z):
    """Negative log marginal likelihood (without the constant) for an isotropic lengthscale, from
    the unscaled squared distances ``sq_dist`` (N, N); inf where K is not positive definite."""
    kernel = SEKernel(np.exp(log_l), np.exp(log_sf2))
    K = kernel.from_sq(sq_dist / np.exp(2 * log_l))
    K[np.diag_indices_from(K)] += np.exp(log_sn2) + JITTER
    L, info = dpotrf(K, lower=1, clean=1, overwrite_a=1)
    if info != 0:
        return np.inf
    alpha = cho_solve((L, True), z, check_finite=False)
    return 0.5 * np.sum(z * alpha) + z.shape[1] * np.sum(np.log(np.diag(L)))


def nll_isotropic_profiled(log_l, log_ratio, sq_dist, z):
    """(NLL without the constant, log sf2) for an isotropic lengthscale and a noise-to-signal ratio
    sn2 / sf2 = exp(log_ratio), at the signal variance that minimises the NLL for them.

    With K = sf2 (k_1 + r I), k_1 the unit kernel, z^T K^-1 z = q / sf2 and log|K| = n log sf2 +
    log|k_1 + r I|, so the NLL is least at sf2 = q / (n p): one factorisation gives the best signal
    variance as well as the likelihood there ((inf, 0) where k_1 + r I is not positive definite)."""
    n, p = z.shape
    K = np.exp(sq_dist * (-0.5 / np.exp(2 * log_l)))
    K[np.diag_indices_from(K)] += np.exp(log_ratio) + JITTER
    L, info = dpotrf(K, lower=1, clean=1, overwrite_a=1)
    if info != 0:
        return np.inf, 0.0
    q = float(np.sum(z * cho_solve((L, True), z, check_finite=False)))
    if not q > 0:
        return np.inf, 0.0
    sf2 = q / (n * p)
    return 0.5 * n * p * (1.0 + np.log(sf2)) + p * float(np.sum(np.log(np.diag(L)))), float(np.log(sf2))


def nll_value(theta, u, z) -> float:
    """The NLL (without the constant) at theta for inputs u (N, d), outputs z (N, p); inf where K
    is not positive definite. One Cholesky factorisation, no gradient."""
    d = u.shape[1]
    K = SEKernel.from_theta(theta, d)(u)
    K[np.diag_indices_from(K)] += np.exp(theta[d + 1]) + JITTER
    L, info = dpotrf(K, lower=1, clean=1, overwrite_a=1)
    if info != 0:
        return np.inf
    alpha = cho_solve((L, True), z, check_finite=False)
    return float(0.5 * np.sum(z * alpha) + z.shape[1] * np.sum(np.log(np.diag(L))))


class MarginalLikelihood:
    """The NLL and its gradient as a function of theta for fixed normalised inputs u (N, d) and
    outputs z (N, p), for an optimiser that calls it many times: the per-axis squared differences
    are computed once, and the (N, N) kernel, factor and inverse live in buffers kept between
    calls (fresh 1.3 MB arrays at N = 400 cost more in page faults than the arithmetic on them).
    The buffers are Fortran-ordered so that LAPACK factorises and inverts them in place; the
    matrices are symmetric, so their flat order is the same either way."""

    def __init__(self, u: np.ndarray, z: np.ndarray, sq_axes: np.ndarray | None = None):
        self.u = np.ascontiguousarray(u, dtype=np.float64)
        self.z = np.ascontiguousarray(z, dtype=np.float64)
        n, d = self.u.shape
        # (d, N N), D_j of dK/dlog l_j = K o D_j / l_j^2; given where another fit on these inputs made them
        self.sq_axes = SEKernel.sq_axes(self.u) if sq_axes is None else sq_axes
        self._k = np.empty((n, n), order="F")
        self._factor = np.empty((n, n), order="F")
        self._outer = np.empty((n, n))  # alpha alpha^T (symmetric: its order does not matter)
        self.evaluations = 0

    def __call__(self, theta: np.ndarray):
        """(NLL, gradient (d + 2,)) at theta = [log l_1..l_d, log sf2, log sn2]."""
        self.evaluations += 1
        u, z = self.u, self.z
        n, d = u.shape
        p = z.shape[1]
        kernel = SEKernel.from_theta(theta, d)
        sn2 = float(np.exp(theta[d + 1]))
        noise = sn2 + JITTER
        K, flat = self._k, self._k.reshape(-1, order="F")
        np.dot(np.exp(-2.0 * theta[:d]), self.sq_axes, out=flat)  # r^2
        flat *= -0.5
        np.exp(flat, out=flat)
        flat *= kernel.signal_var
        flat[:: n + 1] += noise
        L = self._factor
        np.copyto(L, K)
        L, info = dpotrf(L, lower=1, clean=1, overwrite_a=1)
        if info != 0:
            return _FAILED, np.zeros_like(theta)
        alpha = cho_solve((L, True), z, check_finite=False)
        nll = 0.5 * np.sum(z * alpha) + p * np.sum(np.log(np.diag(L))) + 0.5 * n * p * np.log(2 * np.pi)
        k_inv, info = dpotri(L, lower=1, overwrite_c=1)  # lower triangle of K^-1; the upper stays 0
        if info != 0:
            return _FAILED, np.zeros_like(theta)
        tr_k_inv = float(np.trace(k_inv))
        aa = float(np.sum(alpha * alpha))
        za = float(np.sum(z * alpha))
        # B = alpha alpha^T - p K^-1, as alpha alpha^T - 2 p tril(K^-1) (the diagonal does not enter
        # the lengthscales' traces), then B o K, in the factor's buffer (all Fortran-ordered)
        outer = np.dot(alpha, alpha.T, out=self._outer).T  # symmetric: the transpose is the F-ordered view
        w = np.multiply(k_inv, -2.0 * p, out=k_inv)
        w += outer
        w *= K
        grad = np.empty_like(theta)
        grad[:d] = -0.5 * kernel.trace_dlog_lengthscale(w, self.sq_axes)
        # dK/dlog sf2 = K - noise I: alpha^T (K - noise I) alpha = z.alpha - noise |alpha|^2
        grad[d] = -0.5 * ((za - noise * aa) - p * (n - noise * tr_k_inv))
        grad[d + 1] = -0.5 * sn2 * (aa - p * tr_k_inv)
        return nll, grad


def nll_and_grad(theta, u, z):
    """(NLL, gradient (d + 2,)) at theta for the normalised inputs u (N, d) and outputs z (N, p)."""
    return MarginalLikelihood(u, z)(np.asarray(theta, dtype=np.float64))


def optimize_gpytorch(theta0, u, z, bounds, max_iter):
    """The same objective with GPyTorch's ScaleKernel(RBFKernel(ARD)) and GaussianLikelihood, by
    autograd and torch's L-BFGS over their (constrained) raw parameters -> (theta, evaluations)."""
    # torch and gpytorch: optional heavy dependencies, imported only for this backend
    import gpytorch
    import torch

    d = u.shape[1]
    with torch_single_threaded():
        x = torch.as_tensor(u, dtype=torch.float64)
        y = torch.as_tensor(z, dtype=torch.float64)
        noise_floor = float(np.exp(bounds[d + 1][0]))
        kernel = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=d)).double()
        likelihood = gpytorch.likelihoods.GaussianLikelihood(
            noise_constraint=gpytorch.constraints.GreaterThan(noise_floor)
        ).double()
        kernel.base_kernel.lengthscale = torch.as_tensor(np.exp(theta0[:d]), dtype=torch.float64)
        kernel.outputscale = float(np.exp(theta0[d]))
        likelihood.noise = max(float(np.exp(theta0[d + 1])), 1.01 * noise_floor)
        params = list(kernel.parameters()) + list(likelihood.parameters())
        opt = torch.optim.LBFGS(params, lr=1.0, max_iter=max_iter, line_search_fn="strong_wolfe")
        eye = torch.eye(len(x), dtype=torch.float64)
        evals = [0]

        def closure():
            opt.zero_grad()
            evals[0] += 1
            K = kernel(x).to_dense() + (likelihood.noise + JITTER) * eye
            L = torch.linalg.cholesky(K)
            alpha = torch.cholesky_solve(y, L)
            nll = 0.5 * (y * alpha).sum() + y.shape[1] * torch.log(torch.diagonal(L)).sum()
            nll.backward()
            return nll

        try:
            opt.step(closure)
        except RuntimeError as exc:  # Cholesky failure in a line search
            warnings.warn(f"gpytorch hyperparameter optimisation stopped early: {exc}", RuntimeWarning, stacklevel=2)
        with torch.no_grad():
            theta = np.concatenate(
                [
                    np.log(kernel.base_kernel.lengthscale.numpy().ravel()),
                    [np.log(kernel.outputscale.item()), np.log(likelihood.noise.item())],
                ]
            )
    lo = np.array([b[0] for b in bounds])
    hi = np.array([b[1] for b in bounds])
    return np.clip(theta, lo, hi), evals[0]
