"""The behaviour-cloning model: an MLP from observation to action, trained in torch on the CPU.

:class:`BCModel` follows scikit-learn's estimator contract (``fit(X, Y)`` returns self, fitted state
in trailing-underscore attributes, ``predict(X)``). Inputs and targets are standardised with the
training set's mean and std (a constant column keeps std 1), the loss is the mean squared error in
those units, Adam with a fixed number of gradient steps (not epochs: a 10-episode and a 100-episode
dataset get the same optimisation budget), minibatches drawn from a ``torch.Generator`` seeded with
``seed``. ``curve_`` is the training loss every ``log_every`` steps (the mean over those steps) and
the loss on a held-out 10 % of the episodes, when given.

After fitting, the weights are copied to numpy: the replay queries the policy at 100 Hz one
observation at a time, where a numpy forward pass is ~10x cheaper than torch's per-call overhead.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["BCConfig", "BCModel"]


@dataclass
class BCConfig:
    """hidden: widths of the hidden layers; steps: gradient steps; batch: minibatch size; lr: Adam's
    learning rate (cosine-decayed to 10 % of it); weight_decay: AdamW's; seed: weights and minibatches;
    threads: torch's intra-op threads (the machine is shared: 1). noise: (d,) std of Gaussian noise added
    to each input column of every minibatch, in the inputs' units (None: none); link: (input column,
    output column, coefficient) triples: the output's target moves by -coefficient x the noise of that
    input (noise injection with corrective labels, as DART: a perturbed position gets the action that
    leads back to the demonstration); input_link: (input column, input column, coefficient): the second
    input moves by coefficient x the first's noise (a feature computed from the perturbed one)."""

    hidden: tuple = (256, 256)
    steps: int = 8000
    batch: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-4
    seed: int = 0
    log_every: int = 100
    threads: int = 1
    noise: tuple | None = None
    link: tuple = ()
    input_link: tuple = ()

    def __post_init__(self):
        if int(self.steps) < 1 or int(self.batch) < 1 or not self.lr > 0:
            raise ValueError(
                f"BCConfig: steps, batch and lr must be positive, got {self.steps}, {self.batch}, {self.lr}"
            )


