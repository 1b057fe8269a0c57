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


def episode_source(episode, task: str | None = None, keypoints: str = "auto") -> dict:
    """A recorded demonstration (:class:`ptcore.episodes.Episode`) as a library entry like
    :func:`demonstration_library`'s (``name`` is the file name)."""
    from ptcore.sim.pipeline import demo_labels, episode_keypoints

    task = task or episode.task
    name = getattr(episode.path, "name", None) or str(episode.path)
    return {"name": str(name), "scene_params": episode.metadata.get("scene_params"),
            "keypoints": episode_keypoints(episode, task, keypoints), "labels": demo_labels(episode)}


def rank_library(library: list[dict], scene_keypoints, task: str, top_k: int = 3, seed: int = 0):
    """Rank library entries (dicts from :func:`demonstration_library` / :func:`episode_source`)
    for a scene's :class:`ptcore.types.Keypoints` -> :class:`ptcore.library.Ranking` (names are
    the entries' names), with the task's map options. Keypoints are paired by id per entry."""
    from ptcore import tasks
    from ptcore.library import rank_sources
    from ptcore.sim.pipeline import pair_keypoints

    pairs = [pair_keypoints(s["keypoints"], scene_keypoints) for s in library]
    if len({T.shape for _, T in pairs}) != 1:
        raise ValueError("library: the entries share different keypoint ids with the scene; "
                         "give every demonstration the same keypoint set")
    sources = [{"keypoints": S, "positions": s["labels"]["positions"]} for (S, _), s in zip(pairs, library)]
    return rank_sources(sources, pairs[0][1], top_k=top_k, map_options=tasks.map_options(task),
                        names=[s["name"] for s in library], seed=seed)


def transport_library(library: list[dict], scene_keypoints, task: str, indices, seed: int = 0) -> list[tuple]:
    """Transport the entries ``indices`` (e.g. ``ranking.order[:k]``) to the scene with every label
    -> list of (transported labels dict with velocity_var, TransportResult)."""
    from ptcore.sim.pipeline import pair_keypoints, transport_labels

    out = []
    for i in indices:
        S, T = pair_keypoints(library[i]["keypoints"], scene_keypoints)
        labels, _, result = transport_labels(library[i]["labels"], S, T, task, seed=seed)
        out.append((labels, result))
    return out


def fuse_transported(transported: list[tuple], task: str, policy_options: dict | None = None):
    """Fuse (labels, TransportResult) pairs from :func:`transport_library` -> :class:`ptcore.library.Fusion`
    whose ``policy`` is the fused GPPolicy (the task's policy options)."""
    from ptcore import tasks
    from ptcore.library import fuse

    sets = [{"positions": lab["positions"], "position_std": res.position_std, "velocities": lab["velocities"],
             "velocity_var": lab["velocity_var"], "stamps": lab["stamps"]} for lab, res in transported]
    extra = [{n: lab.get(n) for n in ("orientations", "stiffness", "damping", "gripper")} for lab, _ in transported]
    return fuse(sets, extra_labels=extra, policy_options=tasks.policy_options(task, policy_options))
