"""Trajectory similarity, goal-frame errors, and the paper's Mann-Whitney ranking of methods.

Curve measures (Frechet, area between curves, DTW) are those of the ``similaritymeasures`` package
(Jekel et al. 2019), which the paper used. Final errors follow the paper's multi-frame comparison:
the final position error is the distance, in the goal frame, between the rollout's last point and
the reference's; the final approach angle is the direction of the last motion in the goal frame
(reference: its last step; rollout: its last ``lag`` steps, as in the published evaluation),
and the error is the absolute angle difference wrapped to [0, pi].
"""

from __future__ import annotations

import numpy as np
from scipy.stats import mannwhitneyu


def _curves(a, b) -> tuple[np.ndarray, np.ndarray]:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    if a.ndim != 2 or b.ndim != 2 or a.shape[1] != b.shape[1] or len(a) < 2 or len(b) < 2:
        raise ValueError(f"curves: expected two (T >= 2, d) arrays of the same d, got {a.shape} and {b.shape}")
    if not (np.all(np.isfinite(a)) and np.all(np.isfinite(b))):
        raise ValueError("curves: contain NaN or inf")
    return a, b


def frechet(a, b) -> float:
    """Discrete Frechet distance between curves a (T, d) and b (U, d)."""
    import similaritymeasures  # heavy: only the curve metrics need it

    return float(similaritymeasures.frechet_dist(*_curves(a, b)))


def area(a, b) -> float:
    """Area between two 2D curves (quadrilaterals between them, similaritymeasures)."""
    import similaritymeasures  # heavy: only the curve metrics need it

    a, b = _curves(a, b)
    return float(similaritymeasures.area_between_two_curves(a, b))


def dtw(a, b) -> float:
    """Dynamic time warping distance (cumulative Euclidean) between a and b."""
    import similaritymeasures  # heavy: only the curve metrics need it

    return float(similaritymeasures.dtw(*_curves(a, b))[0])


def to_frame(points, A, b) -> np.ndarray:
    """World points (..., d) -> coordinates in the frame with axes A (d, d) and origin b (d,)."""
    return np.linalg.solve(A, (np.asarray(points, dtype=np.float64) - b).T).T


def final_position_error(rollout, reference_final_local, A, b) -> float:
    """|A^-1 (rollout[-1] - b) - reference_final_local|: the final position error in the goal frame."""
    end = to_frame(np.asarray(rollout)[-1:], A, b)[0]
    return float(np.linalg.norm(end - np.asarray(reference_final_local)))


def approach_angle(traj, A, lag: int = 1) -> float:
    """Direction (rad) of traj[-1] - traj[-1 - lag] in the frame with axes A."""
    traj = np.asarray(traj, dtype=np.float64)
    lag = min(int(lag), len(traj) - 1)
    v = np.linalg.solve(A, traj[-1] - traj[-1 - lag])
    return float(np.arctan2(v[1], v[0]))


def angle_difference(a: float, b: float) -> float:
    """|a - b| wrapped to [0, pi]."""
    return float(abs((a - b + np.pi) % (2 * np.pi) - np.pi))


def final_angle_error(rollout, reference_angle: float, A, lag: int = 4) -> float:
    """Wrapped difference between the rollout's final approach angle (over ``lag`` steps) and the reference's."""
    return angle_difference(approach_angle(rollout, A, lag), reference_angle)


def mann_whitney_points(
    results: dict[str, np.ndarray], alpha: float = 0.05, lower_is_better: bool = True
) -> dict[str, int]:
    """For every ordered pair (a, b) of methods, a gets one point when a one-sided Mann-Whitney U test
    says a's values are statistically lower (higher with ``lower_is_better=False``) than b's (p < alpha).

    NaN values are dropped; a method with no values gets no points and gives none."""
    clean = {
        k: np.asarray(v, dtype=np.float64)[np.isfinite(np.asarray(v, dtype=np.float64))] for k, v in results.items()
    }
    points = {k: 0 for k in results}
    alternative = "less" if lower_is_better else "greater"
    for a, va in clean.items():
        for b, vb in clean.items():
            if a == b or len(va) == 0 or len(vb) == 0:
                continue
            if np.all(va == va[0]) and np.all(vb == vb[0]) and va[0] == vb[0]:
                continue  # identical constants: no difference (and scipy would warn)
            if mannwhitneyu(va, vb, alternative=alternative).pvalue < alpha:
                points[a] += 1
    return points


def rank_from_points(points: dict[str, int]) -> dict[str, int]:
    """Rank by points, most points first; methods with equal points share a rank (1, 1, 2, ...)."""
    levels = sorted(set(points.values()), reverse=True)
    return {k: levels.index(v) + 1 for k, v in points.items()}


def mann_whitney_rank(
    results: dict[str, np.ndarray], alpha: float = 0.05, lower_is_better: bool = True
) -> dict[str, int]:
    """The paper's ranking: :func:`mann_whitney_points` then :func:`rank_from_points`."""
    return rank_from_points(mann_whitney_points(results, alpha, lower_is_better))


__all__ = [
    "angle_difference",
    "approach_angle",
    "area",
    "dtw",
    "final_angle_error",
    "final_position_error",
    "frechet",
    "mann_whitney_points",
    "mann_whitney_rank",
    "rank_from_points",
    "to_frame",
]
