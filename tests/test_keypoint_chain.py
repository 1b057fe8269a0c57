"""Segment keypoints along a tag chain (the dressing default) and the dressing/scene_4 replay they fix."""

from pathlib import Path

import numpy as np
import pytest

from ptcore.keypoints import AprilTagConfig, tag_keypoints
from ptcore.tasks import keypoint_recipes

DATA = Path(__file__).resolve().parents[1] / "data" / "dressing"


def poses(*centres):
    out = {}
    for i, c in enumerate(centres):
        T = np.eye(4)
        T[:3, 3] = c
        out[10 + i] = (T, 0.04)
    return out


def test_chain_points_lie_evenly_on_each_segment_after_the_tags():
    p = poses([0, 0, 0], [0.3, 0, 0], [0.3, 0.2, 0])
    kp = tag_keypoints(p, center_only=True, chain=[10, 11, 12], chain_points=2)
    assert kp.ids == ["10", "11", "12", "10-11/p1", "10-11/p2", "11-12/p1", "11-12/p2"]
    np.testing.assert_allclose(
        kp.points[3:], [[0.1, 0, 0], [0.2, 0, 0], [0.3, 0.2 / 3, 0], [0.3, 0.4 / 3, 0]], atol=1e-12
    )
    with_corners = tag_keypoints(p, cube_side=0.05, chain=[10, 11, 12], chain_points=2)
    assert len(with_corners.ids) == 3 * 9 + 4


def test_a_segment_with_a_missing_tag_is_left_out_and_bad_options_are_errors():
    kp = tag_keypoints(poses([0, 0, 0], [0.3, 0, 0]), center_only=True, chain=[10, 11, 12], chain_points=1)
    assert kp.ids == ["10", "11", "10-11/p1"]
    assert tag_keypoints(poses([0, 0, 0]), chain=None, chain_points=0).ids[0] == "10"
    for chain, k in (([10], 2), (None, 1), ([10, 10], 1), ([10, 11], -1), ([10, 11], 1.5)):
        with pytest.raises(ValueError, match="chain"):
            tag_keypoints(poses([0, 0, 0], [0.3, 0, 0]), chain=chain, chain_points=k)
    assert keypoint_recipes()["dressing"][1]["chain"] == "sorted"  # every tag found, in id order: no ids hard-coded
    AprilTagConfig(**keypoint_recipes()["dressing"][1])
    kp = tag_keypoints(poses([0, 0, 0], [0.3, 0, 0], [0.3, 0.2, 0]), center_only=True, chain="sorted", chain_points=1)
    assert kp.ids == ["10", "11", "12", "10-11/p1", "11-12/p1"]
    with pytest.warns(UserWarning, match=r"chain: tag id\(s\) 3, 4 matched nothing \(tags found: 10, 11\)"):
        kp = tag_keypoints(poses([0, 0, 0], [0.3, 0, 0]), center_only=True, chain=[3, 10, 11, 4], chain_points=1)
    assert kp.ids == ["10", "11", "10-11/p1"]


@pytest.mark.skipif(not (DATA / "scene_4.mcap").exists(), reason="sample dataset data/dressing absent")
def test_dressing_far_elbow_passes_below_the_force_limit_with_extracted_keypoints():
    # elbow at 100 deg, demonstration at 20 deg: with the tag centres and cube corners only (and
    # the default lengthscale bound) the ring's rim struck the upper arm at 39 N (limit 20 N)
    from ptcore import pipeline

    r = pipeline.run(pipeline.PairSpec(DATA / "demonstration.mcap", DATA / "scene_4.mcap", config={"replay": True}))
    m = r.metrics
    assert m["replay_success"], m
    assert m["replay_passed_shoulder"] and m["replay_peak_contact_force"] < 15.0
    assert m["det_positive_fraction"] == 1.0
