"""The cleaning task's grid keypoints are correspondences on the generator's bulged, tilted surfaces: node k of
a scene lies where node k of the demonstration lies in the surface's own coordinates (docs/learn.md). With
statistical outlier removal and the grid in the cloud's least-squares plane, the sparsely sampled far side of
an obliquely viewed bulge was dropped and the nodes slid 3-4 cm (the cause of GP transport's lost coverage)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "data" / "cleaning" / "demonstration.mcap"


def _slide(options: dict) -> tuple[float, float]:
    """(median node displacement in the surfaces' (u, v), m; the grid's u-extent over the demonstration's)."""
    from ptcore import tasks
    from ptcore.generate import scene_params
    from ptcore.generate.episode import scene_episode
    from ptcore.pipeline import stages
    from ptcore.pipeline.config import PipelineConfig
    from ptcore.pipeline.runner import ingest_cached
    from ptcore.sim.scenes import surface_local

    task = tasks.resolve("cleaning")
    params = scene_params(task, 0)
    # a scene of the generator's distribution: 8 cm bulge, tilted 7 and 6 deg, raised 12 cm
    params["surface"].update(center=[0.55, 0.02], yaw_deg=2.0, slope_deg=[-7.4, 6.0], height=0.12, curvature=0.079)
    config = PipelineConfig.from_json({"keypoints": {"method": "grid", "options": options}}).for_task(task)
    demo = ingest_cached(str(DEMO), config.keypoints, config.keypoint_options, task="cleaning")
    paired = stages.pair(demo, stages.keypoints(scene_episode(task, params), config, task), config)
    ds, s = demo.episode.metadata["scene_params"]["surface"], params["surface"]
    su, sv = surface_local(ds, *paired.source.points[:, :2].T)
    tu, tv = surface_local(s, *paired.target.points[:, :2].T)
    return float(np.median(np.hypot(tu - su, tv - sv))), float(np.ptp(tu) / np.ptp(su))


@pytest.mark.skipif(not DEMO.is_file(), reason="sample dataset data/ not generated")
def test_the_cleaning_grid_nodes_correspond_on_a_bulged_surface():
    from ptcore import tasks

    recipe = tasks.resolve("cleaning").keypoints.options
    slide, extent = _slide(dict(recipe))
    # the grid spacing is 1.8 x 1.4 cm: a node within 5 mm of its place is the same node
    assert slide < 0.005 and extent == pytest.approx(1.0, abs=0.04)
    # the extractor's general defaults (outlier removal, least-squares plane) on the same scene: centimetres
    slide0, extent0 = _slide({"axis": "plane", "nb_neighbors": 20})
    assert slide0 > 0.02 and extent0 < 0.92
