"""Stochastic variational GP (SVGP) residual, Hensman et al. 2013, with GPyTorch.

For hundreds to thousands of keypoints (the paper's cleaning case: 400 points, 100 inducing):
``M`` inducing inputs ``Z`` (k-means of the inputs, or a random subset), a whitened Gaussian
``q(w) = N(m_c, S_c)`` per output ``c`` with ``u_c = L w``, ``L L^T = K_ZZ + jitter I``, and an
ARD squared-exponential kernel and noise shared by the outputs (as the paper does for the exact GP).
Kernel, noise, ``Z`` and ``q`` maximise the ELBO with minibatch Adam (``optimizer="adam"``) or with
natural gradients on ``q`` plus Adam on the rest (``optimizer="ngd"``), in float64, with a fixed seed.

Prediction is closed form in numpy from the fitted arrays (no torch at predict time, so a reloaded
model predicts bit-identically). With ``a(x) = L^{-1} k_Z(x)``:

    mean_c(x)        = a^T m_c
    var_c(x)         = k(x, x) - a^T a + a^T S_c a
    d mean_c / dx_j  = a_j^T m_c,                   a_j = L^{-1} d k_Z(x) / dx_j
    Var(d f_c/dx_j)  = d^2 k(x, x') / dx_j dx'_j |_{x'=x} - a_j^T a_j + a_j^T S_c a_j

(the derivative of a GP is a GP; the paper's appendix, with the SVGP posterior in place of the exact
one). For the RBF kernel ``d k(x, z)/dx_j = -k (x_j - z_j) / l_j^2`` and the second term is
``s^2 / l_j^2``. Inputs and targets are standardised internally; returned values are in the original
units. The std is the latent function's (no observation noise), like the exact GP's.
"""

from __future__ import annotations

import copy
import warnings

import numpy as np
from scipy.cluster.vq import kmeans2
from scipy.linalg import cholesky, solve_triangular

from ptcore._threads import single_threaded, torch_single_threaded
from ptcore.kernels import SEKernel
from ptcore.maps import ResidualModel
from ptcore.maps._checks import check_fitted, check_query, check_sample_args, check_training
from ptcore.maps._frame import PrincipalFrame
from ptcore.maps.gp import FLAT_LENGTHSCALE_PER_RESIDUAL, ExactGPResidual, tie_flat_lengthscales
from ptcore.maps.invertible import MIN_DET, InvertibleSteps, add_steps_state, read_steps_state
from ptcore.maps.invertible import check_points as grid_check_points

_OPTIMIZERS = ("adam", "ngd")
_INITS = ("kmeans", "subset")


def _init_inducing(x: np.ndarray, m: int, how: str, seed: int) -> np.ndarray:
    """x (N, d) standardised -> Z (m, d)."""
    rng = np.random.default_rng(seed)
    if m >= len(x):
        return x.copy()
    if how == "subset":
        return x[np.sort(rng.choice(len(x), size=m, replace=False))].copy()
    start = x[np.sort(rng.choice(len(x), size=m, replace=False))]
    centres, labels = kmeans2(x, start, iter=20, minit="matrix", seed=rng)
    # an empty cluster keeps its start point; duplicates would make K_ZZ singular, so drop them
    centres = np.unique(np.round(centres, 12), axis=0)
    if len(centres) < m:
        extra = [p for p in x[rng.permutation(len(x))] if not np.any(np.all(np.isclose(centres, p), axis=1))]
        centres = np.vstack([centres, np.array(extra[: m - len(centres)]).reshape(-1, x.shape[1])])
    return centres


