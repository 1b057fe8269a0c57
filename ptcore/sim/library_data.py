"""Libraries of scripted demonstrations: the same task demonstrated in several scenes.

``demonstration_library(task, scenes_overrides)`` records the scripted expert
(:mod:`ptcore.sim.experts`) in each scene and takes the scene's keypoints from its ground truth
(as ``ptcore.sim.pipeline.given_keypoints`` does for a recorded episode); nothing is rendered.
"""

from __future__ import annotations

from ptcore.sim import experts, scenes

# Source scenes of the sample reshelving library: the default scene and two others, none of them
# one of the five sample scenes (data/reshelving/scene_<k>.mcap).
RESHELVING_SOURCES: list[tuple[str, dict]] = [
    ("default", {}),
    ("box_left_yaw_-30", {"box": {"position": [0.42, -0.2], "yaw_deg": -30.0}}),
    ("shelf_right_yaw_25", {"box": {"position": [0.55, -0.05], "yaw_deg": 30.0},
                            "shelf": {"position": [0.55, 0.28], "yaw_deg": 25.0}}),
]


def demonstration_library(task: str, sources: list[tuple[str, dict]], rate_hz: float = 20.0) -> list[dict]:
    """-> one dict per source scene: ``name``, ``scene_params``, ``keypoints``
    (:class:`ptcore.types.Keypoints`), ``labels`` (positions, velocities, stamps, orientations,
    stiffness, damping, gripper)."""
    from ptcore.episodes import Episode
    from ptcore.sim.pipeline import demo_labels, given_keypoints

    out = []
    for name, overrides in sources:
        params = scenes.resolve_scene_params(task, overrides)
        model, data = scenes.compile_scene(task, params)
        gt = scenes.ground_truth(task, params, model, data)
        L = experts.demonstrate(task, params, rate_hz=rate_hz)
        ep = Episode(path=None, role="demonstration", task=task, metadata={"ground_truth": gt, "scene_params": params},
                     stamps=L.stamps, positions=L.positions, orientations=L.orientations, velocities=L.velocities,
                     angular_velocities=L.angular_velocities, stiffness=L.stiffness, damping=L.damping, gripper=L.gripper)
        out.append({"name": name, "scene_params": params, "keypoints": given_keypoints(ep, task), "labels": demo_labels(ep)})
    return out
