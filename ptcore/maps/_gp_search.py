"""The exact GP residual's hyperparameter search: the start (a coarse likelihood search over
isotropic lengthscales), the bounds (the lengthscale rules: no shorter than the keypoints' spacing,
no axis longer than the widest one, the flat axes tied to the others), and L-BFGS-B on the
likelihood of :mod:`ptcore.maps._likelihood`. A mixin of :class:`ptcore.maps.gp.ExactGPResidual`
(its options and fitted frame are the ones read here).
"""

from __future__ import annotations

import numpy as np
from scipy.optimize import minimize

from ptcore.kernels import pairwise_sq
from ptcore.maps._frame import spacing
from ptcore.maps._likelihood import (
    MarginalLikelihood,
    nll_isotropic,
    nll_isotropic_profiled,
    nll_value,
    optimize_gpytorch,
)
from ptcore.maps._warm_start import SHARED_DISTANCES, WARM_STARTS

_LOG_BOUNDS_LENGTHSCALE = (np.log(1e-2), np.log(1e2))  # normalised input units
_LOG_BOUNDS_SIGNAL = (np.log(1e-6), np.log(1e4))  # normalised output units
_MIN_LENGTHSCALE_EXTENT = 0.1  # normalised input units: a fraction of the keypoints' RMS spread
# No lengthscale may exceed the one along the keypoints' widest axis (times this): along an axis
# in which they barely spread (two tags' cube corners, across the line between the tags) the
# likelihood is nearly flat in the lengthscale and takes metres, which extrapolates the residual's
# slope linearly far from the keypoints and folds the map there (reshelving target 3 without
# rotation: det J < 0 30 cm from the tags, lengthscales 0.25 / 2.9 / 1.3 m).
_MAX_LENGTHSCALE_RATIO = 1.0
FLAT_LENGTHSCALE_PER_RESIDUAL = 1.0  # x max|psi along the flat axes|: floor of their lengthscale


def tie_flat_lengthscales(log_ls: np.ndarray, flat: np.ndarray, log_floor: float = -np.inf) -> np.ndarray:
    """Log lengthscales (d,) with those of the flat axes set to the mean of the others.

    The training inputs do not vary along a flat axis, so the likelihood does not depend on its
    lengthscale (its gradient is 0) and the value left there is whatever the search started
    from. It sets how fast psi decays off the surface, where the labels lie (a wiping motion
    1-20 mm above it): shorter than along the surface, the map folds there. Tied to the
    surface's own lengthscales the kernel is isotropic across the surface, as the paper's; and
    never below ``log_floor``. Off the surface at height h, psi's normal part decays as
    exp(-h^2 / 2 l^2), so d psi_n / dh reaches 0.61 max|psi_n| / l at h = l: the map folds there
    unless l > 0.61 max|psi_n| (:data:`FLAT_LENGTHSCALE_PER_RESIDUAL` sets the floor from that)."""
    out = np.array(log_ls, dtype=np.float64)
    flat = np.asarray(flat, dtype=bool)
    if flat.any() and not flat.all():
        out[flat] = max(np.mean(out[~flat]), log_floor)
    return out


