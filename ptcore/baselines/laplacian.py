"""Laplacian editing (LE) of a demonstration, Sorkine et al. 2004 / Nierhoff et al. 2016.

The demonstration (after the mean affine map gamma) is a graph -- a chain, or a ring when it is
periodic -- with the combinatorial Laplacian ``L = D - A``. Its Laplacian coordinates
``Delta = L X`` encode the local shape. Each keypoint is assigned to a distinct node (Hungarian);
node ``i`` matched to keypoint ``j`` should move by ``t_j - gamma(s_j)``. The edited trajectory is

    P = argmin ||L P - Delta||^2 + w^2 ||P[nodes] - (X[nodes] + T - gamma(S))||^2

solved as one sparse least-squares problem. LE transports only the trajectory's nodes.
"""

from __future__ import annotations

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve

from ptcore.baselines._assign import affine_then_match, check_inputs
from ptcore.baselines.contract import keypoint_problem, resample

_GRAPHS = ("auto", "chain", "ring")


def graph_laplacian(n: int, ring: bool) -> sp.csr_matrix:
    """Combinatorial Laplacian (n, n) of a path graph, or of a cycle with ``ring``."""
    if n < 2:
        raise ValueError("trajectory: Laplacian editing needs at least 2 nodes")
    i = np.arange(n - 1)
    rows, cols = [i, i + 1], [i + 1, i]
    if ring and n > 2:
        rows += [np.array([0]), np.array([n - 1])]
        cols += [np.array([n - 1]), np.array([0])]
    a = sp.coo_matrix((np.ones(sum(len(r) for r in rows)), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n))
    a = a.tocsr()
    return (sp.diags(np.asarray(a.sum(axis=1)).ravel()) - a).tocsr()


class LaplacianEditing:
    """Parameters
    ----------
    graph : "chain", "ring" or "auto" (a ring when the demonstration is closed, see ``ring_factor``).
    weight : weight w of the keypoint constraints relative to the shape term.
    max_distance : drop keypoint-node matches farther than this (after gamma); None keeps all.
    rotation, scale : options of the mean affine map gamma.
    ring_factor : "auto" closes the ring when |x_0 - x_T| < ring_factor * max step.

    Fitted: ``trajectory_`` (T, d) edited demonstration, ``affine_``, ``nodes_``, ``keypoints_`` (matched index
    pairs), ``ring_`` (bool), ``keypoint_rmse_`` (RMSE of the matched nodes against their targets).
    """

    def __init__(
        self,
        graph: str = "auto",
        weight: float = 1.0,
        max_distance: float | None = None,
        rotation: bool = True,
        scale: bool = False,
        ring_factor: float = 5.0,
    ):
        self.graph = graph
        self.weight = weight
        self.max_distance = max_distance
        self.rotation = rotation
        self.scale = scale
        self.ring_factor = ring_factor

    def fit(self, trajectory, source=None, target=None) -> LaplacianEditing:
        """trajectory (T, d) demonstration; source, target :class:`~ptcore.baselines.Scene` with
        paired keypoints (N, d), T >= N -> self (or the older ``fit(source_keypoints,
        target_keypoints, trajectory)``)."""
        if self.graph not in _GRAPHS:
            raise ValueError(f"graph: choose one of {_GRAPHS}, got {self.graph!r}")
        s, t, x = check_inputs(*keypoint_problem("LaplacianEditing", trajectory, source, target))
        self.affine_, gx, gs, nodes, kps = affine_then_match(s, t, x, self.rotation, self.scale, self.max_distance)
        if self.graph == "auto":
            step = np.max(np.linalg.norm(np.diff(x, axis=0), axis=1))
            ring = bool(np.linalg.norm(x[0] - x[-1]) < self.ring_factor * step)
        else:
            ring = self.graph == "ring"
        n = len(gx)
        lap = graph_laplacian(n, ring)
        delta = lap @ gx
        goal = gx[nodes] + (t[kps] - gs[kps])
        sel = sp.csr_matrix(
            (np.full(len(nodes), float(self.weight)), (np.arange(len(nodes)), nodes)), shape=(len(nodes), n)
        )
        a = sp.vstack([lap, sel]).tocsr()
        b = np.vstack([delta, self.weight * goal])
        normal = (a.T @ a).tocsc()
        if len(nodes) > 0:
            p = spsolve(normal, a.T @ b)  # normal equations: L^T L + w^2 P^T P is positive definite
        else:  # no constraint: the shape is kept, up to the null space of L (a translation)
            p = gx.copy()
        p = np.asarray(p).reshape(n, -1)
        self.trajectory_ = p
        self.nodes_, self.keypoints_, self.ring_ = nodes, kps, ring
        self.keypoint_rmse_ = float(np.sqrt(np.mean(np.sum((p[nodes] - goal) ** 2, axis=1)))) if len(nodes) else 0.0
        return self

    def transport(self) -> np.ndarray:
        """The edited demonstration (T, d); LE has no map of the space beyond its nodes."""
        if not hasattr(self, "trajectory_"):
            raise ValueError("LaplacianEditing: not fitted; call fit(trajectory, source, target) first")
        return self.trajectory_

    def rollout(self, n_points: int | None = None) -> np.ndarray:
        """The edited demonstration at ``n_points`` nodes (default: its own T), (n, d)."""
        return resample(self.transport(), n_points)


__all__ = ["LaplacianEditing", "graph_laplacian"]
