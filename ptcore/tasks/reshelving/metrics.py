"""Reshelving's metric tracker: the box centre against the slot where it is at the end (position error, yaw
error modulo the box's 90-degree symmetry), grasp success (box lifted >= ``lift`` while both finger pads
touch it)."""

from __future__ import annotations

import numpy as np

from ptcore.sim.contacts import ContactSnapshot
from ptcore.sim.metrics import geom_ids, geom_mask, touching
from ptcore.sim.robot import Robot


def _yaw(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


class ReshelvingMetrics:
    def __init__(
        self,
        model,
        data,
        robot: Robot,
        pos_tol: float = 0.03,
        yaw_tol_deg: float = 15.0,
        lift: float = 0.03,
        contacts: ContactSnapshot | None = None,
    ):
        self.model, self.data, self.robot = model, data, robot
        self.contacts = ContactSnapshot(model, data) if contacts is None else contacts
        try:
            self.box = model.body("box").id
            self.slot = model.site("slot").id
            self.box_geom = model.geom("box_geom").id
        except KeyError as exc:
            raise ValueError(
                f"reshelving scene: missing {exc} (needs body 'box', geom 'box_geom', site 'slot')"
            ) from exc
        self.half_height = float(model.geom_size[self.box_geom][2])
        self.pads = set(geom_ids(model, prefix=f"{robot.prefix}pad_"))
        self._pad_mask = geom_mask(model, self.pads)
        self.z0 = float(data.xpos[self.box][2])
        self.pos_tol, self.yaw_tol, self.lift = pos_tol, np.radians(yaw_tol_deg), lift
        self.grasped = False
        self.max_lift = 0.0
        self.trace = []

    def update(self, t: float) -> None:
        p = self.data.xpos[self.box]
        lift = float(p[2] - self.z0)
        touched = touching(self.contacts.refresh(), self._pad_mask, self.box_geom)
        if len(touched) == len(self.pads) and self.pads:
            self.max_lift = max(self.max_lift, lift)
            if lift >= self.lift:
                self.grasped = True
        self.trace.append(p.copy())

    def result(self) -> dict:
        p = self.data.xpos[self.box]
        R = self.data.xmat[self.box].reshape(3, 3)
        S = self.data.site_xmat[self.slot].reshape(3, 3)
        target = self.data.site_xpos[self.slot] + S[:, 2] * self.half_height
        err = p - target
        dyaw = (_yaw(R) - _yaw(S) + np.pi / 4) % (np.pi / 2) - np.pi / 4
        pos_err = float(np.linalg.norm(err))
        ok = bool(self.grasped and pos_err < self.pos_tol and abs(dyaw) < self.yaw_tol)
        return {
            "success": ok,
            "position_error": pos_err,
            "position_error_xy": float(np.linalg.norm(err[:2])),
            "height_error": float(err[2]),
            "yaw_error_deg": float(np.degrees(abs(dyaw))),
            "grasp_success": bool(self.grasped),
            "max_lift": float(self.max_lift),
        }
