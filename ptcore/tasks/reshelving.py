"""Reshelving (the paper's): pick the tagged box, place it in the tagged shelf slot.

Keypoints: each tag's centre + the 8 corners of a 5 cm cube around it (the paper).
Map: the authors' kernel, an RBF starting at 10 cm.
"""

from ptcore.configs import KeypointConfig, MapConfig
from ptcore.tasks._tags import tag_ground_truth_keypoints
from ptcore.tasks.registry import register, register_simulator
from ptcore.tasks.task import Simulator, Task

TASK = register(Task(
    name="reshelving",
    description="Pick the tagged box from the table and place it in the tagged shelf slot.",
    keypoints=KeypointConfig("apriltag"),
    map=MapConfig("gp", options={"lengthscale": 0.1}),
    simulator=register_simulator(Simulator("reshelving", tag_ground_truth_keypoints,
                                           ("position_error", "yaw_error_deg", "grasp_success"))),
))
