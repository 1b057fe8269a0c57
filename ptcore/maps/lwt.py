"""Locally weighted translations (LWT): a diffeomorphic residual map by construction.

Perrin & Schlehuber-Caissier, "Fast diffeomorphic matching to learn globally asymptotically stable
nonlinear dynamical systems", Systems & Control Letters 96 (2016). The map is a composition of
``K`` local translations

    f_k(x) = x + exp(-rho_k^2 |x - p_k|^2) v_k ,      F = f_K o ... o f_1 ,

fitted greedily: at step k the centre ``p_k`` is the current image of the worst-matched keypoint,
``v_k = beta (y_m - p_k)`` a fraction of its remaining error, and ``rho_k`` minimises the mean
matching error. ``det(I + v g^T) = 1 + g.v >= 1 - sqrt(2/e) rho |v|`` (``g`` the kernel gradient), so
``rho_k |v_k| <= safety * sqrt(e/2)`` with ``safety < 1`` keeps every step -- and the composition
-- a diffeomorphism with ``det J >= prod_k (1 - safety) > 0`` everywhere in space.

As a residual model, ``psi(x) = F(x) - x`` on ``x = gamma(S)`` with ``F(gamma(S)) ~ T``. LWT carries
no uncertainty: std and variances are zeros and samples are identical.
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize_scalar

from ptcore.maps import ResidualModel
from ptcore.maps._checks import check_fitted, check_query, check_sample_args, check_training

_RHO_V_MAX = np.sqrt(np.e / 2.0)  # sup over x of the kernel-gradient term: det >= 1 - rho|v| / sqrt(e/2)


class LWTResidual(ResidualModel):
    """Greedy composition of locally weighted translations.

    Parameters
    ----------
    n_steps : maximum number of local translations K.
    beta : fraction (0, 1] of the worst keypoint's error removed per step.
    safety : in (0, 1); ``rho |v| <= safety * sqrt(e/2)``, so every step has det J >= 1 - safety.
    tol : stop when every keypoint's error is below ``tol`` times the keypoint extent.
    seed : unused (the fit is deterministic); kept for a uniform constructor.
    """

    method = "lwt"

    def __init__(self, n_steps: int = 300, beta: float = 0.5, safety: float = 0.9, tol: float = 1e-5, seed: int = 0):
        self.n_steps = n_steps
        self.beta = beta
        self.safety = safety
        self.tol = tol
        self.seed = seed

    # ------------------------------------------------------------------ fit
    def fit(self, inputs: np.ndarray, targets: np.ndarray) -> LWTResidual:
        """inputs (N, d) = gamma(S), targets (N, d) = T - gamma(S) -> self."""
        x, r = check_training(inputs, targets)
        if not (0.0 < self.beta <= 1.0):
            raise ValueError(f"beta: must lie in (0, 1], got {self.beta}")
        if not (0.0 < self.safety < 1.0):
            raise ValueError(f"safety: must lie in (0, 1), got {self.safety}")
        if int(self.n_steps) < 0:
            raise ValueError(f"n_steps: must be >= 0, got {self.n_steps}")
        y = x + r
        extent = float(np.max(np.ptp(x, axis=0))) if len(x) > 1 else 0.0
        extent = extent if extent > 0 else max(float(np.max(np.abs(x))), 1.0)
        stop = self.tol * extent
        centres, shifts, rhos = [], [], []
        xi = x.copy()
        for _ in range(int(self.n_steps)):
            err = np.linalg.norm(y - xi, axis=1)
            m = int(np.argmax(err))
            if err[m] <= stop:
                break
            p = xi[m].copy()
            v = self.beta * (y[m] - p)
            rho_max = self.safety * _RHO_V_MAX / np.linalg.norm(v)
            sq = np.sum((xi - p) ** 2, axis=1)

            def cost(log_rho, xi=xi, sq=sq, v=v):
                w = np.exp(-np.exp(2.0 * log_rho) * sq)
                return float(np.mean(np.linalg.norm(xi + w[:, None] * v - y, axis=1)))

            # log-rho search between a kernel much wider than the data and the diffeomorphism bound
            lo = np.log(rho_max) - np.log(1e4)
            res = minimize_scalar(cost, bounds=(lo, np.log(rho_max)), method="bounded", options={"xatol": 1e-6})
            rho = float(np.exp(min(res.x, np.log(rho_max))))
            centres.append(p)
            shifts.append(v)
            rhos.append(rho)
            xi = xi + np.exp(-(rho**2) * sq)[:, None] * v
        d = x.shape[1]
        self.centres_ = np.array(centres, dtype=np.float64).reshape(-1, d)
        self.shifts_ = np.array(shifts, dtype=np.float64).reshape(-1, d)
        self.rhos_ = np.array(rhos, dtype=np.float64).reshape(-1)
        self.dim_ = d
        return self

    # ------------------------------------------------------------- predict
    def _forward(self, x: np.ndarray, with_jacobian: bool):
        y = x.copy()
        jac = np.broadcast_to(np.eye(self.dim_), (len(x), self.dim_, self.dim_)).copy() if with_jacobian else None
        for p, v, rho in zip(self.centres_, self.shifts_, self.rhos_, strict=False):
            diff = y - p
            w = np.exp(-(rho**2) * np.sum(diff**2, axis=1))
            if with_jacobian:
                grad = (-2.0 * rho**2 * w)[:, None] * diff  # d w / d y, (M, d)
                step = np.eye(self.dim_) + v[None, :, None] * grad[:, None, :]  # I + v g^T
                jac = step @ jac
            y = y + w[:, None] * v
        return y, jac

    def predict(self, x: np.ndarray, return_std: bool = False):
        """x (M, d) -> psi(x) = F(x) - x (M, d) [, zeros (M, d)]."""
        check_fitted(self, "centres_")
        q = check_query(x, self.dim_)
        y, _ = self._forward(q, with_jacobian=False)
        mean = y - q
        if return_std:
            return mean, np.zeros_like(mean)
        return mean

    def jacobian(self, x: np.ndarray, return_var: bool = False):
        """x (M, d) -> d psi / d x = J_F - I (M, d, d) [, zeros]."""
        check_fitted(self, "centres_")
        q = check_query(x, self.dim_)
        _, jac = self._forward(q, with_jacobian=True)
        jac = jac - np.eye(self.dim_)
        if return_var:
            return jac, np.zeros_like(jac)
        return jac

    def predict_with_jacobian(self, x: np.ndarray):
        check_fitted(self, "centres_")
        q = check_query(x, self.dim_)
        y, jac = self._forward(q, with_jacobian=True)
        mean = y - q
        jac = jac - np.eye(self.dim_)
        return mean, np.zeros_like(mean), jac, np.zeros_like(jac)

    def map_jacobian_det(self, x: np.ndarray) -> np.ndarray:
        """x (M, d) -> det of the full LWT map's Jacobian, prod_k (1 + g_k . v_k) (M,), always > 0."""
        check_fitted(self, "centres_")
        q = check_query(x, self.dim_)
        y = q.copy()
        det = np.ones(len(q))
        for p, v, rho in zip(self.centres_, self.shifts_, self.rhos_, strict=False):
            diff = y - p
            w = np.exp(-(rho**2) * np.sum(diff**2, axis=1))
            det *= 1.0 - 2.0 * rho**2 * w * (diff @ v)
            y = y + w[:, None] * v
        return det

    def sample(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """x (M, d) -> (n, M, d) identical copies of the mean (LWT is deterministic)."""
        mean = self.predict(x)
        return np.repeat(mean[None], check_sample_args(n, rng), axis=0)

    # ------------------------------------------------------------- state
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        check_fitted(self, "centres_")
        arrays = {"centres": self.centres_, "shifts": self.shifts_, "rhos": self.rhos_}
        params = {
            "method": self.method,
            "n_steps": int(self.n_steps),
            "beta": float(self.beta),
            "safety": float(self.safety),
            "tol": float(self.tol),
            "seed": int(self.seed),
            "dim": int(self.dim_),
        }
        return arrays, params

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], params: dict) -> LWTResidual:
        try:
            model = cls(
                n_steps=params["n_steps"],
                beta=params["beta"],
                safety=params["safety"],
                tol=params["tol"],
                seed=params["seed"],
            )
            model.dim_ = int(params["dim"])
            model.centres_ = np.asarray(arrays["centres"], dtype=np.float64)
            model.shifts_ = np.asarray(arrays["shifts"], dtype=np.float64)
            model.rhos_ = np.asarray(arrays["rhos"], dtype=np.float64)
        except KeyError as exc:
            raise ValueError(f"lwt state: missing entry {exc.args[0]!r}") from exc
        k, d = len(model.rhos_), model.dim_
        if model.centres_.shape != (k, d) or model.shifts_.shape != (k, d) or model.rhos_.shape != (k,):
            raise ValueError(
                f"lwt state: centres {model.centres_.shape}, shifts {model.shifts_.shape} and rhos "
                f"{model.rhos_.shape} are not (K, {d}), (K, {d}) and (K,)"
            )
        return model
