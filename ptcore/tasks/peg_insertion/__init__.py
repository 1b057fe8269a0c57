"""Peg insertion: insert the peg held in the hand into the chamfered hole of a board that is moved and tilted
between scenes.

Keypoints: each of the board's two tags' centre + the 8 corners of a 5 cm cube around it (the AprilTag
recipe of reshelving): 18 points on one rigid body, which observe its tilt. Map: ``method="auto"`` (the
exact GP at this size), an RBF from 10 cm, gamma's rotation by what the tags observe (``rotation="auto"``):
the board turns as one body, so the affine part carries the tilt and the residual stays near zero at the
hole between the tags.

The unit: ``scene.xml`` + :mod:`.scene` (the board, posed from ``scene_params``), :mod:`.peg` (the peg on
the hand), :mod:`.expert`, :mod:`.metrics` (inserted depth, lateral error, peak force), :mod:`.unit`
(the simulated task: tool, sample scenes).
"""

from ptcore.configs import MapConfig
from ptcore.tasks.generate import GenerateConfig
from ptcore.tasks.peg_insertion.unit import UNIT
from ptcore.tasks.registry import register, register_simulator
from ptcore.tasks.task import Task

# pt generate: the board anywhere in a 14 x 16 cm patch in front of the robot at 7-12 cm, yawed up to
# 30 deg and tilted up to 12 deg about each of its axes (the sample scenes' non-far spread); both tags stay
# in the camera's view
GENERATE = GenerateConfig(
    scenes={
        "board.position.0": [0.44, 0.58],
        "board.position.1": [-0.08, 0.08],
        "board.position.2": [0.07, 0.12],
        "board.yaw_deg": [-30.0, 30.0],
        "board.tilt_deg.0": [-12.0, 12.0],
        "board.tilt_deg.1": [-12.0, 12.0],
    },
    gate_std=0.04,
    gate_det_min=0.0,
)

TASK = register(
    Task(
        name="peg_insertion",
        description="Insert the peg held in the hand into the chamfered hole of the tagged board.",
        keypoints=UNIT.keypoints,
        map=MapConfig("auto", rotation="auto", options={"lengthscale": 0.1}),
        simulator=register_simulator(UNIT),
        generate=GENERATE,
    )
)
