"""Camera geometry shared by the extractors: validation, back-projection, frame changes."""

from __future__ import annotations

import numpy as np

__all__ = ["check_calibration", "check_transform", "pixels_to_rays", "backproject", "depth_to_points", "transform"]


def check_calibration(K, distortion=None) -> tuple[np.ndarray, np.ndarray | None]:
    """Validate intrinsics ``K`` (3, 3) and plumb_bob ``distortion`` (k,) or None; return float64 copies."""
    if K is None:
        raise ValueError("no camera calibration (K)")
    K = np.asarray(K, dtype=np.float64)
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError(
            f"camera intrinsics K must be a finite (3, 3) matrix with positive focal lengths, got {K.tolist()}"
        )
    if distortion is not None:
        distortion = np.asarray(distortion, dtype=np.float64).ravel()
        if not np.all(np.isfinite(distortion)):
            raise ValueError("distortion coefficients contain NaN or inf")
        if not np.any(distortion):
            distortion = None
    return K, distortion


def check_transform(T, name: str = "T_base_camera") -> np.ndarray:
    """Validate a (4, 4) rigid transform (rotation orthonormal within 1e-4)."""
    if T is None:
        raise ValueError(f"no {name} (camera pose in base, from /tf)")
    T = np.asarray(T, dtype=np.float64)
    if T.shape != (4, 4) or not np.all(np.isfinite(T)):
        raise ValueError(f"{name} must be a finite (4, 4) matrix")
    R = T[:3, :3]
    if np.abs(R @ R.T - np.eye(3)).max() > 1e-4 or np.linalg.det(R) < 0:
        raise ValueError(f"{name} rotation is not orthonormal with det +1")
    return T


def pixels_to_rays(uv: np.ndarray, K: np.ndarray, distortion: np.ndarray | None = None) -> np.ndarray:
    """Pixel coordinates (n, 2) -> normalised camera rays (n, 3) with z = 1 (undistorted)."""
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    if distortion is None:
        xy = (uv - K[:2, 2]) / np.array([K[0, 0], K[1, 1]])
        xy[:, 0] -= K[0, 1] / K[1, 1] * xy[:, 1]  # skew (zero for every camera we know)
    else:
        # heavy, imported on first use: OpenCV
        import cv2

        # the default 5 iterations leave ~0.1 px for strong distortion
        xy = cv2.undistortPoints(
            uv.reshape(-1, 1, 2),
            K,
            distortion,
            None,
            None,
            None,
            (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
        ).reshape(-1, 2)
    return np.column_stack([xy, np.ones(len(xy))])


def backproject(uv: np.ndarray, z: np.ndarray, K: np.ndarray, distortion: np.ndarray | None = None) -> np.ndarray:
    """Pixels (n, 2) with depths along the optical axis (n,) -> points (n, 3) in the camera frame."""
    return pixels_to_rays(uv, K, distortion) * np.asarray(z, dtype=np.float64).reshape(-1, 1)


def transform(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) transform to points (n, 3)."""
    points = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    return points @ T[:3, :3].T + T[:3, 3]


def depth_to_points(depth: np.ndarray, K, distortion=None, T_base_camera=None, stride: int = 1) -> np.ndarray:
    """Back-project every valid depth pixel (finite, > 0) to a point (P, 3), in base when ``T_base_camera`` is given.

    ``stride`` keeps every ``stride``-th row and column (a cheap, even downsampling).
    """
    K, distortion = check_calibration(K, distortion)
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth image must be (H, W), got shape {depth.shape}")
    v, u = np.mgrid[0 : depth.shape[0] : stride, 0 : depth.shape[1] : stride]
    z = depth[v, u]
    ok = np.isfinite(z) & (z > 0)
    if not ok.any():
        raise ValueError("depth image has no valid reading (all zero or NaN)")
    pts = backproject(np.column_stack([u[ok], v[ok]]), z[ok], K, distortion)
    return transform(check_transform(T_base_camera), pts) if T_base_camera is not None else pts
