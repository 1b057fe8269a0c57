"""Peg insertion's expert: the peg (held in the Franka Hand, its axis the tool z) is brought over the hole
along the hole's axis, lowered into it to :data:`INSERT_DEPTH` and held there; tool z along -axis, tool
x along the board's x. The gripper label is the finger opening that holds the peg (constant)."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.sim import scenes
from ptcore.sim.experts import HOME, TOOL_DOWN, Labels, MotionBuilder
from ptcore.tasks.peg_insertion.peg import PEG_RADIUS, PEG_TIP
from ptcore.tasks.peg_insertion.scene import board_rotation

UNIT_NAME = "peg_insertion"
INSERT_DEPTH = 0.025  # m: the peg tip below the hole's mouth at the end (the hole is 35 mm deep)
ABOVE = 0.04  # m: the tip over the mouth, on the axis, before the insertion


def insertion_rotation(board: dict) -> Rotation:
    """Tool z along -axis (into the hole), tool x along the board's x."""
    return board_rotation(board) * Rotation.from_euler("x", np.pi)


def demonstrate(scene_params: dict | None = None, rate_hz: float = 20.0, t0: float = 0.1) -> Labels:
    """Approach over the hole, align on its axis, insert, hold."""
    p = scenes.resolve_scene_params(UNIT_NAME, scene_params)
    R = insertion_rotation(p["board"])
    mouth = np.asarray(p["board"]["position"], dtype=float)
    axis = board_rotation(p["board"]).apply([0.0, 0.0, 1.0])

    def tcp_at(tip_height: float) -> np.ndarray:  # the tcp when the tip is tip_height over the mouth, on the axis
        return mouth + (tip_height + PEG_TIP) * axis

    b = MotionBuilder(HOME, TOOL_DOWN, gripper=2 * PEG_RADIUS)
    b.move("approach", 2.5, tcp_at(ABOVE + 0.06), R)
    b.move("align", 1.5, tcp_at(ABOVE))
    b.move("insert", 2.5, tcp_at(-INSERT_DEPTH))
    b.move("hold", 1.0)
    info = {
        "tool": "gripper",
        "holds": "a 20 mm peg (capsule) in the hand, its tip 60 mm beyond the tcp along tool z",
        "insert_depth": INSERT_DEPTH,
        "gripper_semantics": "commanded finger opening in m: the peg's diameter (held throughout)",
    }
    return b.labels(rate_hz, t0, True, info)
