"""Dressing: pull a sleeve along a mannequin arm (hand, wrist, elbow, shoulder), one tag per segment end.

Keypoints: every detected tag, in increasing id order, is a point of the arm's chain
(``chain="sorted"``: no tag ids are hard-coded), each with the corners of a 5 cm cube around it,
and 4 points on each segment between consecutive tag centres. The paper used the tag centres
only, with which the map folds at a 100-degree elbow; the corners add each segment's orientation,
the segment points keep the segments straight (docs/policy_and_sim.md).
Map: ``method="auto"`` (the exact GP at this size), the rotation of gamma chosen by what the
keypoints determine (``rotation="auto"``: each tag's corners observe its own rotation; on where
they all agree with the global one, a rigid motion of the whole arm; off where the arm bent, where
the global rotation is no segment's and swings the approach 50-60 cm on the real data), RBF from
10 cm, one lengthscale for every axis (``isotropic``, the paper's ``RBF(l)``) under the default
floor: with a lengthscale per principal axis the one across the arm, where the keypoints spread
only over the 5 cm cubes, falls to the floor and the residual decays before the sleeve, which
passes 5-11 cm from the keypoints. Noise std at least 0.1 mm (``min_noise_std``): a nearly rigid
scene's micrometre residual is taken as noise, not interpolated (a warm refit to keypoints noisy
by a millimetre folds such a map). Measured in docs/benchmarks.md (pt bench robot, pt replay).

The unit: ``scene.xml`` + :mod:`.scene` (the mannequin arm, posed from ``scene_params``),
:mod:`.expert`, :mod:`.metrics`, :mod:`.unit` (the simulated task: tool, variants, sample scenes).
"""

from ptcore.configs import MapConfig
from ptcore.tasks.dressing.unit import UNIT
from ptcore.tasks.generate import GenerateConfig
from ptcore.tasks.registry import register, register_simulator
from ptcore.tasks.task import Task

# pt generate: the mannequin's shoulder moved by up to 5 cm, the arm yawed by 15 deg either way, the
# elbow flexed 0-60 deg and the wrist +-15 deg (the sample scenes' non-far spread)
GENERATE = GenerateConfig(
    scenes={
        "shoulder.0": [0.45, 0.55],
        "shoulder.1": [0.26, 0.33],
        "shoulder.2": [0.17, 0.23],
        "yaw_deg": [-105.0, -75.0],
        "elbow_deg": [0.0, 60.0],
        "wrist_deg": [-15.0, 15.0],
    },
    # measured with the gate off (docs/generate.md): successes up to 4.0 cm of position std
    gate_std=0.05,
    gate_det_min=0.0,
)

TASK = register(
    Task(
        name="dressing",
        description="Pull a sleeve along a mannequin arm from beyond the hand to the shoulder.",
        keypoints=UNIT.keypoints,
        map=MapConfig("auto", rotation="auto", options={"lengthscale": 0.1, "isotropic": True, "min_noise_std": 1e-4}),
        simulator=register_simulator(UNIT),
        generate=GENERATE,
    )
)
