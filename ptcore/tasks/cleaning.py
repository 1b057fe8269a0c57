"""Cleaning: wipe a curved surface in a zig-zag, in contact, the tool along the surface normal.

Keypoints: a 20 x 20 grid of the surface point cloud (the paper). Policy: the zig-zag is dense
(strokes 5 cm apart), where a nearly noise-free GP policy swings 2 cm off the labels; more noise
and a shorter phase scale keep it on them.
"""

import numpy as np

from ptcore.configs import KeypointConfig, PolicyConfig
from ptcore.tasks.generate import GenerateConfig
from ptcore.tasks.registry import register, register_simulator
from ptcore.tasks.task import Simulator, Task
from ptcore.types import Keypoints


def surface_ground_truth_keypoints(episode, keypoints: KeypointConfig) -> Keypoints:
    """A 10 x 8 grid on the surface's height function (``ground_truth.surface.params``)."""
    from ptcore.sim.scenes import surface_height_local, surface_to_base  # MuJoCo-side module: deferred

    gt = episode.metadata.get("ground_truth")
    try:
        s = gt["surface"]["params"]
    except (KeyError, TypeError):
        raise ValueError(f"{episode.path}: metadata ground_truth has no surface params") from None
    lu, lv = s["size"][0] / 2, s["size"][1] / 2
    uu, vv = np.meshgrid(np.linspace(-0.9 * lu, 0.9 * lu, 10), np.linspace(-0.9 * lv, 0.9 * lv, 8))
    x, y = surface_to_base(s, uu.ravel(), vv.ravel())
    z = surface_height_local(s, uu.ravel(), vv.ravel())
    ids = [f"u{i}v{j}" for j in range(8) for i in range(10)]
    return Keypoints(ids=ids, points=np.column_stack([x, y, z]), source="given")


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
        keypoints=KeypointConfig("grid"),
        policy=PolicyConfig({"noise": 0.03, "phase_length_scale": 0.02}),
        simulator=register_simulator(
            Simulator(
                "cleaning",
                surface_ground_truth_keypoints,
                ("coverage", "force_mean", "force_std", "alignment_deg_mean"),
            )
        ),
        generate=GENERATE,
    )
)
