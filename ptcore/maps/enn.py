"""Ensemble of small MLPs (E-NN) as the residual map, Lakshminarayanan et al. 2017.

``n_models`` networks with the same architecture are trained independently (different seeds for
the initial weights) on the standardised residuals. The ensemble mean is psi, the ensemble variance
its uncertainty; the Jacobian of each member is computed in closed form (chain rule through the
layers), and the Jacobian variance is the variance of the members' Jacobians, as in the paper.

Training runs in torch (float64, full batch Adam); after fitting, the weights are plain float64
arrays and prediction is numpy, so a saved and reloaded ensemble predicts bit-identically.
Unlike a zero-mean GP, an E-NN has no zero prior far from the keypoints: out of distribution its
residual tends to whatever constant the saturated units give (the paper's Fig. on surfaces).
"""

from __future__ import annotations

import numpy as np

from ptcore._threads import torch_single_threaded
from ptcore._validation import as_count
from ptcore.maps import ResidualModel
from ptcore.maps._checks import check_fitted, check_query, check_sample_args, check_training, no_spread

_ACTIVATIONS = ("tanh", "softplus")


def _act(z: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray]:
    """activation and its derivative, elementwise."""
    if name == "tanh":
        h = np.tanh(z)
        return h, 1.0 - h * h
    # softplus, numerically stable
    h = np.logaddexp(0.0, z)
    return h, 0.5 * (1.0 + np.tanh(0.5 * z))  # sigmoid


