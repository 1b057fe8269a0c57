"""Cleaning's scene: a height-field surface (:mod:`ptcore.sim.scenes`' surface functions) on the table, no
tags (its keypoints are a grid on the observed point cloud); :func:`pose` shapes and places it."""

from __future__ import annotations

import numpy as np

from ptcore.sim.scenes import (
    surface_grid,
    surface_height,
    surface_height_local,
    surface_normal,
    surface_to_base,
    yaw_quat_wxyz,
)

TAG_IDS: dict = {}
CAMERA = {"position": [1.08, 0.0, 0.72], "target": [0.55, 0.0, 0.03]}
DEFAULTS = {
    "surface": {
        "center": [0.55, 0.0],
        "yaw_deg": 0.0,
        "size": [0.36, 0.28],  # footprint along the surface's local u (x) and v (y), m
        "height": 0.04,  # height above the table at the centre, m
        "slope_deg": [0.0, 0.0],  # inclination along u and along v (z rises by tan(angle) per m)
        "curvature": 0.0,  # height of a cylindrical bulge along u: c (1 - (u / (lx/2))^2)
        "bumps": [],  # [[u, v, amplitude, sigma], ...] Gaussian bumps, m
        "resolution": 0.005,  # height-field grid spacing, m
    },
}


def pose(spec, p: dict) -> None:
    s = p["surface"]
    U, V, H = surface_grid(s)
    hmin, hmax = float(H.min()), float(H.max())
    if hmin < 0.005:
        raise ValueError(f"scene_params: surface dips to {hmin:.4f} m, below the table (needs >= 0.005)")
    hf = spec.hfield("surface")
    hf.nrow, hf.ncol = H.shape
    span = max(hmax - hmin, 1e-4)
    hf.size = np.array([s["size"][0] / 2, s["size"][1] / 2, span, hmin])
    hf.userdata = ((H - hmin) / span).ravel().tolist()
    body = spec.body("surface")
    body.pos = np.array([s["center"][0], s["center"][1], hmin])
    body.quat = yaw_quat_wxyz(s["yaw_deg"])
    spec.site("surface_center").pos = np.array([0.0, 0.0, float(surface_height_local(s, 0.0, 0.0)) - hmin])


def truth(model, data, p: dict, out: dict) -> None:
    s = p["surface"]
    lu, lv = s["size"][0] / 2, s["size"][1] / 2
    uu, vv = np.meshgrid(np.linspace(-0.8 * lu, 0.8 * lu, 5), np.linspace(-0.8 * lv, 0.8 * lv, 5))
    x, y = surface_to_base(s, uu.ravel(), vv.ravel())
    z = surface_height(s, x, y)
    cx, cy = surface_to_base(s, 0.0, 0.0)
    out["surface"] = {
        "params": s,
        "height_function": "z = height + tan(slope_u) u + tan(slope_v) v + curvature (1 - (u / (lu/2))^2) "
        "+ sum amp exp(-((u-bu)^2 + (v-bv)^2) / (2 sigma^2)), (u, v) = surface coordinates "
        "(yaw_deg about z at center); ptcore.sim.scenes.surface_height",
        "samples": np.column_stack([x, y, z]).tolist(),
        "center": [float(cx), float(cy), float(surface_height(s, cx, cy))],
        "normal_at_center": surface_normal(s, cx, cy).tolist(),
    }
