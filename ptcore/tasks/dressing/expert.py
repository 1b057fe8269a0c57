"""Dressing's expert (ring): the ring centre travels along the arm axis, tool x along the path (the arm
passes through the ring along tool x), tool z down."""

from __future__ import annotations

import numpy as np
from scipy.interpolate import make_interp_spline
from scipy.spatial.transform import Rotation

from ptcore.sim import scenes
from ptcore.sim.experts import TOOL_DOWN, Labels, MotionBuilder

UNIT_NAME = "dressing"


def dressing_path(scene_params: dict | None = None, beyond: float = 0.05, before_shoulder: float = 0.06, n: int = 400):
    """Dense ring-centre path along the arm axis: beyond the hand tip -> tip -> wrist -> elbow -> shoulder.

    Returns (points (n, 3), tangents (n, 3)); a cubic spline through the axis points (chord length).
    """
    gt = scenes.ground_truth(UNIT_NAME, scene_params)["arm"]
    S, E, W, T = (np.asarray(gt[k]) for k in ("shoulder", "elbow", "wrist", "hand_tip"))
    d_hand = (T - W) / np.linalg.norm(T - W)
    d_up = (E - S) / np.linalg.norm(E - S)
    pts = np.array([T + beyond * d_hand, T, W, E, S + before_shoulder * d_up])
    chord = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    spline = make_interp_spline(chord, pts, k=3, bc_type="natural")
    s = np.linspace(0.0, chord[-1], n)
    P = spline(s)
    D = spline.derivative()(s)
    return P, D / np.linalg.norm(D, axis=1, keepdims=True)


def demonstrate(scene_params: dict | None = None, rate_hz: float = 20.0, t0: float = 0.1, speed: float = 0.1) -> Labels:
    """Pull the sleeve (ring) from beyond the hand along hand -> wrist -> elbow -> shoulder."""
    P, D = dressing_path(scene_params)
    yaw = np.arctan2(D[:, 1], D[:, 0])
    R = Rotation.from_euler("z", np.unwrap(yaw)[:, None]) * TOOL_DOWN
    length = float(np.sum(np.linalg.norm(np.diff(P, axis=0), axis=1)))
    b = MotionBuilder(P[0], R[0])
    b.move("hold", 0.5)
    duration = round(max(4.0, 1.875 * length / speed), 1)  # min-jerk peak = 1.875 x mean speed; whole 0.1 s
    b.path("dress", duration, P, R)
    b.move("hold_end", 0.5)
    return b.labels(rate_hz, t0, False, {"tool": "ring", "path_length": round(length, 6)})
