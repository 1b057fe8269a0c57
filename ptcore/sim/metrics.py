"""The metric framework: what every task's tracker measures with, and the trackers by task.

A task's tracker (its unit's ``metrics``, :class:`ptcore.sim.task.SimTask`) is built on the compiled
model (the names of its scene's geoms and sites), gets ``update(t)`` at the policy rate and returns a
flat dict of numbers with a boolean ``success`` from ``result()``. The contacts come through a
:class:`ptcore.sim.contacts.ContactSnapshot` (``contacts=``: the replay shares its own with the
recorder, so that an instant's contacts are read and their forces computed once). This module holds
what trackers share: geom sets, contact normal forces between two sets, touching geoms, points on a
height-field surface.
"""

from __future__ import annotations

import bisect
from typing import Protocol

import mujoco
import numpy as np
from scipy.interpolate import RegularGridInterpolator

from ptcore.sim.contacts import ContactSnapshot, GeomPairs
from ptcore.sim.task import UnitTable

__all__ = [
    "MetricTracker",
    "TRACKERS",
    "TOOLS",
    "geom_ids",
    "geom_mask",
    "contact_normal_forces",
    "touching",
    "hfield_interpolator",
    "surface_points",
    "Bilinear",
]


class MetricTracker(Protocol):
    """What the replay drives: built as ``cls(model, data, robot, contacts=snapshot, **options)``."""

    def update(self, t: float) -> None: ...

    def result(self) -> dict: ...


TRACKERS = UnitTable("metrics")  # task name -> its tracker class (a view of the registered units)
TOOLS = UnitTable("tool")  # task name -> its tool


def geom_ids(model, names=None, prefix=None) -> list[int]:
    """Ids of the geoms named in ``names`` or whose name starts with ``prefix``."""
    out = []
    for g in range(model.ngeom):
        name = model.geom(g).name
        if (names is not None and name in names) or (prefix is not None and name.startswith(prefix)):
            out.append(g)
    return out


def geom_mask(model, geoms) -> np.ndarray:
    """A boolean mask over the model's geom ids, True at ``geoms``."""
    mask = np.zeros(model.ngeom, dtype=bool)
    mask[list(geoms)] = True
    return mask


def contact_normal_forces(contacts: ContactSnapshot, pairs: GeomPairs, normals: bool = False):
    """Normal forces (C,) N of the contacts between two geom sets, in contact order
    (``mj_contactForce``, each contact's once per instant, shared with the recorder through the
    snapshot); with ``normals`` also (C, 3) the contact normals from the first set to the second."""
    if not contacts.ncon:
        return (_NO_FORCE, _NO_NORMAL) if normals else _NO_FORCE
    idx, forward = contacts.between(pairs)
    fn = contacts.forces(idx)[:, 0] if len(idx) else _NO_FORCE
    if not normals:
        return fn
    if not len(idx):
        return fn, _NO_NORMAL
    return fn, np.where(forward, 1.0, -1.0)[:, None] * contacts.frame[idx, :3]


_NO_FORCE, _NO_NORMAL = np.zeros(0), np.zeros((0, 3))


def touching(contacts: ContactSnapshot, geoms: np.ndarray, other: int) -> set:
    """The geoms among ``geoms`` (a mask over geom ids) with a contact closer than 1 mm to ``other``."""
    out = set()
    if not contacts.ncon:
        return out
    # a plain loop: a grasp has ~10 contacts, fewer than a numpy pass pays for
    for (a, b), near in zip(contacts.geom_pairs(), (contacts.dist < 1e-3).tolist(), strict=False):
        if near:
            if b == other:
                if geoms[a]:
                    out.add(a)
            elif a == other and geoms[b]:
                out.add(b)
    return out


def hfield_interpolator(model, geom: int):
    """(f(v, u) -> local height, rx, ry) of a height-field geom, or None for other geoms."""
    if model.geom_type[geom] != mujoco.mjtGeom.mjGEOM_HFIELD:
        return None
    h = model.geom_dataid[geom]
    rx, ry, top, _ = model.hfield_size[h]
    nr, nc = model.hfield_nrow[h], model.hfield_ncol[h]
    elev = model.hfield_data[model.hfield_adr[h] : model.hfield_adr[h] + nr * nc].reshape(nr, nc) * top
    return Bilinear(np.linspace(-ry, ry, nr), np.linspace(-rx, rx, nc), elev), rx, ry


class Bilinear:
    """Bilinear interpolation on a regular grid, points (M, 2) inside it: scipy's
    RegularGridInterpolator (method linear) without its per-call checks (~5x cheaper on the 4
    points of a surface normal, asked at every tick in contact)."""

    def __init__(self, ys: np.ndarray, xs: np.ndarray, values: np.ndarray):
        self.ys, self.xs, self.values = ys.tolist(), xs.tolist(), values.tolist()

    def __call__(self, points) -> np.ndarray:
        return np.array([self.at(y, x) for y, x in np.asarray(points, dtype=np.float64).tolist()])

    def at(self, y: float, x: float) -> float:
        """The height at one point (y, x), Python floats."""
        ys, xs, v = self.ys, self.xs, self.values
        i = min(max(bisect.bisect_right(ys, y) - 1, 0), len(ys) - 2)
        j = min(max(bisect.bisect_right(xs, x) - 1, 0), len(xs) - 2)
        ty = (y - ys[i]) / (ys[i + 1] - ys[i])
        tx = (x - xs[j]) / (xs[j + 1] - xs[j])
        return (1 - ty) * ((1 - tx) * v[i][j] + tx * v[i][j + 1]) + ty * ((1 - tx) * v[i + 1][j] + tx * v[i + 1][j + 1])


def surface_points(model, data, geom: int, cell: float = 0.01, margin: float = 0.0) -> np.ndarray:
    """Points on the top of a height-field (or box/plane) geom on a grid of spacing ``cell``, at least
    ``margin`` inside its border, world frame."""
    pos = data.geom_xpos[geom]
    R = data.geom_xmat[geom].reshape(3, 3)
    if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_HFIELD:
        h = model.geom_dataid[geom]
        rx, ry, top, _ = model.hfield_size[h]
        nr, nc = model.hfield_nrow[h], model.hfield_ncol[h]
        elev = model.hfield_data[model.hfield_adr[h] : model.hfield_adr[h] + nr * nc].reshape(nr, nc)
        xs = np.arange(-rx + margin + cell / 2, rx - margin, cell)
        ys = np.arange(-ry + margin + cell / 2, ry - margin, cell)
        X, Y = np.meshgrid(xs, ys, indexing="xy")

        # rows run along y, columns along x (MuJoCo's hfield layout)
        f = RegularGridInterpolator((np.linspace(-ry, ry, nr), np.linspace(-rx, rx, nc)), elev)
        Z = f(np.column_stack([Y.ravel(), X.ravel()])) * top
        local = np.column_stack([X.ravel(), Y.ravel(), Z])
    else:
        sx, sy = model.geom_size[geom][:2]
        sz = model.geom_size[geom][2] if model.geom_type[geom] == mujoco.mjtGeom.mjGEOM_BOX else 0.0
        xs = np.arange(-sx + margin + cell / 2, sx - margin, cell)
        ys = np.arange(-sy + margin + cell / 2, sy - margin, cell)
        X, Y = np.meshgrid(xs, ys, indexing="xy")
        local = np.column_stack([X.ravel(), Y.ravel(), np.full(X.size, sz)])
    return pos + local @ R.T
