"""Dressing's scene: a mannequin arm (shoulder, elbow, wrist, hand; tags 10-13 at the segment ends);
:func:`pose` moves the shoulder, yaws the arm and flexes elbow and wrist from ``scene_params``."""

from __future__ import annotations

import numpy as np

from ptcore.sim.scenes import site_pose, yaw_quat_wxyz

TAG_IDS = {"shoulder": 10, "elbow": 11, "wrist": 12, "hand": 13}
CAMERA = {"position": [1.15, 0.0, 0.78], "target": [0.52, 0.02, 0.16]}
ARM_LENGTHS = {"upper_arm": 0.24, "forearm": 0.22, "hand": 0.142}  # shoulder-elbow, elbow-wrist, wrist-tip
DEFAULTS = {
    "shoulder": [0.5, 0.3, 0.2],
    "yaw_deg": -90.0,  # direction of the upper arm (shoulder -> elbow) about +z from +x
    "elbow_deg": 20.0,  # flexion of the forearm about +z relative to the upper arm
    "wrist_deg": 0.0,  # flexion of the hand about +z relative to the forearm
}


def pose(spec, p: dict) -> None:
    up = spec.body("upper_arm")
    up.pos = np.asarray(p["shoulder"], float)
    up.quat = yaw_quat_wxyz(p["yaw_deg"])
    spec.body("forearm").quat = yaw_quat_wxyz(p["elbow_deg"])
    spec.body("hand").quat = yaw_quat_wxyz(p["wrist_deg"])
    z = float(p["shoulder"][2])
    if z < 0.14:
        raise ValueError(f"scene_params: shoulder height {z} m leaves no room under the arm (>= 0.14)")
    spec.geom("torso_post").fromto = np.array([-0.13, 0.0, -z, -0.13, 0.0, -0.13])


def truth(model, data, p: dict, out: dict) -> None:
    out["arm"] = {name: site_pose(model, data, name)[0].tolist() for name in ("shoulder", "elbow", "wrist", "hand_tip")}
    out["arm"]["radii"] = {"upper_arm": 0.045, "forearm": 0.038, "hand": 0.032}
