"""Synthetic camera images of tag36h11 markers with exact, known poses (for tests and benchmarks).

Each output pixel's ray is undistorted and intersected with the tag plane (ray casting, so lens
distortion and perspective are exact); the marker texture is sampled there. Supersampling by
``oversample`` and area averaging give realistic anti-aliased edges.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

__all__ = ["render_tags", "pose_matrix", "default_K"]


def default_K(width: int = 640, height: int = 480, fov_deg: float = 60.0) -> np.ndarray:
    f = 0.5 * height / np.tan(np.radians(fov_deg) / 2)
    return np.array([[f, 0.0, (width - 1) / 2], [0.0, f, (height - 1) / 2], [0.0, 0.0, 1.0]])


def pose_matrix(rotvec=(0.0, 0.0, 0.0), translation=(0.0, 0.0, 0.5)) -> np.ndarray:
    """(4, 4) transform from a rotation vector (rad) and a translation."""
    T = np.eye(4)
    T[:3, :3] = Rotation.from_rotvec(rotvec).as_matrix()
    T[:3, 3] = translation
    return T


def _marker_texture(tag_id: int, pixels_per_bit: int) -> np.ndarray:
    # heavy, imported on first use: OpenCV
    import cv2

    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    return cv2.aruco.generateImageMarker(d, int(tag_id), 8 * pixels_per_bit, borderBits=1)


def render_tags(
    tags: dict,
    K: np.ndarray,
    size: tuple[int, int] = (480, 640),
    distortion: np.ndarray | None = None,
    oversample: int = 3,
    background: int = 200,
    white_margin: float = 0.25,
) -> np.ndarray:
    """Render markers into an (H, W, 3) uint8 RGB image.

    tags: ``{tag_id: (T_camera_tag (4, 4), side metres)}``; the tag frame is OpenCV's (x right,
    y up on the printed marker, z out of its face), ``side`` is the black square's edge. Each tag
    sits on a white card extending ``white_margin * side`` beyond the black square.
    """
    # heavy, imported on first use: OpenCV
    import cv2

    H, W = size
    s = int(oversample)
    image = np.full((H * s, W * s), float(background))
    depth = np.full((H * s, W * s), np.inf)
    dist = np.zeros(5) if distortion is None else np.asarray(distortion, float)
    for tag_id, (T, side) in tags.items():
        T = np.asarray(T, float)
        R, t = T[:3, :3], T[:3, 3]
        half = 0.5 + white_margin
        card = np.array([[-1, 1, 0], [1, 1, 0], [1, -1, 0], [-1, -1, 0]], float) * half * side
        if np.any(card @ R.T[:, 2] + t[2] <= 0):
            continue
        box, _ = cv2.projectPoints(card, cv2.Rodrigues(R)[0], t, K, dist)
        box = box.reshape(-1, 2)
        u0, v0 = np.floor(box.min(axis=0)).astype(int) - 3
        u1, v1 = np.ceil(box.max(axis=0)).astype(int) + 3
        u0, v0, u1, v1 = max(u0, 0), max(v0, 0), min(u1, W - 1), min(v1, H - 1)
        if u1 < u0 or v1 < v0:
            continue
        # only the supersamples of the card's bounding box are ray cast
        vs, us = np.mgrid[v0 * s : (v1 + 1) * s, u0 * s : (u1 + 1) * s].astype(np.float64)
        uv = np.column_stack([(us.ravel() + 0.5) / s - 0.5, (vs.ravel() + 0.5) / s - 0.5])
        if distortion is None:
            rays = np.column_stack([(uv[:, 0] - K[0, 2]) / K[0, 0], (uv[:, 1] - K[1, 2]) / K[1, 1], np.ones(len(uv))])
        else:
            xy = cv2.undistortPoints(
                uv.reshape(-1, 1, 2),
                K,
                dist,
                None,
                None,
                None,
                (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 50, 1e-12),
            ).reshape(-1, 2)
            rays = np.column_stack([xy, np.ones(len(xy))])
        n = R[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            lam = (t @ n) / (rays @ n)
        local = (rays * lam[:, None] - t) @ R  # coordinates in the tag frame
        x, y = local[:, 0] / side, local[:, 1] / side
        sub_depth = depth[v0 * s : (v1 + 1) * s, u0 * s : (u1 + 1) * s].ravel()
        hit = (lam > 0) & (np.abs(x) <= half) & (np.abs(y) <= half) & (lam < sub_depth)
        tex = _marker_texture(tag_id, 16).astype(np.float64)
        S = tex.shape[0]
        col = (x + 0.5) * S - 0.5
        row = (0.5 - y) * S - 0.5
        inside = hit & (col >= -0.5) & (col <= S - 0.5) & (row >= -0.5) & (row <= S - 0.5)
        vals = np.full(len(x), 255.0)
        vals[inside] = tex[
            np.clip(np.round(row[inside]).astype(int), 0, S - 1), np.clip(np.round(col[inside]).astype(int), 0, S - 1)
        ]
        sub_img = image[v0 * s : (v1 + 1) * s, u0 * s : (u1 + 1) * s].ravel()
        sub_img[hit] = vals[hit]
        sub_depth[hit] = lam[hit]
        image[v0 * s : (v1 + 1) * s, u0 * s : (u1 + 1) * s] = sub_img.reshape(vs.shape)
        depth[v0 * s : (v1 + 1) * s, u0 * s : (u1 + 1) * s] = sub_depth.reshape(vs.shape)
    img = image.astype(np.float32)
    if s > 1:
        img = cv2.resize(img, (W, H), interpolation=cv2.INTER_AREA)
    img = np.clip(np.round(img), 0, 255).astype(np.uint8)
    return np.repeat(img[:, :, None], 3, axis=2)
