"""Recorded points: the ``/scene/points`` cloud taken as the keypoints exactly as recorded.

For clouds that are already ordered and paired between source and target (the paper's recorded
surfaces are 20 x 20 grids). Ids are the row indices 0 .. P-1.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptcore.keypoints._episode import context, point_cloud
from ptcore.types import Keypoints

__all__ = ["PointsConfig", "extract_points", "check_paired"]


@dataclass
class PointsConfig:
    """cloud: index of the ``/scene/points`` message, or ``"all"`` (stacked in recording order)."""

    cloud: int | str = 0


def extract_points(episode, config: PointsConfig | None = None) -> Keypoints:
    config = config or PointsConfig()
    with context(episode, "/scene/points"):
        pts, stamp = point_cloud(episode, config.cloud)
        bad = ~np.all(np.isfinite(pts), axis=1)
        if bad.any():
            raise ValueError(f"{int(bad.sum())} of {len(pts)} point(s) have NaN or inf coordinates")
        if len(pts) == 0:
            raise ValueError("point cloud is empty")
    return Keypoints(
        ids=list(range(len(pts))),
        points=pts,
        frame_id="base",
        source="points",
        stamp=stamp,
        extra={"topic": "/scene/points"},
    )


def check_paired(source: Keypoints, target: Keypoints) -> None:
    """Recorded clouds pair row by row: a count mismatch is an error that names the ways out."""
    if len(source) != len(target):
        raise ValueError(
            f"recorded points: source has {len(source)} points and target {len(target)}: they cannot be "
            "paired row by row; use --method grid (resample both on the same n x n grid) or pair them "
            "with ptcore.keypoints.match (Coherent Point Drift / assignment)"
        )
