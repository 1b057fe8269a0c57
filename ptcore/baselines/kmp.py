"""Reshaped KMP: the time-indexed trajectory deformation the paper compares with.

After the mean affine map gamma, every keypoint is matched to a distinct demonstration node
(Hungarian); the matched nodes' time indices ``t*`` carry the displacements ``T - gamma(S)``, and a
kernel regression over time moves the whole demonstration (the paper's Sec. 2-D surface cleaning):

    X_hat = X + phi(t),     phi(t*) = T - gamma(S),

with phi a zero-mean GP over the normalised time index t in [0, 1] (squared-exponential kernel),
which also gives the analytical uncertainty of the paper's Table. Like KMP with via-points, it
deforms the demonstration as a function of time only: points are moved by their time index, not by
where they are, so it transports only the demonstration.
"""

from __future__ import annotations

import numpy as np
from scipy.linalg import cho_solve, cholesky, solve_triangular

from ptcore._threads import single_threaded
from ptcore.baselines._assign import affine_then_match, check_inputs
from ptcore.baselines.contract import keypoint_problem, resample
from ptcore.kernels import SEKernel


class ReshapedKMP:
    """Parameters
    ----------
    lengthscale : kernel lengthscale in normalised time (the demonstration spans [0, 1]).
    signal_std : prior std of phi; default: the RMS of the keypoint displacements.
    noise_std : noise std relative to ``signal_std``.
    max_distance, rotation, scale : as for :class:`LaplacianEditing`.

    Fitted: ``trajectory_`` (T, d), ``std_`` (T, d) the GP std of phi at every node, ``affine_``,
    ``nodes_``, ``keypoints_``, ``keypoint_rmse_``.
    """

    def __init__(
        self,
        lengthscale: float = 0.02,
        signal_std: float | None = None,
        noise_std: float = 1e-3,
        max_distance: float | None = None,
        rotation: bool = True,
        scale: bool = False,
    ):
        self.lengthscale = lengthscale
        self.signal_std = signal_std
        self.noise_std = noise_std
        self.max_distance = max_distance
        self.rotation = rotation
        self.scale = scale

    def fit(self, trajectory, source=None, target=None) -> ReshapedKMP:
        """trajectory (T, d) demonstration; source, target :class:`~ptcore.baselines.Scene` with
        paired keypoints (N, d) -> self (or the older ``fit(source_keypoints, target_keypoints,
        trajectory)``)."""
        if not self.lengthscale > 0:
            raise ValueError(f"lengthscale: must be > 0, got {self.lengthscale}")
        s, t, x = check_inputs(*keypoint_problem("ReshapedKMP", trajectory, source, target))
        self.affine_, gx, gs, nodes, kps = affine_then_match(s, t, x, self.rotation, self.scale, self.max_distance)
        n = len(gx)
        time = np.linspace(0.0, 1.0, n)
        disp = t[kps] - gs[kps]  # (K, d)
        sf = self.signal_std if self.signal_std is not None else float(np.sqrt(np.mean(disp**2))) if len(disp) else 1.0
        sf = sf if sf > 0 else 1.0
        sn = self.noise_std * sf

        kernel = SEKernel(self.lengthscale, sf**2)

        def k(a, b):  # on the time axis
            return kernel(a[:, None], b[:, None])

        phi, var = np.zeros_like(gx), np.full(n, sf**2)
        self._cov = k(time, time)
        if len(nodes):
            ts = time[nodes]
            with single_threaded():
                L = cholesky(k(ts, ts) + (sn**2 + 1e-12 * sf**2) * np.eye(len(ts)), lower=True)
                ks = k(time, ts)
                phi = ks @ cho_solve((L, True), disp)
                v = solve_triangular(L, ks.T, lower=True)
                var = np.maximum(sf**2 - np.sum(v * v, axis=0), 0.0)
                self._cov = self._cov - v.T @ v
        self.trajectory_ = gx + phi
        self.std_ = np.repeat(np.sqrt(var)[:, None], gx.shape[1], axis=1)
        self.nodes_, self.keypoints_ = nodes, kps
        goal = gx[nodes] + disp
        self.keypoint_rmse_ = (
            float(np.sqrt(np.mean(np.sum((self.trajectory_[nodes] - goal) ** 2, axis=1)))) if len(nodes) else 0.0
        )
        return self

    def sample(self, n: int, rng: np.random.Generator) -> np.ndarray:
        """(n, T, d) joint posterior samples of the reshaped demonstration (phi is a GP over time)."""
        if not hasattr(self, "trajectory_"):
            raise ValueError("ReshapedKMP: not fitted; call fit(trajectory, source, target) first")
        cov = 0.5 * (self._cov + self._cov.T)
        evals, evecs = np.linalg.eigh(cov)
        root = evecs * np.sqrt(np.maximum(evals, 0.0))
        eps = rng.standard_normal((int(n), cov.shape[0], self.trajectory_.shape[1]))
        return self.trajectory_[None] + np.einsum("ab,kbd->kad", root, eps)

    def transport(self) -> np.ndarray:
        """The reshaped demonstration (T, d)."""
        if not hasattr(self, "trajectory_"):
            raise ValueError("ReshapedKMP: not fitted; call fit(trajectory, source, target) first")
        return self.trajectory_

    def rollout(self, n_points: int | None = None) -> np.ndarray:
        """The reshaped demonstration at ``n_points`` nodes (default: its own T), (n, d)."""
        return resample(self.transport(), n_points)
