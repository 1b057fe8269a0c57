"""Dressing's metric tracker: the ring tool passes the hand, wrist and elbow and reaches the shoulder (its
centre's progress along the arm axis where the arm is at that tick, with the arm inside the ring), the
minimum signed distance between ring and arm geometry (negative = penetration), the peak contact force
between them."""

from __future__ import annotations

import math

import numpy as np

from ptcore.sim.contacts import ContactSnapshot, GeomPairs
from ptcore.sim.metrics import contact_normal_forces, geom_ids, geom_mask
from ptcore.sim.min_distance import MinGeomDistance
from ptcore.sim.robot import Robot

DRESSING_KEYPOINTS = ("hand_tip", "wrist", "elbow", "shoulder")
DISTANCE_MAX = 0.1  # m: the ring-arm distance is resolved up to this (mj_geomDistance's distmax)
DRESSING_ARM_GEOMS = (
    "shoulder_ball",
    "upper_arm",
    "elbow_ball",
    "forearm",
    "hand",
    "torso",
    "plate_10",
    "plate_11",
    "plate_12",
    "plate_13",
)


class DressingMetrics:
    """Progress of the ring centre along the arm polyline hand tip -> wrist -> elbow -> shoulder.

    A keypoint counts as passed when the ring centre's projection on the polyline has reached it
    (within ``shoulder_tol`` for the shoulder, where the torso stops the sleeve) while the arm axis
    lies inside the ring (lateral distance < ``lateral_tol``)."""

    def __init__(
        self,
        model,
        data,
        robot: Robot,
        lateral_tol: float = 0.05,
        shoulder_tol: float = 0.08,
        max_force: float = 20.0,
        max_penetration: float = 0.005,
        contacts: ContactSnapshot | None = None,
    ):
        self.model, self.data, self.robot = model, data, robot
        self.contacts = ContactSnapshot(model, data) if contacts is None else contacts
        try:
            self.sites = [model.site(n).id for n in DRESSING_KEYPOINTS]
        except KeyError as exc:
            raise ValueError(f"dressing scene: missing site {exc} (needs {DRESSING_KEYPOINTS})") from exc
        self.arm = geom_ids(model, names=DRESSING_ARM_GEOMS)
        if not self.arm:
            raise ValueError(f"dressing scene: none of the arm geoms {DRESSING_ARM_GEOMS}")
        self.ring = geom_ids(model, prefix=f"{robot.prefix}ring")
        if not self.ring:
            raise ValueError("dressing: the robot has no ring tool (geoms 'panda/ring*')")
        self.lateral_tol, self.shoulder_tol = lateral_tol, shoulder_tol
        self.max_force, self.max_penetration = max_force, max_penetration
        self._pass_tol = np.array([0.01, 0.01, 0.01, self.shoulder_tol])
        self.points = None
        self._locate()
        # a still mannequin (its sites' bodies welded to the world, none mocap) never moves them
        bodies = model.site_bodyid[self.sites]
        self._sites_move = bool(
            ((model.body_weldid[bodies] != 0) | (model.body_mocapid[model.body_rootid[bodies]] >= 0)).any()
        )
        self.passed = np.zeros(len(self.sites), dtype=bool)
        self.progress = 0.0
        self.min_lateral = np.inf
        self.min_distance = np.inf
        self.peak_force = 0.0
        self._arm_set, self._ring_set = geom_mask(model, self.arm), geom_mask(model, self.ring)
        self._ring_arm = GeomPairs(self._ring_set, self._arm_set)
        self._distance = MinGeomDistance(model, data, self.ring, self.arm, DISTANCE_MAX)

    def _locate(self) -> None:
        # the arm polyline where the mannequin is now (a moving scene rotates it); recomputed only
        # when a keypoint site moved (a still scene's are not even compared)
        points = self.data.site_xpos[self.sites]
        if self.points is not None and not (points != self.points).any():
            return
        self.points = points
        seg = np.linalg.norm(np.diff(self.points, axis=0), axis=1)
        self.arc = np.r_[0.0, np.cumsum(seg)]
        self._seg_a, self._seg_u = self.points[:-1], np.diff(self.points, axis=0)
        self._seg_uu = np.einsum("kd,kd->k", self._seg_u, self._seg_u)
        self._pass_at = self.arc - self._pass_tol
        # the same segments as Python floats for _project (3 segments: cheaper than numpy calls)
        self._segs = list(
            zip(
                self._seg_a.tolist(),
                self._seg_u.tolist(),
                self._seg_uu.tolist(),
                self.arc[:-1].tolist(),
                np.diff(self.arc).tolist(),
                strict=False,
            )
        )

    def _project(self, c):
        """(distance to the polyline, arc length of the nearest point) of the point c (3,)."""
        cx, cy, cz = c.tolist()
        best = None
        for (ax, ay, az), (ux, uy, uz), uu, arc0, length in self._segs:
            dx, dy, dz = cx - ax, cy - ay, cz - az
            s = min(max((dx * ux + dy * uy + dz * uz) / uu, 0.0), 1.0)
            ex, ey, ez = cx - (ax + s * ux), cy - (ay + s * uy), cz - (az + s * uz)
            d = math.sqrt(ex * ex + ey * ey + ez * ez)
            if best is None or d < best[0]:  # the first of equal distances
                best = (d, arc0 + s * length)
        return best

    def update(self, t: float) -> None:
        if self._sites_move:
            self._locate()
        lateral, arc = self._project(self.robot.tcp_position())
        if lateral < self.lateral_tol:
            self.progress = max(self.progress, arc)
            self.passed |= arc >= self._pass_at
        self.min_lateral = min(self.min_lateral, lateral)
        self.min_distance = self._distance.update()
        fn = contact_normal_forces(self.contacts.refresh(), self._ring_arm)
        self.peak_force = max(self.peak_force, float(sum(fn.tolist())))

    def result(self) -> dict:
        ok = bool(
            np.all(self.passed) and self.min_distance > -self.max_penetration and self.peak_force < self.max_force
        )
        out = {"success": ok}
        for name, p in zip(DRESSING_KEYPOINTS, self.passed, strict=False):
            out[f"passed_{name}"] = bool(p)
        out.update(
            progress=float(self.progress / self.arc[-1]),
            distance_to_shoulder=float(self.arc[-1] - self.progress),
            min_distance=float(self.min_distance),
            peak_contact_force=float(self.peak_force),
        )
        return out
