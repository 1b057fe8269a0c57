"""The peg the hand holds: a capsule on the hand's flange between the fingers, its axis the tool z."""

from __future__ import annotations

import mujoco
import numpy as np

from ptcore.sim.panda import HAND_TCP, ROBOT_GROUP

PEG_RADIUS = 0.01  # m
PEG_BEYOND = 0.05  # m: the capsule's lower end centre beyond the tcp along tool z
PEG_BACK = 0.03  # m: its upper end centre short of the tcp (between the fingers)
PEG_TIP = PEG_BEYOND + PEG_RADIUS  # m: the tip beyond the tcp


def attach_peg(spec, prefix: str) -> None:
    """Add the peg (geom ``{prefix}peg``) to the attached robot's flange: rigid, in the robot's collision
    group (it touches the scene, not the fingers)."""
    flange = spec.body(f"{prefix}flange")
    if flange is None:
        raise ValueError(f"peg: the robot has no flange body {prefix}flange")
    g = flange.add_geom()
    g.name = f"{prefix}peg"
    g.type = mujoco.mjtGeom.mjGEOM_CAPSULE
    g.fromto = np.array([0.0, 0.0, HAND_TCP - PEG_BACK, 0.0, 0.0, HAND_TCP + PEG_BEYOND])
    g.size = np.array([PEG_RADIUS, 0.0, 0.0])
    g.rgba = np.array([0.85, 0.55, 0.15, 1.0])
    g.friction = np.array([0.4, 0.005, 0.0001])
    g.contype, g.conaffinity, g.mass = ROBOT_GROUP, 0, 0.0
    g.condim = 3
