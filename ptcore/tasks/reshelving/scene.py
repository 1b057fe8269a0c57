"""Reshelving's scene: a box on the table (tag 0 on its top) and a shelf with a slot (tag 1); ``scene.xml``
holds the default poses, :func:`pose` moves them from ``scene_params``."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.sim.scenes import site_pose, yaw_quat_wxyz

TAG_IDS = {"box": 0, "slot": 1}
CAMERA = {"position": [1.17, 0.05, 0.73], "target": [0.52, 0.05, 0.06]}
DEFAULTS = {
    "box": {"position": [0.45, -0.18], "yaw_deg": 0.0, "size": [0.07, 0.07, 0.08]},
    "shelf": {"position": [0.55, 0.2], "yaw_deg": 0.0, "height": 0.15},
}


def pose(spec, p: dict) -> None:
    box, shelf = p["box"], p["shelf"]
    sx, sy, sz = (float(v) / 2 for v in box["size"])
    body = spec.body("box")
    body.pos = np.array([box["position"][0], box["position"][1], sz])
    body.quat = yaw_quat_wxyz(box["yaw_deg"])
    spec.geom("box_geom").size = np.array([sx, sy, sz])
    spec.geom("tag_0").pos = np.array([0.0, 0.0, sz + 2e-4])
    spec.site("tag_0").pos = np.array([0.0, 0.0, sz + 2e-4])
    if min(sx, sy) * 2 < 0.07 - 1e-9:
        spec.mesh("tag_patch_box").scale = np.array([2 * min(sx, sy), 2 * min(sx, sy), 1.0])
    body = spec.body("shelf")
    body.pos = np.array([shelf["position"][0], shelf["position"][1], 0.0])
    body.quat = yaw_quat_wxyz(shelf["yaw_deg"])
    h = float(shelf["height"])
    spec.geom("shelf_board").pos = np.array([0.0, 0.0, h - 0.01])
    for k in range(4):
        g = spec.geom(f"shelf_post_{k}")
        g.pos = np.array([g.pos[0], g.pos[1], (h - 0.02) / 2])
        g.size = np.array([0.015, 0.015, (h - 0.02) / 2])
    for k in range(2):
        g = spec.geom(f"shelf_divider_{k}")
        g.pos = np.array([0.0, g.pos[1], h + 0.02])
    spec.geom("tag_1").pos = np.array([0.0, 0.0, h + 2e-4])
    spec.site("tag_1").pos = np.array([0.0, 0.0, h + 2e-4])
    spec.site("slot").pos = np.array([0.0, 0.0, h])


def truth(model, data, p: dict, out: dict) -> None:
    pos, quat, _ = site_pose(model, data, "slot")
    out["slot"] = {
        "position": pos.tolist(),
        "quaternion": quat.tolist(),
        "description": "centre of the slot on the shelf board top; the box is placed with its bottom centre here",
    }
    bid = model.body("box").id
    out["box"] = {
        "position": data.xpos[bid].tolist(),
        "quaternion": Rotation.from_matrix(data.xmat[bid].reshape(3, 3)).as_quat().tolist(),
        "size": list(map(float, p["box"]["size"])),
    }
