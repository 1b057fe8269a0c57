"""Peg insertion's scene: a board with a chamfered square hole (``scene.xml``) on a stand, two tags on its
top either side of the hole; :func:`pose` moves, yaws and tilts it from ``scene_params``."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.sim.scenes import site_pose

TAG_IDS = {"board_left": 20, "board_right": 21}
CAMERA = {"position": [1.1, 0.0, 0.7], "target": [0.5, 0.0, 0.08]}
DEFAULTS = {
    "board": {
        "position": [0.5, 0.0, 0.08],  # the centre of the hole's mouth (base frame), m
        "yaw_deg": 0.0,  # about +z
        "tilt_deg": [0.0, 0.0],  # about the board's own x, then its y (the hole's axis leans by both)
    },
}
HOLE_HALF_WIDTH = 0.0115  # m: the square hole's half side (scene.xml)
HOLE_DEPTH = 0.035  # m: mouth to the floor plate
CHAMFER = 0.004  # m: the 45-degree chamfer round the mouth
BOARD_BOTTOM = 0.04  # m below the mouth (walls + floor plate)
BOARD_HALF = (0.10, 0.06)  # m: the board's half sides along its x and y


def board_rotation(board: dict) -> Rotation:
    """The board's orientation: yaw about +z of the tilts about its own x then y."""
    roll, pitch = (float(a) for a in board["tilt_deg"])
    return Rotation.from_euler("ZXY", [float(board["yaw_deg"]), roll, pitch], degrees=True)


def pose(spec, p: dict) -> None:
    board = p["board"]
    R = board_rotation(board)
    pos = np.asarray(board["position"], dtype=float)
    corners = np.array([[sx, sy, -BOARD_BOTTOM] for sx in (-1, 1) for sy in (-1, 1)]) * [*BOARD_HALF, 1.0]
    lowest = float((pos + R.apply(corners))[:, 2].min())
    if lowest < 0.005:
        raise ValueError(f"scene_params: the board dips to {lowest:.4f} m, below the table (needs >= 0.005)")
    body = spec.body("board")
    body.pos = pos
    q = R.as_quat()  # x, y, z, w
    body.quat = np.array([q[3], q[0], q[1], q[2]])
    under = pos + R.apply([0.0, 0.0, -BOARD_BOTTOM])
    spec.geom("stand").fromto = np.array([under[0], under[1], 0.0, under[0], under[1], under[2]])


def truth(model, data, p: dict, out: dict) -> None:
    pos, quat, R = site_pose(model, data, "hole")
    out["hole"] = {
        "position": pos.tolist(),
        "quaternion": quat.tolist(),
        "axis": R[:, 2].tolist(),
        "half_width": HOLE_HALF_WIDTH,
        "depth": HOLE_DEPTH,
        "chamfer": CHAMFER,
        "description": "centre of the hole's mouth; axis: out of the board along the hole",
    }
