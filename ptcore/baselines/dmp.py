"""Discrete dynamic movement primitive with start and goal adaptation (Ijspeert et al. 2013).

    tau dz = alpha_z (beta_z (g - y) - z) + s S f(s),     tau dy = z,     tau ds = -alpha_s s

with ``f(s) = sum_i psi_i(s) w_i / sum_i psi_i(s)`` learned from one demonstration by locally
weighted regression. ``S`` adapts the forcing term to a new start y0 and goal g: "rotation" (default)
is the similarity (rotation and isotropic scale) mapping the demonstrated start-to-goal vector onto
the new one, which keeps the shape of a 2D/3D motion; "diagonal" is the classic per-axis (g - y0)
scaling, which mirrors or flattens the shape when a component of g - y0 shrinks or changes sign.
A DMP generates the trajectory from the start and goal only; it does not see other task points
(frame orientations, keypoints) and does not transport velocities of arbitrary labels.
"""

from __future__ import annotations

import numpy as np

from ptcore.baselines.contract import Scene

_SCALINGS = ("rotation", "diagonal")


def _similarity(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation times scale mapping vector a onto vector b (d = 2 or 3); identity when a ~ 0."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    d = len(a)
    if na < 1e-12:
        return np.eye(d)
    ua, ub = a / na, b / nb if nb > 0 else a / na
    if d == 2:
        c, s = float(ua @ ub), float(ua[0] * ub[1] - ua[1] * ub[0])
        R = np.array([[c, -s], [s, c]])
    else:
        v, c = np.cross(ua, ub), float(ua @ ub)
        vx = np.array([[0, -v[2], v[1]], [v[2], 0, -v[0]], [-v[1], v[0], 0]])
        R = np.eye(3) + vx + vx @ vx / (1 + c) if c > -1 + 1e-12 else -np.eye(3)
    return (nb / na) * R


class DMP:
    """Parameters
    ----------
    n_basis : number of Gaussian basis functions in the phase.
    alpha_z, beta_z, alpha_s : gains (critically damped with beta_z = alpha_z / 4).
    scaling : "rotation" or "diagonal" (see the module docstring).
    substeps : Euler substeps per output sample in :meth:`rollout`.
    """

    def __init__(
        self,
        n_basis: int = 50,
        alpha_z: float = 25.0,
        beta_z: float | None = None,
        alpha_s: float = 4.0,
        scaling: str = "rotation",
        substeps: int = 10,
    ):
        self.n_basis = n_basis
        self.alpha_z = alpha_z
        self.beta_z = beta_z
        self.alpha_s = alpha_s
        self.scaling = scaling
        self.substeps = substeps

    def fit(self, trajectory, source: Scene | None = None, target: Scene | None = None) -> DMP:
        """trajectory (T, D), sampled uniformly over the unit duration -> self. ``target``: the
        :class:`~ptcore.baselines.Scene` whose ``start`` / ``goal`` :meth:`rollout` adapts to
        (default: the demonstration's own); ``source`` is not used (a DMP sees only the
        demonstration's own start and goal)."""
        if self.scaling not in _SCALINGS:
            raise ValueError(f"scaling: choose one of {_SCALINGS}, got {self.scaling!r}")
        if target is not None and not isinstance(target, Scene):
            raise ValueError(f"target: expected a ptcore.baselines.Scene (start, goal), got {type(target).__name__}")
        self.target_ = target
        y = np.asarray(trajectory, dtype=np.float64)
        if y.ndim != 2 or len(y) < 3 or not np.all(np.isfinite(y)):
            raise ValueError(f"demo: expected a finite (T >= 3, D) trajectory, got shape {y.shape}")
        n, _ = y.shape
        self.beta_z_ = self.beta_z if self.beta_z is not None else self.alpha_z / 4.0
        dt = 1.0 / (n - 1)
        yd = np.gradient(y, dt, axis=0)
        ydd = np.gradient(yd, dt, axis=0)
        s = np.exp(-self.alpha_s * np.linspace(0.0, 1.0, n))
        self.y0_, self.goal_ = y[0].copy(), y[-1].copy()
        self.centres_ = np.exp(-self.alpha_s * np.linspace(0.0, 1.0, int(self.n_basis)))
        widths = np.diff(self.centres_)
        self.widths_ = 1.0 / np.r_[widths, widths[-1]] ** 2
        # forcing term in the demonstration's own scaling (S = I)
        f = ydd - self.alpha_z * (self.beta_z_ * (self.goal_ - y) - yd)
        psi = self._basis(s)  # (T, B)
        # locally weighted regression of f / s per basis
        num = np.einsum("tb,t,td->bd", psi, s, f)
        den = np.einsum("tb,t->b", psi, s * s)[:, None] + 1e-10
        self.weights_ = num / den  # (B, D)
        self.n_samples_ = n
        return self

    def _basis(self, s):
        return np.exp(-self.widths_[None] * (s[:, None] - self.centres_[None]) ** 2)

    def _forcing(self, s: float) -> np.ndarray:
        psi = self._basis(np.array([s]))[0]
        return s * (psi @ self.weights_) / (psi.sum() + 1e-10)

    def rollout(self, *args, n_points: int | None = None, start=None, goal=None) -> np.ndarray:
        """Integrate from ``start`` to ``goal`` -> (n_points, D): by default the target scene's
        (:meth:`fit`), else the demonstration's. ``rollout(n_points)``, or the older
        ``rollout(start, goal, n_points)``."""
        if not hasattr(self, "weights_"):
            raise ValueError("DMP: not fitted; call fit(trajectory) first")
        if len(args) == 1 and isinstance(args[0], (int, np.integer)):
            n_points = args[0]
        elif args:  # the older form rollout(start, goal=None, n_points=None)
            start, goal, n_old = (*args, None, None)[:3]
            n_points = n_points if n_old is None else n_old
        scene = self.target_ or Scene()
        start = scene.start if start is None else start
        goal = scene.goal if goal is None else goal
        y0 = self.y0_ if start is None else np.asarray(start, dtype=np.float64)
        g = self.goal_ if goal is None else np.asarray(goal, dtype=np.float64)
        if y0.shape != self.y0_.shape or g.shape != self.goal_.shape:
            raise ValueError(f"start/goal: expected shape {self.y0_.shape}")
        n = int(n_points or self.n_samples_)
        if self.scaling == "rotation":
            S = _similarity(self.goal_ - self.y0_, g - y0)
        else:
            old = self.goal_ - self.y0_
            S = np.diag(np.where(np.abs(old) > 1e-12, (g - y0) / np.where(np.abs(old) > 1e-12, old, 1.0), 1.0))
        dt = 1.0 / (n - 1) / int(self.substeps)
        y, z, s = y0.copy(), np.zeros_like(y0), 1.0
        out = [y.copy()]
        for _ in range(n - 1):
            for _ in range(int(self.substeps)):
                zd = self.alpha_z * (self.beta_z_ * (g - y) - z) + S @ self._forcing(s)
                y = y + z * dt
                z = z + zd * dt
                s = s - self.alpha_s * s * dt
            out.append(y.copy())
        return np.array(out)