class SVGPResidual(ResidualModel):
    """Sparse variational multi-output GP psi: R^d -> R^d.

    Parameters
    ----------
    n_inducing : number of inducing points M (capped at N).
    n_iter : optimisation steps (each on one minibatch).
    batch_size : minibatch size (full batch when N <= batch_size).
    lr : Adam learning rate (hyperparameters, inducing locations, and q under "adam").
    ngd_lr : natural-gradient step on q under "ngd"; default 1.0 for a full batch (one step reaches
        the optimal q for the current hyperparameters) and 0.1 for minibatches.
    optimizer : "adam" or "ngd".
    init : inducing initialisation, "kmeans" or "subset".
    learn_inducing : optimise Z as well (off by default: with natural gradients and a small noise it
        can make q indefinite; k-means Z is already good for gridded keypoints).
    jitter : added to K_ZZ (standardised units) before its Cholesky factor.
    noise_floor : lower bound of the noise variance (standardised units; 1e-7 is a relative noise std
        of 3e-4, near what the exact GP's marginal likelihood picks for the cleaning grids).
    seed : seeds the inducing initialisation, torch and the minibatch order.
    invertible : constrain the map x + psi(x) to det J > 0 (default): where the fitted SVGP folds on
        the check points it is taken as a composition of steps that do not, the later steps exact
        GPs with the SVGP's kernel on at most 1,000 keypoints (:mod:`ptcore.maps.invertible`).
    min_det : each step of that composition keeps det(I + lam J) at least this on the check points.

    Fitted attributes include ``steps_``, ``constrained_`` and ``constraint_`` as for the exact GP.
    """

    method = "svgp"

    def __init__(
        self,
        n_inducing: int = 100,
        n_iter: int = 150,
        batch_size: int = 512,
        lr: float = 0.02,
        ngd_lr: float | None = None,
        optimizer: str = "ngd",
        init: str = "kmeans",
        learn_inducing: bool = False,
        jitter: float = 1e-6,
        noise_floor: float = 1e-7,
        seed: int = 0,
        invertible: bool = True,
        min_det: float = MIN_DET,
    ):
        self.n_inducing = n_inducing
        self.n_iter = n_iter
        self.batch_size = batch_size
        self.lr = lr
        self.ngd_lr = ngd_lr
        self.optimizer = optimizer
        self.init = init
        self.learn_inducing = learn_inducing
        self.jitter = jitter
        self.noise_floor = noise_floor
        self.seed = seed
        self.invertible = invertible
        self.min_det = min_det

    # ------------------------------------------------------------------ fit
    def fit(self, inputs: np.ndarray, targets: np.ndarray, check_points=None) -> SVGPResidual:
        """inputs (N, d) = gamma(S), targets (N, d) = T - gamma(S) -> self.

        check_points: optional (P, d) points where the invertibility constraint must hold too."""
        x, y = check_training(inputs, targets)
        if self.optimizer not in _OPTIMIZERS:
            raise ValueError(f"optimizer: choose one of {_OPTIMIZERS}, got {self.optimizer!r}")
        if self.init not in _INITS:
            raise ValueError(f"init: choose one of {_INITS}, got {self.init!r}")
        if int(self.n_inducing) < 1 or int(self.n_iter) < 0 or int(self.batch_size) < 1:
            raise ValueError("n_inducing, batch_size: must be >= 1; n_iter: must be >= 0")
        n, d = x.shape
        self.dim_ = d
        # the exact GP's input frame: principal axes, flat axes flattened (see maps/_frame.py)
        self.frame_ = PrincipalFrame().fit(x)
        self.x_scale_ = self.frame_.scale_
        y_rms = float(np.sqrt(np.mean(y**2)))
        degenerate = y_rms <= 1e-12 * max(self.x_scale_, 1.0)
        self.y_scale_ = y_rms if not degenerate else 1.0
        xs = self.frame_.training_inputs(x)
        ys = y / self.y_scale_
        self.train_x_, self.train_y_ = xs, ys  # kept for a warm refit (saved with the state)
        self._response = None
        z0 = _init_inducing(xs, int(self.n_inducing), self.init, int(self.seed))
        if degenerate:
            # nothing to explain (a rigid motion): psi = 0 with a vanishing prior, like the exact GP
            m = len(z0)
            self.inducing_, self.q_mean_ = z0, np.zeros((d, m))
            self.q_cov_ = np.broadcast_to(np.eye(m), (d, m, m)).copy()
            self.lengthscale_, self.outputscale_, self.noise_ = np.ones(d), 1e-12, float(self.noise_floor)
            self.n_iter_, self.final_loss_ = 0, float("nan")
        else:
            init = self._initial_hyperparameters(xs, ys)
            with torch_single_threaded():
                self._train(xs, ys, z0, init)
            # inputs and inducing points are 0 along the flat axes: q does not depend on their
            # lengthscales, which set how psi decays off the surface (see gp.tie_flat_lengthscales)
            flat = self.frame_.flat_
            normal = (
                np.abs(ys @ self.frame_.axes_[:, flat]).max(initial=0.0) if flat.any() else 0.0
            )  # psi along the normal
            floor = np.log(max(FLAT_LENGTHSCALE_PER_RESIDUAL * normal * self.y_scale_ / self.x_scale_, 1e-300))
            self.lengthscale_ = np.exp(tie_flat_lengthscales(np.log(self.lengthscale_), flat, floor))
        self._precompute()
        self.steps_, self.constrained_ = None, False
        self.constraint_ = "off" if not self.invertible else "no residual"
        if self.invertible and not degenerate:
            with single_threaded():
                points = grid_check_points(self.frame_, xs, self.lengthscale_)
                extra = None if check_points is None else check_query(check_points, d, "check_points")
                self.steps_ = InvertibleSteps(  # mean_and_jacobian is the SVGP's own until constrained_ is set
                    self.frame_,
                    np.log(self.lengthscale_),
                    np.log(self.outputscale_),
                    np.log(self.noise_),
                    self.y_scale_,
                    float(self.min_det),
                    seed=int(self.seed),
                ).fit(self.mean_and_jacobian, x, y, points, extra)
            self.constrained_ = self.refit_constrained_ = self.steps_.constrained
            self.constraint_ = self.steps_.describe()
        return self

    def _initial_hyperparameters(self, xs: np.ndarray, ys: np.ndarray):
        """Exact-GP marginal likelihood on a random subset of n_inducing points (cheap, O(M^3)):
        the ELBO alone, started far from it, settles on a much larger noise (the trace term)."""
        rng = np.random.default_rng(int(self.seed))
        m = min(len(xs), max(int(self.n_inducing), 2))
        idx = np.sort(rng.choice(len(xs), size=m, replace=False))
        gp = ExactGPResidual(noise_min=np.sqrt(float(self.noise_floor)), principal_axes=False, seed=int(self.seed)).fit(
            xs[idx], ys[idx]
        )  # xs is already in the principal frame: keep its axes
        noise = max(float(gp.noise_var_), 2.0 * float(self.noise_floor))
        return np.asarray(gp.lengthscale_, dtype=np.float64), float(gp.signal_var_), noise

    def _optimizers(self, model, likelihood, n: int, natural: bool):
        """(NGD on the variational parameters or None, Adam on the rest or on everything)."""
        # torch and gpytorch: optional heavy dependencies, imported only for this map
        import gpytorch
        import torch

        if not natural:
            return None, torch.optim.Adam(list(model.parameters()) + list(likelihood.parameters()), lr=float(self.lr))
        hyper = [p for name, p in model.named_parameters() if "variational_distribution" not in name]
        hyper += list(likelihood.parameters())
        ngd_lr = self.ngd_lr if self.ngd_lr is not None else (1.0 if int(self.batch_size) >= n else 0.1)
        ngd = gpytorch.optim.NGD(model.variational_parameters(), num_data=n, lr=float(ngd_lr))
        return ngd, torch.optim.Adam(hyper, lr=float(self.lr))

    def _read_trained(self, model, likelihood, loss) -> None:
        """The trained model's inducing points, whitened q(w), kernel and noise as numpy arrays."""
        import torch  # optional heavy dependency, imported only for this map

        model.eval()
        with torch.no_grad():
            strategy = model.variational_strategy
            vdist = strategy.variational_distribution  # whitened q(w), batch (d,)
            self.inducing_ = strategy.inducing_points.detach().numpy().copy()
            self.q_mean_ = vdist.mean.detach().numpy().copy()  # (d, M)
            cov = vdist.covariance_matrix.detach().numpy().copy()  # (d, M, M)
            self.q_cov_ = 0.5 * (cov + np.swapaxes(cov, -1, -2))
            self.lengthscale_ = model.covar_module.base_kernel.lengthscale.detach().numpy().reshape(-1).copy()
            self.outputscale_ = float(model.covar_module.outputscale.detach())
            self.noise_ = float(likelihood.noise.detach().reshape(-1)[0])
            self.final_loss_ = float(loss.detach()) if loss is not None else float("nan")
        self._torch_model = (model, likelihood)  # kept for the consistency test; not saved

    def _train(self, xs: np.ndarray, ys: np.ndarray, z0: np.ndarray, init) -> None:
        import gpytorch
        import torch
        from gpytorch.utils.memoize import clear_cache_hook
        from linear_operator.utils.errors import NotPSDError

        n, d = xs.shape
        m = len(z0)
        natural = self.optimizer == "ngd"
        jitter = float(self.jitter)

        class _Model(gpytorch.models.ApproximateGP):
            def __init__(self):
                vd_cls = (
                    gpytorch.variational.NaturalVariationalDistribution
                    if natural
                    else gpytorch.variational.CholeskyVariationalDistribution
                )
                vd = vd_cls(m, batch_shape=torch.Size([d]))
                strategy = gpytorch.variational.VariationalStrategy(
                    self, torch.from_numpy(z0.copy()), vd, learn_inducing_locations=bool(learn), jitter_val=jitter
                )
                super().__init__(strategy)
                self.mean_module = gpytorch.means.ZeroMean()
                self.covar_module = gpytorch.kernels.ScaleKernel(gpytorch.kernels.RBFKernel(ard_num_dims=d))

            def forward(self, x):
                return gpytorch.distributions.MultivariateNormal(self.mean_module(x), self.covar_module(x))

        learn = self.learn_inducing
        with torch.random.fork_rng(devices=[]), gpytorch.settings.cholesky_jitter(double_value=jitter):
            torch.manual_seed(int(self.seed))
            model = _Model().double()
            likelihood = gpytorch.likelihoods.GaussianLikelihood(
                noise_constraint=gpytorch.constraints.GreaterThan(float(self.noise_floor))
            ).double()
            # standardised data: unit signal, lengthscale about half the spread, small noise
            ls0, sf0, sn0 = init
            model.covar_module.outputscale = sf0
            model.covar_module.base_kernel.lengthscale = torch.as_tensor(ls0, dtype=torch.float64).reshape(1, d)
            likelihood.noise = max(sn0, 1.01 * float(self.noise_floor))
            x_t = torch.from_numpy(xs)
            y_t = torch.from_numpy(ys.T.copy())  # (d, N): one batch entry per output
            mll = gpytorch.mlls.VariationalELBO(likelihood, model, num_data=n)
            ngd, adam = self._optimizers(model, likelihood, n, natural)
            gen = torch.Generator().manual_seed(int(self.seed))
            bs = min(int(self.batch_size), n)
            model.train()
            likelihood.train()
            order = torch.randperm(n, generator=gen)
            pos = 0
            modules = torch.nn.ModuleList([model, likelihood])
            good = copy.deepcopy(modules.state_dict())
            self.n_iter_ = 0
            for it in range(int(self.n_iter)):
                if bs == n:
                    idx = slice(None)
                else:
                    if pos + bs > n:
                        order = torch.randperm(n, generator=gen)
                        pos = 0
                    idx = order[pos : pos + bs]
                    pos += bs
                try:
                    if natural:
                        ngd.zero_grad()
                    adam.zero_grad()
                    loss = -mll(model(x_t[idx]), y_t[:, idx]).sum()
                    loss.backward()
                    if natural:
                        ngd.step()
                    adam.step()
                    # one more forward pass would be needed to know the step was sound; the natural
                    # parameters are checked on the next iteration, so keep the state before it
                    prev, good = good, copy.deepcopy(modules.state_dict())
                except NotPSDError as exc:
                    if it == 0:
                        raise ValueError(
                            "inputs: the SVGP covariance is not positive definite at the initial hyperparameters "
                            "(duplicate keypoints?); increase jitter"
                        ) from exc
                    # a step left q or K_ZZ indefinite: keep the last sound state and stop
                    modules.load_state_dict(prev)
                    clear_cache_hook(model.variational_strategy)
                    warnings.warn(
                        f"svgp: stopped after {it} of {self.n_iter} steps (covariance no longer positive definite); "
                        "consider a larger noise_floor or jitter",
                        RuntimeWarning,
                        stacklevel=4,
                    )
                    break
                self.n_iter_ = it + 1
            self._read_trained(model, likelihood, loss if int(self.n_iter) > 0 else None)

    def refit(self, inputs: np.ndarray, targets: np.ndarray, motion=None) -> SVGPResidual:
        """Warm refit: new inputs and targets (N, d), N as fitted; kernel, noise, inducing points and
        the variational covariance kept -> self.

        For fixed hyperparameters and inducing points the ELBO's optimal variational mean is linear
        in the (standardised) targets, m*(y) = P y with P = (noise I + a a^T)^-1 a, a = L^-1 K_ZX
        (whitened), and its covariance does not depend on them. The refit moves the fitted mean by
        the change of that optimum, ``q_mean += P_new y_new - P_old y_old``: the change of the map
        is exactly that of the ELBO-optimal posterior, and a refit to the fitted targets gives the
        fitted map back. With ``motion`` the input frame moves with the inputs (see
        :meth:`ResidualModel.refit`), so K_ZX and P are unchanged: the refit is one (M, N) product."""
        check_fitted(self, "chol_")
        x, y = check_training(inputs, targets)
        if getattr(self, "train_x_", None) is None:
            raise ValueError(
                "svgp: refit needs the training inputs, which this saved model does not hold (fit it again)"
            )
        if x.shape != self.train_x_.shape:
            raise ValueError(
                f"inputs: {x.shape[0]} points of dimension {x.shape[1]}, the model was "
                f"fitted on {self.train_x_.shape[0]} of dimension {self.train_x_.shape[1]}"
            )
        frame = self.frame_.moved(motion) if motion is not None else self.frame_
        xs = frame.training_inputs(x)
        ys = y / self.y_scale_
        with single_threaded():
            p_old = self._optimal_response(self.train_x_)
            same = bool(np.max(np.abs(xs - self.train_x_), initial=0.0) <= 1e-9)
            if same:
                xs, p_new = self.train_x_, p_old
                q_mean = self.q_mean_ + (p_old @ (ys - self.train_y_)).T
            else:
                p_new = self._optimal_response(xs)
                q_mean = self.q_mean_ + (p_new @ ys - p_old @ self.train_y_).T
        self.frame_, self.x_scale_ = frame, frame.scale_
        self.q_mean_, self.train_x_, self.train_y_ = q_mean, xs, ys
        self._response = (xs, p_new)
        steps = getattr(self, "steps_", None)
        if steps is not None and getattr(self, "refit_constrained_", steps.constrained):
            # the invertibility constraint kept: its steps fitted again (ExactGPResidual.refit)
            self.constrained_ = False  # mean_and_jacobian: the SVGP's own while the steps are fitted
            with single_threaded():
                points = grid_check_points(self.frame_, xs, self.lengthscale_)
                self.steps_ = steps.refit(self.frame_, self.mean_and_jacobian, x, y, points, motion)
            self.constrained_ = self.steps_.constrained
            self.constraint_ = self.steps_.describe()
        return self

    def _optimal_response(self, xs: np.ndarray) -> np.ndarray:
        """P (M_ind, N): the ELBO-optimal whitened variational mean is P y for standardised targets y."""
        cached = getattr(self, "_response", None)
        if cached is not None and cached[0] is xs:
            return cached[1]
        a = solve_triangular(self.chol_, self._k(self.inducing_, xs), lower=True)
        gram = a @ a.T
        gram[np.diag_indices_from(gram)] += self.noise_
        p = np.linalg.solve(gram, a)
        self._response = (xs, p)
        return p

    def mean_and_jacobian(self, x: np.ndarray):
        """x (M, d) -> (mean (M, d), J (M, d, d)) of psi, without the uncertainty."""
        if getattr(self, "constrained_", False):  # the composition of steps: the general path
            return self.predict(x), self.jacobian(x)
        check_fitted(self, "chol_")
        xs = self._standardise(x)
        with single_threaded():
            z = self.inducing_
            kzx = self._k(z, xs)
            a = solve_triangular(self.chol_, kzx, lower=True)
            mean = (self.q_mean_ @ a).T
            dk = -self._kernel().input_grad(z, xs, kzx)  # d k(x, z)/dx = -d k(z, x)/dz, (M_ind, M, d)
            aj = solve_triangular(self.chol_, dk.reshape(len(z), -1), lower=True).reshape(dk.shape)
            jac = np.einsum("ci,imj->mcj", self.q_mean_, aj)
        return mean * self.y_scale_, self.frame_.jacobian_to_base(jac, self.y_scale_)

    def _precompute(self) -> None:
        z = self.inducing_
        kzz = self._k(z, z) + self.jitter * np.eye(len(z))
        self.chol_ = cholesky(kzz, lower=True)

    # ------------------------------------------------------------- kernel
    def _kernel(self) -> SEKernel:
        return SEKernel(self.lengthscale_, self.outputscale_)

    def _k(self, a: np.ndarray, b: np.ndarray) -> np.ndarray:
        """standardised inputs a (P, d), b (Q, d) -> K (P, Q)."""
        return self._kernel()(a, b)

    # ------------------------------------------------------------- predict
    def _standardise(self, x) -> np.ndarray:
        return self.frame_(check_query(x, self.dim_))

    def _moments(self, xs: np.ndarray, with_jacobian: bool):
        z = self.inducing_
        kzx = self._k(z, xs)  # (M_ind, M)
        a = solve_triangular(self.chol_, kzx, lower=True)  # (M_ind, M)
        mean = (self.q_mean_ @ a).T  # (M, d)
        sa = np.einsum("cij,jm->cim", self.q_cov_, a)  # (d, M_ind, M)
        var = self.outputscale_ - np.sum(a * a, axis=0)[None, :] + np.einsum("im,cim->cm", a, sa)
        var = np.maximum(var, 0.0).T  # (M, d)
        if not with_jacobian:
            return mean, var, None, None
        kernel = self._kernel()
        dk = -kernel.input_grad(z, xs, kzx)  # d k(x, z)/dx = -d k(z, x)/dz, (M_ind, M, d)
        aj = solve_triangular(self.chol_, dk.reshape(len(z), -1), lower=True).reshape(dk.shape)
        jac = np.einsum("ci,imj->mcj", self.q_mean_, aj)  # (M, d_out, d_in)
        # covariance of the derivative directions j, l (the frame turns them onto the base axes)
        prior = kernel.grad_prior_cov()  # (d_in, d_in)
        saj = np.einsum("cik,kml->ciml", self.q_cov_, aj)  # (d_out, M_ind, M, d_in)
        jcov = prior[None, None] - np.einsum("imj,iml->mjl", aj, aj)[:, None] + np.einsum("imj,ciml->mcjl", aj, saj)
        return mean, var, jac, jcov

    def _to_original(self, mean, var, jac=None, jcov=None):
        sy = self.y_scale_
        out = [mean * sy, np.sqrt(var) * sy]
        if jac is not None:
            out += [self.frame_.jacobian_to_base(jac, sy), self.frame_.variance_to_base(jcov, sy)]
        return out

    def predict(self, x: np.ndarray, return_std: bool = False):
        """x (M, d) -> mean (M, d) [, latent std (M, d)]."""
        check_fitted(self, "chol_")
        with single_threaded():
            q = check_query(x, self.dim_)
            mean, var, _, _ = self._moments(self.frame_(q), with_jacobian=False)
        mean, std = self._to_original(mean, var)
        if self.constrained_:
            with single_threaded():
                mean = self.steps_.compose(q, lambda _: (mean, None), with_jacobian=False)[0]
        return (mean, std) if return_std else mean

    def jacobian(self, x: np.ndarray, return_var: bool = False):
        """x (M, d) -> J (M, d, d), J[m, i, j] = d psi_i / d x_j [, its variance (M, d, d)]."""
        _, _, jac, jvar = self.predict_with_jacobian(x)
        return (jac, jvar) if return_var else jac

    def predict_with_jacobian(self, x: np.ndarray):
        check_fitted(self, "chol_")
        with single_threaded():
            q = check_query(x, self.dim_)
            moments = self._moments(self.frame_(q), with_jacobian=True)
            mean, std, jac, jvar = self._to_original(*moments)
            if self.constrained_:
                mean, jac = self.steps_.compose(q, lambda _: (mean, jac), with_jacobian=True)
        return mean, std, jac, jvar

    def posterior_cov(self, x: np.ndarray) -> np.ndarray:
        """x (M, d) -> (d, M, M) joint posterior covariance of each output of psi at x (original units)."""
        check_fitted(self, "chol_")
        xs = self._standardise(x)
        with single_threaded():
            a = solve_triangular(self.chol_, self._k(self.inducing_, xs), lower=True)
            base = self._k(xs, xs) - a.T @ a
            cov = base[None] + np.einsum("im,cij,jn->cmn", a, self.q_cov_, a)
        return 0.5 * (cov + np.swapaxes(cov, 1, 2)) * self.y_scale_**2

    def sample(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """x (M, d) -> (n, M, d) joint samples of the variational posterior of psi at x (about the
        composition's mean when the invertibility constraint is active)."""
        mean = self.predict(x)
        n = check_sample_args(n, rng)
        cov = self.posterior_cov(x)
        m = len(mean)
        out = np.empty((int(n), m, self.dim_))
        with single_threaded():
            for c in range(self.dim_):
                # eigh, not Cholesky: near-duplicate queries make the covariance rank deficient
                evals, evecs = np.linalg.eigh(cov[c])
                root = evecs * np.sqrt(np.maximum(evals, 0.0))
                out[:, :, c] = mean[None, :, c] + rng.standard_normal((int(n), m)) @ root.T
        return out

    # ------------------------------------------------------------- state
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        check_fitted(self, "chol_")
        arrays = {
            "inducing": self.inducing_,
            "q_mean": self.q_mean_,
            "q_cov": self.q_cov_,
            "lengthscale": self.lengthscale_,
            **{f"frame/{k}": v for k, v in self.frame_.get_state().items()},
        }
        if getattr(self, "train_x_", None) is not None:  # for a warm refit after loading
            arrays["train_x"], arrays["train_y"] = self.train_x_, self.train_y_
        params = {
            "method": self.method,
            "n_inducing": int(self.n_inducing),
            "n_iter": int(self.n_iter),
            "batch_size": int(self.batch_size),
            "lr": float(self.lr),
            "ngd_lr": None if self.ngd_lr is None else float(self.ngd_lr),
            "optimizer": self.optimizer,
            "init": self.init,
            "learn_inducing": bool(self.learn_inducing),
            "jitter": float(self.jitter),
            "noise_floor": float(self.noise_floor),
            "seed": int(self.seed),
            "dim": int(self.dim_),
            "y_scale": float(self.y_scale_),
            "outputscale": float(self.outputscale_),
            "noise": float(self.noise_),
            "invertible": bool(self.invertible),
            "min_det": float(self.min_det),
        }
        add_steps_state(self, arrays, params)
        return arrays, params

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], params: dict) -> SVGPResidual:
        try:
            model = cls(
                **{
                    k: params[k]
                    for k in (
                        "n_inducing",
                        "n_iter",
                        "batch_size",
                        "lr",
                        "ngd_lr",
                        "optimizer",
                        "init",
                        "learn_inducing",
                        "jitter",
                        "noise_floor",
                        "seed",
                    )
                },
                **{k: params[k] for k in ("invertible", "min_det") if k in params},
            )
            model.dim_ = int(params["dim"])
            model.y_scale_ = float(params["y_scale"])
            model.outputscale_ = float(params["outputscale"])
            model.noise_ = float(params["noise"])
            model.inducing_ = np.asarray(arrays["inducing"], dtype=np.float64)
            model.q_mean_ = np.asarray(arrays["q_mean"], dtype=np.float64)
            model.q_cov_ = np.asarray(arrays["q_cov"], dtype=np.float64)
            model.lengthscale_ = np.asarray(arrays["lengthscale"], dtype=np.float64)
            model.frame_ = PrincipalFrame.from_state({k[6:]: v for k, v in arrays.items() if k.startswith("frame/")})
            model.x_scale_ = model.frame_.scale_
            # the training data (for a warm refit): both or, in a state saved before they were kept, neither
            if ("train_x" in arrays) != ("train_y" in arrays):
                raise KeyError("train_y" if "train_x" in arrays else "train_x")
            model.train_x_ = np.asarray(arrays["train_x"], dtype=np.float64) if "train_x" in arrays else None
            model.train_y_ = np.asarray(arrays["train_y"], dtype=np.float64) if "train_y" in arrays else None
            model._response = None
        except KeyError as exc:
            raise ValueError(f"svgp state: missing entry {exc.args[0]!r}") from exc
        m, d = model.inducing_.shape
        if model.q_mean_.shape != (d, m) or model.q_cov_.shape != (d, m, m) or model.lengthscale_.shape != (d,):
            raise ValueError("svgp state: inconsistent array shapes")
        model._precompute()
        read_steps_state(model, arrays, params)
        return model
