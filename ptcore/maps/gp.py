"""Exact multi-output GP residual psi with a shared ARD squared-exponential kernel.

The d outputs share lengthscales, signal variance and noise (the paper's appendix), so the kernel
matrix is factorised once (Cholesky, float64) for all of them. Inputs are expressed in the
keypoints' principal frame ``u = P^T (x - c) / s_x`` (see :mod:`ptcore.maps._frame`: the ARD axes
are the principal axes, flat axes flattened), outputs are scaled by ``s_y``::

    k(u, u') = sf2 * exp(-0.5 * sum_j (u_j - u'_j)^2 / l_j^2)
    mean     = K*  (K + sn2 I)^-1 Y                       (paper eq. mean_gp)
    var      = k** - K* (K + sn2 I)^-1 K*^T               (eq. variance_gp)
    mean'    = K*^10 (K + sn2 I)^-1 Y                     (eq. derivative_gp)
    var'_j   = k**^11_jj - K*^10_j (K + sn2 I)^-1 K*^01_j,   k**^11_jj = sf2 / l_j^2

The kernel and its derivatives are :class:`ptcore.kernels.SEKernel`. Hyperparameters maximise the
exact log marginal likelihood summed over outputs (:mod:`ptcore.maps._likelihood`), searched as
:mod:`ptcore.maps._gp_search` says. The default optimiser is L-BFGS-B on analytic gradients in
numpy (``backend="numpy"``), about 3x faster here than autograd through GPyTorch's kernel, which
remains available as ``backend="gpytorch"`` (same objective, same parameterisation; a test checks
they agree).
"""

from __future__ import annotations

import time

import numpy as np
from scipy.linalg import cho_solve, cholesky, solve_triangular

from ptcore._threads import single_threaded
from ptcore._validation import as_count, as_number
from ptcore.kernels import SEKernel
from ptcore.maps import ResidualModel
from ptcore.maps._checks import check_fitted, check_query, check_sample_args, check_training, state_loader
from ptcore.maps._frame import PrincipalFrame, spacing
from ptcore.maps._gp_search import (
    _LOG_BOUNDS_SIGNAL,
    FLAT_LENGTHSCALE_PER_RESIDUAL,
    HyperparameterSearch,
    tie_flat_lengthscales,
)
from ptcore.maps._likelihood import JITTER as _JITTER
from ptcore.maps._source_inputs import source_inputs
from ptcore.maps.invertible import MIN_DET, InvertibleSteps, add_steps_state, read_steps_state
from ptcore.maps.invertible import check_points as grid_check_points

__all__ = [
    "ExactGPResidual",
    "FLAT_LENGTHSCALE_PER_RESIDUAL",
    "factor_memory_bytes",
    "fit_memory_bytes",
    "tie_flat_lengthscales",
]

_QUERY_BLOCK_BYTES = 256 * 2**20  # working memory of one block of Jacobian queries
_MEAN_JACOBIAN_ROWS = 256  # queries per block of mean_and_jacobian (the fold checks' thousands of points)


def fit_memory_bytes(n: int, d: int) -> int:
    """Peak working memory of :meth:`ExactGPResidual.fit` on n keypoints in d dimensions: the
    (N, N, d) squared differences reused by every gradient and about 8 (N, N) float64 matrices
    (kernel, its factor and inverse, the gradient's weights)."""
    return int(8 * n * n * (d + 8))


def factor_memory_bytes(n: int) -> int:
    """Peak working memory of the one factorisation on n keypoints after a likelihood search on a
    subsample (``hyper_subsample``): the kernel matrix, its squared distances and its factor."""
    return int(8 * n * n * 3)


class _StageClock:
    """Wall seconds of the fit's stages, in order (``fit_seconds_``: what ``pt bench core --profile`` prints)."""

    def __init__(self):
        self.seconds: dict[str, float] = {}
        self._last = time.perf_counter()

    def lap(self, stage: str) -> None:
        now = time.perf_counter()
        self.seconds[stage] = self.seconds.get(stage, 0.0) + now - self._last
        self._last = now


