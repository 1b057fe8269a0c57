"""Scripted expert demonstrations (the labels of the sample data): the machinery every task's expert uses.

A task's expert (its unit's ``expert``, :class:`ptcore.sim.task.SimTask`) turns a scene
(``scene_params``) into end-effector labels at ``rate_hz``: tcp position, orientation (xyzw), linear
and angular velocity, translational stiffness and damping (3x3) and, with a gripper, its command.
Motions are built at 1 kHz from minimum-jerk segments (:class:`MotionBuilder`) and sampled;
velocities are central differences of the dense motion (exact to ~1e-6). Tool conventions follow
ptcore.sim.panda: the tcp's z axis is the tool's approach axis.

Stiffness: ``k_iso`` isotropic plus ``k_along`` along the direction of motion (weight grows with
speed), and in contact (cleaning) ``k_normal`` along the surface normal; damping D = 2 sqrt(K)
(critical damping of a unit mass).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ptcore.sim import scenes
from ptcore.sim.task import UnitTable, sim_task

DENSE_HZ = 1000
K_ISO, K_ALONG, K_NORMAL, V_REF = 400.0, 1000.0, 150.0, 0.05
HOME = np.array([0.35, 0.0, 0.40])
TOOL_DOWN = Rotation.from_euler("x", np.pi)  # tool z = -world z, tool x = world x


@dataclass
class Labels:
    """Expert labels sampled at ``rate_hz``; arrays (M, ...) as in :class:`ptcore.episodes.Episode`."""

    stamps: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray
    velocities: np.ndarray
    angular_velocities: np.ndarray
    stiffness: np.ndarray
    damping: np.ndarray
    gripper: np.ndarray | None
    phases: list = field(default_factory=list)  # [{"name", "start", "end"}] seconds
    info: dict = field(default_factory=dict)


def min_jerk(s):
    s = np.clip(s, 0.0, 1.0)
    return s**3 * (10 - 15 * s + 6 * s**2)


class MotionBuilder:
    """Piecewise minimum-jerk motion at DENSE_HZ: positions, rotations, gripper, contact weight."""

    def __init__(self, p0, R0: Rotation, gripper: float | None = None):
        self.p = [np.asarray(p0, float)[None]]
        self.R = [R0.as_quat()[None]]
        self.g = [np.array([np.nan if gripper is None else gripper])]
        self.c = [np.zeros(1)]
        self.n = [np.array([[0.0, 0.0, 1.0]])]
        self.phases = []
        self.t = 0.0

    @property
    def last(self):
        return self.p[-1][-1], Rotation.from_quat(self.R[-1][-1]), self.g[-1][-1], self.c[-1][-1], self.n[-1][-1]

    def move(
        self, name: str, duration: float, p1=None, R1: Rotation | None = None, gripper=None, contact=None, normal=None
    ):
        p0, R0, g0, c0, n0 = self.last
        p1 = p0 if p1 is None else np.asarray(p1, float)
        R1 = R0 if R1 is None else R1
        g1 = g0 if gripper is None else gripper
        c1 = c0 if contact is None else contact
        n1 = n0 if normal is None else np.asarray(normal, float)
        k = int(round(duration * DENSE_HZ))
        s = min_jerk(np.arange(1, k + 1) / k)[:, None]
        rel = (R0.inv() * R1).as_rotvec()
        self.p.append(p0 + (p1 - p0) * s)
        self.R.append((R0 * Rotation.from_rotvec(s * rel)).as_quat())
        self.g.append(g0 + (g1 - g0) * s[:, 0])
        self.c.append(c0 + (c1 - c0) * s[:, 0])
        n = n0 + (n1 - n0) * s
        self.n.append(n / np.linalg.norm(n, axis=1, keepdims=True))
        self.phases.append({"name": name, "start": round(self.t, 6), "end": round(self.t + k / DENSE_HZ, 6)})
        self.t += k / DENSE_HZ

    def path(self, name: str, duration: float, points: np.ndarray, rotations: Rotation, contact=None, normals=None):
        """Follow dense ``points`` (P, 3) with ``rotations`` (P) under one minimum-jerk timing in arc length."""
        points = np.asarray(points, float)
        seg = np.linalg.norm(np.diff(points, axis=0), axis=1)
        arc = np.r_[0.0, np.cumsum(seg)]
        k = int(round(duration * DENSE_HZ))
        sigma = arc[-1] * min_jerk(np.arange(1, k + 1) / k)
        P = np.column_stack([np.interp(sigma, arc, points[:, j]) for j in range(3)])
        R = Slerp(arc, rotations)(sigma)
        _, _, g0, c0, n0 = self.last
        self.p.append(P)
        self.R.append(R.as_quat())
        self.g.append(np.full(k, g0))
        self.c.append(np.full(k, c0 if contact is None else contact))
        if normals is None:
            self.n.append(np.tile(n0, (k, 1)))
        else:
            self.n.append(np.column_stack([np.interp(sigma, arc, normals[:, j]) for j in range(3)]))
        self.phases.append({"name": name, "start": round(self.t, 6), "end": round(self.t + k / DENSE_HZ, 6)})
        self.t += k / DENSE_HZ

    def labels(self, rate_hz: float, t0: float, has_gripper: bool, info: dict) -> Labels:
        p = np.concatenate(self.p)
        q = np.concatenate(self.R)
        q = _continuous(q)
        g = np.concatenate(self.g)
        c = np.concatenate(self.c)
        n = np.concatenate(self.n)
        dt = 1.0 / DENSE_HZ
        v = np.gradient(p, dt, axis=0)
        R = Rotation.from_quat(q)
        i0 = np.r_[0, np.arange(len(q) - 2), len(q) - 2]
        i1 = np.r_[1, np.arange(2, len(q)), len(q) - 1]
        w = (R[i1] * R[i0].inv()).as_rotvec() / ((i1 - i0) * dt)[:, None]
        step = DENSE_HZ / rate_hz
        if abs(step - round(step)) > 1e-9:
            raise ValueError(f"rate_hz must divide {DENSE_HZ}, got {rate_hz}")
        idx = np.arange(0, len(p), int(round(step)))
        K = stiffness_profile(v[idx], c[idx], n[idx])
        return Labels(
            stamps=np.round((t0 + idx * dt) * 1e9) / 1e9,  # whole nanoseconds, as stored in MCAP
            positions=p[idx],
            orientations=q[idx],
            velocities=v[idx],
            angular_velocities=w[idx],
            stiffness=K,
            damping=critical_damping(K),
            gripper=g[idx] if has_gripper else None,
            phases=[{**ph, "start": round(ph["start"] + t0, 6), "end": round(ph["end"] + t0, 6)} for ph in self.phases],
            info=info,
        )


def _continuous(q: np.ndarray) -> np.ndarray:
    """Flip quaternion signs so consecutive ones lie in the same hemisphere (and w >= 0 at the start)."""
    q = q.copy()
    if q[0, 3] < 0:
        q[0] = -q[0]
    for i in range(1, len(q)):
        if np.dot(q[i], q[i - 1]) < 0:
            q[i] = -q[i]
    return q


def stiffness_profile(v: np.ndarray, contact: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """(M, 3, 3) stiffness: k_iso I + (k_along - k_iso) w u u^T, softened to k_normal along n in contact."""
    speed = np.linalg.norm(v, axis=1)
    u = np.where(speed[:, None] > 1e-9, v / np.maximum(speed, 1e-12)[:, None], 0.0)
    w = np.clip(speed / V_REF, 0.0, 1.0)
    eye = np.eye(3)
    K = K_ISO * eye + (K_ALONG - K_ISO) * w[:, None, None] * u[:, :, None] * u[:, None, :]
    nn = normals[:, :, None] * normals[:, None, :]
    Pt = eye - nn
    K_contact = Pt @ K @ Pt + K_NORMAL * nn
    c = contact[:, None, None]
    K = (1 - c) * K + c * K_contact
    return 0.5 * (K + np.transpose(K, (0, 2, 1)))


def critical_damping(K: np.ndarray, mass: float = 1.0) -> np.ndarray:
    """D = 2 sqrt(mass K) per sample (matrix square root of the SPD stiffness)."""
    lam, Q = np.linalg.eigh(K)
    return 2.0 * np.sqrt(mass) * (Q * np.sqrt(np.clip(lam, 0.0, None))[:, None, :]) @ np.transpose(Q, (0, 2, 1))


def gripper_rotation(yaw_deg: float) -> Rotation:
    """Tool z down, tool x at ``yaw_deg`` about +z (fingers close along tool y)."""
    return Rotation.from_euler("z", np.deg2rad(yaw_deg)) * TOOL_DOWN


def nearest_equivalent(angle: float, reference: float, period: float) -> float:
    """``angle`` + k ``period`` closest to ``reference`` (a square box looks the same every 90 deg)."""
    return float(angle - period * np.round((angle - reference) / period))


EXPERTS = UnitTable("expert")  # task name -> its expert (a view of the registered units)


def demonstrate(task, scene_params: dict | None = None, rate_hz: float = 20.0, t0: float = 0.1) -> Labels:
    """The expert labels of ``task`` (a registered name or a unit) in the scene ``scene_params``."""
    unit = sim_task(task)
    return unit.expert(scenes.resolve_scene_params(unit, scene_params), rate_hz=rate_hz, t0=t0)