class HyperparameterSearch:
    """The search's methods; the class using it holds the options (``lengthscale``, ``signal_std``,
    ``noise_std``, bounds, ``isotropic``, ``optimize_noise``, ``normalize``, ``backend``,
    ``max_iter``) and the fitted ``frame_``, ``x_scale_``, ``y_scale_``."""

    def _initial_theta(self, u, z, d, log_noise_min):
        theta = np.empty(d + 2)
        sf = self.signal_std / self.y_scale_ if self.signal_std is not None else 1.0
        sn = self.noise_std / self.y_scale_ if self.noise_std is not None else 1e-2
        theta[d] = 2 * np.log(max(sf, 1e-3))
        theta[d + 1] = max(2 * np.log(max(sn, 1e-12)), log_noise_min)
        if self.lengthscale is not None:
            ls = np.asarray(self.lengthscale, dtype=np.float64)
            if ls.size == d:  # per-axis lengthscales are given along the base axes: express them
                ls = np.abs(self.frame_.axes_.T) @ ls  # approximately along the principal axes
            ls = np.broadcast_to(ls, (d,)) / self.x_scale_
            if not np.all(ls > 0):
                raise ValueError("lengthscale: must be positive")
            theta[:d] = np.log(ls)
        elif self.optimize:
            # Coarse search over isotropic lengthscales: the likelihood has poor local optima
            # (everything explained as noise) that a gradient method started far away can reach.
            shared = getattr(self, "_shared", None)  # the source keypoints' own distances, when these are they
            sq = shared.sq if shared is not None else pairwise_sq(u, u)
            spread = 1.0 if self.normalize else float(np.sqrt(np.mean(np.sum((u - u.mean(0)) ** 2, 1)) / d)) or 1.0
            lo, hi = self._log_lengthscale_bounds(u)
            grid = np.clip(np.log(spread * np.array([0.1, 0.2, 0.4, 0.8, 1.6, 3.2])), lo, hi)
            if self._profile_signal():
                theta = self._profiled_start(theta, grid, sq, z, d, log_noise_min)
            else:
                best = None
                for log_l in grid:
                    val = nll_isotropic(log_l, theta[d], theta[d + 1], sq, z)
                    if best is None or val < best[0]:
                        best = (val, log_l)
                theta[:d] = best[1]
            if self.warm_start:
                theta = self._warm_or(theta, u, z, log_noise_min)
        else:
            theta[:d] = 0.0
        return theta

    def _profile_signal(self) -> bool:
        """Whether the start also takes the signal variance from the data: where neither the signal
        nor the noise is given and both are fitted, in the normalised frame (the authors' GP,
        ``normalize=False``, keeps the start it was compared with)."""
        return self.signal_std is None and self.noise_std is None and self.optimize_noise and self.normalize

    def _profiled_start(self, theta, grid, sq, z, d, log_noise_min):
        """The coarse search with the signal variance at its best for each lengthscale (closed form,
        :func:`nll_isotropic_profiled`) and the noise at the same ratio to it as the fixed start's
        (1e-4): the same six factorisations as with sf2 = 1, and L-BFGS-B then starts near the
        optimum's signal variance (the 400-keypoint cleaning targets' optima lie at sf2 = 1-2;
        from sf2 = 1, noise 1e-4 it took 24-31 evaluations, from here 18-23, to the same optimum)."""
        log_ratio = theta[d + 1] - theta[d]
        best = None
        for log_l in grid:
            val, log_sf2 = nll_isotropic_profiled(log_l, log_ratio, sq, z)
            if best is None or val < best[0]:
                best = (val, log_l, log_sf2)
        if best[0] == np.inf:  # no lengthscale of the grid factorises: the fixed start
            theta[:d] = grid[0]
            return theta
        lo, hi = self._log_signal_bounds()
        theta[:d] = best[1]
        theta[d] = min(max(best[2], lo), hi)
        theta[d + 1] = max(theta[d] + log_ratio, log_noise_min)
        return theta

    def _search_key(self) -> tuple:
        """The options that shape the likelihood search (a warm start is only taken between equals)."""
        names = ("noise_min", "min_lengthscale", "lengthscale_bounds", "signal_var_bounds", "isotropic")
        names += ("optimize_noise", "normalize", "backend", "flat_tol", "principal_axes", "signal_std", "noise_std")
        return tuple(repr(getattr(self, k)) for k in names)

    def _warm_or(self, theta, u, z, log_noise_min):
        """The previous fit's optimum on the same inputs (:mod:`ptcore.maps._warm_start`) where its
        likelihood beats the coarse search's start, else that start."""
        self.warm_started_, self._search_start = False, None
        found, warm = WARM_STARTS.find(self._search_key(), u, z)
        if not found or warm is None or warm.shape != theta.shape:
            return theta
        lo, hi = self._log_lengthscale_bounds(u)
        warm[: len(theta) - 2] = np.clip(warm[: len(theta) - 2], lo, hi)
        warm[-1] = max(warm[-1], log_noise_min)
        if nll_value(warm, u, z) < nll_value(theta, u, z):
            self.warm_started_, self._search_start = True, warm
            return warm
        return theta

    def _remember_optimum(self, u, z, theta) -> None:
        if self.warm_start and self.optimize and self.lengthscale is None:
            WARM_STARTS.add(self._search_key(), u, z, getattr(self, "_search_start", None), theta)

    def _log_lengthscale_bounds(self, u):
        """(low, high) of log lengthscale in normalised units."""
        if self.lengthscale_bounds is not None:
            lo, hi = (float(b) for b in self.lengthscale_bounds)
            if not 0 < lo <= hi:
                raise ValueError(f"lengthscale_bounds: expected 0 < low <= high, got {self.lengthscale_bounds!r}")
            return np.log(lo / self.x_scale_), np.log(hi / self.x_scale_)
        lo = max(_LOG_BOUNDS_LENGTHSCALE[0], np.log(self._min_lengthscale(u)))
        return lo, max(lo, _LOG_BOUNDS_LENGTHSCALE[1])

    def _log_signal_bounds(self):
        if self.signal_var_bounds is None:
            return _LOG_BOUNDS_SIGNAL
        lo, hi = (float(b) for b in self.signal_var_bounds)
        if not 0 < lo <= hi:
            raise ValueError(f"signal_var_bounds: expected 0 < low <= high, got {self.signal_var_bounds!r}")
        return np.log(lo / self.y_scale_**2), np.log(hi / self.y_scale_**2)

    def _log_flat_floor(self, targets):
        """log of the flat axes' lengthscale floor in normalised units (see tie_flat_lengthscales)."""
        flat = self.frame_.flat_
        if not flat.any():
            return -np.inf
        normal = np.abs(targets @ self.frame_.axes_[:, flat]).max(initial=0.0)
        return np.log(max(FLAT_LENGTHSCALE_PER_RESIDUAL * normal / self.x_scale_, 1e-300))

    def _lengthscale_cap(self, log_ls):
        """Upper bounds (d,) of the log lengthscales if a non-flat axis is longer than the widest
        axis's lengthscale x _MAX_LENGTHSCALE_RATIO, else None (ARD in the normalised frame only)."""
        if self.isotropic or not self.normalize or self.lengthscale_bounds is not None:
            return None
        spread = getattr(self.frame_, "spread_", None)
        if spread is None:
            return None
        free = ~self.frame_.flat_
        widest = int(np.argmax(spread))
        limit = log_ls[widest] + np.log(_MAX_LENGTHSCALE_RATIO)
        over = free & (log_ls > limit + 1e-9)
        if not over.any():
            return None
        cap = np.full(len(log_ls), np.inf)
        cap[over] = limit
        return cap

    def _optimize(self, theta0, u, z, log_noise_min, upper=None):
        d = u.shape[1]
        lo, hi = self._log_lengthscale_bounds(u)
        bounds = [(lo, hi)] * d + [self._log_signal_bounds(), (log_noise_min, max(log_noise_min, np.log(1e2)))]
        if upper is not None:
            bounds[:d] = [(lo, max(lo, min(hi, c))) for c in upper]
        theta0 = np.clip(theta0, [b[0] for b in bounds], [b[1] for b in bounds])
        tied = self.isotropic or not self.optimize_noise or not self.normalize
        if self.backend == "gpytorch":
            if tied:
                raise ValueError(
                    "backend: 'gpytorch' fits the ARD kernel with free noise in the normalised frame only; "
                    "use backend='numpy' with isotropic, optimize_noise=False or normalize=False"
                )
            theta, nit = optimize_gpytorch(theta0, u, z, bounds, self.max_iter)
            self.n_evaluations_ += nit
        else:
            # per-axis squared distances of exactly these inputs (shared with earlier fits on them) and buffers
            shared = getattr(self, "_shared", None)
            sq_axes = shared.sq_axes if shared is not None else (SHARED_DISTANCES(u) if self.warm_start else None)
            likelihood = MarginalLikelihood(u, z, sq_axes)
            # free parameters: one (isotropic) or d log lengthscales, log sf2, log sn2 unless fixed
            n_ls = 1 if self.isotropic else d
            free_noise = self.optimize_noise

            def full(p):
                th = np.empty(d + 2)
                th[:d] = p[:n_ls]
                th[d] = p[n_ls]
                th[d + 1] = p[n_ls + 1] if free_noise else theta0[d + 1]
                return th

            def objective(p):
                nll, g = likelihood(full(p))
                gp = [g[:d].sum()] if self.isotropic else list(g[:d])
                gp.append(g[d])
                if free_noise:
                    gp.append(g[d + 1])
                return nll, np.array(gp)

            p0 = [theta0[:d].mean()] if self.isotropic else list(theta0[:d])
            p0.append(theta0[d])
            pb = bounds[:n_ls] + [bounds[d]]
            if free_noise:
                p0.append(theta0[d + 1])
                pb.append(bounds[d + 1])
            res = minimize(
                objective,
                np.array(p0),
                jac=True,
                method="L-BFGS-B",
                bounds=pb,
                options={"maxiter": self.max_iter, "ftol": 1e-12 if tied else 1e-9, "gtol": 1e-8 if tied else 1e-6},
            )
            theta, nit = full(res.x), int(res.nit)
            self.n_evaluations_ += likelihood.evaluations
        self.n_iter_ = nit
        return theta

    def _min_lengthscale(self, u):
        """Lower bound of the lengthscales in normalised units.

        A lengthscale shorter than the spacing of the keypoints is not supported by the data;
        along a direction in which the keypoints do not spread at all (a flat surface's normal)
        the likelihood would otherwise shrink it to explain tiny residual noise, folding the map
        just off the surface (det J < 0). Default: the median nearest-neighbour distance, and
        never below 0.1 x the keypoints' RMS spread (so that a denser set of the same keypoints
        does not lower it without end)."""
        if self.min_lengthscale is not None:
            return float(self.min_lengthscale) / self.x_scale_
        return max(getattr(self, "_spacing", None) or spacing(u), _MIN_LENGTHSCALE_EXTENT)