class ExactGPResidual(HyperparameterSearch, ResidualModel):
    """Exact GP regression of the residual, zero prior mean (far from keypoints psi -> 0).

    Parameters
    ----------
    lengthscale : float or (d,) array, optional
        Initial (or, with ``optimize=False``, fixed) lengthscales in input units. Default: chosen by
        a coarse likelihood search over isotropic values before the gradient optimisation.
    signal_std, noise_std : float, optional
        Initial/fixed prior std of psi and observation noise std, in output units.
    noise_min : float
        Lower bound of the noise std relative to the output scale (keeps K well conditioned).
    min_noise_std : float, optional
        Lower bound of the noise std in output units (e.g. the keypoints' detection noise, metres):
        a fit to a nearly rigid motion, whose residual is micrometres, then takes it as noise
        instead of interpolating it at the shortest lengthscale (which a warm refit to keypoints
        noisy by a millimetre folds). Default: none.
    min_lengthscale : float, optional
        Lower bound of the lengthscales in input units; default the median keypoint spacing.
    lengthscale_bounds : (low, high), optional
        Bounds of the lengthscales in input units; overrides ``min_lengthscale`` and the default
        bounds (the paper's robot kernels: ``(0.1, 0.5)`` reshelving, ``(0.05, 0.15)`` dressing).
    signal_var_bounds : (low, high), optional
        Bounds of the signal variance in output units squared (scikit-learn's ``ConstantKernel``
        default is ``(1e-5, 1e5)``); default ``(1e-6, 1e4)`` times the output scale squared.
    isotropic : bool
        One lengthscale for every axis (the paper's ``RBF(length_scale=[l])``) instead of ARD.
    optimize_noise : bool
        Fit the noise (default) or keep ``noise_std`` fixed (a ``WhiteKernel`` with fixed bounds).
    normalize : bool
        Express inputs in the keypoints' normalised principal frame and outputs in their RMS scale
        (default). False: the kernel on the inputs and outputs as given, no flattening: the
        authors' (scikit-learn's) GP, for reproducing their plans.
    max_memory_gb : float or None
        The fit refuses (ValueError) keypoint sets whose working memory would exceed this; None: no
        bound. It is :func:`fit_memory_bytes` (8 N^2 (d + 8) bytes: 3.2 GiB at N = 6,000 in 3-D) of
        the likelihood search and :func:`factor_memory_bytes` (24 N^2 bytes: 2.2 GiB at 10,000) of
        the final factorisation. Queries run in blocks of at most 256 MiB of working memory.
    hyper_subsample : int or None
        Above this many keypoints the hyperparameters maximise the likelihood of a random subset of
        this size (seeded), and the GP is then factorised once on all keypoints (an O(N^3) search
        at 4,096 keypoints took 9 minutes here); None: always all keypoints.
    flat_tol : float
        An axis along which the keypoints spread less than ``flat_tol`` x their spacing is flat.
    principal_axes : bool
        ARD along the keypoints' principal axes (default) or along the input axes as given.
    optimize : bool
        Maximise the marginal likelihood (default) or keep the given hyperparameters.
    max_iter : int
        L-BFGS iterations.
    backend : "numpy" | "gpytorch"
        Hyperparameter optimiser (see module docstring).
    invertible : bool
        Constrain the map x + psi(x) to det J > 0 (default): where the fitted GP folds on the check
        points (the keypoints and a grid around them), it is taken as a composition of steps that
        do not (:mod:`ptcore.maps.invertible`); the mean changes there, the uncertainty does not.
    min_det : float
        Each step of that composition keeps det(I + lam J) at least this on the check points.
    warm_start : bool
        Start the likelihood search from the optimum of a recent warm-start fit in this process on
        the same normalised inputs (a batch's pairs of one demonstration) where that start is the
        better one (:mod:`ptcore.maps._warm_start`; ``warm_started_`` says whether it was taken);
        the optimum equals the cold fit's within the optimiser's tolerance, but depends on which
        fits came before. Default off: a fit's numbers depend on its inputs alone; the pipeline's
        map cache turns it on for the maps it fits (batches).
    gamma_fit : "kabsch" | "gls"
        The map's gamma (fitted by PolicyTransport): Kabsch, or GLS given this GP (:mod:`ptcore.maps.gamma_gls`).

    Fitted attributes: ``lengthscale_`` (d,) along the principal axes ``frame_.axes_``,
    ``signal_var_``, ``noise_var_`` (all in original units), ``log_marginal_likelihood_``,
    ``n_iter_``, ``n_evaluations_`` (of the likelihood and its gradient), ``fit_seconds_`` (wall
    seconds per stage), ``hyper_points_`` (keypoints the likelihood search saw), the factorisation
    ``chol_``, ``alpha_``; ``steps_`` (the invertibility constraint's
    :class:`~ptcore.maps.invertible.InvertibleSteps`, None when off or nothing to constrain),
    ``constrained_`` (bool: the fitted GP folded and the map is a composition of steps) and
    ``constraint_`` (one line: how many steps, the smallest det on the check points, the keypoint
    RMSE before and after).
    """

    method = "gp"

    def __init__(
        self,
        lengthscale: float | list[float] | None = None,
        signal_std: float | None = None,
        noise_std: float | None = None,
        noise_min: float = 1e-4,
        optimize: bool = True,
        max_iter: int = 100,
        backend: str = "numpy",
        min_lengthscale: float | None = None,
        flat_tol: float = 0.25,
        principal_axes: bool = True,
        seed: int = 0,
        lengthscale_bounds: list[float] | None = None,
        signal_var_bounds: list[float] | None = None,
        isotropic: bool = False,
        optimize_noise: bool = True,
        normalize: bool = True,
        max_memory_gb: float | None = 4.0,
        hyper_subsample: int | None = 2000,
        invertible: bool = True,
        min_det: float = MIN_DET,
        min_noise_std: float | None = None,
        warm_start: bool = False,
        gamma_fit: str = "kabsch",
    ):
        if backend not in ("numpy", "gpytorch"):
            raise ValueError(f"backend: expected 'numpy' or 'gpytorch', got {backend!r}")
        self.lengthscale = lengthscale
        self.signal_std = signal_std
        self.noise_std = noise_std
        self.noise_min = noise_min
        self.optimize = optimize
        self.max_iter = max_iter
        self.backend = backend
        self.min_lengthscale = min_lengthscale
        self.flat_tol = flat_tol
        self.principal_axes = principal_axes
        self.seed = seed
        self.lengthscale_bounds = lengthscale_bounds
        self.signal_var_bounds = signal_var_bounds
        self.isotropic = isotropic
        self.optimize_noise = optimize_noise
        self.normalize = normalize
        self.max_memory_gb = max_memory_gb
        self.hyper_subsample = hyper_subsample
        self.invertible = invertible
        self.min_det = min_det
        self.min_noise_std = min_noise_std
        self.warm_start = warm_start
        self.gamma_fit = gamma_fit  # checked and used by PolicyTransport, which fits gamma

    # ------------------------------------------------------------------ fitting
    def fit(self, inputs: np.ndarray, targets: np.ndarray, check_points=None, source=None) -> ExactGPResidual:
        """inputs (N, d) = gamma(S), targets (N, d) = T - gamma(S) -> self.

        check_points: optional (P, d) points (in the inputs' space, e.g. gamma of the labels) where
        the invertibility constraint must hold too, beyond its own check points. source: optional
        ``(S, (M, a, b))``, the keypoints before the similarity gamma(x) = M (x - a) + b that made
        ``inputs``: the input frame and what depends on S alone are then computed from S, once per
        process for every fit on the same S (:mod:`ptcore.maps._source_inputs`; the same numbers
        as a fit on S alone, to the bit)."""
        inputs, targets = check_training(inputs, targets)
        self._check_options()
        n, d = inputs.shape
        sub = self._subsample_size(n)
        need = fit_memory_bytes(n, d) if sub is None else max(fit_memory_bytes(sub, d), factor_memory_bytes(n))
        if self.max_memory_gb is not None and need > float(self.max_memory_gb) * 2**30:
            raise ValueError(
                f"inputs: an exact GP on {n} keypoints needs about {need / 2**30:.2f} GiB "
                f"(max_memory_gb={self.max_memory_gb}); use method='svgp' or 'auto', or fewer keypoints"
            )
        shared, frame = (
            (None, None) if not self.normalize else source_inputs(inputs, source, self.flat_tol, self.principal_axes)
        )
        if shared is not None:
            self.frame_, u = frame, shared.u
        elif self.normalize:
            self.frame_ = PrincipalFrame(self.flat_tol, self.principal_axes).fit(inputs)
        else:
            self.frame_ = PrincipalFrame.identity(d)
        self.x_scale_ = self.frame_.scale_
        y_rms = float(np.sqrt(np.mean(targets**2)))
        degenerate = y_rms <= 1e-12 * max(self.x_scale_, 1.0)
        self.y_scale_ = y_rms if (self.normalize and not degenerate) else 1.0
        if shared is None:
            u = self.frame_.training_inputs(inputs)
        z = targets / self.y_scale_
        self.train_u_ = u
        # of all keypoints, also where the search sees a subset
        self._spacing = shared.spacing if shared is not None else spacing(u)
        hu, hz = u, z
        self.hyper_points_ = n
        self._shared = shared  # the search's distances of these inputs
        if sub is not None:  # a seeded random subset for the likelihood search
            pick = np.sort(np.random.default_rng(int(self.seed)).choice(n, size=sub, replace=False))
            hu, hz = u[pick], z[pick]
            self.hyper_points_ = sub
            self._shared = None

        log_noise_min = 2 * np.log(max(self.noise_min, (self.min_noise_std or 0.0) / self.y_scale_))
        self.warm_started_ = False
        clock = _StageClock()
        with single_threaded():  # N x N Cholesky factorisations, like the optimisation's
            theta = self._initial_theta(hu, hz, d, log_noise_min)
        clock.lap("start")
        self.n_iter_ = self.n_evaluations_ = 0
        if degenerate:
            # No residual to explain (e.g. a rigid motion): psi = 0 and no deformation uncertainty.
            theta[d] = _LOG_BOUNDS_SIGNAL[0]
            theta[d + 1] = log_noise_min
        elif self.optimize:
            with single_threaded():
                theta = self._optimize(theta, hu, hz, log_noise_min)
                cap = self._lengthscale_cap(theta[:d])
                if cap is not None:  # again, with no axis longer than the widest one
                    theta = self._optimize(theta, hu, hz, log_noise_min, upper=cap)
                self._remember_optimum(hu, hz, theta)
            theta[:d] = tie_flat_lengthscales(theta[:d], self.frame_.flat_, self._log_flat_floor(targets))
        clock.lap("search")
        self._set_hyperparameters(theta)
        with single_threaded():
            self._factorize(u, z)
            clock.lap("factor")
            self._constrain(inputs, targets, degenerate, check_points)
            clock.lap("constraint")
        self.fit_seconds_ = clock.seconds
        self._shared = None
        return self

    def _constrain(self, inputs, targets, degenerate, extra):
        """Fit the invertibility constraint (:mod:`ptcore.maps.invertible`) on the fitted GP."""
        self.steps_, self.constrained_ = None, False
        if not self.invertible or degenerate:
            self.constraint_ = "off" if not self.invertible else "no residual"
            return
        d = inputs.shape[1]
        points = grid_check_points(self.frame_, self.train_u_, np.exp(self.theta_[:d]))
        if extra is not None:
            extra = check_query(extra, d, "check_points")
        self.steps_ = InvertibleSteps(
            self.frame_,
            self.theta_[:d],
            self.theta_[d],
            self.theta_[d + 1],
            self.y_scale_,
            as_number("min_det", self.min_det),
            seed=self.seed,
        ).fit(self._plain_mean_and_jacobian, inputs, targets, points, extra)
        self.constrained_ = self.refit_constrained_ = self.steps_.constrained
        self.constraint_ = self.steps_.describe()

    def _subsample_size(self, n: int) -> int | None:
        """Keypoints the likelihood search sees when it is a subset, else None."""
        if self.hyper_subsample is None or not self.optimize:
            return None
        k = as_count("hyper_subsample", self.hyper_subsample, minimum=2)
        return k if n > k else None

    def refit(self, inputs: np.ndarray, targets: np.ndarray, motion=None) -> ExactGPResidual:
        """Warm refit: new inputs (N, d) and targets (N, d), N as fitted; lengthscales, signal and
        noise variance and the output scale kept, only ``alpha_`` (and, where the kernel matrix
        changed, the Cholesky factor) recomputed -> self.

        With ``motion`` (the similarity that carried the previous inputs to these, see
        :meth:`ResidualModel.refit`) the principal frame moves with the inputs (``normalize=True``),
        so their normalised coordinates, hence the kernel matrix and its Cholesky factor, are
        unchanged: the refit is one triangular solve, O(N^2 d). Otherwise (no motion, the identity
        frame of ``normalize=False``, or inputs that the motion does not explain) the kernel
        matrix is rebuilt and factorised, O(N^3). A model fitted on a degenerate residual (psi = 0,
        a rigid motion) keeps its vanishing prior.

        The invertibility constraint is kept: where it acted at the fit (``constrained_``; then
        ``refit_constrained_`` stays True), every refit fits the steps again on the new keypoints
        with the kernel kept (:meth:`InvertibleSteps.refit`), on the check points moved with them,
        so the refitted map does not fold on them either (dressing's 48 keypoints: ~10-20 ms). A map
        that did not fold at the fit is refitted as the GP alone (one solve; the online policy
        rejects a refit that folds on its labels)."""
        check_fitted(self, "alpha_")
        inputs, targets = check_training(inputs, targets)
        if inputs.shape != self.train_u_.shape:
            raise ValueError(
                f"inputs: {inputs.shape[0]} points of dimension {inputs.shape[1]}, the model was "
                f"fitted on {self.train_u_.shape[0]} of dimension {self.train_u_.shape[1]}"
            )
        frame = self.frame_.moved(motion) if (motion is not None and self.normalize) else self.frame_
        u = frame.training_inputs(inputs)
        z = targets / self.y_scale_
        keep = bool(np.max(np.abs(u - self.train_u_), initial=0.0) <= 1e-9)
        with single_threaded():
            if keep:  # the same normalised inputs: same kernel matrix, same factor
                chol = self.chol_
                alpha = cho_solve((chol, True), z, check_finite=False)
            else:
                chol, alpha = self._factor(u, z)
        self.frame_, self.x_scale_ = frame, frame.scale_
        if not keep:
            self.train_u_ = u
        self.chol_, self.alpha_ = chol, alpha
        self.log_marginal_likelihood_ = self._lml(z)
        self.refit_kept_factor_ = keep
        steps = getattr(self, "steps_", None)
        if steps is not None and getattr(self, "refit_constrained_", steps.constrained):
            d = inputs.shape[1]
            with single_threaded():
                points = grid_check_points(self.frame_, self.train_u_, np.exp(self.theta_[:d]))
                self.steps_ = steps.refit(self.frame_, self._plain_mean_and_jacobian, inputs, targets, points, motion)
            self.constrained_ = self.steps_.constrained
            self.constraint_ = self.steps_.describe()
        return self

    def mean_and_jacobian(self, x: np.ndarray):
        """x (M, d) -> (mean (M, d), J (M, d, d)) of psi, without the uncertainty.

        The Jacobian as two matrix products, sum_n k_mn (u_mk - u_nk) a_ni = u_mk (K a)_mi -
        (K (u_k a_i))_m, O(M N d^2) without the (M, N, d) array of the other queries: 5x faster for
        the 300 labels x 400 keypoints of a fold check, and exact to the round-off of K a."""
        if getattr(self, "constrained_", False):  # the composition of steps: the general path
            return self.predict(x), self.jacobian(x)
        return self._plain_mean_and_jacobian(x)

    def _plain_mean_and_jacobian(self, x: np.ndarray):
        """:meth:`mean_and_jacobian` of the fitted GP alone (also where the constraint acts)."""
        x = self._query(x)
        if len(x) > _MEAN_JACOBIAN_ROWS:  # blocks whose kernel rows stay in cache (6,280 check points: 1.6x faster)
            parts = [
                self._plain_mean_and_jacobian(x[i : i + _MEAN_JACOBIAN_ROWS])
                for i in range(0, len(x), _MEAN_JACOBIAN_ROWS)
            ]
            return np.concatenate([p[0] for p in parts]), np.concatenate([p[1] for p in parts])
        with single_threaded():
            u, ks, _, _ = self._cross(x)
            ka = ks @ self.alpha_  # (M, d_out)
            jac_u = self.kernel_.grad_of_sum(u, self.train_u_, self.alpha_, ks)
            jac = self.frame_.jacobian_to_base(jac_u, self.y_scale_)
        return ka * self.y_scale_, jac

    def _check_options(self):
        as_number("noise_min", self.noise_min)
        as_count("max_iter", self.max_iter, minimum=0)
        as_number("flat_tol", self.flat_tol, strict=False)
        for name in ("signal_std", "noise_std", "min_lengthscale", "min_noise_std"):
            as_number(name, getattr(self, name), allow_none=True)

    def _query(self, x) -> np.ndarray:
        """x validated against the fitted state: (M, d) float64, finite."""
        check_fitted(self, "alpha_")
        return check_query(x, self.train_u_.shape[1])

    def _set_hyperparameters(self, theta):
        d = len(theta) - 2
        self.theta_ = np.array(theta, dtype=np.float64)
        self.kernel_ = SEKernel.from_theta(self.theta_, d)
        self.lengthscale_ = np.exp(theta[:d]) * self.x_scale_
        self.signal_var_ = float(np.exp(theta[d])) * self.y_scale_**2
        self.noise_var_ = float(np.exp(theta[d + 1])) * self.y_scale_**2

    def _factorize(self, u, z):
        self.chol_, self.alpha_ = self._factor(u, z)
        self.log_marginal_likelihood_ = self._lml(z)

    def _factor(self, u, z):
        """(Cholesky factor of K + (sn2 + jitter) I at the normalised inputs u, alpha = (K + ...)^-1 z)."""
        d = u.shape[1]
        K = self.kernel_(u)
        K[np.diag_indices_from(K)] += np.exp(self.theta_[d + 1]) + _JITTER
        try:
            chol = cholesky(K, lower=True, check_finite=False)
        except np.linalg.LinAlgError as exc:
            raise ValueError(
                "source: the keypoint kernel matrix is singular (duplicate source keypoints with different targets?)"
            ) from exc
        return chol, cho_solve((chol, True), z, check_finite=False)

    def _lml(self, z) -> float:
        n, d = z.shape
        return float(
            -0.5 * np.sum(z * self.alpha_) - d * np.sum(np.log(np.diag(self.chol_))) - 0.5 * n * d * np.log(2 * np.pi)
        )

    # --------------------------------------------------------------- prediction
    def _cross(self, x):
        """Normalised queries (M, d), cross-covariance K* (M, N) and hyperparameters."""
        kernel = self.kernel_
        u = self.frame_(x)
        return u, kernel(u, self.train_u_), kernel.lengthscale, kernel.signal_var

    def predict(self, x: np.ndarray, return_std: bool = False):
        """x (M, d) -> mean (M, d) [, std (M, d)] of psi(x) (latent function, no noise)."""
        x = self._query(x)
        with single_threaded():
            _, ks, _, sf2 = self._cross(x)
            mean = (ks @ self.alpha_) * self.y_scale_
            if self.constrained_:
                mean = self.steps_.compose(x, lambda q: (mean, None), with_jacobian=False)[0]
            if not return_std:
                return mean
            v = solve_triangular(self.chol_, ks.T, lower=True, check_finite=False)
            var = np.maximum(sf2 - np.sum(v * v, axis=0), 0.0)
        std = np.sqrt(var) * self.y_scale_
        return mean, np.repeat(std[:, None], x.shape[1], axis=1)

    def jacobian(self, x: np.ndarray, return_var: bool = False):
        """x (M, d) -> J (M, d, d), J[m, i, j] = d psi_i / d x_j [, element-wise variance (M, d, d)]."""
        x = self._query(x)
        _, _, jac, jac_var = self._predict_all(x, need_std=False, need_jac_var=return_var)
        return (jac, jac_var) if return_var else jac

    def predict_with_jacobian(self, x: np.ndarray):
        x = self._query(x)
        return self._predict_all(x, need_std=True, need_jac_var=True)

    def _predict_all(self, x, need_std, need_jac_var):
        """The fitted GP's moments at x, its mean and Jacobian those of the composition of steps
        when the invertibility constraint is active (the std and Jacobian variance stay the GP's)."""
        mean, std, jac, jac_var = self._plain(x, need_std, need_jac_var)
        if self.constrained_:
            with single_threaded():
                psi, jpsi = self.steps_.compose(x, lambda q: (mean, jac), with_jacobian=True)
            return (psi if need_std else None), std, jpsi, jac_var
        return (mean if need_std else None), std, jac, jac_var

    def _plain(self, x, need_std, need_jac_var):
        """(mean, std or None, J, J variance or None) of the fitted GP alone at x (M, d)."""
        m, d = x.shape
        n = self.train_u_.shape[0]
        rows = max(1, int(_QUERY_BLOCK_BYTES // (8 * n * d * 3)))  # dk, w and their products: ~3 (M, N, d)
        if m > rows:  # in blocks of queries, so that memory stays bounded for any number of labels
            parts = [self._plain(x[i : i + rows], need_std, need_jac_var) for i in range(0, m, rows)]
            return tuple(None if parts[0][k] is None else np.concatenate([p[k] for p in parts]) for k in range(4))
        with single_threaded():
            u, ks, ls, sf2 = self._cross(x)
            dk = self.kernel_.input_grad(u, self.train_u_, ks)  # K^10, (M, N, d)
            jac = self.frame_.jacobian_to_base(np.einsum("mnk,ni->mik", dk, self.alpha_), self.y_scale_)
            mean = (ks @ self.alpha_) * self.y_scale_
            std = jac_var = None
            if need_std:
                v = solve_triangular(self.chol_, ks.T, lower=True, check_finite=False)
                std = np.sqrt(np.maximum(sf2 - np.sum(v * v, axis=0), 0.0)) * self.y_scale_
                std = np.repeat(std[:, None], d, axis=1)
            if need_jac_var:
                w = solve_triangular(
                    self.chol_, dk.transpose(1, 0, 2).reshape(n, m * d), lower=True, check_finite=False
                )
                w = w.reshape(n, m, d)
                # posterior covariance of the derivative directions (K^11 - K^10 K^-1 K^01), (M, d, d)
                cov_u = self.kernel_.grad_prior_cov(d)[None] - np.einsum("nmk,nml->mkl", w, w)
                var_j = self.frame_.variance_to_base(cov_u, self.y_scale_)  # shared by outputs
                jac_var = np.repeat(var_j[:, None, :], d, axis=1)
        return mean, std, jac, jac_var

    def sample(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """x (M, d) -> (n, M, d) joint posterior samples of psi(x) (about the composition's mean
        when the invertibility constraint is active)."""
        x = self._query(x)
        n = check_sample_args(n, rng)
        m, d = x.shape
        with single_threaded():
            u, ks, ls, sf2 = self._cross(x)
            mean = ks @ self.alpha_
            v = solve_triangular(self.chol_, ks.T, lower=True, check_finite=False)
            cov = self.kernel_(u) - v.T @ v
            cov = 0.5 * (cov + cov.T)
            evals, evecs = np.linalg.eigh(cov)  # robust to the rank deficiency of near-duplicate queries
            root = evecs * np.sqrt(np.maximum(evals, 0.0))
            centre = mean * self.y_scale_
            if self.constrained_:
                centre = self.steps_.compose(x, lambda q: (centre, None), with_jacobian=False)[0]
        eps = rng.standard_normal((n, m, d))
        return centre[None] + np.einsum("ab,kbd->kad", root, eps) * self.y_scale_

    # ------------------------------------------------------------- persistence
    def get_state(self):
        check_fitted(self, "alpha_")
        arrays = {
            "train_u": self.train_u_,
            "chol": self.chol_,
            "alpha": self.alpha_,
            "theta": self.theta_,
            **{f"frame/{k}": v for k, v in self.frame_.get_state().items()},
        }
        params = {
            "y_scale": self.y_scale_,
            "lengthscale": self.lengthscale_.tolist(),
            "signal_var": self.signal_var_,
            "noise_var": self.noise_var_,
            "log_marginal_likelihood": self.log_marginal_likelihood_,
            "n_iter": self.n_iter_,
            "hyper_points": int(self.hyper_points_),
            "options": {
                "lengthscale": None if self.lengthscale is None else np.asarray(self.lengthscale).tolist(),
                "signal_std": self.signal_std,
                "noise_std": self.noise_std,
                "noise_min": self.noise_min,
                "optimize": self.optimize,
                "max_iter": self.max_iter,
                "backend": self.backend,
                "min_lengthscale": self.min_lengthscale,
                "flat_tol": self.flat_tol,
                "principal_axes": self.principal_axes,
                "seed": self.seed,
                "lengthscale_bounds": None
                if self.lengthscale_bounds is None
                else [float(b) for b in self.lengthscale_bounds],
                "signal_var_bounds": None
                if self.signal_var_bounds is None
                else [float(b) for b in self.signal_var_bounds],
                "isotropic": self.isotropic,
                "optimize_noise": self.optimize_noise,
                "normalize": self.normalize,
                "max_memory_gb": self.max_memory_gb,
                "hyper_subsample": self.hyper_subsample,
                "invertible": self.invertible,
                "min_det": self.min_det,
                "min_noise_std": self.min_noise_std,
                "warm_start": self.warm_start,
            },
        }
        add_steps_state(self, arrays, params)
        return arrays, params

    @classmethod
    @state_loader("gp")
    def from_state(cls, arrays, params):
        model = cls(**params["options"])
        model.train_u_, model.chol_, model.alpha_ = arrays["train_u"], arrays["chol"], arrays["alpha"]
        model.frame_ = PrincipalFrame.from_state(
            {k[6:]: v for k, v in arrays.items() if k.startswith("frame/")}, model.flat_tol
        )
        model.x_scale_, model.y_scale_ = model.frame_.scale_, float(params["y_scale"])
        model._set_hyperparameters(arrays["theta"])
        model.log_marginal_likelihood_ = params["log_marginal_likelihood"]
        model.n_iter_ = params["n_iter"]
        model.hyper_points_ = int(params.get("hyper_points", len(model.train_u_)))
        read_steps_state(model, arrays, params)
        return model
