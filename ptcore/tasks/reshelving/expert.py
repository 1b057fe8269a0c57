"""Reshelving's expert (Franka Hand): tool z down, fingers close along the tool y axis; gripper label =
commanded opening in m (0.08 open, 0.0 close: the hand stops on the box)."""

from __future__ import annotations

from ptcore.sim import scenes
from ptcore.sim.experts import HOME, TOOL_DOWN, Labels, MotionBuilder, gripper_rotation, nearest_equivalent

UNIT_NAME = "reshelving"


def demonstrate(scene_params: dict | None = None, rate_hz: float = 20.0, t0: float = 0.1) -> Labels:
    """Approach the box from above, grasp, lift, carry to the slot, place, release, retreat."""
    p = scenes.resolve_scene_params(UNIT_NAME, scene_params)
    box, shelf = p["box"], p["shelf"]
    bx, by = box["position"]
    bh = float(box["size"][2])
    grasp_depth = min(0.025, bh / 2)  # tcp below the box top
    sx, sy = shelf["position"]
    board = float(shelf["height"])
    carry_z = board + 0.04 + 0.03 + (bh - grasp_depth)  # box bottom 3 cm over the dividers
    yaw_box = nearest_equivalent(box["yaw_deg"], 0.0, 90.0)
    yaw_slot = nearest_equivalent(shelf["yaw_deg"], yaw_box, 180.0)
    R_pick, R_place = gripper_rotation(yaw_box), gripper_rotation(yaw_slot)
    z_grasp = bh - grasp_depth
    z_place = board + bh - grasp_depth
    b = MotionBuilder(HOME, TOOL_DOWN, gripper=0.08)
    b.move("approach", 2.0, [bx, by, bh + 0.12], R_pick)
    b.move("descend", 1.2, [bx, by, z_grasp])
    b.move("grasp", 0.8, gripper=0.0)
    b.move("lift", 1.2, [bx, by, carry_z])
    b.move("carry", 2.5, [sx, sy, carry_z], R_place)
    b.move("place", 1.4, [sx, sy, z_place])
    b.move("release", 0.8, gripper=0.08)
    b.move("retreat", 1.2, [sx, sy, z_place + 0.12])
    info = {
        "tool": "gripper",
        "grasp_depth_below_top": grasp_depth,
        "gripper_semantics": "commanded finger opening in m: 0.08 open, 0.0 close (the hand stops on the box)",
    }
    return b.labels(rate_hz, t0, True, info)
