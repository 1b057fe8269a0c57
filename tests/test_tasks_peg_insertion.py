"""The peg-insertion task: its expert inserts the peg in its own scene, the policy transported by the GP map
from the board's AprilTags inserts it into a moved and tilted board, and the metrics measure what happened
(depth along the hole's axis, distance from the axis, contact force), including when it goes wrong.

Tolerances: the expert ends with the tip INSERT_DEPTH = 25 mm below the mouth; the impedance controller
settles on its attractor within ~0.1 mm in free space (no contact: peak force 0), with a ~1 mm overshoot
on the way (max depth). The hole leaves 1.5 mm of radial clearance, so a peg inside it is within 1.5 mm of
the axis plus the capsule's tilt in it (< 1 mm)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore import pipeline, tasks
from ptcore.policy import GPPolicy
from ptcore.sim import experts, scenes
from ptcore.sim.replay import replay
from ptcore.sim.task import sim_task
from ptcore.tasks.peg_insertion.expert import INSERT_DEPTH
from ptcore.tasks.peg_insertion.scene import HOLE_HALF_WIDTH

DATA = Path(__file__).resolve().parents[1] / "data" / "peg_insertion"
CLEARANCE = HOLE_HALF_WIDTH - 0.01  # the hole's half side less the peg's radius: 1.5 mm


def _policy(labels, offset=(0.0, 0.0, 0.0)) -> GPPolicy:
    return GPPolicy().fit(
        positions=labels.positions + np.asarray(offset),
        velocities=labels.velocities,
        orientations=labels.orientations,
        stiffness=labels.stiffness,
        damping=labels.damping,
        gripper=labels.gripper,
        stamps=labels.stamps,
    )


@pytest.fixture(scope="module")
def demonstration():
    return experts.demonstrate("peg_insertion")


def test_the_expert_inserts_the_peg_in_its_own_scene(demonstration):
    m = replay(_policy(demonstration), "peg_insertion").metrics
    assert m["success"]
    assert m["inserted_depth"] == pytest.approx(INSERT_DEPTH, abs=1e-3)
    assert INSERT_DEPTH - 1e-4 <= m["max_inserted_depth"] < INSERT_DEPTH + 2e-3
    assert m["lateral_error"] < 2e-4 and m["peak_force"] < 1.0  # on the axis, touching nothing


def test_the_expert_follows_the_tilted_hole(demonstration):
    # the labels end on the hole's axis, tool z into the hole, wherever the board leans
    _, overrides, _ = sim_task("peg_insertion").sample_scenes[1]  # yawed 20 deg, tilted 12 deg
    labels = experts.demonstrate("peg_insertion", overrides)
    hole = scenes.ground_truth("peg_insertion", overrides)["hole"]
    axis, mouth = np.asarray(hole["axis"]), np.asarray(hole["position"])
    assert np.degrees(np.arccos(axis[2])) == pytest.approx(12.0, abs=1e-6)
    tool_z = Rotation.from_quat(labels.orientations[-1]).apply([0.0, 0.0, 1.0])
    np.testing.assert_allclose(tool_z, -axis, atol=1e-9)
    d = labels.positions[-1] - mouth
    np.testing.assert_allclose(d - (d @ axis) * axis, 0.0, atol=1e-9)
    assert not np.allclose(labels.positions[-1], demonstration.positions[-1], atol=0.02)


@pytest.mark.skipif(not (DATA / "scene_1.mcap").is_file(), reason="sample dataset not built")
def test_the_transported_policy_inserts_into_a_moved_and_tilted_board():
    # the whole chain: tags detected in the rendered images, the GP map, the refit, the replay
    config = pipeline.PipelineConfig(replay=True)
    r = pipeline.generalize(DATA / "demonstration.mcap", DATA / "scene_1.mcap", config=config, use_cache=False)
    m = r.metrics
    assert r.task.name == "peg_insertion" and m["replay_success"] is True
    assert m["replay_inserted_depth"] == pytest.approx(INSERT_DEPTH, abs=2e-3)
    assert m["replay_lateral_error"] < CLEARANCE


def test_the_chamfer_guides_a_peg_that_misses_the_mouth(demonstration):
    # 4 mm off the axis, beyond the 1.5 mm clearance but within the chamfer: the peg touches the chamfer,
    # slides in, and ends within the clearance of the axis
    m = replay(_policy(demonstration, (0.004, 0.0, 0.0)), "peg_insertion").metrics
    assert m["success"] and m["peak_force"] > 5.0
    assert m["lateral_error"] <= CLEARANCE + 1e-3
    assert m["inserted_depth"] == pytest.approx(INSERT_DEPTH, abs=2e-3)


def test_a_policy_left_in_the_old_scene_fails(demonstration):
    # the demonstration's policy where the board moved 6 cm: the peg lands on the board top beside the hole
    _, overrides, _ = sim_task("peg_insertion").sample_scenes[0]
    m = replay(_policy(demonstration), "peg_insertion", overrides).metrics
    assert not m["success"]
    assert m["max_inserted_depth"] < 2e-3 and m["lateral_error"] > 0.03 and m["peak_force"] > 5.0


def test_pt_generate_draws_valid_boards():
    # every drawn board lies above the table (pose refuses one that dips into it) with both tags in view
    task = tasks.get_task("peg_insertion")
    defaults = scenes.default_scene_params("peg_insertion")
    for seed in range(30):
        params = task.generate.scenes.sample(seed, defaults)
        for key, (lo, hi) in task.generate.scenes.ranges.items():
            parts = key.split(".")
            v = params[parts[0]][parts[1]] if len(parts) == 2 else params[parts[0]][parts[1]][int(parts[2])]
            assert lo <= v <= hi
        model, data = scenes.compile_scene("peg_insertion", params)
        T = scenes.camera_pose(model, data)
        cam = params["camera"]
        K = scenes.camera_intrinsics(cam["width"], cam["height"], cam["fovy_deg"])
        for tag in scenes.ground_truth("peg_insertion", params, model, data)["tags"].values():
            corners = np.asarray(tag["corners"])
            pc = (corners - T[:3, 3]) @ T[:3, :3]  # in the optical frame
            uv = pc[:, :2] / pc[:, 2:] * [K[0, 0], K[1, 1]] + [K[0, 2], K[1, 2]]
            assert (pc[:, 2] > 0).all() and (uv > 20).all() and (uv < [cam["width"] - 20, cam["height"] - 20]).all()
