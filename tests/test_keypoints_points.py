"""Recorded points: taken as recorded, paired row by row; NaN and count mismatch are clear errors."""

from pathlib import Path

import numpy as np
import pytest

from ptcore.episodes import Episode, PointCloud
from ptcore.keypoints import extract, extract_pair


def _episode(points, path="p.mcap"):
    return Episode(path=Path(path), role="scene", task="cleaning", point_clouds=[PointCloud(stamp=2.0, points=points)])


def test_points_as_recorded_and_paired():
    rng = np.random.default_rng(0)
    a, b = rng.normal(size=(400, 3)), rng.normal(size=(400, 3))
    kp = extract(_episode(a), "points")
    assert kp.source == "points" and kp.ids == list(range(400)) and kp.stamp == 2.0
    np.testing.assert_array_equal(kp.points, a)
    s, t = extract_pair(_episode(a), _episode(b), "points")
    np.testing.assert_array_equal(t.points, b)


def test_points_errors():
    rng = np.random.default_rng(1)
    with pytest.raises(ValueError, match=r"source has 400 points and target 390.*--method grid.*match"):
        extract_pair(_episode(rng.normal(size=(400, 3))), _episode(rng.normal(size=(390, 3))), "points")
    bad = rng.normal(size=(50, 3))
    bad[4, 1] = np.nan
    with pytest.raises(ValueError, match=r"^nan\.mcap: /scene/points: 1 of 50 point\(s\) have NaN"):
        extract(_episode(bad, "nan.mcap"), "points")
    with pytest.raises(ValueError, match=r"^empty\.mcap: /scene/points: episode has no point cloud"):
        extract(Episode(path=Path("empty.mcap"), task="cleaning"), "points")
