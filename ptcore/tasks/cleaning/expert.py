"""Cleaning's expert (wiper): the tcp on the surface (the sponge presses itself), tool z along -normal."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.sim import scenes
from ptcore.sim.experts import HOME, TOOL_DOWN, Labels, MotionBuilder

UNIT_NAME = "cleaning"


def demonstrate(scene_params: dict | None = None, rate_hz: float = 20.0, t0: float = 0.1, strokes: int = 6) -> Labels:
    """Approach, wipe a zig-zag in contact over most of the surface with the tool along -normal, retreat."""
    p = scenes.resolve_scene_params(UNIT_NAME, scene_params)
    s = p["surface"]
    lu, lv = s["size"][0] / 2, s["size"][1] / 2
    us = np.linspace(-(lu - 0.05), lu - 0.05, strokes)
    v_end = lv - 0.04

    def surf(u, v):
        x, y = scenes.surface_to_base(s, u, v)
        z = float(scenes.surface_height(s, x, y))
        n = scenes.surface_normal(s, x, y)
        return np.array([float(x), float(y), z]), n

    def tool_rotation(n):
        # tool z = -n, tool x = surface u direction projected orthogonal to n
        yaw = np.deg2rad(s["yaw_deg"])
        xdir = np.array([np.cos(yaw), np.sin(yaw), 0.0])
        z = -np.asarray(n)
        x = xdir - np.dot(xdir, z) * z
        x /= np.linalg.norm(x)
        return Rotation.from_matrix(np.column_stack([x, np.cross(z, x), z]))

    start, n_start = surf(us[0], -v_end)
    b = MotionBuilder(HOME, TOOL_DOWN)
    b.move("approach", 1.5, start + 0.10 * n_start, tool_rotation(n_start), normal=n_start)
    b.move("contact", 1.0, start, contact=1.0)
    for i, u in enumerate(us):
        v0, v1 = (-v_end, v_end) if i % 2 == 0 else (v_end, -v_end)
        vv = np.linspace(v0, v1, 60)
        pts, nrm = zip(*(surf(u, v) for v in vv), strict=False)
        pts, nrm = np.array(pts), np.array(nrm)
        rots = Rotation.concatenate([tool_rotation(n) for n in nrm])
        b.path(f"wipe_{i}", 1.2, pts, rots, contact=1.0, normals=nrm)
        if i + 1 < len(us):
            uu = np.linspace(u, us[i + 1], 12)
            pts, nrm = zip(*(surf(x, v1) for x in uu), strict=False)
            pts, nrm = np.array(pts), np.array(nrm)
            rots = Rotation.concatenate([tool_rotation(n) for n in nrm])
            b.path(f"step_{i}", 0.5, pts, rots, contact=1.0, normals=nrm)
    end, n_end = b.last[0], b.last[4]
    b.move("lift", 1.0, end + 0.10 * n_end, contact=0.0)
    b.move("retreat", 1.0, end + 0.10 * n_end + np.array([0.0, 0.0, 0.05]))
    return b.labels(
        rate_hz,
        t0,
        False,
        {"tool": "wiper", "strokes": strokes, "contact": "tcp on the surface; the wiper's sponge presses ~5 mm"},
    )
