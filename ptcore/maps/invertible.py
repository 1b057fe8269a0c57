"""The invertibility constraint of the GP residuals: a composition of steps, each with det J > 0.

A GP residual psi fitted to a large deformation can fold the map phi = x + psi(x) (det J <= 0) near
its keypoints: on the paper's 2-D surfaces the exact GP did so on 3 of 10 cases (on up to 21 % of
the labels) where the locally weighted translations (:mod:`ptcore.maps.lwt`), a composition of
small diffeomorphic steps, never do. The same idea is applied to the fitted GP:

    F = f_K o ... o f_1,    f_1(x) = x + lam_1 psi_1(x),    f_k(x) = x + lam_k g_k(x)  (k >= 2)
    psi(x) = F(x) - x,      J_F = prod_k (I + lam_k J_k(x_{k-1}))

``psi_1`` is the fitted model. Its step ``lam_1`` is the largest in (0, 1] for which
``det(I + mu J_1) >= min_det`` for every ``mu <= lam_1`` on a set of check points (the keypoints
and a grid over their principal box, widened by :data:`CHECK_MARGIN` lengthscales on each side:
beyond that the residual's slope has decayed). When ``lam_1 = 1`` (no fold) the map is the fitted
model, unchanged. Otherwise each further step ``g_k`` is an exact GP with the first model's kernel
(hyperparameters fixed, no new likelihood search) fitted to the keypoints' remaining residual
``T - F_{k-1}(S)``, and taken with the largest step that keeps det above ``min_det`` on the check
points carried through the steps so far. The composition's det J on the check points is the product
of the steps' dets: positive by construction. The steps stop at the first full step (``lam_k = 1``),
after :data:`MAX_STEPS`, or when a step can no longer move (``lam_k`` < 1e-3).

A warm refit (:meth:`InvertibleSteps.refit`, the residuals' ``refit``) keeps the constraint: the
model's weights are solved again for the new keypoints and the steps fitted again on them with the
same kernel, on the check points moved with the keypoints (no fold on the check points, before or
after a refit).

Uncertainty: the posterior std, Jacobian variance and samples are the first model's (its posterior
over the whole residual given the keypoints); the steps change the mean only.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve, cholesky

from ptcore.kernels import SEKernel
from ptcore.maps._frame import FLAT_EXTENT_TOL, PrincipalFrame

MIN_DET = 0.1  # each step keeps det(I + lam J) above this on the check points
MAX_STEPS = 30
CHECK_MARGIN = 3.0  # lengthscales beyond the keypoints' principal box
MAX_CHECK_POINTS = 6000
MAX_STEP_POINTS = 1000  # keypoints a correction step is fitted on (a random subset above this)
_LAMBDAS = np.linspace(0.0, 1.0, 129)
_JITTER = 1e-10


def check_points(
    frame: PrincipalFrame, train_u: np.ndarray, lengthscale_u: np.ndarray, max_points: int = MAX_CHECK_POINTS
) -> np.ndarray:
    """The keypoints and a grid over their principal box widened by :data:`CHECK_MARGIN` x the
    lengthscale on each side (normalised units ``train_u`` (N, d), ``lengthscale_u`` (d,)), about
    ``max_points`` grid points spaced evenly relative to the lengthscales -> base coordinates (P, d)."""
    d = train_u.shape[1]
    ls = np.asarray(lengthscale_u, dtype=np.float64)
    lo = train_u.min(axis=0) - CHECK_MARGIN * ls
    hi = train_u.max(axis=0) + CHECK_MARGIN * ls
    extent = (hi - lo) / ls  # in lengthscales
    per = float(np.prod(extent)) / max_points
    step = per ** (1.0 / d) if per > 0 else 1.0
    counts = np.clip(np.ceil(extent / step).astype(int) + 1, 3, None)
    while np.prod(counts) > max_points and counts.max() > 3:
        counts[np.argmax(counts)] -= 1
    axes = [np.linspace(lo[j], hi[j], counts[j]) for j in range(d)]
    grid = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, d)
    u = np.vstack([train_u, grid])
    return frame.center_ + frame.scale_ * (u @ frame.axes_.T)


def det_polynomial(jac: np.ndarray) -> np.ndarray:
    """jac (P, d, d) -> coefficients (P, d + 1) of det(I + lam J) = sum_k c_k lam^k (c_0 = 1): the
    elementary symmetric polynomials of J's eigenvalues, from traces and the determinant."""
    p, d = jac.shape[0], jac.shape[-1]
    c = np.empty((p, d + 1))
    c[:, 0] = 1.0
    tr = np.trace(jac, axis1=1, axis2=2)
    if d == 1:
        c[:, 1] = tr
    elif d == 2:
        c[:, 1], c[:, 2] = tr, np.linalg.det(jac)
    elif d == 3:
        tr2 = np.einsum("pij,pji->p", jac, jac)
        c[:, 1], c[:, 2], c[:, 3] = tr, 0.5 * (tr * tr - tr2), np.linalg.det(jac)
    else:
        c[:] = np.real(np.array([np.poly(-m) for m in np.linalg.eigvals(jac)]))  # [1, e_1, ..., e_d]
    return c


