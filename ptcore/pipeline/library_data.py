"""Libraries of scripted demonstrations: the same task demonstrated in several scenes.

``demonstration_episodes(task, scenes_overrides)`` records the scripted expert
(:mod:`ptcore.sim.experts`) in each scene as a demonstration :class:`ptcore.episodes.Episode` with
the scene's ``ground_truth`` and ``scene_params`` (nothing is rendered: its keypoints are the
task's recipe at the ground truth, ``--keypoints given``). ``demonstration_library`` turns them
into library entries (the sample reshelving library's sources:
``ptcore.tasks.reshelving.unit.LIBRARY_SOURCES``); ``rank_library`` / ``transport_library`` /
``fuse_transported`` run the pipeline's stages (:mod:`ptcore.pipeline.library`) over entries.
"""

from __future__ import annotations

from ptcore import tasks
from ptcore.episodes import Episode
from ptcore.library import fuse, rank_sources
from ptcore.pipeline import stages
from ptcore.pipeline.config import PipelineConfig
from ptcore.pipeline.keypoints import pair_keypoints
from ptcore.pipeline.library import episode_labels
from ptcore.pipeline.runner import ingest
from ptcore.sim import experts, scenes


def demonstration_episodes(
    task: str, sources: list[tuple[str, dict]], rate_hz: float = 20.0
) -> list[tuple[str, object]]:
    """-> (name, demonstration :class:`ptcore.episodes.Episode`) per source scene (``path`` None;
    metadata ``ground_truth`` and ``scene_params``)."""
    out = []
    for name, overrides in sources:
        params = scenes.resolve_scene_params(task, overrides)
        model, data = scenes.compile_scene(task, params)
        gt = scenes.ground_truth(task, params, model, data)
        L = experts.demonstrate(task, params, rate_hz=rate_hz)
        ep = Episode(
            path=None,
            role="demonstration",
            task=task,
            metadata={"ground_truth": gt, "scene_params": params},
            stamps=L.stamps,
            positions=L.positions,
            orientations=L.orientations,
            velocities=L.velocities,
            angular_velocities=L.angular_velocities,
            stiffness=L.stiffness,
            damping=L.damping,
            gripper=L.gripper,
        )
        out.append((name, ep))
    return out


def demonstration_library(task: str, sources: list[tuple[str, dict]], rate_hz: float = 20.0) -> list[dict]:
    """-> one dict per source scene: ``name``, ``scene_params``, ``episode``, ``keypoints``
    (:class:`ptcore.types.Keypoints`, the task's recipe at the ground truth), ``labels`` (positions,
    velocities, stamps, orientations, stiffness, damping, gripper)."""
    out = []
    for name, ep in demonstration_episodes(task, sources, rate_hz):
        kp = ingest(ep, keypoints="given", task=task).keypoints
        out.append(
            {
                "name": name,
                "scene_params": ep.metadata["scene_params"],
                "episode": ep,
                "keypoints": kp,
                "labels": episode_labels(ep),
            }
        )
    return out


def episode_source(episode, task: str | None = None, keypoints: str = "auto") -> dict:
    """A recorded demonstration (:class:`ptcore.episodes.Episode`) as a library entry like
    :func:`demonstration_library`'s (``name`` is the file name; keypoints by the pipeline's method)."""
    task = task or episode.task
    name = getattr(episode.path, "name", None) or str(episode.path)
    return {
        "name": str(name),
        "scene_params": episode.metadata.get("scene_params"),
        "episode": episode,
        "keypoints": ingest(episode, keypoints=keypoints, task=task).keypoints,
        "labels": episode_labels(episode),
    }


def _paired(library: list[dict], scene_keypoints):

    return [pair_keypoints(s["keypoints"], scene_keypoints, "given", names=(s["name"], "scene")) for s in library]


def _task_config(task: str, seed: int):

    return PipelineConfig(seed=seed).for_task(tasks.get_task(task))


def rank_library(library: list[dict], scene_keypoints, task: str, top_k: int = 3, seed: int = 0):
    """Rank library entries (dicts from :func:`demonstration_library` / :func:`episode_source`)
    for a scene's :class:`ptcore.types.Keypoints` -> :class:`ptcore.library.Ranking` (names are
    the entries' names), the maps fitted by stage fit with the task's map config (as
    :func:`transport_library` fits them). Keypoints are paired by id per entry."""
    config = _task_config(task, seed)
    pairs = _paired(library, scene_keypoints)
    sources = [
        {"keypoints": S.points, "target": T.points, "positions": s["labels"]["positions"]}
        for (S, T), s in zip(pairs, library, strict=False)
    ]
    return rank_sources(
        sources,
        pairs[0][1].points,
        top_k=top_k,
        method=config.map_config()["method"],
        names=[s["name"] for s in library],
        seed=seed,
        fit=lambda i, _s, _t: stages.fit(stages.Paired(*pairs[i]), config, task_name=task).map,
    )


def transport_library(library: list[dict], scene_keypoints, task: str, indices, seed: int = 0) -> list[tuple]:
    """Transport the entries ``indices`` (e.g. ``ranking.order[:k]``) to the scene with every label
    (stages fit + transport with the task's map config) -> list of (transported labels dict with
    velocity_var, TransportResult)."""
    config = _task_config(task, seed)
    pairs = _paired(library, scene_keypoints)
    out = []
    for i in indices:
        S, T = pairs[i]
        fitted = stages.fit(stages.Paired(S, T), config, task_name=task)
        ep, result = stages.transport_episode(fitted.map, library[i]["episode"], S, T)
        out.append((episode_labels(ep), result))
    return out


def fuse_transported(transported: list[tuple], task: str, policy_options: dict | None = None):
    """Fuse (labels, TransportResult) pairs from :func:`transport_library` -> :class:`ptcore.library.Fusion`
    whose ``policy`` is the fused GPPolicy (the task's policy options)."""
    sets = [
        {
            "positions": lab["positions"],
            "position_std": res.position_std,
            "velocities": lab["velocities"],
            "velocity_var": lab["velocity_var"],
            "stamps": lab["stamps"],
        }
        for lab, res in transported
    ]
    extra = [{n: lab.get(n) for n in ("orientations", "stiffness", "damping", "gripper")} for lab, _ in transported]
    return fuse(sets, extra_labels=extra, policy_options=tasks.policy_options(task, policy_options))
