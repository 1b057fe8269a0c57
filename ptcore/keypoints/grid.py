"""Gridded point cloud keypoints: crop, clean, smooth along the surface normal, resample on an ordered n x n grid.

The grid lives in the plane of the region of interest (ROI). Corners ``c0 c1 c2 c3`` of the ROI go
around it; node ``(i, j)`` (row i, column j, both 0..n-1) is the bilinear blend
``(1-u)(1-v) c0 + u(1-v) c1 + u v c2 + (1-u) v c3`` with ``u = j / (n-1)``, ``v = i / (n-1)``,
lifted along the plane normal to the smoothed surface; keypoint ``k = i * n + j`` (row-major, id
``k``). So ``c0 -> c1`` runs along a row and ``c0 -> c3`` along a column, as in the paper's recorded
20 x 20 surfaces (x fastest, then y).

Without an ROI the grid spans the cloud's minimum-area bounding rectangle in its principal
plane; its corners are ordered deterministically: ``c0 -> c1`` along the rectangle side closer to
the base x axis (pointing to +x), ``c0 -> c3`` along the normal x that side (normal pointing up,
away from the table side of the surface), so a scene and its moved copy get the same ordering.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np
import scipy.sparse as sp
from scipy.sparse.linalg import spsolve
from scipy.spatial import cKDTree

from ptcore.keypoints._episode import camera_frames, context, episode_name, point_cloud
from ptcore.keypoints._geometry import depth_to_points
from ptcore.types import Keypoints

__all__ = ["GridConfig", "GridResult", "grid_cloud", "default_roi", "extract_grid"]


@dataclass
class GridConfig:
    """Options of :func:`grid_cloud`.

    n:            nodes per side (n x n keypoints)
    roi:          (4, 3) ROI corners in base (order: see module docstring), or None for the default
    box:          ``(min_xyz, max_xyz)`` axis-aligned crop in base applied first, or None
    nb_neighbors, std_ratio: Open3D statistical outlier removal (``nb_neighbors=0`` turns it off)
    smoothing:    width of the Gaussian smoothing kernel in grid spacings (a local plane fit per node)
    min_support:  points needed within the kernel support for a node to be measured; else it is a hole
    max_hole_fraction: more holes than this fraction of the nodes is an error
    min_points:   fewer cloud points than this (after cropping) is an error; None = n * n
    cloud:        index of the ``/scene/points`` message to use, or ``"all"`` for all of them stacked
    axis:         ``"plane"``: grid in the ROI's (or cloud's) least-squares plane, heights along its
                  normal; ``"z"``: grid in base x-y, heights along base z (the paper's wording)
    """

    n: int = 20
    roi: np.ndarray | None = None
    box: tuple | None = None
    nb_neighbors: int = 20
    std_ratio: float = 2.0
    smoothing: float = 1.0
    min_support: int = 3
    max_hole_fraction: float = 0.5
    min_points: int | None = None
    cloud: int | str = 0
    axis: str = "plane"


@dataclass
class GridResult:
    """points (n*n, 3) row-major nodes; filled (n*n,) True where a hole was interpolated;
    corners (4, 3) ROI corners in the plane; normal (3,); support (n*n,) points per node kernel."""

    points: np.ndarray
    filled: np.ndarray
    corners: np.ndarray
    normal: np.ndarray
    support: np.ndarray
    n_points: int
    extra: dict = field(default_factory=dict)


def _check_points(points) -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3:
        raise ValueError(f"point cloud must be (P, 3), got shape {pts.shape}")
    bad = ~np.all(np.isfinite(pts), axis=1)
    if bad.any():
        raise ValueError(f"point cloud has {int(bad.sum())} point(s) with NaN or inf coordinates")
    return pts


def _plane(points: np.ndarray, axis: str = "plane") -> tuple[np.ndarray, np.ndarray]:
    """(centroid, unit normal) of the least-squares plane, normal oriented towards +z of base
    (``axis="z"``: the horizontal plane through the centroid, the paper's x-y grid with z heights)."""
    c = points.mean(axis=0)
    if axis == "z":
        return c, np.array([0.0, 0.0, 1.0])
    if axis != "plane":
        raise ValueError(f"axis must be 'plane' or 'z', got {axis!r}")
    _, s, vt = np.linalg.svd(points - c, full_matrices=False)
    if len(s) < 2 or s[1] < FLAT_RATIO * max(s[0], 1e-300):
        # float32 coordinates (an MCAP cloud) put a line's points ~1e-7 of its length apart: a
        # relative tolerance far above round-off, far below any surface patch's aspect ratio
        rms = s[:2] / np.sqrt(len(points)) if len(s) else np.zeros(2)
        raise ValueError(
            f"points are collinear or coincident (RMS spread {1000 * rms[0]:.3g} mm along their line, "
            f"{1000 * (rms[1] if len(rms) > 1 else 0.0):.3g} mm across it): no plane to grid on"
        )
    n = vt[2] if len(vt) > 2 else np.cross(vt[0], vt[1])
    if n[2] < 0:
        n = -n
    return c, n / np.linalg.norm(n)


FLAT_RATIO = 1e-3  # a spread across the line below this fraction of the spread along it: collinear


def _check_extent(quad: np.ndarray, what: str) -> None:
    """The grid's rectangle in its plane (4, 2) must have a width: a sliver collapses the grid."""
    sides = np.linalg.norm(quad - np.roll(quad, -1, axis=0), axis=1)
    longest = float(sides.max())
    if not longest > 0 or abs(_area(quad)) < FLAT_RATIO * longest**2:
        raise ValueError(
            f"{what} spans {1000 * longest:.3g} mm by {1000 * abs(_area(quad)) / max(longest, 1e-300):.3g} mm "
            "in its plane: a line, not a surface to grid"
        )


def _in_plane_axes(normal: np.ndarray, direction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e1 = direction - (direction @ normal) * normal
    if np.linalg.norm(e1) < 1e-9:
        raise ValueError("ROI edge c0 -> c1 is parallel to the plane normal")
    e1 /= np.linalg.norm(e1)
    return e1, np.cross(normal, e1)


def default_roi(points: np.ndarray, axis: str = "plane") -> np.ndarray:
    """(4, 3) corners of the cloud's minimum-area bounding rectangle in its principal plane (ordered, see module)."""
    # heavy, imported on first use: OpenCV
    import cv2

    pts = _check_points(points)
    c, a1, a2, q = _in_plane(pts, axis)
    box = cv2.boxPoints(cv2.minAreaRect(q.astype(np.float32))).astype(np.float64)  # 4 corners in (a1, a2)
    edges = [box[1] - box[0], box[2] - box[1]]
    # side closest to base x (the a1 axis), pointing to +a1
    d1 = max(edges, key=lambda e: abs(e[0]) / (np.linalg.norm(e) + 1e-300))
    d1 = d1 / np.linalg.norm(d1)
    if d1[0] < 0:
        d1 = -d1
    d2 = np.array([-d1[1], d1[0]])  # normal x d1 in the plane (right-handed about the up normal)
    centre = box.mean(axis=0)
    s1 = np.abs((box - centre) @ d1).max()
    s2 = np.abs((box - centre) @ d2).max()
    local = [
        centre - s1 * d1 - s2 * d2,
        centre + s1 * d1 - s2 * d2,
        centre + s1 * d1 + s2 * d2,
        centre - s1 * d1 + s2 * d2,
    ]
    return np.array([c + p[0] * a1 + p[1] * a2 for p in local])


def _in_plane(pts: np.ndarray, axis: str):
    """(centroid, in-plane axes a1, a2, coordinates (P, 2)) of a cloud in its grid plane; a cloud
    that is a line or a point there (e.g. a vertical line with ``axis="z"``) is an error."""
    c, n = _plane(pts, axis)
    ref = np.array([1.0, 0.0, 0.0]) if abs(n[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    a1, a2 = _in_plane_axes(n, ref)
    q = (pts - c) @ np.column_stack([a1, a2])
    sv = np.linalg.svd(q - q.mean(axis=0), compute_uv=False) / np.sqrt(len(q))
    if not sv[0] > 1e-12 * max(float(np.abs(pts).max()), 1e-300) or sv[1] < FLAT_RATIO * sv[0]:
        raise ValueError(
            f"points lie on a line or a point in the grid plane (RMS spread {1000 * sv[0]:.3g} mm by "
            f"{1000 * sv[1]:.3g} mm): no surface to grid"
        )
    return c, a1, a2, q


def _remove_outliers(pts: np.ndarray, nb_neighbors: int, std_ratio: float) -> np.ndarray:
    if nb_neighbors <= 0 or len(pts) <= nb_neighbors:
        return pts
    # heavy, imported on first use: Open3D
    import open3d as o3d

    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    _, keep = pcd.remove_statistical_outlier(nb_neighbors=int(nb_neighbors), std_ratio=float(std_ratio))
    return pts[np.asarray(keep, dtype=int)]


def _crop_box(pts: np.ndarray, box) -> np.ndarray:
    # heavy, imported on first use: Open3D
    import open3d as o3d

    lo, hi = (np.asarray(b, dtype=np.float64).reshape(3) for b in box)
    if np.any(hi <= lo):
        raise ValueError(f"box: max {hi.tolist()} must exceed min {lo.tolist()} on every axis")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    idx = o3d.geometry.AxisAlignedBoundingBox(lo, hi).get_point_indices_within_bounding_box(pcd.points)
    return pts[np.sort(np.asarray(idx, dtype=int))]


def _laplace_fill(h: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """Fill invalid nodes of an (n, n) grid with the discrete harmonic interpolation of the valid ones."""
    n = h.shape[0]
    holes = np.flatnonzero(~valid.ravel())
    if len(holes) == 0:
        return h
    index = -np.ones(n * n, dtype=int)
    index[holes] = np.arange(len(holes))
    rows, cols, vals = [], [], []
    rhs = np.zeros(len(holes))
    flat = h.ravel()
    for r, k in enumerate(holes):
        i, j = divmod(k, n)
        nbrs = [
            (i + di, j + dj) for di, dj in ((-1, 0), (1, 0), (0, -1), (0, 1)) if 0 <= i + di < n and 0 <= j + dj < n
        ]
        rows.append(r), cols.append(r), vals.append(float(len(nbrs)))
        for a, b in nbrs:
            m = a * n + b
            if index[m] >= 0:
                rows.append(r), cols.append(index[m]), vals.append(-1.0)
            else:
                rhs[r] += flat[m]
    A = sp.csr_matrix((vals, (rows, cols)), shape=(len(holes), len(holes)))
    out = flat.copy()
    out[holes] = spsolve(A, rhs)
    return out.reshape(n, n)


def grid_cloud(
    points,
    n: int = 20,
    roi=None,
    box=None,
    nb_neighbors: int = 20,
    std_ratio: float = 2.0,
    smoothing: float = 1.0,
    min_support: int = 3,
    max_hole_fraction: float = 0.5,
    min_points: int | None = None,
    axis: str = "plane",
) -> GridResult:
    """Resample a cloud (P, 3) onto an ordered n x n grid (see the module docstring and :class:`GridConfig`)."""
    n = _check_grid_options(n, smoothing, std_ratio, max_hole_fraction)
    pts = _check_points(points)
    if box is not None:
        pts = _crop_box(pts, box)
    need = n * n if min_points is None else int(min_points)
    if roi is not None:
        pts, origin, normal, e1, e2, quad = _roi_points(pts, roi, axis, n, need, smoothing, nb_neighbors, std_ratio)
    else:
        if len(pts) < need:
            raise ValueError(
                f"{len(pts)} point(s), fewer than the {need} grid nodes (use a smaller grid size or min_points)"
            )
        _in_plane(pts, axis)  # a line or a point is named as such, before outlier removal
        pts = _remove_outliers(pts, nb_neighbors, std_ratio)
        if len(pts) < 3:
            raise ValueError(f"{len(pts)} point(s) left after outlier removal")
        corners = default_roi(pts, axis)
        origin, normal = _plane(pts, axis)
        e1, e2 = _in_plane_axes(normal, corners[1] - corners[0])
        quad = (corners - origin) @ np.column_stack([e1, e2])
        _check_extent(quad, "the cloud's bounding rectangle")
    if len(pts) < 3:
        raise ValueError(f"{len(pts)} point(s) left after outlier removal")
    B = np.column_stack([e1, e2])
    nodes, heights, support, valid = _node_heights(
        (pts - origin) @ B, (pts - origin) @ normal, quad, n, smoothing, min_support, max_hole_fraction
    )
    grid = origin + nodes @ B.T + heights[:, None] * normal
    corners3 = origin + quad @ B.T
    return GridResult(points=grid, filled=~valid, corners=corners3, normal=normal, support=support, n_points=len(pts))


def _check_grid_options(n, smoothing, std_ratio, max_hole_fraction) -> int:
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"n: grid size must be an integer >= 2, got {n!r}")
    for name, v, lo in (
        ("smoothing", smoothing, 0.0),
        ("std_ratio", std_ratio, 0.0),
        ("max_hole_fraction", max_hole_fraction, -1e-300),
    ):
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float, np.integer, np.floating))
            or not (np.isfinite(v) and v > lo)
        ):
            raise ValueError(f"{name}: expected a positive number, got {v!r}")
    return int(n)


def _roi_points(pts, roi, axis, n, need, smoothing, nb_neighbors, std_ratio):
    """The points that fit the grid inside the ROI's quadrilateral, outliers removed, and the ROI's plane:
    (points, origin, normal, e1, e2, the corners in the plane's coordinates (4, 2))."""
    try:
        corners = np.asarray(roi, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"roi: must be 4 finite corner points (4, 3), got {roi!r}") from None
    if corners.shape != (4, 3) or not np.all(np.isfinite(corners)):
        raise ValueError(f"roi: must be 4 finite corner points (4, 3), got shape {corners.shape}")
    try:
        origin, normal = _plane(corners, axis)
        e1, e2 = _in_plane_axes(normal, corners[1] - corners[0])
        quad = (corners - origin) @ np.column_stack([e1, e2])
        _check_extent(quad, "the corners")
    except ValueError as exc:
        raise ValueError(f"roi: degenerate corners: {exc}") from None
    q = (pts - origin) @ np.column_stack([e1, e2])
    # heavy, imported on first use: matplotlib
    import matplotlib.path as mpath

    inside = mpath.Path(quad).contains_points(q, radius=1e-9 if _area(quad) > 0 else -1e-9)
    if inside.sum() < need:
        raise ValueError(
            f"{int(inside.sum())} point(s) inside the ROI, fewer than the {need} grid nodes "
            f"(use a smaller grid size or min_points)"
        )
    # heights near the ROI's edges also use the points just outside it (within the kernel
    # support), so edge nodes are not fitted from one side only
    spacing = 0.5 * (np.linalg.norm(quad[1] - quad[0]) + np.linalg.norm(quad[3] - quad[0])) / (n - 1)
    near = inside | (_distance_to_polygon(q, quad) <= 2.0 * max(float(smoothing), 1e-3) * spacing)
    return _remove_outliers(pts[near], nb_neighbors, std_ratio), origin, normal, e1, e2, quad


def _node_heights(q, h, quad, n, smoothing, min_support, max_hole_fraction):
    """The n x n nodes of the quadrilateral ``quad`` (plane coordinates) and the cloud's height at each (a
    Gaussian-weighted local fit of the points ``q`` with heights ``h``, holes filled): (nodes, heights,
    support, valid)."""
    u = np.linspace(0.0, 1.0, n)
    U, V = np.meshgrid(u, u)  # row i <-> v, column j <-> u
    U, V = U.ravel()[:, None], V.ravel()[:, None]
    nodes = (1 - U) * (1 - V) * quad[0] + U * (1 - V) * quad[1] + U * V * quad[2] + (1 - U) * V * quad[3]
    spacing = 0.5 * (np.linalg.norm(quad[1] - quad[0]) + np.linalg.norm(quad[3] - quad[0])) / (n - 1)
    sigma = max(float(smoothing), 1e-3) * spacing
    radius = 2.0 * sigma
    tree = cKDTree(q)
    heights = np.zeros(n * n)
    support = np.zeros(n * n, dtype=int)
    for k, neigh in enumerate(tree.query_ball_point(nodes, r=radius)):
        support[k] = len(neigh)
        if len(neigh) < max(int(min_support), 1):
            continue
        d = q[neigh] - nodes[k]
        w = np.exp(-0.5 * np.sum(d * d, axis=1) / sigma**2)
        heights[k] = _local_fit(d / sigma, w, h[neigh])
    valid = support >= max(int(min_support), 1)
    n_holes = int((~valid).sum())
    if n_holes > max_hole_fraction * n * n:
        raise ValueError(
            f"{n_holes} of {n * n} grid nodes have fewer than {min_support} points within "
            f"{radius * 1000:.1f} mm: the cloud does not cover the ROI"
        )
    if n_holes:
        heights = _laplace_fill(heights.reshape(n, n), valid.reshape(n, n)).ravel()
    return nodes, heights, support, valid


RIDGE = 0.1


def _local_fit(d: np.ndarray, w: np.ndarray, h: np.ndarray) -> float:
    """Weighted local quadratic of the heights, evaluated at the node (d = offsets in kernel widths).

    The quadratic terms are ridge-regularised (weight ``RIDGE`` times the total kernel weight): where
    the support surrounds the node they follow the curvature (no bias on bumps), at an edge of
    the cloud they shrink towards a plane instead of extrapolating the noise. Fewer than 6 points,
    points nearly on a line, or a fit outside the range of the heights it came from: the weighted mean.
    """
    x, y = d[:, 0], d[:, 1]
    mean = float(np.sum(w * h) / np.sum(w))
    if len(d) >= 6:
        A = np.column_stack([np.ones(len(d)), x, y, x * x, x * y, y * y])
        Aw = A * w[:, None]
        M = A.T @ Aw + RIDGE * np.sum(w) * np.diag([0.0, 0.0, 0.0, 1.0, 1.0, 1.0])
        if np.linalg.cond(M[:3, :3]) < 1e4:
            z = float(np.linalg.solve(M, Aw.T @ h)[0])
            lo, hi = h.min(), h.max()
            if lo - 0.25 * (hi - lo) <= z <= hi + 0.25 * (hi - lo):  # no wild extrapolation from a sliver of points
                return z
    return mean


def _distance_to_polygon(q: np.ndarray, poly: np.ndarray) -> np.ndarray:
    """Distance of 2D points (P, 2) to the boundary of a polygon (k, 2)."""
    out = np.full(len(q), np.inf)
    for a, b in zip(poly, np.roll(poly, -1, axis=0), strict=False):
        ab = b - a
        t = np.clip(((q - a) @ ab) / max(ab @ ab, 1e-300), 0.0, 1.0)
        out = np.minimum(out, np.linalg.norm(q - (a + t[:, None] * ab), axis=1))
    return out


def _area(quad: np.ndarray) -> float:
    x, y = quad[:, 0], quad[:, 1]
    return 0.5 * float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1)))


