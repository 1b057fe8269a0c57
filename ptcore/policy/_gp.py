"""Exact multi-output GP regression with one shared squared-exponential kernel.

All outputs share length scales and noise (the paper's appendix: one factorisation of
K + sigma_n^2 I serves every output), so one Cholesky factor and one kernel vector per query serve
position, phase, orientation, stiffness, damping and gripper channels alike. Outputs are modelled
in units of their own prior standard deviation: the kernel has unit signal variance and each
channel c is scaled by ``scale[c]`` outside.

Shapes: N training inputs, M queries, D input dims, C output channels.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_factor, cho_solve, solve_triangular

from ptcore._threads import single_threaded
from ptcore.kernels import SEKernel

_UNIT = SEKernel()  # unit lengthscales and signal variance: the inputs come length-scaled


def se_kernel(A: np.ndarray, B: np.ndarray) -> np.ndarray:
    """Unit-variance SE kernel between already length-scaled inputs A (M, D), B (N, D) -> (M, N)."""
    return _UNIT(A, B)


class SharedKernelGP:
    """GP posterior for C outputs with a common SE kernel on length-scaled inputs.

    fit(U (N, D) scaled inputs, Y (N, C) standardised zero-mean targets, noise) computes
    ``alpha = (K + noise I)^-1 Y`` and the Cholesky factor; queries are in scaled units too.
    """

    def fit(self, U: np.ndarray, Y: np.ndarray, noise, label_noise: np.ndarray | None = None) -> SharedKernelGP:
        """noise: float, shared; label_noise: optional (N,) added per input (heteroscedastic)."""
        U = np.ascontiguousarray(U, dtype=np.float64)
        Y = np.ascontiguousarray(Y, dtype=np.float64)
        with single_threaded():
            K = se_kernel(U, U)
            K[np.diag_indices_from(K)] += noise if label_noise is None else noise + label_noise
            self.chol_ = cho_factor(K, lower=True)
            self.alpha_ = cho_solve(self.chol_, Y)
        self.U_ = U
        self.noise_ = float(noise)
        return self

    @classmethod
    def from_arrays(cls, U: np.ndarray, L: np.ndarray, alpha: np.ndarray, noise: float) -> SharedKernelGP:
        gp = cls()
        gp.U_ = np.asarray(U, dtype=np.float64)
        gp.chol_ = (np.asarray(L, dtype=np.float64), True)
        gp.alpha_ = np.asarray(alpha, dtype=np.float64)
        gp.noise_ = float(noise)
        return gp

    def predict(
        self, Uq: np.ndarray, return_var: bool = False, return_grad: bool = False, return_grad_mean: bool = True
    ):
        """Uq (M, D) -> mean (M, C) [, var (M,) unit-prior latent variance in [0, 1]]
        [, grad_mean (M, C, D), grad_var (M, D)] (gradients w.r.t. the scaled inputs);
        ``return_grad_mean=False`` gives None for grad_mean (not computed)."""
        Uq = np.atleast_2d(np.asarray(Uq, dtype=np.float64))
        with single_threaded():
            Ks = se_kernel(Uq, self.U_)  # (M, N)
            mean = Ks @ self.alpha_
            out = [mean]
            if return_var or return_grad:
                # the factor is finite by construction: skip scipy's scan of the N x N matrix
                W = cho_solve(self.chol_, Ks.T, check_finite=False).T  # (M, N): (K + noise)^-1 k*
                var = np.clip(1.0 - np.einsum("mn,mn->m", Ks, W), 0.0, 1.0)
                if return_var:
                    out.append(var)
                if return_grad:
                    dK = _UNIT.input_grad(Uq, self.U_, Ks)  # d k(u, u_i) / du, (M, N, D)
                    grad_mean = np.einsum("mnd,nc->mcd", dK, self.alpha_) if return_grad_mean else None
                    grad_var = -2.0 * np.einsum("mnd,mn->md", dK, W)
                    out.extend([grad_mean, grad_var])
        return out[0] if len(out) == 1 else tuple(out)

    def log_marginal_likelihood(self, Y: np.ndarray) -> float:
        """Sum over channels of log p(Y[:, c]) under the fitted kernel (for hyperparameter search)."""
        L = self.chol_[0]
        n, c = Y.shape
        fit = np.einsum("nc,nc->", Y, self.alpha_)
        logdet = 2.0 * np.log(np.diag(L)).sum()
        return float(-0.5 * fit - 0.5 * c * logdet - 0.5 * n * c * np.log(2 * np.pi))


def lower_factor(gp: SharedKernelGP) -> np.ndarray:
    """The lower Cholesky factor as a plain array (cho_factor leaves garbage above the diagonal)."""
    return np.tril(gp.chol_[0])


__all__ = ["SharedKernelGP", "se_kernel", "lower_factor", "solve_triangular"]
