"""Reshelving (the paper's): pick the tagged box, place it in the tagged shelf slot.

Keypoints: each tag's centre + the 8 corners of a 5 cm cube around it (the paper).
Map: ``method="auto"`` (the exact GP at this size), an RBF starting at 10 cm (the authors'), gamma
with its rotation. ``--task reshelving-paper`` is the authors' configuration (no rotation).
"""

from ptcore.configs import KeypointConfig, MapConfig
from ptcore.tasks._tags import tag_ground_truth_keypoints
from ptcore.tasks.registry import register, register_simulator
from ptcore.tasks.task import Simulator, Task

TASK = register(Task(
    name="reshelving",
    description="Pick the tagged box from the table and place it in the tagged shelf slot.",
    keypoints=KeypointConfig("apriltag"),
    # rotation on: each tag's cube corners observe its orientation, and the sample's box yaws; with
    # rotation="auto" (off for 2 tags) the GP alone misses the grasp on scene_3/scene_4
    map=MapConfig("auto", rotation=True, options={"lengthscale": 0.1}),
    simulator=register_simulator(Simulator("reshelving", tag_ground_truth_keypoints,
                                           ("position_error", "yaw_error_deg", "grasp_success"))),
))
