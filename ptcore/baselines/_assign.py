"""Shared steps of the trajectory-reshaping baselines: the mean affine map and the keypoint-node matching."""

from __future__ import annotations

import numpy as np
from scipy.optimize import linear_sum_assignment

from ptcore.affine import AffineMap


def check_inputs(source, target, trajectory) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    s = np.asarray(source, dtype=np.float64)
    t = np.asarray(target, dtype=np.float64)
    x = np.asarray(trajectory, dtype=np.float64)
    if s.ndim != 2 or s.shape != t.shape:
        raise ValueError(f"source/target: expected two (N, d) arrays of the same shape, got {s.shape} and {t.shape}")
    if x.ndim != 2 or x.shape[1] != s.shape[1]:
        raise ValueError(f"trajectory: expected shape (T, {s.shape[1]}), got {x.shape}")
    if len(x) < len(s):
        raise ValueError(f"trajectory: {len(x)} nodes cannot each take one of {len(s)} keypoints; resample it")
    if len(s) == 0:
        raise ValueError("source: no keypoints")
    for name, a in (("source", s), ("target", t), ("trajectory", x)):
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{name}: contains NaN or inf")
    return s, t, x


def affine_then_match(source, target, trajectory, rotation=True, scale=False, max_distance=None):
    """Apply the mean affine map gamma (as the paper does before every method), then match every
    keypoint to a distinct trajectory node with the Hungarian algorithm (cost: Euclidean distance).

    Returns gamma(trajectory) (T, d), gamma(source) (N, d), node indices (K,), keypoint indices (K,),
    with K = N unless ``max_distance`` drops matches farther than it (after gamma)."""
    affine = AffineMap(rotation=rotation, scale=scale).fit(source, target)
    gx, gs = affine(trajectory), affine(source)
    cost = np.linalg.norm(gx[:, None, :] - gs[None, :, :], axis=2)
    nodes, kps = linear_sum_assignment(cost)
    if max_distance is not None:
        keep = cost[nodes, kps] < max_distance
        nodes, kps = nodes[keep], kps[keep]
    return affine, gx, gs, nodes, kps