def extract_grid(episode, config: GridConfig | None = None) -> Keypoints:
    """Gridded ``/scene/points`` of an episode as ``n * n`` keypoints (ids 0 .. n*n-1, row-major).

    Without a point cloud, the depth image of camera frame 0 is back-projected to base instead.
    """
    config = config or GridConfig()
    if getattr(episode, "point_clouds", None):
        topic = "/scene/points"
        with context(episode, topic):
            pts, stamp = point_cloud(episode, config.cloud)
    else:
        topic = "/camera/depth"
        ((idx, cam),) = camera_frames(episode, 0, need=("depth", "K", "T_base_camera"))
        with context(episode, topic, idx):
            pts, stamp = depth_to_points(cam.depth, cam.K, cam.distortion, cam.T_base_camera, stride=2), cam.stamp
    with context(episode, topic):
        res = grid_cloud(
            pts,
            n=config.n,
            roi=config.roi,
            box=config.box,
            nb_neighbors=config.nb_neighbors,
            std_ratio=config.std_ratio,
            smoothing=config.smoothing,
            min_support=config.min_support,
            max_hole_fraction=config.max_hole_fraction,
            min_points=config.min_points,
            axis=config.axis,
        )
    if res.filled.any():
        warnings.warn(
            f"{episode_name(episode)}: {topic}: {int(res.filled.sum())} of {len(res.filled)} grid nodes "
            f"had no points nearby and were interpolated from their neighbours",
            stacklevel=2,
        )
    return Keypoints(
        ids=list(range(len(res.points))),
        points=res.points,
        frame_id="base",
        source="grid",
        stamp=stamp,
        extra={
            "n": config.n,
            "roi": res.corners.tolist(),
            "normal": res.normal.tolist(),
            "filled": np.flatnonzero(res.filled).tolist(),
            "topic": topic,
            "n_points": res.n_points,
        },
    )
