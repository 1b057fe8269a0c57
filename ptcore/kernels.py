"""The squared-exponential (RBF) kernel: the one definition every GP in ptcore evaluates.

GPyTorch's separation is the model: a kernel object holds its hyperparameters (ARD lengthscales
``l`` and signal variance ``sf2``) and evaluates the covariance and its derivatives; the noise
(the likelihood) and the posterior (the model: the map's residual psi, the policy's shared-kernel
GP, KMP's time GP, the sparse map) live elsewhere and only call it::

    k(a, b)                 = sf2 exp(-0.5 r^2),  r^2 = sum_j (a_j - b_j)^2 / l_j^2
    d k(a, b) / d a_j       = -k(a, b) (a_j - b_j) / l_j^2              (paper's k^10)
    d2 k / d a_j d b_l |a=b = sf2 / l_j^2 [j = l]                       (k^11 at zero distance)
    d k / d log l_j         = k (a_j - b_j)^2 / l_j^2
    d k / d log sf2         = k

The squared distances are ``|a|^2 + |b|^2 - 2 a.b`` (one matrix product, clipped at 0 against
round-off), the form the exact GP map, its invertibility steps and the policy's GP used before it
lived here (their kernel matrices are unchanged to the bit); KMP and the sparse map summed squared
differences, which agree with it to rounding.
"""

from __future__ import annotations

import numpy as np

__all__ = ["SEKernel", "pairwise_sq"]


def pairwise_sq(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Squared Euclidean distances (len(a), len(b)), clipped at 0 against round-off."""
    sq = np.sum(a * a, 1)[:, None] + np.sum(b * b, 1)[None, :] - 2.0 * (a @ b.T)
    return np.maximum(sq, 0.0)


class SEKernel:
    """ARD squared-exponential kernel with lengthscales (d,) (or a scalar) and signal variance.

    ``SEKernel()`` is the unit kernel on inputs already divided by their lengthscales."""

    def __init__(self, lengthscale=1.0, signal_var: float = 1.0):
        self.lengthscale = np.asarray(lengthscale, dtype=np.float64)
        self.signal_var = float(signal_var)
        self._unit_scale = bool(np.all(self.lengthscale == 1.0))

    @classmethod
    def from_theta(cls, theta: np.ndarray, d: int) -> SEKernel:
        """From the log hyperparameters ``theta = [log l_1..l_d, log sf2, ...]`` of the GP maps."""
        theta = np.asarray(theta, dtype=np.float64)
        return cls(np.exp(theta[:d]), float(np.exp(theta[d])))

    def scaled(self, a: np.ndarray) -> np.ndarray:
        """Inputs divided by the lengthscales (the unit kernel's inputs)."""
        return a if self._unit_scale else a / self.lengthscale

    def scaled_sq(self, a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
        """r^2 (A, B) between a (A, d) and b (B, d) (b = a when None)."""
        sa = self.scaled(a)
        return pairwise_sq(sa, sa if b is None else self.scaled(b))

    def from_sq(self, sq: np.ndarray) -> np.ndarray:
        """k from r^2 (any shape)."""
        k = np.exp(-0.5 * sq)
        return k if self.signal_var == 1.0 else self.signal_var * k

    def __call__(self, a: np.ndarray, b: np.ndarray | None = None) -> np.ndarray:
        """K (A, B) between a (A, d) and b (B, d) (b = a when None)."""
        return self.from_sq(self.scaled_sq(a, b))

    def diag(self, a: np.ndarray) -> np.ndarray:
        """k(a_m, a_m) (A,): the prior variance."""
        return np.full(len(a), self.signal_var)

    def input_grad(self, a: np.ndarray, b: np.ndarray, k: np.ndarray | None = None) -> np.ndarray:
        """d k(a_m, b_n) / d a_mj (A, B, d); ``k`` the kernel matrix k(a, b) when already at hand."""
        k = self(a, b) if k is None else k
        return -k[:, :, None] * (a[:, None, :] - b[None, :, :]) / self.lengthscale**2

    def grad_of_sum(self, a: np.ndarray, b: np.ndarray, weights: np.ndarray, k: np.ndarray | None = None):
        """sum_n d k(a_m, b_n) / d a_mj w_nc (A, C, d) for weights (B, C), as two matrix products:
        -(a_mj (K w)_mc - (K (b_j w_c))_m) / l_j^2, O(A B C d) without the (A, B, d) array."""
        k = self(a, b) if k is None else k
        n, d = b.shape
        kw = k @ weights  # (A, C)
        kbw = (k @ (weights[:, :, None] * b[:, None, :]).reshape(n, -1)).reshape(len(a), -1, d)
        return -(a[:, None, :] * kw[:, :, None] - kbw) / self.lengthscale**2

    def grad_prior_cov(self, d: int | None = None) -> np.ndarray:
        """Prior covariance of the derivative directions at one point (d, d): diag(sf2 / l^2) (k^11)."""
        d = self.lengthscale.size if d is None else d
        return np.diag(np.broadcast_to(self.signal_var / self.lengthscale**2, (d,)))

    # ------------------------------------------------ derivatives w.r.t. the hyperparameters
    # d k / d log sf2 = k itself. Those w.r.t. log l_j enter a likelihood's gradient only as the
    # traces tr(B dK/dlog l_j) = sum_ik B_ik k_ik (a_ij - a_kj)^2 / l_j^2: one product of the
    # per-axis squared differences (computed once per set of inputs) with B o K, no (N, N) array
    # per lengthscale. The i = k terms vanish, so neither K's diagonal (noise or not) nor B's matters.

    @staticmethod
    def sq_axes(a: np.ndarray) -> np.ndarray:
        """Per-axis squared differences (d, N * N) of the inputs a (N, d), unscaled."""
        return np.stack([(a[:, None, j] - a[None, :, j]) ** 2 for j in range(a.shape[1])]).reshape(a.shape[1], -1)

    def trace_dlog_lengthscale(self, bk: np.ndarray, sq_axes: np.ndarray) -> np.ndarray:
        """tr(B dK/dlog l_j) (d,) from ``bk`` = B o K (N, N) for a symmetric B, or for any matrix
        whose sum with its transpose is 2 B off the diagonal (e.g. twice B's lower triangle), and
        the inputs' :meth:`sq_axes`."""
        flat = bk.reshape(-1, order="F" if bk.flags.f_contiguous else "C")
        return (sq_axes @ flat) / np.broadcast_to(self.lengthscale**2, (len(sq_axes),))
