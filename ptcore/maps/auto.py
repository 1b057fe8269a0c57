"""``method="auto"``: the exact GP on small keypoint sets, the SVGP on large ones.

The exact GP's fit costs O(N^3) per likelihood evaluation and 8 N^2 (d + 8) bytes
(:func:`ptcore.maps.gp.fit_memory_bytes`); the SVGP's (100 inducing points, minibatches of 512)
grows slowly with N. Measured on the cleaning surfaces resampled to N keypoints (``pt bench
svgp-scaling`` / ``pt bench density``, one BLAS thread, 2 shared cores): the exact GP fits
N = 676 in 2.5 s and 1,024 in 13 s, the SVGP 3.1 s and 4.3 s, so the crossover,
:data:`CROSSOVER`, is 800. Above it, or where the exact fit would need more than
``max_memory_gb``, the SVGP is used.
"""

from __future__ import annotations

import inspect

import numpy as np

from ptcore.maps import ResidualModel
from ptcore.maps._checks import check_fitted, check_training
from ptcore.maps.gp import ExactGPResidual, fit_memory_bytes
from ptcore.maps.svgp import SVGPResidual

CROSSOVER = 800  # keypoints: above this the SVGP fits faster than the exact GP on this machine

_CLASSES = {"gp": ExactGPResidual, "svgp": SVGPResidual}


def _names(cls) -> set[str]:
    return set(inspect.signature(cls.__init__).parameters) - {"self"}


def _accepted(cls, options: dict) -> dict:
    names = _names(cls)
    return {k: v for k, v in options.items() if k in names}


class AutoResidual(ResidualModel):
    """Chooses the exact GP (N <= ``crossover`` and its fit within ``max_memory_gb``) or the SVGP.

    Other options are passed to the chosen model where it accepts them (e.g. ``lengthscale`` to
    the exact GP, ``n_inducing`` to the SVGP); an option neither model has is refused.

    Fitted attributes: ``method_used_`` ("gp" | "svgp"), ``reason_`` (why, one line),
    ``model_`` (the fitted residual).
    """

    method = "auto"
    passes_options_to = (ExactGPResidual, SVGPResidual)

    def __init__(self, crossover: int = CROSSOVER, max_memory_gb: float = 4.0, seed: int = 0, **options):
        known = set().union(*(_names(c) for c in _CLASSES.values()))
        for key in options:
            if key not in known:
                raise ValueError(
                    f"{key}: unknown option of transport method 'auto' (known: "
                    f"{', '.join(sorted(known | {'crossover', 'max_memory_gb'}))})"
                )
        self.crossover = crossover
        self.max_memory_gb = max_memory_gb
        self.seed = seed
        self.options = options

    def choose(self, n: int, d: int) -> tuple[str, str]:
        """(method, reason) for n keypoints in d dimensions."""
        need = fit_memory_bytes(n, d) / 2**30
        if n > int(self.crossover):
            return "svgp", f"{n} keypoints > crossover {int(self.crossover)}: SVGP"
        if need > float(self.max_memory_gb):
            return "svgp", f"exact GP would need {need:.1f} GiB > max_memory_gb={self.max_memory_gb}: SVGP"
        return "gp", f"{n} keypoints <= crossover {int(self.crossover)}: exact GP ({need * 1024:.0f} MiB)"

    def fit(self, inputs: np.ndarray, targets: np.ndarray, check_points=None) -> AutoResidual:
        """inputs (N, d) = gamma(S), targets (N, d) = T - gamma(S) -> self; check_points (P, d)
        optional points where the chosen model's invertibility constraint must hold too."""
        x, _ = check_training(inputs, targets)
        self.method_used_, self.reason_ = self.choose(*x.shape)
        cls = _CLASSES[self.method_used_]
        opts = _accepted(cls, {**self.options, "seed": self.seed})
        if self.method_used_ == "gp":
            opts["max_memory_gb"] = self.max_memory_gb
        self.model_ = cls(**opts).fit(inputs, targets, check_points=check_points)
        return self

    @property
    def constrained_(self) -> bool:
        return bool(getattr(self.model_, "constrained_", False))

    @property
    def constraint_(self) -> str:
        return getattr(self.model_, "constraint_", "off")

    def predict(self, x, return_std: bool = False):
        check_fitted(self, "model_")
        return self.model_.predict(x, return_std=return_std)

    def jacobian(self, x, return_var: bool = False):
        check_fitted(self, "model_")
        return self.model_.jacobian(x, return_var=return_var)

    def predict_with_jacobian(self, x):
        check_fitted(self, "model_")
        return self.model_.predict_with_jacobian(x)

    def mean_and_jacobian(self, x):
        check_fitted(self, "model_")
        return self.model_.mean_and_jacobian(x)

    def refit(self, inputs, targets, motion=None) -> AutoResidual:
        """The chosen model's warm refit (the choice is kept) -> self."""
        check_fitted(self, "model_")
        self.model_.refit(inputs, targets, motion)
        return self

    def sample(self, x, n: int, rng: np.random.Generator) -> np.ndarray:
        check_fitted(self, "model_")
        return self.model_.sample(x, n, rng)

    def get_state(self):
        check_fitted(self, "model_")
        arrays, params = self.model_.get_state()
        return arrays, {
            "method_used": self.method_used_,
            "reason": self.reason_,
            "model": params,
            "crossover": int(self.crossover),
            "max_memory_gb": float(self.max_memory_gb),
            "seed": int(self.seed),
            "options": dict(self.options),
        }

    @classmethod
    def from_state(cls, arrays, params):
        try:
            model = cls(
                crossover=params["crossover"],
                max_memory_gb=params["max_memory_gb"],
                seed=params["seed"],
                **params.get("options", {}),
            )
            model.method_used_, model.reason_ = params["method_used"], params["reason"]
            model.model_ = _CLASSES[model.method_used_].from_state(arrays, params["model"])
        except KeyError as exc:
            raise ValueError(f"auto state: missing entry {exc.args[0]!r}") from exc
        return model
