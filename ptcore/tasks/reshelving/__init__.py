"""Reshelving (the paper's): pick the tagged box, place it in the tagged shelf slot.

Keypoints: each tag's centre + the 8 corners of a 5 cm cube around it (the paper).
Map: ``method="auto"`` (the exact GP at this size), an RBF starting at 10 cm (the authors'), gamma's
rotation by what the tags observe (``rotation="auto"``). ``--task reshelving-paper`` is the authors'
configuration (no rotation).

The unit: ``scene.xml`` + :mod:`.scene` (the box and the shelf, posed from ``scene_params``),
:mod:`.expert`, :mod:`.metrics`, :mod:`.unit` (the simulated task: tool, variants, sample scenes).
"""

from ptcore.configs import MapConfig
from ptcore.tasks.generate import GenerateConfig
from ptcore.tasks.registry import register, register_simulator
from ptcore.tasks.reshelving.unit import UNIT
from ptcore.tasks.task import Task

# pt generate: the box anywhere on the table in front of the robot (yawed up to 30 deg), the shelf
# moved, yawed and raised within the sample scenes' spread (.unit.SAMPLE_SCENES); both tags
# stay in the camera's view and the box clear of the shelf's posts
GENERATE = GenerateConfig(
    scenes={
        "box.position.0": [0.38, 0.54],
        "box.position.1": [-0.24, -0.10],
        "box.yaw_deg": [-30.0, 30.0],
        "shelf.position.0": [0.48, 0.62],
        "shelf.position.1": [0.15, 0.27],
        "shelf.yaw_deg": [-20.0, 20.0],
        "shelf.height": [0.12, 0.18],
    },
    # measured with the gate off (docs/generate.md, 200 seeds): the std does not predict a missed grasp here
    # (failures at 2.3-4.1 cm, successes 0.6-5.0 cm), so the gate sits past the successes with half a cm to
    # spare and catches only maps far off what any success needed (4 cm, set on an earlier map, rejected 20
    # successes for 2 failures)
    gate_std=0.055,
    gate_det_min=0.0,
)

TASK = register(
    Task(
        name="reshelving",
        description="Pick the tagged box from the table and place it in the tagged shelf slot.",
        keypoints=UNIT.keypoints,
        # rotation "auto": each tag's cube corners observe its orientation; on where the global rotation
        # brings both tags nearer their own (the sample's scene_3/scene_4, whose box turned 45/90 deg: the GP
        # alone misses the grasp there), off where it takes one away (the real targets 0-9)
        map=MapConfig("auto", rotation="auto", options={"lengthscale": 0.1}),
        simulator=register_simulator(UNIT),
        generate=GENERATE,
    )
)
