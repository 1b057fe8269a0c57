"""Task-parameterised Gaussian mixture model with Gaussian mixture regression (Calinon 2016).

Each demonstration ``x (T_i, D)`` comes with P frames ``(A_j, b_j)``; in frame j it reads
``xi_j = A_j^{-1} (x - b_j)``, and with the phase ``t in [0, 1]`` every sample is P vectors
``z_j = [t, xi_j]``. The model has K components, each with a Gaussian per frame; EM maximises
``sum_n log sum_k pi_k prod_j N(z_nj | mu_kj, Sigma_kj)`` (time-based initialisation, a small
diagonal regulariser). For new frames every component's frame Gaussians are mapped to the world,
``mu = A~_j mu_kj + b~_j``, ``Sigma = A~_j Sigma_kj A~_j^T`` (``A~ = diag(1, A_j)``, ``b~ = [0, b_j]``),
fused by the product of Gaussians, and GMR on t gives the trajectory's mean (and covariance).

:meth:`reproduce` returns the GMR mean itself. :meth:`rollout` executes it "as a dynamical system",
as the implementation the paper used for its TP-GMM baseline does (Alizadeh et al. 2017, the
BatyaGG code): a spring-damper ``a = kp (x_gmr(t) - x) - kv v`` integrated with step ``dt`` from a
start position, one step per GMR sample. With its gains (150, 20, 0.01 s) the rollout lags the GMR
reference by about kv / kp seconds of motion, which is why that baseline misses the goal by ~10
units in the paper's data. TP-GMM needs several demonstrations; it reproduces a trajectory, not a
map of the space.
"""

from __future__ import annotations

import numpy as np
from scipy.special import logsumexp

from ptcore._threads import single_threaded
from ptcore.baselines.contract import Scene


def _log_gauss(z: np.ndarray, mu: np.ndarray, cov: np.ndarray) -> np.ndarray:
    """log N(z | mu, cov) for z (N, q)."""
    L = np.linalg.cholesky(cov)
    sol = np.linalg.solve(L, (z - mu).T)
    return -0.5 * np.sum(sol * sol, axis=0) - np.sum(np.log(np.diag(L))) - 0.5 * len(mu) * np.log(2 * np.pi)