class EnsembleResidual(ResidualModel):
    """Ensemble of MLPs psi: R^d -> R^d.

    Parameters
    ----------
    n_models : ensemble size.
    hidden : hidden layer widths.
    activation : "tanh" or "softplus" (smooth, so the Jacobian exists everywhere).
    n_epochs : full-batch Adam steps per member.
    lr : Adam learning rate.
    weight_decay : L2 penalty on the weights (on the standardised problem).
    seed : member k is initialised with seed ``seed + k``.
    """

    method = "enn"

    def __init__(
        self,
        n_models: int = 5,
        hidden: tuple[int, ...] = (64, 64),
        activation: str = "tanh",
        n_epochs: int = 1500,
        lr: float = 5e-3,
        weight_decay: float = 0.0,
        seed: int = 0,
    ):
        self.n_models = n_models
        self.hidden = hidden
        self.activation = activation
        self.n_epochs = n_epochs
        self.lr = lr
        self.weight_decay = weight_decay
        self.seed = seed

    # ------------------------------------------------------------------ fit
    def fit(self, inputs: np.ndarray, targets: np.ndarray) -> EnsembleResidual:
        """inputs (N, d), targets (N, d) -> self."""
        import torch

        x, y = check_training(inputs, targets)
        if self.activation not in _ACTIVATIONS:
            raise ValueError(f"activation: choose one of {_ACTIVATIONS}, got {self.activation!r}")
        as_count("n_models", self.n_models)
        as_count("n_epochs", self.n_epochs, minimum=0)
        for h in self.hidden:
            as_count("hidden", h)
        if not float(self.lr) > 0:
            raise ValueError(f"lr: must be > 0, got {self.lr}")
        d = x.shape[1]
        self.dim_ = d
        self.x_mean_ = x.mean(axis=0)
        sx = float(np.sqrt(np.mean(np.var(x, axis=0)))) if len(x) > 1 else 0.0
        # Identical keypoints: the spread is round-off, and the Jacobian (y_scale / x_scale times
        # the network's) would reach 1e13; without spread the network sees one input (unit scale).
        self.x_scale_ = 1.0 if no_spread(sx, x) else sx
        sy = float(np.sqrt(np.mean(y**2)))
        # no residual (up to round-off): a vanishing output scale gives psi ~ 0 rather than the
        # untrained networks' O(1) outputs
        self.y_scale_ = max(sy, 1e-9 * self.x_scale_)
        xs = torch.from_numpy((x - self.x_mean_) / self.x_scale_)
        ys = torch.from_numpy(y / self.y_scale_)
        widths = [d, *[int(h) for h in self.hidden], d]
        act = torch.tanh if self.activation == "tanh" else torch.nn.functional.softplus

        members = []
        with torch_single_threaded(), torch.random.fork_rng(devices=[]):
            for k in range(int(self.n_models)):
                torch.manual_seed(int(self.seed) + k)
                layers = [
                    torch.nn.Linear(a, b, dtype=torch.float64) for a, b in zip(widths[:-1], widths[1:], strict=False)
                ]
                params = [p for layer in layers for p in layer.parameters()]
                opt = torch.optim.Adam(params, lr=self.lr, weight_decay=self.weight_decay)
                for _ in range(int(self.n_epochs)):
                    opt.zero_grad()
                    h = xs
                    for layer in layers[:-1]:
                        h = act(layer(h))
                    loss = torch.mean((layers[-1](h) - ys) ** 2)
                    loss.backward()
                    opt.step()
                members.append(
                    [(layer.weight.detach().numpy().copy(), layer.bias.detach().numpy().copy()) for layer in layers]
                )
        # stacked per layer: weights (K, out, in), biases (K, out)
        self.weights_ = [np.stack([m[i][0] for m in members]) for i in range(len(widths) - 1)]
        self.biases_ = [np.stack([m[i][1] for m in members]) for i in range(len(widths) - 1)]
        return self

    # ------------------------------------------------------------- predict
    def _members(self, x: np.ndarray, with_jacobian: bool):
        """x (M, d) -> member outputs (K, M, d) [, member Jacobians (K, M, d, d)] in original units."""
        z0 = (x - self.x_mean_) / self.x_scale_
        h = np.broadcast_to(z0, (self.weights_[0].shape[0], *z0.shape))  # (K, M, d)
        jac = None
        if with_jacobian:
            jac = np.broadcast_to(np.eye(self.dim_), (h.shape[0], h.shape[1], self.dim_, self.dim_))
        n_layers = len(self.weights_)
        for i, (w, b) in enumerate(zip(self.weights_, self.biases_, strict=False)):
            pre = np.einsum("koi,kmi->kmo", w, h) + b[:, None, :]
            if with_jacobian:
                jac = np.einsum("koi,kmij->kmoj", w, jac)
            if i < n_layers - 1:
                h, dh = _act(pre, self.activation)
                if with_jacobian:
                    jac = dh[..., None] * jac
            else:
                h = pre
        out = h * self.y_scale_
        if with_jacobian:
            jac = jac * (self.y_scale_ / self.x_scale_)
        return out, jac

    def predict(self, x: np.ndarray, return_std: bool = False):
        """x (M, d) -> ensemble mean (M, d) [, ensemble std (M, d)]."""
        check_fitted(self, "weights_")
        q = check_query(x, self.dim_)
        out, _ = self._members(q, with_jacobian=False)
        mean = out.mean(axis=0)
        if return_std:
            return mean, out.std(axis=0)
        return mean

    def jacobian(self, x: np.ndarray, return_var: bool = False):
        """x (M, d) -> mean member Jacobian (M, d, d) [, its variance over members]."""
        check_fitted(self, "weights_")
        q = check_query(x, self.dim_)
        _, jac = self._members(q, with_jacobian=True)
        if return_var:
            return jac.mean(axis=0), jac.var(axis=0)
        return jac.mean(axis=0)

    def predict_with_jacobian(self, x: np.ndarray):
        check_fitted(self, "weights_")
        q = check_query(x, self.dim_)
        out, jac = self._members(q, with_jacobian=True)
        return out.mean(axis=0), out.std(axis=0), jac.mean(axis=0), jac.var(axis=0)

    def sample(self, x: np.ndarray, n: int, rng: np.random.Generator) -> np.ndarray:
        """x (M, d) -> (n, M, d): each sample is one member drawn at random (a function, so jointly coherent)."""
        check_fitted(self, "weights_")
        q = check_query(x, self.dim_)
        n = check_sample_args(n, rng)
        out, _ = self._members(q, with_jacobian=False)
        idx = rng.integers(0, out.shape[0], size=n)
        return out[idx].copy()

    # ------------------------------------------------------------- state
    def get_state(self) -> tuple[dict[str, np.ndarray], dict]:
        check_fitted(self, "weights_")
        arrays = {"x_mean": self.x_mean_}
        for i, (w, b) in enumerate(zip(self.weights_, self.biases_, strict=False)):
            arrays[f"weight_{i}"] = w
            arrays[f"bias_{i}"] = b
        params = {
            "method": self.method,
            "n_models": int(self.n_models),
            "hidden": [int(h) for h in self.hidden],
            "activation": self.activation,
            "n_epochs": int(self.n_epochs),
            "lr": float(self.lr),
            "weight_decay": float(self.weight_decay),
            "seed": int(self.seed),
            "dim": int(self.dim_),
            "x_scale": float(self.x_scale_),
            "y_scale": float(self.y_scale_),
            "n_layers": len(self.weights_),
        }
        return arrays, params

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], params: dict) -> EnsembleResidual:
        try:
            model = cls(
                n_models=params["n_models"],
                hidden=tuple(params["hidden"]),
                activation=params["activation"],
                n_epochs=params["n_epochs"],
                lr=params["lr"],
                weight_decay=params["weight_decay"],
                seed=params["seed"],
            )
            model.dim_ = int(params["dim"])
            model.x_scale_ = float(params["x_scale"])
            model.y_scale_ = float(params["y_scale"])
            model.x_mean_ = np.asarray(arrays["x_mean"], dtype=np.float64)
            n_layers = int(params["n_layers"])
            model.weights_ = [np.asarray(arrays[f"weight_{i}"], dtype=np.float64) for i in range(n_layers)]
            model.biases_ = [np.asarray(arrays[f"bias_{i}"], dtype=np.float64) for i in range(n_layers)]
        except KeyError as exc:
            raise ValueError(f"enn state: missing entry {exc.args[0]!r}") from exc
        if model.activation not in _ACTIVATIONS:
            raise ValueError(f"enn state: unknown activation {model.activation!r}")
        return model