def largest_step(jac: np.ndarray, min_det: float = MIN_DET) -> tuple[float, np.ndarray]:
    """jac (P, d, d) of a step's residual -> (lam, det (P,) of I + lam J): the largest lam on a grid of
    (0, 1] with det(I + mu J) >= min_det at every point for every mu <= lam (0 if none)."""
    powers = _LAMBDAS[:, None] ** np.arange(jac.shape[-1] + 1)[None, :]  # (L, d + 1)
    det = powers @ det_polynomial(jac).T  # (L, P)
    ok = np.all(det >= min_det, axis=1)
    bad = np.flatnonzero(~ok)
    k = len(_LAMBDAS) - 1 if len(bad) == 0 else max(int(bad[0]) - 1, 0)
    return float(_LAMBDAS[k]), det[k]


class InvertibleSteps:
    """The correction steps of :mod:`ptcore.maps.invertible` for a fitted residual model.

    Fitted attributes: ``lam_`` (K,) step sizes (``lam_[0]`` the fitted model's), ``step_u_`` and
    ``step_alpha_`` (lists, K - 1) the correction GPs' normalised inputs and weights,
    ``min_det_`` the composition's smallest det(I + J_psi) on the check points, ``n_check_``,
    ``keypoint_rmse_before_`` / ``keypoint_rmse_after_``, ``stopped_`` (why the steps ended).
    """

    def __init__(
        self,
        frame: PrincipalFrame,
        log_lengthscale: np.ndarray,
        log_signal_var: float,
        log_noise_var: float,
        y_scale: float,
        min_det: float = MIN_DET,
        max_steps: int = MAX_STEPS,
        seed: int = 0,
    ):
        self.frame = frame
        self.log_lengthscale = np.asarray(log_lengthscale, dtype=np.float64)
        self.log_signal_var = float(log_signal_var)
        self.log_noise_var = float(log_noise_var)
        self.y_scale = float(y_scale)
        self.min_det = float(min_det)
        self.max_steps = int(max_steps)
        self.seed = int(seed)

    @property
    def constrained(self) -> bool:
        return bool(self.lam_[0] < 1.0)

    def fit(
        self, first, inputs: np.ndarray, targets: np.ndarray, points: np.ndarray, extra_points: np.ndarray | None = None
    ) -> InvertibleSteps:
        """first(x) -> (mean (M, d), jac (M, d, d)) of the fitted model in base units; inputs, targets
        (N, d) its training data (targets the residual); points (P, d) the check points of the
        keypoints' grid, extra_points (Q, d) those given with the fit (the labels), kept for a refit."""
        self.extra_points_ = None if extra_points is None else np.asarray(extra_points, dtype=np.float64)
        if self.extra_points_ is not None:
            points = np.vstack([points, self.extra_points_])
        goal = inputs + targets
        mean_p, jac_p = first(points)
        lam, det = largest_step(jac_p, self.min_det)
        self.lam_, self.step_u_, self.step_alpha_ = [lam], [], []
        self.n_check_ = len(points)
        x = inputs + first(inputs)[0]
        self.keypoint_rmse_before_ = _rmse(x, goal)
        self.stopped_ = "no fold"
        if lam >= 1.0:
            self.min_det_ = float(det.min())
            self.keypoint_rmse_after_ = self.keypoint_rmse_before_
            self.lam_ = np.array(self.lam_)
            return self
        x = inputs + lam * first(inputs)[0]
        p = points + lam * mean_p
        det_total = det
        rng = np.random.default_rng(self.seed)
        self.stopped_ = f"{self.max_steps} steps"
        for _ in range(self.max_steps - 1):
            idx = (
                np.arange(len(x))
                if len(x) <= MAX_STEP_POINTS
                else np.sort(rng.choice(len(x), MAX_STEP_POINTS, replace=False))
            )
            u, alpha = self._fit_step(x[idx], goal[idx] - x[idx])
            mean_s, jac_s = self._step(u, alpha, p)
            lam, det = largest_step(jac_s, self.min_det)
            if lam < 1e-3:
                self.stopped_ = "a step could not move without folding"
                break
            self.lam_.append(lam)
            self.step_u_.append(u)
            self.step_alpha_.append(alpha)
            det_total = det_total * det
            p = p + lam * mean_s
            x = x + lam * self._step(u, alpha, x, jac=False)[0]
            if lam >= 1.0:
                self.stopped_ = "full step"
                break
        self.lam_ = np.array(self.lam_)
        self.min_det_ = float(det_total.min())
        self.keypoint_rmse_after_ = _rmse(x, goal)
        return self

    def refit(
        self, frame: PrincipalFrame, first, inputs: np.ndarray, targets: np.ndarray, points: np.ndarray, motion=None
    ) -> InvertibleSteps:
        """The same constraint (kernel, min_det, max_steps, seed) fitted again for a warm refit of the
        model -> a new InvertibleSteps (self unchanged). frame: the model's input frame after the
        refit; first, inputs, targets, points as in :meth:`fit` (points: the grid of the moved
        keypoints); motion (M, a, b), x -> M (x - a) + b, the similarity that carried the previous
        inputs to these (None: not moved), which carries the fit's extra check points along."""
        extra = getattr(self, "extra_points_", None)
        if extra is not None and motion is not None:
            M, a, b = (np.asarray(v, dtype=np.float64) for v in motion)
            extra = (extra - a) @ M.T + b
        steps = InvertibleSteps(
            frame,
            self.log_lengthscale,
            self.log_signal_var,
            self.log_noise_var,
            self.y_scale,
            self.min_det,
            self.max_steps,
            self.seed,
        )
        return steps.fit(first, inputs, targets, points, extra)

    def _kernel(self) -> SEKernel:
        return SEKernel(np.exp(self.log_lengthscale), np.exp(self.log_signal_var))

    def _fit_step(self, x, r):
        u = self.frame(x)
        # the first model's flat axes stay flat while the moved keypoints still barely spread along
        # them (a cleaning surface moved by millimetres): unflattened, an interpolating step would
        # take its slope along the normal from millimetre height differences and fold the map there
        spread = u.std(axis=0)
        keep_flat = self.frame.flat_ & (spread < FLAT_EXTENT_TOL * spread.max(initial=0.0))
        u[:, keep_flat] = 0.0
        K = self._kernel()(u)
        K[np.diag_indices_from(K)] += np.exp(self.log_noise_var) + _JITTER
        alpha = cho_solve((cholesky(K, lower=True, check_finite=False), True), r / self.y_scale, check_finite=False)
        return u, alpha

    def _step(self, u_train, alpha, x, jac: bool = True):
        """One correction GP's mean (M, d) [and Jacobian (M, d, d)] at x (M, d), base units."""
        kernel = self._kernel()
        u = self.frame(x)
        ks = kernel(u, u_train)
        mean = (ks @ alpha) * self.y_scale
        if not jac:
            return mean, None
        jac_u = kernel.grad_of_sum(u, u_train, alpha, ks)  # two products, no (M, N, d) array
        return mean, self.frame.jacobian_to_base(jac_u, self.y_scale)

    def compose(self, x: np.ndarray, first, with_jacobian: bool):
        """x (M, d), first(x) -> (mean, jac or None) of the fitted model -> (psi (M, d), J_psi or None)."""
        d = x.shape[1]
        mean, jac = first(x)
        y = x + self.lam_[0] * mean
        J = np.eye(d) + self.lam_[0] * jac if with_jacobian else None
        for lam, u, alpha in zip(self.lam_[1:], self.step_u_, self.step_alpha_, strict=False):
            m, j = self._step(u, alpha, y, jac=with_jacobian)
            if with_jacobian:
                J = (np.eye(d) + lam * j) @ J
            y = y + lam * m
        return y - x, (J - np.eye(d) if with_jacobian else None)

    def describe(self) -> str:
        """One line for a summary: whether and how the map was constrained."""
        if not self.constrained:
            return f"no fold (min det {self.min_det_:.3g} on {self.n_check_} check points)"
        return (
            f"constrained: {len(self.lam_)} steps (first {self.lam_[0]:.2f}), min det {self.min_det_:.3g} on "
            f"{self.n_check_} check points, keypoint RMSE {self.keypoint_rmse_before_:.3g} -> "
            f"{self.keypoint_rmse_after_:.3g} ({self.stopped_})"
        )

    # ------------------------------------------------------------- persistence
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        arrays = {
            "lam": np.asarray(self.lam_),
            "kernel": np.r_[self.log_lengthscale, self.log_signal_var, self.log_noise_var],
        }
        for k, (u, a) in enumerate(zip(self.step_u_, self.step_alpha_, strict=False)):
            arrays[f"u{k}"], arrays[f"alpha{k}"] = u, a
        if getattr(self, "extra_points_", None) is not None:
            arrays["extra_points"] = self.extra_points_
        params = {
            "y_scale": self.y_scale,
            "min_det": self.min_det,
            "max_steps": self.max_steps,
            "seed": self.seed,
            "min_det_fitted": self.min_det_,
            "n_check": self.n_check_,
            "stopped": self.stopped_,
            "keypoint_rmse_before": self.keypoint_rmse_before_,
            "keypoint_rmse_after": self.keypoint_rmse_after_,
        }
        return arrays, params

    @classmethod
    def from_state(cls, frame: PrincipalFrame, arrays: dict, params: dict) -> InvertibleSteps:
        kernel = np.asarray(arrays["kernel"], dtype=np.float64)
        d = len(kernel) - 2
        steps = cls(
            frame,
            kernel[:d],
            kernel[d],
            kernel[d + 1],
            params["y_scale"],
            params["min_det"],
            params["max_steps"],
            params["seed"],
        )
        steps.lam_ = np.asarray(arrays["lam"], dtype=np.float64)
        n = len(steps.lam_) - 1
        steps.step_u_ = [np.asarray(arrays[f"u{k}"], dtype=np.float64) for k in range(n)]
        steps.step_alpha_ = [np.asarray(arrays[f"alpha{k}"], dtype=np.float64) for k in range(n)]
        steps.min_det_, steps.n_check_, steps.stopped_ = (
            float(params["min_det_fitted"]),
            int(params["n_check"]),
            params["stopped"],
        )
        steps.keypoint_rmse_before_ = float(params["keypoint_rmse_before"])
        steps.keypoint_rmse_after_ = float(params["keypoint_rmse_after"])
        extra = arrays.get("extra_points")  # absent in a state saved before refits redid the steps
        steps.extra_points_ = None if extra is None else np.asarray(extra, dtype=np.float64)
        return steps