@dataclass
class BCModel:
    config: BCConfig = field(default_factory=BCConfig)

    def fit(
        self,
        X: np.ndarray,
        Y: np.ndarray,
        X_val: np.ndarray | None = None,
        Y_val: np.ndarray | None = None,
        x_floor: np.ndarray | None = None,
    ):
        """``x_floor`` (d,): the smallest std each input column is divided by (default: none, a constant
        column keeps 1)."""
        import torch  # optional heavy dependency: only training needs it

        X, Y = np.asarray(X, np.float64), np.asarray(Y, np.float64)
        if X.ndim != 2 or Y.ndim != 2 or len(X) != len(Y) or not len(X):
            raise ValueError(f"BCModel.fit: X (N, d) and Y (N, a) with N > 0, got {X.shape} and {Y.shape}")
        cfg = self.config
        self.x_mean_, self.x_std_ = _moments(X)
        if x_floor is not None:
            self.x_std_ = np.maximum(self.x_std_ * (X.std(0) > 1e-8), np.asarray(x_floor, float))
        self.y_mean_, self.y_std_ = _moments(Y)
        torch.set_num_threads(int(cfg.threads))
        torch.manual_seed(int(cfg.seed))
        gen = torch.Generator().manual_seed(int(cfg.seed))
        net = _mlp(X.shape[1], Y.shape[1], cfg.hidden)
        opt, sched = adamw_cosine(net.parameters(), cfg)
        xt = torch.as_tensor((X - self.x_mean_) / self.x_std_, dtype=torch.float32)
        yt = torch.as_tensor((Y - self.y_mean_) / self.y_std_, dtype=torch.float32)
        val = None
        if X_val is not None and len(X_val):
            val = (
                torch.as_tensor((np.asarray(X_val) - self.x_mean_) / self.x_std_, dtype=torch.float32),
                torch.as_tensor((np.asarray(Y_val) - self.y_mean_) / self.y_std_, dtype=torch.float32),
            )
        noise = None if cfg.noise is None else torch.as_tensor(np.asarray(cfg.noise, float), dtype=torch.float32)
        x_scale = torch.as_tensor(self.x_std_, dtype=torch.float32)
        y_scale = torch.as_tensor(self.y_std_, dtype=torch.float32)
        link = [(int(i), int(j), float(c)) for i, j, c in cfg.link]
        moved = None
        if cfg.input_link:  # as index tensors: one gather per minibatch (each target column once)
            src, dst, coef = (np.asarray(v) for v in zip(*cfg.input_link, strict=True))
            if len(set(dst.tolist())) != len(dst):
                raise ValueError("BCConfig.input_link: each target column at most once")
            moved = (torch.as_tensor(src), torch.as_tensor(dst), torch.as_tensor(coef, dtype=torch.float32))
        self.curve_, window, t0 = [], [], time.perf_counter()
        for step in range(1, int(cfg.steps) + 1):
            idx = torch.randint(0, len(xt), (min(int(cfg.batch), len(xt)),), generator=gen)
            xb, yb = xt[idx], yt[idx]
            if noise is not None:
                n = torch.randn(xb.shape, generator=gen) * noise
                if moved is not None:
                    n[:, moved[1]] = n[:, moved[1]] + moved[2] * n[:, moved[0]]
                xb = xb + n / x_scale
                if link:
                    yb = yb.clone()
                    for i, j, c in link:
                        yb[:, j] -= c * n[:, i] / y_scale[j]
            loss = torch.nn.functional.mse_loss(net(xb), yb)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            sched.step()
            window.append(float(loss.detach()))
            if step % int(cfg.log_every) == 0 or step == int(cfg.steps):
                row = {"step": step, "loss": float(np.mean(window)), "wall_s": time.perf_counter() - t0}
                if val is not None:
                    with torch.no_grad():
                        row["val_loss"] = float(torch.nn.functional.mse_loss(net(val[0]), val[1]))
                self.curve_.append(row)
                window = []
        self.layers_ = numpy_layers(net)
        self.train_s_ = time.perf_counter() - t0
        return self

    def predict(self, X: np.ndarray) -> np.ndarray:
        """Actions (N, a) of observations (N, d) (or one (d,) -> (a,)), by the numpy copy of the weights."""
        X = np.asarray(X, np.float64)
        h = (np.atleast_2d(X) - self.x_mean_) / self.x_std_
        for i, (W, b) in enumerate(self.layers_):
            h = h @ W + b
            if i < len(self.layers_) - 1:
                h = np.maximum(h, 0.0)
        out = h * self.y_std_ + self.y_mean_
        return out[0] if X.ndim == 1 else out

    def loss(self, X: np.ndarray, Y: np.ndarray) -> float:
        """The mean squared error in standardised units (the training loss) of the fitted model on (X, Y)."""
        r = (self.predict(X) - np.asarray(Y)) / self.y_std_
        return float(np.mean(r**2))


def adamw_cosine(params, config):
    """AdamW with ``config``'s learning rate cosine-decayed to 10 % of it over ``config.steps``: the optimiser
    and scheduler of every behaviour-cloning model here."""
    import torch  # optional heavy dependency: only training needs it

    opt = torch.optim.AdamW(params, lr=config.lr, weight_decay=config.weight_decay)
    return opt, torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=int(config.steps), eta_min=0.1 * config.lr)


def numpy_layers(net) -> list[tuple[np.ndarray, np.ndarray]]:
    """(W (in, out), b) float64 copies of the Linear layers of a torch Sequential: the replay evaluates the
    network in numpy, without torch."""
    import torch  # optional heavy dependency: only a trained network has layers to copy

    return [
        (m.weight.detach().numpy().astype(np.float64).T.copy(), m.bias.detach().numpy().astype(np.float64).copy())
        for m in net
        if isinstance(m, torch.nn.Linear)
    ]


def _moments(A: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    mean, std = A.mean(0), A.std(0)
    return mean, np.where(std > 1e-8, std, 1.0)


def _mlp(d_in: int, d_out: int, hidden):
    import torch

    layers, d = [], d_in
    for h in hidden:
        layers += [torch.nn.Linear(d, int(h)), torch.nn.ReLU()]
        d = int(h)
    layers.append(torch.nn.Linear(d, d_out))
    return torch.nn.Sequential(*layers)
