"""The keypoints of an episode for the pipeline, and the pairing of a source and a target set.

Method ``auto`` is resolved per episode: the episode's metadata ``keypoints``, else its task's
recipe (:mod:`ptcore.tasks`), else what it observed (``/scene/keypoints``: given, images:
apriltag, clouds: points). ``given`` takes the recorded ``/scene/keypoints``, else the simulator's
ground truth through the task's recipe.

Recorded keypoints: an episode holds one ``/scene/keypoints`` message per observation; a
transported episode holds two, [source, target] (the pair its map was fitted on), and lives in
the target's scene. So the recorded keypoints of an episode are its last message when it is a
transported episode (``metadata.transport``), else its first; ``-K index=K`` picks one.
"""

from __future__ import annotations

import warnings

from ptcore.configs import KEYPOINT_METHODS, KeypointConfig
from ptcore.episodes import Episode
from ptcore.keypoints import extract
from ptcore.keypoints.apriltag import check_tag_size, pair_tags
from ptcore.types import Keypoints

__all__ = ["resolve_keypoint_method", "extract_keypoints", "recorded_keypoints", "pair_keypoints", "episode_name"]


def episode_name(episode: Episode) -> str:
    return str(episode.path) if episode.path is not None else f"<{episode.role} {episode.task}>"


def resolve_keypoint_method(
    episode: Episode, method: str = "auto", options: dict | None = None, task=None
) -> tuple[str, dict]:
    """(method, options) for an episode; ``task``: its :class:`~ptcore.tasks.Task` (recipe under ``options``)."""
    options = dict(options or {})
    if method != "auto":
        if task is not None and task.keypoints.method == method:
            return method, {**task.keypoints.options, **options}
        return method, options
    meta = episode.metadata.get("keypoints")
    if isinstance(meta, str) and meta in KEYPOINT_METHODS and meta != "auto":
        return meta, {**dict(episode.metadata.get("keypoint_options") or {}), **options}
    if task is not None and task.keypoints.method != "auto":
        return task.keypoints.method, {**task.keypoints.options, **options}
    if episode.keypoints:
        return "given", options
    if episode.cameras:
        return "apriltag", options
    if episode.point_clouds:
        return "points", options
    raise ValueError(
        f"{episode_name(episode)}: no observation to take keypoints from "
        "(/scene/keypoints, /camera/color or /scene/points)"
    )


def recorded_keypoints(episode: Episode, index: int | None = None) -> Keypoints:
    """The episode's recorded keypoints (module docstring: last for a transported episode, else first)."""
    if not episode.keypoints:
        raise ValueError(f"{episode_name(episode)}: /scene/keypoints: no keypoints recorded")
    if index is None:
        index = -1 if isinstance(episode.metadata.get("transport"), dict) else 0
    try:
        return episode.keypoints[int(index)]
    except IndexError:
        raise ValueError(
            f"{episode_name(episode)}: /scene/keypoints: no message {index} ({len(episode.keypoints)} recorded)"
        ) from None


def _tag_sizes(episode: Episode):
    """Printed tag sizes: metadata ``tag_size``, else the sizes listed in ``ground_truth.tags``."""
    if episode.metadata.get("tag_size") is not None:
        return episode.metadata["tag_size"]
    gt = episode.metadata.get("ground_truth")
    tags = gt.get("tags") if isinstance(gt, dict) else None
    if tags:
        try:
            return {int(k): float(v["size"]) for k, v in tags.items()}
        except (KeyError, TypeError, ValueError):
            return None
    return None


def extract_keypoints(episode: Episode, method: str, options: dict | None = None, task=None) -> Keypoints:
    """Keypoints of ``episode`` by ``method`` (:func:`ptcore.keypoints.extract`, or ``given``)."""
    options = dict(options or {})
    name = episode_name(episode)
    if method == "recorded":
        return recorded_keypoints(episode, options.get("index"))
    if method == "given":
        if episode.keypoints:
            return recorded_keypoints(episode, options.get("index"))
        sim = task.simulator if task is not None else None
        if sim is not None and isinstance(episode.metadata.get("ground_truth"), dict):
            recipe = task.keypoints
            return sim.ground_truth_keypoints(
                episode,
                KeypointConfig(recipe.method, {**recipe.options, **options}) if recipe.method != "auto" else recipe,
            )
        raise ValueError(
            f"{name}: /scene/keypoints: no keypoints recorded and no ground_truth metadata "
            "(--keypoints given needs one of them)"
        )
    if method == "apriltag" and options.get("tag_size") is None:
        sizes = _tag_sizes(episode)
        if sizes is not None:
            # a size from the file is checked here, naming the file (the extractor would name only tag_size)
            field = "tag_size" if episode.metadata.get("tag_size") is not None else "ground_truth.tags.<id>.size"
            check_tag_size(sizes, f"{name}: metadata {field}")
            options["tag_size"] = sizes
    return extract(episode, method, options)


def pair_keypoints(
    source: Keypoints,
    target: Keypoints,
    method: str = "given",
    options: dict | None = None,
    names: tuple[str, str] = ("source", "target"),
) -> tuple[Keypoints, Keypoints]:
    """Ordered, equal-length (source, target): tags by id; other keypoints by equal or common ids.

    Points of recorded clouds (``points``) carry no correspondence beyond their index: they pair only
    when both clouds have the same number of points (tracked points), never by a common prefix.
    """
    options = options or {}
    if method == "apriltag":
        try:
            return pair_tags(source, target, min_tags=int(options.get("min_tags", 1)))
        except ValueError as exc:
            raise ValueError(f"{names[1]}: {exc} (demonstration {names[0]})") from None
    sid, tid = [str(i) for i in source.ids], [str(i) for i in target.ids]
    if sid == tid:
        return source, target
    if method == "points":
        raise ValueError(
            f"{names[1]}: its {len(target)} cloud points do not pair with the {len(source)} of {names[0]} "
            "(recorded points pair only point for point): use --keypoints grid, or match the clouds "
            "first (ptcore.keypoints.match)"
        )
    common = set(sid) & set(tid)
    if common and len(set(sid)) == len(sid) and len(set(tid)) == len(tid):
        dropped = (len(sid) - len(common)) + (len(tid) - len(common))
        if dropped:
            warnings.warn(f"{names[0]} / {names[1]}: {dropped} keypoint(s) without a partner dropped", stacklevel=2)
        t_index = {i: k for k, i in enumerate(tid)}
        ks = [k for k, i in enumerate(sid) if i in common]
        kt = [t_index[sid[k]] for k in ks]
        return _subset(source, ks), _subset(target, kt)
    if len(source) == len(target):
        return source, target
    raise ValueError(
        f"{names[1]}: {len(target)} keypoints do not pair with the {len(source)} of {names[0]} "
        "(no common ids): use --keypoints grid or match the sets first (ptcore.keypoints.match)"
    )


def _subset(kp: Keypoints, keep: list[int]) -> Keypoints:
    return Keypoints(
        ids=[kp.ids[k] for k in keep],
        points=kp.points[keep],
        frame_id=kp.frame_id,
        source=kp.source,
        stamp=kp.stamp,
        extra=dict(kp.extra),
    )
