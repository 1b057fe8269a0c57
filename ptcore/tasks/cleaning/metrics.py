"""Cleaning's metric tracker: the fraction of the surface patch (less a 2 cm border band) swept by the pad
while in contact, the normal contact force mean/std while in contact (and the sponge spring's force), the
angle between the tool axis and the surface normal under the pad."""

from __future__ import annotations

import bisect
import math

import numpy as np

from ptcore.sim.contacts import ContactSnapshot, GeomPairs
from ptcore.sim.metrics import contact_normal_forces, geom_ids, geom_mask, hfield_interpolator, surface_points
from ptcore.sim.robot import Robot


class CleaningMetrics:
    def __init__(
        self,
        model,
        data,
        robot: Robot,
        cell: float = 0.01,
        margin: float = 0.02,
        min_coverage: float = 0.8,
        region: np.ndarray | None = None,
        contacts: ContactSnapshot | None = None,
    ):
        self.model, self.data, self.robot = model, data, robot
        self.contacts = ContactSnapshot(model, data) if contacts is None else contacts
        try:
            self.surface_geom = model.geom("surface").id
        except KeyError as exc:
            raise ValueError("cleaning scene: missing geom 'surface'") from exc
        self.pad = geom_ids(model, names=(f"{robot.prefix}wiper_pad",))
        if not self.pad:
            raise ValueError("cleaning: the robot has no wiper tool (geom 'panda/wiper_pad')")
        self.pad_radius = float(model.geom_size[self.pad[0]][0])
        # the area to clean: the surface patch less a ``margin`` band along its border, where the
        # pad's rim would hang over the edge (the full patch is reported too)
        # both sorted by x, so that a tick tests only the strip of points the pad can reach
        full = _by_x(surface_points(model, data, self.surface_geom, cell, margin=0.0))
        self.points = _by_x(
            surface_points(model, data, self.surface_geom, cell, margin=margin)
            if region is None
            else np.asarray(region, dtype=np.float64)
        )
        self.full_points = full
        self._xs = (self.points[:, 0].tolist(), full[:, 0].tolist())
        self.swept = np.zeros(len(self.points), dtype=bool)
        self.swept_full = np.zeros(len(full), dtype=bool)
        spring = f"{robot.prefix}wiper_spring"
        self.spring = model.joint(spring).id if spring in [model.joint(j).name for j in range(model.njnt)] else None
        self.spring_forces = []
        self._height = hfield_interpolator(model, self.surface_geom)
        self.forces, self.angles = [], []
        self.min_coverage = min_coverage
        self._pad_set, self._surf_set = geom_mask(model, self.pad), geom_mask(model, [self.surface_geom])
        self._pad_surface = GeomPairs(self._pad_set, self._surf_set)
        self.contact_steps = 0
        self.steps = 0
        self._reach2 = (self.pad_radius + 0.005) ** 2  # squared distances: no square root per grid point

    def update(self, t: float) -> None:
        self.steps += 1
        hfield = self._height is not None
        out = contact_normal_forces(self.contacts.refresh(), self._pad_surface, normals=not hfield)
        fn = out if hfield else out[0]
        if not len(fn):
            return
        self.contact_steps += 1
        axis = self.robot.tcp_matrix()[:, 2]
        if hfield:
            # the surface's own normal under the pad (contact normals on height-field prisms jitter)
            n = self._surface_normal(self.data.geom_xpos[self.pad[0]])
        else:
            n = np.sum(fn[:, None] * out[1], axis=0)
            n = n / max(np.linalg.norm(n), 1e-12)
        self.forces.append(sum(fn.tolist()))
        self.angles.append(math.degrees(math.acos(min(max(abs(float(axis @ n)), 0.0), 1.0))))
        centre = self.data.geom_xpos[self.pad[0]]
        reach2 = self._reach2
        x, r = float(centre[0]), self.pad_radius + 0.006  # beyond r in x is beyond the reach
        for xs, points, swept in zip(
            self._xs, (self.points, self.full_points), (self.swept, self.swept_full), strict=False
        ):
            lo, hi = bisect.bisect_left(xs, x - r), bisect.bisect_left(xs, x + r)
            d = points[lo:hi] - centre
            swept[lo:hi] |= np.einsum("nd,nd->n", d, d) < reach2
        if self.spring is not None:
            # the sponge's spring force: what the tool presses with, without contact-solver jitter
            q = self.data.qpos[self.model.jnt_qposadr[self.spring]]
            self.spring_forces.append(float(-self.model.jnt_stiffness[self.spring] * q))

    def _surface_normal(self, p_world):
        pos = self.data.geom_xpos[self.surface_geom]
        R = self.data.geom_xmat[self.surface_geom].reshape(3, 3)
        u, v = (R.T @ (p_world - pos))[:2]
        f, rx, ry = self._height
        e = 2e-3
        u, v = _clip(u, -rx + e, rx - e), _clip(v, -ry + e, ry - e)
        at = f.at
        dzdu = (at(v, u + e) - at(v, u - e)) / (2 * e)
        dzdv = (at(v + e, u) - at(v - e, u)) / (2 * e)
        n = R @ np.array([-dzdu, -dzdv, 1.0])
        return n / math.sqrt(n.dot(n))  # np.linalg.norm of a vector, without its checks

    def result(self) -> dict:
        cov = float(self.swept.mean()) if len(self.swept) else 0.0
        f = np.asarray(self.forces)
        a = np.asarray(self.angles)
        sf = np.asarray(self.spring_forces)
        return {
            "success": bool(cov >= self.min_coverage),
            "coverage": cov,
            "coverage_full_patch": float(self.swept_full.mean()) if len(self.swept_full) else 0.0,
            "sponge_force_mean": float(sf.mean()) if len(sf) else 0.0,
            "sponge_force_std": float(sf.std()) if len(sf) else 0.0,
            "contact_fraction": self.contact_steps / max(self.steps, 1),
            "force_mean": float(f.mean()) if len(f) else 0.0,
            "force_std": float(f.std()) if len(f) else 0.0,
            "force_max": float(f.max()) if len(f) else 0.0,
            "alignment_deg_mean": float(a.mean()) if len(a) else float("nan"),
            "alignment_deg_max": float(a.max()) if len(a) else float("nan"),
        }


def _clip(a, lo: float, hi: float) -> float:
    return min(max(float(a), lo), hi)


def _by_x(points: np.ndarray) -> np.ndarray:
    return points[np.argsort(points[:, 0], kind="stable")]
