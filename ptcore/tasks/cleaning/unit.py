"""Cleaning as a simulated task: the unit :mod:`ptcore.sim` asks (scene, expert, metrics, samples), with
the surface's point cloud in every observation and its height field coarsened for a replay."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore.configs import KeypointConfig
from ptcore.episodes import PointCloud
from ptcore.sim.replay import replay_surface_resolution
from ptcore.sim.scenes import surface_height_local, surface_point_cloud, surface_to_base
from ptcore.sim.task import SimTask
from ptcore.tasks.cleaning import expert, scene
from ptcore.tasks.cleaning.metrics import CleaningMetrics
from ptcore.types import Keypoints

NAME = "cleaning"

# The sample data's scenes: (description, scene_params overrides, far outside the demonstration?)
SAMPLE_SCENES: list[tuple[str, dict, bool]] = [
    ("tilted 10 deg along u and raised", {"surface": {"slope_deg": [10.0, 0.0], "height": 0.07}}, False),
    ("raised 6 cm", {"surface": {"height": 0.10}}, False),
    ("curved: 5 cm cylindrical bulge", {"surface": {"curvature": 0.05}}, False),
    (
        "bumpy: four 1.5-2.5 cm bumps",
        {
            "surface": {
                "bumps": [
                    [-0.08, -0.06, 0.02, 0.03],
                    [0.06, 0.05, 0.025, 0.035],
                    [0.1, -0.07, 0.015, 0.025],
                    [-0.07, 0.07, 0.018, 0.03],
                ]
            }
        },
        False,
    ),
    ("far: tilted 25 deg along u and raised 9 cm", {"surface": {"slope_deg": [25.0, 0.0], "height": 0.13}}, True),
    (
        "moved 5 cm, yawed 20 deg, tilted 12 deg along v, curved and bumpy",
        {
            "surface": {
                "center": [0.58, 0.05],
                "yaw_deg": 20.0,
                "slope_deg": [0.0, 12.0],
                "height": 0.08,
                "curvature": 0.03,
                "bumps": [[0.05, 0.0, 0.02, 0.03]],
            }
        },
        True,
    ),
]


def surface_ground_truth_keypoints(episode, keypoints: KeypointConfig) -> Keypoints:
    """A 10 x 8 grid on the surface's height function (``ground_truth.surface.params``)."""
    gt = episode.metadata.get("ground_truth")
    try:
        s = gt["surface"]["params"]
    except (KeyError, TypeError):
        raise ValueError(f"{episode.path}: metadata ground_truth has no surface params") from None
    lu, lv = s["size"][0] / 2, s["size"][1] / 2
    uu, vv = np.meshgrid(np.linspace(-0.9 * lu, 0.9 * lu, 10), np.linspace(-0.9 * lv, 0.9 * lv, 8))
    x, y = surface_to_base(s, uu.ravel(), vv.ravel())
    z = surface_height_local(s, uu.ravel(), vv.ravel())
    ids = [f"u{i}v{j}" for j in range(8) for i in range(10)]
    return Keypoints(ids=ids, points=np.column_stack([x, y, z]), source="given")


class Cleaning(SimTask):
    name = NAME
    folder = Path(__file__).resolve().parent
    defaults = scene.DEFAULTS
    camera = scene.CAMERA
    tag_ids = scene.TAG_IDS
    tool = "wiper"
    metrics = CleaningMetrics
    # The surface is a height field over the table, seen obliquely by the task camera (scene.CAMERA): its far
    # side, beyond a bulge's crest, is sampled at a grazing angle, a few points per cm^2 where the near side
    # has dozens. Statistical outlier removal (a neighbour distance beyond the cloud's mean + 2 std) takes
    # those true points for outliers, and a least-squares plane of the rest leans toward the near side: on
    # the generator's bulged scenes the grid spanned 79-88 % of the surface and its nodes slid 3-4 cm over
    # it, so that node k of a scene was not node k of the demonstration (docs/learn.md). The cloud is
    # already cropped to the surface's footprint (Cleaning.point_clouds), so no outlier removal; the grid
    # in base x-y with heights along z (the paper's wording) puts node k at the same place of every such
    # surface (1-2 mm). On the real stereo clouds of ../shared/reference-data/pointclouds3d the nodes lie
    # as close to the cloud either way (median 6.6-8.5 mm).
    keypoints = KeypointConfig("grid", {"axis": "z", "nb_neighbors": 0})
    table_columns = ("coverage", "force_mean", "force_std", "alignment_deg_mean")
    headline = "coverage"
    sample_scenes = SAMPLE_SCENES
    sample_description = (
        "Wipe the surface in a zig-zag in contact, tool along the surface normal; the surface is seen as /scene/points."
    )
    scene_module = scene
    expert_module = expert
    truth_keypoints = staticmethod(surface_ground_truth_keypoints)

    def point_clouds(self, params: dict, frame) -> list:
        pts = surface_point_cloud(params["surface"], frame, stride=4)
        return [PointCloud(stamp=frame.stamp, points=pts.astype(np.float32).astype(np.float64), frame_id="base")]

    def replay_scene_params(self, params: dict, surface_resolution) -> dict:
        """The surface's height field on the grid of :func:`ptcore.sim.replay.replay_surface_resolution`
        (``"auto"``), on one of at least ``surface_resolution`` m (a number), or on its own (None)."""
        if surface_resolution == "auto":
            params["surface"]["resolution"] = replay_surface_resolution(params["surface"])
        elif surface_resolution is not None:
            params["surface"]["resolution"] = max(float(params["surface"]["resolution"]), float(surface_resolution))
        return params


UNIT = Cleaning()