def add_steps_state(model, arrays: dict, params: dict) -> None:
    """Add a fitted model's ``steps_`` (if any) and ``constraint_`` to its saved state, in place."""
    params["constraint"] = getattr(model, "constraint_", "off")
    steps = getattr(model, "steps_", None)
    params["steps"] = None
    if steps is not None:
        a, params["steps"] = steps.get_state()
        arrays.update({f"steps/{k}": v for k, v in a.items()})


def read_steps_state(model, arrays: dict, params: dict) -> None:
    """Set ``steps_``, ``constrained_`` and ``constraint_`` of a loaded model. A state saved before
    the constraint existed has neither "steps" nor "constraint": the model is the GP alone; one with
    either must have both (a ValueError names what is missing)."""
    model.steps_ = None
    model.constraint_ = "off"
    if "steps" in params or "constraint" in params:
        try:
            saved = params["steps"]
            model.constraint_ = params["constraint"]
            if saved is not None:
                sub = {k[6:]: v for k, v in arrays.items() if k.startswith("steps/")}
                model.steps_ = InvertibleSteps.from_state(model.frame_, sub, saved)
        except KeyError as exc:
            raise ValueError(
                f"{model.method} state: missing entry {exc.args[0]!r} of the invertibility steps"
            ) from None
        except (TypeError, ValueError, IndexError) as exc:
            raise ValueError(
                f"{model.method} state: invalid invertibility steps ({' '.join(str(exc).split())})"
            ) from None
    model.constrained_ = bool(model.steps_ is not None and model.steps_.constrained)


def _rmse(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))
