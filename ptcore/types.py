"""Small value types shared across ptcore."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

KEYPOINT_SOURCES = ("apriltag", "grid", "dino", "points", "given")


@dataclass
class Keypoints:
    """An ordered set of 3D keypoints (the ``ptcore.Keypoints`` message of ``/scene/keypoints``).

    ids:      one identifier per point (str or int), in order
    points:   (N, 3) float64, metres, in ``frame_id``
    frame_id: frame of ``points`` (``base`` for everything the pipeline uses)
    source:   how they were obtained, one of :data:`KEYPOINT_SOURCES`
    """

    ids: list
    points: np.ndarray
    frame_id: str = "base"
    source: str = "given"
    stamp: float = 0.0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.points = (
            np.asarray(self.points, dtype=np.float64).reshape(-1, 3) if np.size(self.points) else np.zeros((0, 3))
        )
        self.ids = list(self.ids)
        if len(self.ids) != len(self.points):
            raise ValueError(f"Keypoints: {len(self.ids)} ids for {len(self.points)} points")
        if self.source not in KEYPOINT_SOURCES:
            raise ValueError(f"Keypoints: source {self.source!r} is not one of {KEYPOINT_SOURCES}")

    def __len__(self) -> int:
        return len(self.points)

    def to_json(self) -> dict:
        return {
            "ids": [i if isinstance(i, (int, str)) else str(i) for i in self.ids],
            "points": self.points.tolist(),
            "frame_id": self.frame_id,
            "source": self.source,
        }

    @classmethod
    def from_json(cls, data: dict) -> Keypoints:
        return cls(
            ids=list(data["ids"]),
            points=np.asarray(data["points"], dtype=np.float64),
            frame_id=data.get("frame_id", "base"),
            source=data.get("source", "given"),
        )
