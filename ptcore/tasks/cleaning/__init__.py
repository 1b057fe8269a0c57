"""Cleaning: wipe a curved surface in a zig-zag, in contact, the tool along the surface normal.

Keypoints: a 20 x 20 grid of the surface point cloud (the paper). Policy: the zig-zag is dense
(strokes 5 cm apart), where a nearly noise-free GP policy swings 2 cm off the labels; more noise
and a shorter phase scale keep it on them.

The unit: ``scene.xml`` + :mod:`.scene` (the height-field surface, shaped from ``scene_params``),
:mod:`.expert`, :mod:`.metrics`, :mod:`.unit` (the simulated task: tool, point cloud, sample scenes).
"""

from ptcore.configs import PolicyConfig
from ptcore.tasks.cleaning.unit import UNIT
from ptcore.tasks.generate import GenerateConfig
from ptcore.tasks.registry import register, register_simulator
from ptcore.tasks.task import Task

# pt generate: the surface moved by 5 cm, yawed 20 deg, raised 6-10 cm, tilted up to 15 deg along
# each axis (a slanted desk or drafting board) and bulged up to 10 cm (a car bonnet, a seat's back: more
# than the wiper spring's 4.5 cm of travel, so that a path moved rigidly leaves the surface or bottoms the
# spring out over the bulge); its lowest corner stays >= 1.4 cm above the table (10 cm - tan 15 deg x
# (0.18 + 0.14) m). Tilts up to 8 deg and a 5 cm bulge were within the spring's reach of any rigid map.
GENERATE = GenerateConfig(
    scenes={
        "surface.center.0": [0.50, 0.60],
        "surface.center.1": [-0.05, 0.05],
        "surface.yaw_deg": [-20.0, 20.0],
        "surface.height": [0.10, 0.14],
        "surface.slope_deg.0": [-15.0, 15.0],
        "surface.slope_deg.1": [-15.0, 15.0],
        "surface.curvature": [0.0, 0.10],
    },
    # measured with the gate off (docs/generate.md): successes up to 6.5 cm of position std (one pair; the rest
    # under 3.1 cm)
    gate_std=0.07,
    gate_det_min=0.0,
)

TASK = register(
    Task(
        name="cleaning",
        description="Wipe the surface in a zig-zag in contact, the tool along the surface normal.",
        keypoints=UNIT.keypoints,
        policy=PolicyConfig({"noise": 0.03, "phase_length_scale": 0.02}),
        simulator=register_simulator(UNIT),
        generate=GENERATE,
    )
)
