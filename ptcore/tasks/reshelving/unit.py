"""Reshelving as a simulated task: the unit :mod:`ptcore.sim` asks (scene, expert, metrics, variants, samples)."""

from __future__ import annotations

from pathlib import Path

from ptcore.configs import KeypointConfig
from ptcore.sim.moving import Variant
from ptcore.sim.task import SimTask
from ptcore.tasks._tags import tag_ground_truth_keypoints
from ptcore.tasks.reshelving import expert, scene
from ptcore.tasks.reshelving.metrics import ReshelvingMetrics

NAME = "reshelving"

# The sample data's scenes: (description, scene_params overrides, far outside the demonstration?)
SAMPLE_SCENES: list[tuple[str, dict, bool]] = [
    ("box moved 8 cm and yawed 20 deg", {"box": {"position": [0.5, -0.12], "yaw_deg": 20.0}}, False),
    ("shelf moved 6 cm and yawed -15 deg", {"shelf": {"position": [0.6, 0.23], "yaw_deg": -15.0}}, False),
    (
        "box and shelf moved, yawed -25 / 10 deg",
        {"box": {"position": [0.4, -0.22], "yaw_deg": -25.0}, "shelf": {"position": [0.5, 0.17], "yaw_deg": 10.0}},
        False,
    ),
    (
        "box yawed 45 deg, shelf raised to 18 cm and yawed 20 deg",
        {
            "box": {"position": [0.52, -0.08], "yaw_deg": 45.0},
            "shelf": {"position": [0.57, 0.26], "yaw_deg": 20.0, "height": 0.18},
        },
        False,
    ),
    (
        "far: box yawed 90 deg and moved 25 cm, shelf moved 12 cm and yawed 35 deg",
        {"box": {"position": [0.63, 0.0], "yaw_deg": 90.0}, "shelf": {"position": [0.47, 0.31], "yaw_deg": 35.0}},
        True,
    ),
]

# Source scenes of the sample reshelving library: the default scene and two others, none of them
# one of the five sample scenes (data/reshelving/scene_<k>.mcap).
LIBRARY_SOURCES: list[tuple[str, dict]] = [
    ("default", {}),
    ("box_left_yaw_-30", {"box": {"position": [0.42, -0.2], "yaw_deg": -30.0}}),
    (
        "shelf_right_yaw_25",
        {"box": {"position": [0.55, -0.05], "yaw_deg": 30.0}, "shelf": {"position": [0.55, 0.28], "yaw_deg": 25.0}},
    ),
]

_CONVEYOR_2 = Variant(
    NAME,
    "the box carried on a conveyor at 2 cm/s along +x during the reach",
    {"moves": [{"body": "box", "velocity": [0.02, 0.0, 0.0], "start": 0.0}]},
)
VARIANTS = {
    "conveyor-2": _CONVEYOR_2,
    "conveyor-5": Variant(
        NAME,
        "the box carried on a conveyor at 5 cm/s along +x during the reach",
        {"moves": [{"body": "box", "velocity": [0.05, 0.0, 0.0], "start": 0.0}]},
    ),
    "shelf-bump": Variant(
        NAME,
        "the shelf bumped 4 cm along +x and 3 deg at t = 5 s, over 0.3 s (during the carry)",
        {"moves": [{"body": "shelf", "translation": [0.04, 0.0, 0.0], "yaw_deg": 3.0, "start": 5.0, "duration": 0.3}]},
    ),
    "conveyor": _CONVEYOR_2,
}


class Reshelving(SimTask):
    name = NAME
    folder = Path(__file__).resolve().parent
    defaults = scene.DEFAULTS
    camera = scene.CAMERA
    tag_ids = scene.TAG_IDS
    tool = "gripper"
    metrics = ReshelvingMetrics
    keypoints = KeypointConfig("apriltag")
    table_columns = ("position_error", "yaw_error_deg", "grasp_success")
    headline = "position_error"
    moving_columns = ("motion_box_held_t",)
    variants = VARIANTS
    sample_scenes = SAMPLE_SCENES
    sample_description = "Pick the tagged box (tag 0) from the table and place it in the tagged shelf slot (tag 1)."

    def pose(self, spec, params: dict) -> None:
        scene.pose(spec, params)

    def truth(self, model, data, params: dict, out: dict) -> None:
        scene.truth(model, data, params, out)

    def expert(self, params: dict, rate_hz: float, t0: float):
        return expert.demonstrate(params, rate_hz=rate_hz, t0=t0)

    def ground_truth_keypoints(self, episode, keypoints):
        return tag_ground_truth_keypoints(episode, keypoints)


UNIT = Reshelving()
