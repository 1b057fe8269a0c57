"""Gridded point cloud: ordering, ROI, smoothing along the normal, hole filling, errors, reference and sample clouds."""

from pathlib import Path

import numpy as np
import pytest

from ptcore.episodes import CameraFrame, Episode, PointCloud
from ptcore.keypoints import GridConfig, extract, extract_pair, grid_cloud

REPO = Path(__file__).resolve().parents[1]


def surface(x, y):
    return 0.05 + 0.1 * x + 0.015 * np.exp(-((x - 0.52) ** 2 + (y - 0.02) ** 2) / (2 * 0.04**2))


def cloud(rng, n=6000, noise=0.0, lo=(0.35, -0.12), hi=(0.7, 0.14)):
    xy = rng.uniform(lo, hi, size=(n, 2))
    return np.column_stack([xy, surface(xy[:, 0], xy[:, 1]) + noise * rng.normal(size=n)])


def test_ordered_grid_on_a_surface_default_roi(rng):
    pts = cloud(rng)
    res = grid_cloud(pts)
    g = res.points.reshape(20, 20, 3)
    assert res.points.shape == (400, 3) and not res.filled.any()
    # row-major: x fastest (c0 -> c1 along +x), rows along +y, c0 at the (min x, min y) corner
    assert np.all(np.diff(g[:, :, 0], axis=1) > 0) and np.all(np.diff(g[:, :, 1], axis=0) > 0)
    np.testing.assert_allclose(g[0, 0, :2], [0.35, -0.12], atol=4e-3)
    np.testing.assert_allclose(g[-1, -1, :2], [0.7, 0.14], atol=4e-3)
    np.testing.assert_allclose(g[..., 2], surface(g[..., 0], g[..., 1]), atol=5e-4)


def test_axis_z_grids_in_base_xy(rng):
    pts = cloud(rng)
    res = grid_cloud(pts, axis="z")
    g = res.points.reshape(20, 20, 3)
    np.testing.assert_allclose(res.normal, [0, 0, 1])
    np.testing.assert_allclose(g[0, :, 1], g[0, 0, 1], atol=1e-3)  # rows at constant y (the cloud is x-y aligned)
    np.testing.assert_allclose(g[..., 2], surface(g[..., 0], g[..., 1]), atol=5e-4)
    with pytest.raises(ValueError, match="axis must be"):
        grid_cloud(pts, axis="y")


def test_smoothing_removes_noise_and_outliers(rng):
    pts = cloud(rng, noise=0.002)
    pts = np.vstack([pts, [[0.5, 0.0, 0.4], [0.6, 0.05, -0.3], [0.45, -0.05, 0.25]]])  # flying pixels
    res = grid_cloud(pts)
    err = res.points[:, 2] - surface(res.points[:, 0], res.points[:, 1])
    assert np.abs(err).max() < 3e-3 and np.sqrt(np.mean(err**2)) < 6e-4  # 2 mm rms noise in, < 0.6 mm rms out


def test_roi_corners_define_order_and_extent(rng):
    pts = cloud(rng)
    roi = np.array([[0.65, 0.1, 0], [0.4, 0.1, 0], [0.4, -0.08, 0], [0.65, -0.08, 0]], float)  # c0 at +x +y
    res = grid_cloud(pts, n=10, roi=roi, smoothing=0.5)  # 10 nodes: a narrower kernel than one 2.8 cm spacing
    g = res.points.reshape(10, 10, 3)
    np.testing.assert_allclose(g[0, 0, :2], [0.65, 0.1], atol=1e-9)
    np.testing.assert_allclose(g[0, -1, :2], [0.4, 0.1], atol=1e-9)  # c0 -> c1 along the first row
    np.testing.assert_allclose(g[-1, 0, :2], [0.65, -0.08], atol=1e-9)  # c0 -> c3 down the first column
    np.testing.assert_allclose(g[..., 2], surface(g[..., 0], g[..., 1]), atol=5e-4)
    box = grid_cloud(pts, n=5, box=([0.4, -0.1, -1], [0.6, 0.1, 1]))
    # nodes are lifted along the (tilted) plane normal, so they may leave the box by a millimetre
    assert box.points[:, 0].min() >= 0.4 - 2e-3 and box.points[:, 0].max() <= 0.6 + 2e-3
    assert box.points[:, 0].min() < 0.405 and box.points[:, 0].max() > 0.595


def test_yawed_surface_gets_the_same_ordering(rng):
    pts = cloud(rng, lo=(-0.15, -0.1), hi=(0.15, 0.1))
    pts[:, 2] = 0.05 + 0.05 * pts[:, 0]
    base = grid_cloud(pts).points
    c, s = np.cos(np.radians(25)), np.sin(np.radians(25))
    Rz = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    moved = grid_cloud(pts @ Rz.T + [0.5, 0.1, 0.02]).points
    np.testing.assert_allclose(moved, base @ Rz.T + [0.5, 0.1, 0.02], atol=2e-3)


def test_holes_are_interpolated_not_zero(rng):
    pts = cloud(rng, n=8000)
    hole = (np.abs(pts[:, 0] - 0.58) < 0.06) & (np.abs(pts[:, 1] - 0.03) < 0.06)
    res = grid_cloud(pts[~hole])
    assert 6 <= res.filled.sum() <= 60
    filled = res.points[res.filled]
    np.testing.assert_allclose(filled[:, 2], surface(filled[:, 0], filled[:, 1]), atol=3e-3)
    assert np.all(filled[:, 2] > 0.04)  # never zero


