"""The running minimum of ``mj_geomDistance`` between two geom sets, calling MuJoCo only for the
pairs that could lower it.

A pair's distance changes between two instants by at most how far its geoms' points moved. A geom
of body b lies within ``reach_b`` of b's origin (its offset plus its bounding radius), so its
points move by at most |dp_b| + reach_b |dR_b|_F (the body's translation and the Frobenius norm of
its rotation's change, which bounds the spectral one). Summed per body from tick to tick this is
the body's travel ``C_b``; a pair evaluated at distance d when the minimum was m need not be
evaluated again until the travel of its two bodies since then exceeds d - m (less a margin for
MuJoCo's rounding): until then its distance cannot be below the minimum. Bodies that cannot move
(welded to the world, not mocap) travel nothing and are never read again; in a still scene only
the tool's body moves, so a tick with nothing due costs a comparison.

The minimum is that of evaluating every pair at every instant (``mj_geomDistance`` with
``distmax``: a pair farther apart returns ``distmax``): a skipped pair's distance is at least the
running minimum, so it could not have lowered it.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np

MARGIN = 1e-6  # m: kept from each pair's budget against the rounding of MuJoCo's distances
HOT = 5e-3  # m: pairs this close to the minimum are checked on floats (a tool moves ~1 mm a tick)


class MinGeomDistance:
    """``value``: the minimum over :meth:`update` calls and over every pair (a in ``geoms_a``, b in
    ``geoms_b``) of ``mj_geomDistance(model, data, a, b, distmax)`` (inf before the first)."""

    def __init__(self, model, data, geoms_a, geoms_b, distmax: float):
        self.model, self.data, self.distmax = model, data, float(distmax)
        a, b = np.asarray(geoms_a, dtype=np.int64), np.asarray(geoms_b, dtype=np.int64)
        self.pair_a, self.pair_b = np.repeat(a, len(b)), np.tile(b, len(a))
        self._pairs = list(zip(self.pair_a.tolist(), self.pair_b.tolist(), strict=True))
        geoms = np.concatenate([a, b])
        bodies = np.unique(model.geom_bodyid[geoms])
        slot = {int(body): i for i, body in enumerate(bodies.tolist())}
        self.bodies = bodies
        self._slot_a = np.array([slot[int(model.geom_bodyid[g])] for g in self.pair_a.tolist()], dtype=np.int64)
        self._slot_b = np.array([slot[int(model.geom_bodyid[g])] for g in self.pair_b.tolist()], dtype=np.int64)
        self._slot_list = (self._slot_a.tolist(), self._slot_b.tolist())
        # reach: the farthest any of the body's geoms' points lies from its origin; unbounded geoms
        # (planes: rbound 0) have none, so their pairs are evaluated at every instant
        reach = np.zeros(len(bodies))
        for g in geoms.tolist():
            r = float(model.geom_rbound[g])
            r = math.inf if r <= 0 else r + float(np.linalg.norm(model.geom_pos[g]))
            i = slot[int(model.geom_bodyid[g])]
            reach[i] = max(reach[i], r)
        root = model.body_rootid[bodies]
        moves = (model.body_weldid[bodies] != 0) | (model.body_mocapid[root] >= 0) | ~np.isfinite(reach)
        self._moving = [(i, int(body), float(reach[i])) for i, body in enumerate(bodies.tolist()) if moves[i]]
        # the body pairs the geom pairs span: the largest travel sum over them bounds every pair's
        self._body_pairs = sorted(set(zip(self._slot_a.tolist(), self._slot_b.tolist(), strict=True)))
        self._prev = {}  # body -> (position, rotation) at the last update, as Python floats
        self.travel = [0.0] * len(bodies)  # C_b
        # A pair is evaluated when the travel of its two bodies exceeds its due (-inf: never
        # evaluated). Pairs within HOT of the minimum (the minimum's own is due at every motion) are
        # checked one by one on floats; the others through the array, behind its least due.
        self._due = np.full(len(self._pairs), -np.inf)  # inf for the hot pairs
        self._next_due = -np.inf
        self._hot: dict[int, float] = {}  # pair -> due
        self.value = math.inf
        self.n_calls = 0

    def _move(self) -> list:
        """Add each moving body's travel since the last update; returns the travels (a list)."""
        xpos, xmat, travel, prev = self.data.xpos, self.data.xmat, self.travel, self._prev
        for i, body, reach in self._moving:
            p, R = xpos[body].tolist(), xmat[body].tolist()
            last = prev.get(body)
            prev[body] = (p, R)
            if last is None:
                continue
            (p0, p1, p2), R0 = last
            dp = math.sqrt((p[0] - p0) ** 2 + (p[1] - p1) ** 2 + (p[2] - p2) ** 2)
            dR = math.sqrt(sum((r - r0) ** 2 for r, r0 in zip(R, R0, strict=True)))
            if dp or dR:
                travel[i] += dp + reach * dR if math.isfinite(reach) else math.inf
        return travel

    def update(self) -> float:
        """Evaluate the pairs that could lower the minimum now; returns the minimum."""
        t = self._move()
        slot_a, slot_b = self._slot_list
        todo = [k for k, due in self._hot.items() if t[slot_a[k]] + t[slot_b[k]] > due]
        if max(t[i] + t[j] for i, j in self._body_pairs) > self._next_due:
            travel = np.array(t)
            cold = np.flatnonzero(travel[self._slot_a] + travel[self._slot_b] > self._due).tolist()
            todo += cold
        else:
            cold = None
        if not todo:
            return self.value  # no pair has travelled its budget
        m, d, dmax, pairs = self.model, self.data, self.distmax, self._pairs
        dist = []
        for k in todo:
            a, b = pairs[k]
            v = mujoco.mj_geomDistance(m, d, a, b, dmax, None)  # no closest points: ~25% cheaper
            dist.append(v)
            if v < self.value:
                self.value = float(v)
        self.n_calls += len(todo)
        # budgets against the minimum after this instant (a lower minimum only lengthens them)
        due, hot = self._due, self._hot
        lowered = False  # an array due set: the least one may have fallen
        for k, v in zip(todo, dist, strict=True):
            budget = v - self.value - MARGIN
            if budget < HOT:
                hot[k] = t[slot_a[k]] + t[slot_b[k]] + budget
                due[k] = math.inf
            else:
                hot.pop(k, None)
                due[k] = t[slot_a[k]] + t[slot_b[k]] + budget
                lowered = True
        if cold is not None or lowered:
            self._next_due = float(due.min())
        return self.value
