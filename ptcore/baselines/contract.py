"""The one signature of the trajectory baselines: ``fit(trajectory, source, target)``, ``rollout(n_points)``.

Every baseline transports a demonstrated trajectory from the scene it was shown in (``source``)
to a new one (``target``); each scene is a :class:`Scene`, holding what the methods look at:

- ``keypoints`` (N, d) with optional ``groups`` (N,): Laplacian editing, reshaped KMP and the
  rigid-per-object transport (source and target paired row by row);
- ``frames`` (A (P, d, d), b (P, d)): TP-GMM (one source scene per demonstration);
- ``start`` / ``goal`` (d,): the DMP (from the demonstration's own ends when not given).

``fit(trajectory, source, target)`` with ``trajectory`` (T, d) (TP-GMM: a list of them, and a
list of source scenes) returns the fitted baseline; ``rollout(n_points=None)`` the transported
trajectory, (n_points, d) float64 (default: as many points as the demonstration). The older call
forms (``fit(source_keypoints, target_keypoints, trajectory)``, ``TPGMM.fit(demos, frames)``,
``DMP.rollout(start, goal, n)``, ``TPGMM.rollout(A, b, start, n)``) still work.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any, Protocol, runtime_checkable

import numpy as np

__all__ = ["Scene", "TrajectoryBaseline", "is_scene", "keypoint_problem", "resample"]


@dataclass(frozen=True)
class Scene:
    """What a baseline sees of one scene (module docstring); every field optional."""

    keypoints: np.ndarray | None = None
    groups: Sequence[str] | None = None
    frames: tuple[np.ndarray, np.ndarray] | None = None
    start: np.ndarray | None = None
    goal: np.ndarray | None = None

    def need(self, field: str, role: str, method: str) -> Any:
        """The field, or a one-line error naming the scene's role and the method that needs it."""
        value = getattr(self, field)
        if value is None:
            raise ValueError(f"{role}.{field}: {method} needs the scene's {field}")
        return value


@runtime_checkable
class TrajectoryBaseline(Protocol):
    """A trajectory baseline (module docstring)."""

    def fit(self, trajectory, source: Scene | None = None, target: Scene | None = None): ...

    def rollout(self, n_points: int | None = None) -> np.ndarray: ...


def is_scene(value) -> bool:
    """Whether a ``fit`` argument is the new form's scene (or absent), not an older positional array."""
    return value is None or isinstance(value, Scene)


def keypoint_problem(method: str, trajectory, source, target) -> tuple:
    """(source keypoints, target keypoints, trajectory) of ``fit(trajectory, source, target)`` with
    two scenes, or of the older ``fit(source_keypoints, target_keypoints, trajectory)``."""
    if is_scene(source) and is_scene(target):
        if source is None or target is None:
            raise ValueError(f"source/target: {method} needs both scenes (their keypoints)")
        return source.need("keypoints", "source", method), target.need("keypoints", "target", method), trajectory
    return trajectory, source, target


def resample(trajectory: np.ndarray, n_points: int | None) -> np.ndarray:
    """``trajectory`` (T, d) at ``n_points`` evenly spaced node indices (linear between nodes);
    itself (a copy) when ``n_points`` is None or T."""
    x = np.asarray(trajectory, dtype=np.float64)
    if n_points is None or int(n_points) == len(x):
        return x.copy()
    n = int(n_points)
    if n < 2:
        raise ValueError(f"n_points: must be at least 2, got {n_points!r}")
    grid = np.linspace(0.0, len(x) - 1.0, n)
    node = np.arange(len(x), dtype=np.float64)
    return np.column_stack([np.interp(grid, node, x[:, j]) for j in range(x.shape[1])])