def test_bad_clouds():
    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match="fewer than the 400 grid nodes"):
        grid_cloud(cloud(rng, n=300))
    assert grid_cloud(cloud(rng, n=300), min_points=200).points.shape == (400, 3)
    nan = cloud(rng)
    nan[5] = np.nan
    with pytest.raises(ValueError, match="1 point.s. with NaN"):
        grid_cloud(nan)
    far = cloud(rng)
    far = np.vstack([far[:3000], far[:20] + [0.8, 0, 0]])  # ROI mostly empty
    with pytest.raises(ValueError, match="do not cover the ROI|fewer than"):
        grid_cloud(far, roi=np.array([[1.0, -0.1, 0], [1.6, -0.1, 0], [1.6, 0.1, 0], [1.0, 0.1, 0]]))
    line = np.column_stack([np.linspace(0, 1, 500), np.zeros(500), np.zeros(500)])
    with pytest.raises(ValueError, match="collinear"):
        grid_cloud(line)


def _episode(points, path="clean.mcap"):
    return Episode(path=Path(path), role="scene", task="cleaning", point_clouds=[PointCloud(stamp=0.0, points=points)])


def test_episode_adapter_errors_and_pairing(rng):
    pts = cloud(rng)
    a, b = extract_pair(_episode(pts), _episode(pts + [0, 0, 0.05]), "grid")
    assert a.ids == b.ids == list(range(400)) and a.source == "grid"
    np.testing.assert_allclose(b.points - a.points, np.tile([0, 0, 0.05], (400, 1)), atol=1e-9)
    bad = cloud(rng)
    bad[[3, 7]] = np.nan
    with pytest.raises(ValueError, match=r"^nan\.mcap: /scene/points: point cloud has 2 point\(s\) with NaN"):
        extract(_episode(bad, "nan.mcap"), "grid")
    with pytest.raises(ValueError, match=r"^few\.mcap: /scene/points: 50 point\(s\), fewer than the 400 grid nodes"):
        extract(_episode(cloud(rng, n=50), "few.mcap"), "grid")
    K = np.array([[300.0, 0, 79.5], [0, 300, 59.5], [0, 0, 1]])
    cam = CameraFrame(
        stamp=0.0, color=None, depth=np.zeros((120, 160), np.float32), K=K, distortion=None, T_base_camera=np.eye(4)
    )
    with pytest.raises(ValueError, match=r"^zero\.mcap: /camera/depth\[0\]: depth image has no valid reading"):
        extract(Episode(path=Path("zero.mcap"), task="cleaning", cameras=[cam]), "grid")


def test_depth_fallback_when_no_cloud():
    K = np.array([[200.0, 0, 79.5], [0, 200, 59.5], [0, 0, 1]])
    cam = CameraFrame(
        stamp=0.0,
        color=None,
        depth=np.full((120, 160), 0.5, np.float32),
        K=K,
        distortion=None,
        T_base_camera=np.diag([1.0, -1.0, -1.0, 1.0]) @ np.eye(4)
        + np.array([[0, 0, 0, 0.4], [0, 0, 0, 0], [0, 0, 0, 0.6], [0, 0, 0, 0]]),
    )
    kp = extract(Episode(path=Path("d.mcap"), task="cleaning", cameras=[cam]), "grid", GridConfig(n=8))
    np.testing.assert_allclose(kp.points[:, 2], 0.1, atol=1e-6)  # camera at z = 0.6 looking down 0.5 m
    assert kp.extra["topic"] == "/camera/depth"


def test_reference_pointclouds_grid_to_20x20(reference_dir):
    files = sorted((reference_dir / "pointclouds3d").glob("*.npz"))
    assert len(files) == 5
    for f in files:
        pts = np.load(f)["points"]
        # the towel holder cloud has 256 points, fewer than the 400 nodes: accepted explicitly
        res = grid_cloud(pts, min_points=200)
        g = res.points.reshape(20, 20, 3)
        assert np.all(np.isfinite(g)) and res.filled.mean() < 0.15, f.name
        assert np.all(np.diff(g[:, :, 0], axis=1) > 0) and np.all(np.diff(g[:, :, 1], axis=0) > 0), f.name
        # nodes lie on the cloud (its points are ~1.2 cm apart); the dustbin cover's steep walls are
        # not a height field over its principal plane, so nodes over them sit between wall points
        from scipy.spatial import cKDTree

        d, _ = cKDTree(pts).query(res.points[~res.filled])
        assert np.median(d) < 0.01, f.name
        assert (np.percentile(d, 95) < 0.04) if f.name.startswith("dustbin") else (d.max() < 0.03), f.name


@pytest.mark.skipif(
    not (REPO / "data" / "cleaning" / "scene_0.mcap").is_file(), reason="sample dataset data/ not generated"
)
def test_sample_cleaning_scenes_within_3mm():
    from ptcore.episodes import read_episode
    from ptcore.sim.scenes import surface_height

    for f in sorted((REPO / "data" / "cleaning").glob("*.mcap")):
        ep = read_episode(f)
        kp = extract(ep)  # the task default: grid 20 x 20
        assert kp.source == "grid" and len(kp) == 400
        s = ep.metadata["ground_truth"]["surface"]["params"]
        err = np.abs(kp.points[:, 2] - surface_height(s, kp.points[:, 0], kp.points[:, 1]))
        assert err.max() < 3e-3, (f.name, err.max())
