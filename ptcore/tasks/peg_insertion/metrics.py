"""Peg insertion's metric tracker: how deep the peg's tip is in the hole (along the hole's axis, below its
mouth), how far off the axis it is (lateral error), and the peak contact force between the peg and the
board (the sum of the normal forces of their contacts at one instant).

Success: the tip at least ``min_depth`` into the hole at the end, within ``max_lateral`` of the axis (the
hole's 1.5 mm clearance and a millimetre for the capsule's tilt), and the peak force under ``max_force``."""

from __future__ import annotations

import numpy as np

from ptcore.sim.contacts import ContactSnapshot, GeomPairs
from ptcore.sim.metrics import contact_normal_forces, geom_mask
from ptcore.sim.robot import Robot


class PegInsertionMetrics:
    def __init__(
        self,
        model,
        data,
        robot: Robot,
        min_depth: float = 0.02,
        max_lateral: float = 0.0025,
        max_force: float = 50.0,
        contacts: ContactSnapshot | None = None,
    ):
        self.model, self.data, self.robot = model, data, robot
        self.contacts = ContactSnapshot(model, data) if contacts is None else contacts
        try:
            self.hole = model.site("hole").id
            board = model.body("board").id
            self.peg = model.geom(f"{robot.prefix}peg").id
        except KeyError as exc:
            raise ValueError(
                f"peg insertion scene: missing {exc} (needs site 'hole', body 'board' and the robot's geom 'peg')"
            ) from exc
        board_geoms = [g for g in np.flatnonzero(model.geom_bodyid == board) if model.geom_contype[g]]
        self._peg_board = GeomPairs(geom_mask(model, [self.peg]), geom_mask(model, board_geoms))
        # the capsule's tip: its centre + (half length + radius) along its own axis, towards the tool's z
        # (MuJoCo orients a capsule's frame along its fromto either way)
        axis = data.geom_xmat[self.peg].reshape(3, 3)[:, 2]
        sign = 1.0 if float(axis @ robot.tcp_matrix()[:, 2]) > 0 else -1.0
        self._tip_offset = sign * float(model.geom_size[self.peg][1] + model.geom_size[self.peg][0])
        self.min_depth, self.max_lateral, self.max_force = min_depth, max_lateral, max_force
        self.max_depth = -np.inf
        self.peak_force = 0.0
        self.depth, self.lateral = self._measure()

    def tip(self) -> np.ndarray:
        R = self.data.geom_xmat[self.peg].reshape(3, 3)
        return self.data.geom_xpos[self.peg] + self._tip_offset * R[:, 2]

    def _measure(self) -> tuple[float, float]:
        """(depth of the tip below the mouth along the axis, its distance from the axis), m."""
        axis = self.data.site_xmat[self.hole].reshape(3, 3)[:, 2]
        d = self.tip() - self.data.site_xpos[self.hole]
        along = float(d @ axis)
        return -along, float(np.linalg.norm(d - along * axis))

    def update(self, t: float) -> None:
        self.depth, self.lateral = self._measure()
        self.max_depth = max(self.max_depth, self.depth)
        fn = contact_normal_forces(self.contacts.refresh(), self._peg_board)
        self.peak_force = max(self.peak_force, float(sum(fn.tolist())))

    def result(self) -> dict:
        depth, lateral = self._measure()
        ok = bool(depth >= self.min_depth and lateral <= self.max_lateral and self.peak_force < self.max_force)
        return {
            "success": ok,
            "inserted_depth": depth,
            "max_inserted_depth": float(max(self.max_depth, depth)),
            "lateral_error": lateral,
            "peak_force": float(self.peak_force),
        }
