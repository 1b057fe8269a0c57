"""Reshelving (the paper's): pick the tagged box, place it in the tagged shelf slot.

Keypoints: each tag's centre + the 8 corners of a 5 cm cube around it (the paper).
Map: ``method="auto"`` (the exact GP at this size), an RBF starting at 10 cm (the authors'), gamma's
rotation by what the tags observe (``rotation="auto"``). ``--task reshelving-paper`` is the authors'
configuration (no rotation).
"""

from ptcore.configs import KeypointConfig, MapConfig
from ptcore.tasks._tags import tag_ground_truth_keypoints
from ptcore.tasks.registry import register, register_simulator
from ptcore.tasks.task import Simulator, Task

TASK = register(Task(
    name="reshelving",
    description="Pick the tagged box from the table and place it in the tagged shelf slot.",
    keypoints=KeypointConfig("apriltag"),
    # rotation "auto": each tag's cube corners observe its orientation; on where the global rotation
    # brings both tags nearer their own (the sample's scene_3/scene_4, whose box turned 45/90 deg: the GP
    # alone misses the grasp there), off where it takes one away (the real targets 0-9)
    map=MapConfig("auto", rotation="auto", options={"lengthscale": 0.1}),
    simulator=register_simulator(Simulator("reshelving", tag_ground_truth_keypoints,
                                           ("position_error", "yaw_error_deg", "grasp_success"))),
))
