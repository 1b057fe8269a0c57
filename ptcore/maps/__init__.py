"""Residual regressors psi for the transportation map phi(x) = gamma(x) + psi(gamma(x)).

Each ``method=`` of :class:`ptcore.PolicyTransport` except ``"affine"`` names a
:class:`ResidualModel` subclass. They are imported lazily, so that a method's heavy
dependencies load only when it is used.
"""

from __future__ import annotations

import importlib

import numpy as np

# method name -> "module:Class"
METHODS: dict[str, str] = {
    "gp": "ptcore.maps.gp:ExactGPResidual",
    "svgp": "ptcore.maps.svgp:SVGPResidual",
    "lwt": "ptcore.maps.lwt:LWTResidual",
    "enn": "ptcore.maps.enn:EnsembleResidual",
    "auto": "ptcore.maps.auto:AutoResidual",  # gp up to a measured crossover N, svgp above
}


class ResidualModel:
    """Interface of psi: R^d -> R^d, fitted on ``inputs = gamma(S)``, ``targets = T - gamma(S)``.

    Subclasses follow scikit-learn's contract: ``__init__`` stores options only, ``fit`` returns
    ``self`` and sets fitted attributes ending in ``_``. Shapes: N training points, M queries, d dims.
    Uncertainty-free models return zeros for std/var and identical samples.
    """

    method: str = ""

    def fit(self, inputs: np.ndarray, targets: np.ndarray) -> ResidualModel:
        """inputs (N, d), targets (N, d) -> self."""
        raise NotImplementedError

    def predict(self, x: np.ndarray, return_std: bool = False):
        """x (M, d) -> mean (M, d) [, std (M, d)] of psi(x)."""
        raise NotImplementedError

    def jacobian(self, x: np.ndarray, return_var: bool = False):
        """x (M, d) -> J (M, d, d) with J[m, i, j] = d psi_i / d x_j at x[m] [, var (M, d, d)]."""
        raise NotImplementedError

    def refit(self, inputs: np.ndarray, targets: np.ndarray, motion=None) -> ResidualModel:
        """New training data of the same shape, every hyperparameter kept (a warm refit) -> self.

        ``motion`` = (M, a, b): the similarity x -> M (x - a) + b that carried the previous training
        inputs to these (gamma's change when the map is refitted to new targets); a model whose
        input frame follows its inputs moves it along. Models without a warm refit raise
        NotImplementedError."""
        raise NotImplementedError(f"{self.method or type(self).__name__}: no warm refit")

    def mean_and_jacobian(self, x: np.ndarray):
        """x (M, d) -> (mean (M, d), J (M, d, d)), without the uncertainty (Newton steps use it)."""
        return self.predict(x), self.jacobian(x)

    def predict_with_jacobian(self, x: np.ndarray):
        """x (M, d) -> (mean, std, J, J_var); override when sharing work between them pays."""
        mean, std = self.predict(x, return_std=True)
        jac, jac_var = self.jacobian(x, return_var=True)
        return mean, std, jac, jac_var

    def sample(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """x (M, d) -> (n, M, d) joint posterior samples of psi at x."""
        raise NotImplementedError

    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        """Fitted state as (arrays for npz, JSON-serialisable parameters)."""
        raise NotImplementedError

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], params: dict) -> ResidualModel:
        """Inverse of :meth:`get_state`; predictions must be bit-identical."""
        raise NotImplementedError


def residual_class(method: str) -> type[ResidualModel]:
    if method not in METHODS:
        raise ValueError(f"method: unknown transport method {method!r}; choose 'affine' or one of {sorted(METHODS)}")
    module_name, class_name = METHODS[method].split(":")
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as exc:
        if exc.name == module_name:
            raise ValueError(f"method: transport method {method!r} is not available in this build") from exc
        raise
    return getattr(module, class_name)
