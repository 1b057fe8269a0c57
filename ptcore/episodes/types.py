"""The typed, in-memory form of an episode (what :func:`read_episode` returns)."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ptcore.types import Keypoints

__all__ = ["CameraFrame", "PointCloud", "Episode", "ROLES"]

ROLES = ("demonstration", "scene")


@dataclass
class CameraFrame:
    """One camera observation: ``/camera/color`` (+ matching ``/camera/depth``, ``/camera/calibration``, ``/tf``).

    stamp:         seconds
    color:         (H, W, 3) uint8 RGB, or None
    depth:         (H, W) float32 metres along the optical axis; 0 or NaN = no reading; or None
    K:             (3, 3) intrinsics, or None
    distortion:    (k,) plumb_bob coefficients, or None
    T_base_camera: (4, 4) pose of the camera optical frame (x right, y down, z forward) in base, or None
    """

    stamp: float
    color: np.ndarray | None = None
    depth: np.ndarray | None = None
    K: np.ndarray | None = None
    distortion: np.ndarray | None = None
    T_base_camera: np.ndarray | None = None
    frame_id: str = "camera"


@dataclass
class PointCloud:
    """A scene point cloud (``/scene/points``): points (P, 3) float64 metres in ``frame_id`` (base)."""

    stamp: float
    points: np.ndarray
    frame_id: str = "base"


_ARRAYS = {  # field -> trailing shape (M leading)
    "positions": (3,),
    "orientations": (4,),
    "velocities": (3,),
    "angular_velocities": (3,),
    "stiffness": (3, 3),
    "damping": (3, 3),
    "gripper": (),
    "position_std": (3,),
    "velocity_var": (3,),
}


@dataclass
class Episode:
    """One episode: labels of a demonstration (or transported demonstration) and/or scene observations.

    Label arrays share the leading length M of ``stamps`` (the ``/ee/pose`` time stamps):
    positions (M, 3) m in base; orientations (M, 4) unit quaternions x y z w; velocities (M, 3) m/s and
    angular_velocities (M, 3) rad/s (computed from poses and stamps when the log has no ``/ee/twist``;
    then ``metadata["velocities_computed"]`` is True); stiffness, damping (M, 3, 3); gripper (M,) m;
    position_std, velocity_var (M, 3) for transported episodes. Any of them may be None.
    ``metadata`` holds the free-form keys of the MCAP metadata record ``episode`` (JSON-decoded).
    """

    path: Path | None = None
    role: str = "demonstration"
    task: str = ""
    metadata: dict = field(default_factory=dict)
    stamps: np.ndarray | None = None
    positions: np.ndarray | None = None
    orientations: np.ndarray | None = None
    velocities: np.ndarray | None = None
    angular_velocities: np.ndarray | None = None
    stiffness: np.ndarray | None = None
    damping: np.ndarray | None = None
    gripper: np.ndarray | None = None
    position_std: np.ndarray | None = None
    velocity_var: np.ndarray | None = None
    cameras: list[CameraFrame] = field(default_factory=list)
    point_clouds: list[PointCloud] = field(default_factory=list)
    keypoints: list[Keypoints] = field(default_factory=list)

    def __post_init__(self):
        if self.path is not None:
            self.path = Path(self.path)
        for name in ("stamps", *_ARRAYS):
            value = getattr(self, name)
            if value is not None:
                setattr(self, name, np.asarray(value, dtype=np.float64))
        self.metadata = dict(self.metadata or {})
        self.cameras = list(self.cameras or [])
        self.point_clouds = list(self.point_clouds or [])
        self.keypoints = list(self.keypoints or [])

    def __len__(self) -> int:
        return 0 if self.stamps is None else len(self.stamps)

    def validate(self, name: str | None = None) -> Episode:
        """Check shapes, finiteness and time order; raise a one-line ValueError naming the field."""
        where = name or (str(self.path) if self.path else "episode")
        if self.role not in ROLES:
            raise ValueError(f"{where}: role {self.role!r} is not one of {ROLES}")
        if self.stamps is None:
            for f in _ARRAYS:
                if getattr(self, f) is not None:
                    raise ValueError(f"{where}: {f} given without stamps")
            if self.role == "demonstration":
                raise ValueError(f"{where}: /ee/pose: a demonstration needs stamps and positions")
        else:
            s = self.stamps
            if s.ndim != 1:
                raise ValueError(f"{where}: stamps must be (M,), got shape {s.shape}")
            m = len(s)
            if not np.all(np.isfinite(s)) or (m and s[0] < 0):
                raise ValueError(f"{where}: stamps must be finite and >= 0")
            if m > 1 and np.any(np.diff(s) <= 0):
                i = int(np.argmax(np.diff(s) <= 0))
                raise ValueError(f"{where}: /ee/pose: non-monotonic time at index {i + 1} ({s[i]} -> {s[i + 1]} s)")
            if self.positions is None:
                raise ValueError(f"{where}: /ee/pose: stamps given without positions")
            for f, trailing in _ARRAYS.items():
                v = getattr(self, f)
                if v is None:
                    continue
                if v.shape != (m, *trailing):
                    raise ValueError(f"{where}: {f} must have shape {(m, *trailing)}, got {v.shape}")
                if not np.all(np.isfinite(v)):
                    i = int(np.argwhere(~np.isfinite(v.reshape(m, -1)))[0, 0])
                    raise ValueError(f"{where}: {f}: NaN or inf at index {i} (t={s[i]} s)")
            if self.orientations is not None:
                norms = np.linalg.norm(self.orientations, axis=1)
                if m and np.any(np.abs(norms - 1.0) > 1e-3):
                    i = int(np.argmax(np.abs(norms - 1.0)))
                    raise ValueError(f"{where}: orientations: quaternion at index {i} has norm {norms[i]:.6g}, not 1")
        if self.role == "scene" and not (self.cameras or self.point_clouds or self.keypoints):
            raise ValueError(
                f"{where}: a scene episode needs an observation (/camera/*, /scene/points or /scene/keypoints)"
            )
        for k, cam in enumerate(self.cameras):
            if cam.color is None and cam.depth is None:
                raise ValueError(f"{where}: cameras[{k}]: neither color nor depth")
            if cam.color is not None and (
                cam.color.ndim != 3 or cam.color.shape[2] != 3 or cam.color.dtype != np.uint8
            ):
                raise ValueError(
                    f"{where}: cameras[{k}].color must be (H, W, 3) uint8, got {cam.color.shape} {cam.color.dtype}"
                )
            if cam.depth is not None and cam.depth.ndim != 2:
                raise ValueError(f"{where}: cameras[{k}].depth must be (H, W), got {cam.depth.shape}")
            if cam.K is not None and (np.shape(cam.K) != (3, 3) or not np.all(np.isfinite(cam.K))):
                raise ValueError(f"{where}: cameras[{k}].K must be a finite (3, 3) matrix")
            if cam.T_base_camera is not None and (
                np.shape(cam.T_base_camera) != (4, 4) or not np.all(np.isfinite(cam.T_base_camera))
            ):
                raise ValueError(f"{where}: cameras[{k}].T_base_camera must be a finite (4, 4) matrix")
        for k, pc in enumerate(self.point_clouds):
            p = np.asarray(pc.points)
            if p.ndim != 2 or p.shape[1] != 3 or not np.all(np.isfinite(p)):
                raise ValueError(f"{where}: point_clouds[{k}].points must be finite (P, 3), got shape {p.shape}")
        for k, kp in enumerate(self.keypoints):
            if not np.all(np.isfinite(kp.points)):
                raise ValueError(f"{where}: keypoints[{k}]: NaN or inf in points")
        return self
