"""Peg insertion as a simulated task: the unit :mod:`ptcore.sim` asks (scene, peg, expert, metrics, samples)."""

from __future__ import annotations

from pathlib import Path

from ptcore.configs import KeypointConfig
from ptcore.sim.task import SimTask
from ptcore.tasks._tags import tag_ground_truth_keypoints
from ptcore.tasks.peg_insertion import expert, scene
from ptcore.tasks.peg_insertion.metrics import PegInsertionMetrics
from ptcore.tasks.peg_insertion.peg import attach_peg

NAME = "peg_insertion"

# The sample data's scenes: (description, scene_params overrides, far outside the demonstration?)
SAMPLE_SCENES: list[tuple[str, dict, bool]] = [
    (
        "board moved 6 cm and tilted 10 deg about its x",
        {"board": {"position": [0.52, 0.06, 0.08], "tilt_deg": [10.0, 0.0]}},
        False,
    ),
    (
        "board moved, yawed 20 deg and tilted 12 deg about its y",
        {"board": {"position": [0.46, -0.05, 0.09], "yaw_deg": 20.0, "tilt_deg": [0.0, 12.0]}},
        False,
    ),
    (
        "board raised 4 cm and tilted 8 / -8 deg",
        {"board": {"position": [0.5, 0.02, 0.12], "tilt_deg": [8.0, -8.0]}},
        False,
    ),
    (
        "board moved 7 cm, yawed -25 deg and tilted -10 deg about its x",
        {"board": {"position": [0.56, -0.04, 0.07], "yaw_deg": -25.0, "tilt_deg": [-10.0, 0.0]}},
        False,
    ),
    (
        "far: board moved 11 cm, yawed 40 deg and tilted 15 / 12 deg",
        {"board": {"position": [0.45, 0.1, 0.1], "yaw_deg": 40.0, "tilt_deg": [15.0, 12.0]}},
        True,
    ),
]


class PegInsertion(SimTask):
    name = NAME
    folder = Path(__file__).resolve().parent
    defaults = scene.DEFAULTS
    camera = scene.CAMERA
    tag_ids = scene.TAG_IDS
    tool = "gripper"
    metrics = PegInsertionMetrics
    keypoints = KeypointConfig("apriltag")
    table_columns = ("inserted_depth", "lateral_error", "peak_force")
    headline = "lateral_error"
    sample_scenes = SAMPLE_SCENES
    sample_description = (
        "Insert the peg held in the hand into the chamfered hole (1.5 mm radial clearance) of the tagged "
        "board (tags 20, 21), along the hole's axis."
    )
    scene_module = scene
    expert_module = expert
    truth_keypoints = staticmethod(tag_ground_truth_keypoints)

    def attach_tool(self, spec, prefix: str) -> None:
        attach_peg(spec, prefix)


UNIT = PegInsertion()