def _check_frames(A, b, dim: int, name: str) -> tuple[np.ndarray, np.ndarray]:
    A = np.asarray(A, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if A.ndim != 3 or A.shape[1:] != (dim, dim) or b.shape != (A.shape[0], dim):
        raise ValueError(f"{name}: expected frames A (P, {dim}, {dim}) and b (P, {dim}), got {A.shape} and {b.shape}")
    if not (np.all(np.isfinite(A)) and np.all(np.isfinite(b))):
        raise ValueError(f"{name}: frames contain NaN or inf")
    if np.any(np.abs(np.linalg.det(A)) < 1e-12):
        raise ValueError(f"{name}: a frame matrix A is singular")
    return A, b


class TPGMM:
    """Parameters
    ----------
    n_components : K.
    n_iter : EM iterations (stops earlier when the log-likelihood gain < tol).
    reg : diagonal regulariser added to every covariance (in the data's units squared, per axis
        relative to the data variance).
    tol : relative log-likelihood tolerance.

    Fitted: ``priors_`` (K,), ``means_`` (K, P, 1+D), ``covs_`` (K, P, 1+D, 1+D), ``log_likelihood_``.
    """

    def __init__(self, n_components: int = 6, n_iter: int = 200, reg: float = 1e-4, tol: float = 1e-7):
        self.n_components = n_components
        self.n_iter = n_iter
        self.reg = reg
        self.tol = tol

    def fit(self, trajectory, source=None, target: Scene | None = None) -> TPGMM:
        """trajectory: list of (T_i, D) demonstrations; source: their scenes, a list of
        :class:`~ptcore.baselines.Scene` with ``frames`` (A (P, D, D), b (P, D)) (or the older
        list of (A, b)); target: the scene (``frames``, optional ``start``) :meth:`rollout` runs in
        -> self."""
        demos = trajectory
        if source is None:
            raise ValueError("source: TPGMM needs one frame set per demonstration")
        frames = [
            s.need("frames", f"source[{i}]", "TPGMM") if isinstance(s, Scene) else s for i, s in enumerate(source)
        ]
        if target is not None and not isinstance(target, Scene):
            raise ValueError(f"target: expected a ptcore.baselines.Scene (frames, start), got {type(target).__name__}")
        self.target_ = target
        if len(demos) == 0 or len(demos) != len(frames):
            raise ValueError(f"demos/frames: need one frame set per demonstration, got {len(demos)} and {len(frames)}")
        dim = np.asarray(demos[0]).shape[1]
        z_all = []
        for i, (x, (A, b)) in enumerate(zip(demos, frames, strict=False)):
            x = np.asarray(x, dtype=np.float64)
            if x.ndim != 2 or x.shape[1] != dim or len(x) < 2 or not np.all(np.isfinite(x)):
                raise ValueError(f"demos[{i}]: expected a finite (T >= 2, {dim}) trajectory, got shape {x.shape}")
            A, b = _check_frames(A, b, dim, f"frames[{i}]")
            t = np.linspace(0.0, 1.0, len(x))[:, None]
            local = np.einsum("pij,npj->npi", np.linalg.inv(A), x[:, None, :] - b[None])  # (T, P, D)
            z_all.append(np.concatenate([np.broadcast_to(t[:, None, :], (len(x), len(A), 1)), local], axis=2))
        z = np.concatenate(z_all)  # (N, P, 1+D)
        n, p, q = z.shape
        k = int(self.n_components)
        if k < 1 or k > n:
            raise ValueError(f"n_components: must be in [1, {n}], got {k}")
        self.dim_, self.n_frames_, self.n_samples_ = dim, p, len(np.asarray(demos[0]))
        reg = self.reg * np.var(z.reshape(-1, p * q), axis=0).reshape(p, q) + 1e-12

        # time-based initialisation: K equal phase bins
        bins = np.minimum((z[:, 0, 0] * k).astype(int), k - 1)
        resp = np.zeros((n, k))
        resp[np.arange(n), bins] = 1.0
        prev = -np.inf
        with single_threaded():
            self.n_iter_ = 0
            for _ in range(int(self.n_iter)):
                self.n_iter_ += 1
                self._m_step(z, resp, reg)
                logp = np.log(self.priors_)[None, :] + np.stack(
                    [sum(_log_gauss(z[:, j], self.means_[c, j], self.covs_[c, j]) for j in range(p)) for c in range(k)],
                    axis=1,
                )
                ll = logsumexp(logp, axis=1)
                resp = np.exp(logp - ll[:, None])
                total = float(np.sum(ll))
                if np.isfinite(prev) and abs(total - prev) <= self.tol * abs(prev):
                    break
                prev = total
        self.log_likelihood_ = total
        return self

    def _m_step(self, z, resp, reg):
        n, p, q = z.shape
        nk = resp.sum(axis=0) + 1e-12
        self.priors_ = nk / n
        self.means_ = np.einsum("nk,npq->kpq", resp, z) / nk[:, None, None]
        diff = z[:, None] - self.means_[None]  # (N, K, P, q)
        self.covs_ = np.einsum("nk,nkpi,nkpj->kpij", resp, diff, diff) / nk[:, None, None, None]
        self.covs_ += np.eye(q)[None, None] * reg[None, :, :, None]

    def frame_product(self, A, b) -> tuple[np.ndarray, np.ndarray]:
        """New frames A (P, D, D), b (P, D) -> world Gaussians per component: means (K, 1+D), covs (K, 1+D, 1+D)."""
        if not hasattr(self, "means_"):
            raise ValueError("TPGMM: not fitted; call fit(demos, frames) first")
        A, b = _check_frames(A, b, self.dim_, "frames")
        if len(A) != self.n_frames_:
            raise ValueError(f"frames: the model has {self.n_frames_} frames, got {len(A)}")
        q = self.dim_ + 1
        At = np.zeros((len(A), q, q))
        At[:, 0, 0] = 1.0
        At[:, 1:, 1:] = A
        bt = np.concatenate([np.zeros((len(A), 1)), b], axis=1)
        mu_w = np.einsum("pij,kpj->kpi", At, self.means_) + bt[None]
        cov_w = np.einsum("pij,kpjl,pml->kpim", At, self.covs_, At)
        prec = np.linalg.inv(cov_w)
        cov = np.linalg.inv(prec.sum(axis=1))
        mean = np.einsum("kij,kj->ki", cov, np.einsum("kpij,kpj->ki", prec, mu_w))
        return mean, cov

    def reproduce(self, A, b, n_points: int = 100) -> tuple[np.ndarray, np.ndarray]:
        """GMR at n_points phases in [0, 1] for frames (A, b) -> mean (n, D), covariance (n, D, D)."""
        mean, cov = self.frame_product(A, b)
        t = np.linspace(0.0, 1.0, int(n_points))
        # responsibilities of each component for the phase t
        logw = (
            np.log(self.priors_)[None]
            - 0.5 * (t[:, None] - mean[None, :, 0]) ** 2 / cov[None, :, 0, 0]
            - 0.5 * np.log(2 * np.pi * cov[None, :, 0, 0])
        )
        h = np.exp(logw - logsumexp(logw, axis=1, keepdims=True))  # (n, K)
        gain = cov[:, 1:, 0] / cov[:, 0, 0][:, None]  # (K, D)
        mu = mean[None, :, 1:] + gain[None] * (t[:, None, None] - mean[None, :, 0:1])  # (n, K, D)
        cond = cov[:, 1:, 1:] - np.einsum("ki,kj->kij", gain, cov[:, 0, 1:])  # (K, D, D)
        x = np.einsum("nk,nkd->nd", h, mu)
        dev = mu - x[:, None]
        sigma = np.einsum("nk,kij->nij", h, cond) + np.einsum("nk,nki,nkj->nij", h, dev, dev)
        return x, sigma

    def rollout(self, *args, n_points: int | None = None, **gains) -> np.ndarray:
        """The execution in the target scene of :meth:`fit`: :meth:`track` of its frames from its
        ``start`` (default: the GMR reference's first point) at ``n_points`` (default: as many as
        the first demonstration) -> (n, D). ``gains``: kp, kv, dt of :meth:`track`. The older
        form ``rollout(A, b, start, n_points=100, kp, kv, dt)`` is :meth:`track`."""
        if args and not (len(args) == 1 and isinstance(args[0], (int, np.integer))):
            return self.track(*args, **({"n_points": n_points} if n_points is not None else {}), **gains)
        if not hasattr(self, "means_"):
            raise ValueError("TPGMM: not fitted; call fit(trajectory, source, target) first")
        n = int(args[0] if args else n_points or self.n_samples_)
        target = self.target_ or Scene()
        A, b = target.need("frames", "target", "TPGMM.rollout")
        start = target.start if target.start is not None else self.reproduce(A, b, n)[0][0]
        return self.track(A, b, start, n, **gains)

    def track(
        self, A, b, start, n_points: int = 100, kp: float = 150.0, kv: float = 20.0, dt: float = 0.01
    ) -> np.ndarray:
        """Track the GMR reference for frames (A, b) with a spring-damper from ``start`` (D,) -> (n, D)."""
        ref, _ = self.reproduce(A, b, n_points)
        x = np.asarray(start, dtype=np.float64).copy()
        if x.shape != (self.dim_,):
            raise ValueError(f"start: expected shape ({self.dim_},), got {x.shape}")
        v = np.zeros_like(x)
        out = np.empty_like(ref)
        for i, target in enumerate(ref):
            v = v + (kp * (target - x) - kv * v) * dt
            x = x + v * dt
            out[i] = x
        return out
