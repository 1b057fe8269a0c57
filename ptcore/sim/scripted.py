"""Scripted demonstrations on the task scenes' default layouts (stand-ins for kinesthetic ones).

Used by the sim tests and as a fallback when no sample dataset is present: minimum-jerk segments
between waypoints, with pauses for the gripper. Returns plain label arrays.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

DOWN = np.array([1.0, 0.0, 0.0, 0.0])  # xyzw: tool z pointing down, tool x along base x


def min_jerk(waypoints, durations, pauses=None, rate: float = 100.0):
    """Positions (M, 3), stamps (M,), segment index (M,) through waypoints (W, 3)."""
    W = np.asarray(waypoints, dtype=np.float64)
    pauses = pauses or [0.0] * len(durations)
    P, T, seg = [W[:1]], [np.zeros(1)], [np.zeros(1, int)]
    t0 = 0.0
    for k, (d, p) in enumerate(zip(durations, pauses, strict=False)):
        n = max(2, int(round(d * rate)))
        tau = np.linspace(0, 1, n + 1)[1:]
        s = 10 * tau**3 - 15 * tau**4 + 6 * tau**5
        P.append(W[k] + (W[k + 1] - W[k]) * s[:, None])
        T.append(t0 + tau * d)
        seg.append(np.full(n, k))
        t0 += d
        if p > 0:
            m = int(round(p * rate))
            P.append(np.repeat(W[k + 1][None], m, 0))
            T.append(t0 + np.arange(1, m + 1) / rate)
            seg.append(np.full(m, k))
            t0 += p
    return np.concatenate(P), np.concatenate(T), np.concatenate(seg)


def _labels(P, t, quat, K, gripper=None):
    V = np.gradient(P, t, axis=0)
    M = len(P)
    Kd = np.broadcast_to(np.diag(K), (M, 3, 3)).copy()
    Dd = np.broadcast_to(np.diag(2.0 * np.sqrt(np.asarray(K) * 2.0)), (M, 3, 3)).copy()
    q = np.broadcast_to(np.asarray(quat, dtype=np.float64), (M, 4)).copy()
    out = dict(positions=P, velocities=V, stamps=t, orientations=q, stiffness=Kd, damping=Dd)
    if gripper is not None:
        out["gripper"] = gripper
    return out


def reshelving_demo(box=(0.45, -0.18, 0.04), slot=(0.55, 0.2, 0.15), box_half=0.04, rate: float = 100.0) -> dict:
    box, slot = np.asarray(box, float), np.asarray(slot, float)
    grasp_z = box[2] + 0.01
    place = slot + np.array([0.0, 0.0, box_half + 0.01 + 0.003])
    W = [
        box + [0, 0, 0.2],
        [box[0], box[1], grasp_z],
        box + [0, 0, 0.25],
        place + [0, 0, 0.15],
        place,
        place + [0, 0, 0.15],
    ]
    W[0][2] = box[2] + 0.2
    P, t, seg = min_jerk(W, [2.0, 1.5, 2.5, 1.5, 1.5], pauses=[0.8, 0.0, 0.0, 0.8, 0.0], rate=rate)
    closed = (seg >= 1) & ~((seg == 3) & (t > t[seg == 3][-1] - 0.4)) & (seg <= 3)
    gripper = np.where(closed, 0.0, 0.08)
    # close during the pause at the grasp: the first pause sample onwards
    return _labels(P, t, DOWN, (800.0, 800.0, 800.0), gripper)


def cleaning_demo(center=(0.55, 0.0, 0.01), half=(0.15, 0.11), strokes: int = 5, rate: float = 100.0) -> dict:
    """A boustrophedon over a flat patch with the tool pressing on it (tcp on the surface)."""
    c = np.asarray(center, float)
    ys = np.linspace(-half[1], half[1], strokes)
    W = [c + [-half[0], ys[0], 0.1]]
    for k, y in enumerate(ys):
        x0, x1 = (-half[0], half[0]) if k % 2 == 0 else (half[0], -half[0])
        W.append(c + [x0, y, 0.0])
        W.append(c + [x1, y, 0.0])
    W.append(W[-1] + np.array([0, 0, 0.1]))
    durs = [1.5] + [2.5 if k % 2 == 0 else 0.8 for k in range(len(W) - 3)] + [1.0]
    P, t, _ = min_jerk(W, durs, rate=rate)
    return _labels(P, t, DOWN, (600.0, 600.0, 600.0))


def _heading_quat(d) -> np.ndarray:
    """xyzw of the tool frame with z down and x along the horizontal direction d."""
    d = np.array([d[0], d[1], 0.0]) / np.linalg.norm(d[:2])
    z = np.array([0.0, 0.0, -1.0])
    return Rotation.from_matrix(np.column_stack([d, np.cross(z, d), z])).as_quat()


def dressing_demo(
    hand_tip, wrist, elbow, shoulder, lead_in: float = 0.08, speed: float = 0.06, rate: float = 100.0
) -> dict:
    """The ring centre along the arm axis from beyond the hand tip to the shoulder, tool x along
    the arm (towards the shoulder), tool z down."""
    K = [np.asarray(p, float) for p in (hand_tip, wrist, elbow, shoulder)]
    d0 = (K[0] - K[1]) / np.linalg.norm(K[0] - K[1])
    W = [K[0] + lead_in * d0] + K
    durs = [max(1.0, np.linalg.norm(W[k + 1] - W[k]) / speed) for k in range(len(W) - 1)]
    P, t, seg = min_jerk(W, durs, pauses=[0.0] * (len(W) - 2) + [0.5], rate=rate)
    # heading: the arm direction of the current segment, blended at the joints
    dirs = np.array([W[k + 1] - W[k] for k in range(len(W) - 1)])

    keys = Rotation.from_quat(np.array([_heading_quat(d) for d in dirs]))
    mids = np.array([t[seg == k].mean() for k in range(len(dirs))])
    q = Slerp(mids, keys)(np.clip(t, mids[0], mids[-1])).as_quat()
    lab = _labels(P, t, q[0], (600.0, 600.0, 600.0))
    lab["orientations"] = q
    return lab
