"""Dressing as a simulated task: the unit :mod:`ptcore.sim` asks (scene, expert, metrics, variants, samples)."""

from __future__ import annotations

from pathlib import Path

from ptcore.configs import KeypointConfig
from ptcore.sim.moving import Variant
from ptcore.sim.task import SimTask
from ptcore.tasks._tags import tag_ground_truth_keypoints
from ptcore.tasks.dressing import expert, scene
from ptcore.tasks.dressing.metrics import DressingMetrics

NAME = "dressing"

# The sample data's scenes: (description, scene_params overrides, far outside the demonstration?)
SAMPLE_SCENES: list[tuple[str, dict, bool]] = [
    ("elbow flexed 40 deg", {"elbow_deg": 40.0}, False),
    (
        "shoulder moved and raised 2 cm, arm yawed -100 deg",
        {"shoulder": [0.55, 0.28, 0.22], "yaw_deg": -100.0},
        False,
    ),
    (
        "shoulder moved, arm yawed -80 deg, elbow 35 deg, wrist 15 deg",
        {"shoulder": [0.46, 0.32, 0.18], "yaw_deg": -80.0, "elbow_deg": 35.0, "wrist_deg": 15.0},
        False,
    ),
    (
        "elbow flexed 60 deg, arm yawed -95 deg",
        {"shoulder": [0.48, 0.3, 0.2], "yaw_deg": -95.0, "elbow_deg": 60.0},
        False,
    ),
    (
        "far: elbow flexed 100 deg, shoulder moved 10 cm, arm yawed -100 deg",
        {"shoulder": [0.4, 0.32, 0.2], "yaw_deg": -100.0, "elbow_deg": 100.0},
        True,
    ),
]

VARIANTS = {
    "arm-rotate": Variant(
        NAME,
        "the arm rotating 8 deg about the shoulder (vertical axis) over t = 0.5-3.5 s",
        {"moves": [{"body": "upper_arm", "yaw_deg": 8.0, "start": 0.5, "duration": 3.0}]},
    ),
}


class Dressing(SimTask):
    name = NAME
    folder = Path(__file__).resolve().parent
    defaults = scene.DEFAULTS
    camera = scene.CAMERA
    tag_ids = scene.TAG_IDS
    tool = "ring"
    metrics = DressingMetrics
    keypoints = KeypointConfig("apriltag", {"chain": "sorted", "chain_points": 4})
    table_columns = ("min_distance", "peak_contact_force", "passed_shoulder")
    headline = "peak_contact_force"
    moving_columns = ("progress",)
    variants = VARIANTS
    sample_scenes = SAMPLE_SCENES
    sample_description = (
        "Pull a sleeve (the ring tool) from beyond the hand along hand, wrist, elbow to the shoulder of a "
        "mannequin arm (tags 10-13)."
    )
    scene_module = scene
    expert_module = expert
    truth_keypoints = staticmethod(tag_ground_truth_keypoints)


UNIT = Dressing()
