"""Keypoints from observations: AprilTags, gridded point clouds, DINO matches, recorded points; matching.

>>> from ptcore.keypoints import extract, extract_pair, match
>>> kp = extract(episode, "apriltag", AprilTagConfig(tag_size=0.056))      # -> ptcore.Keypoints in base
>>> src, tgt = extract_pair(demo, scene, "grid")                          # paired, same count and order
>>> source, target = match(unordered_source, unordered_target)           # MatchResult (.residual)

Ids: AprilTag ``"<tag>"`` (centre) and ``"<tag>/c0"``..``"<tag>/c7"`` (cube corners); grid, points
and DINO use ints (row-major node index, recorded row, match rank). See docs/keypoints.md.
"""

from __future__ import annotations

import dataclasses

from ptcore.keypoints._episode import episode_name
from ptcore.keypoints.apriltag import AprilTagConfig, detect_tags, extract_apriltag, pair_tags, tag_keypoints
from ptcore.keypoints.dino import DinoConfig, extract_dino
from ptcore.keypoints.grid import GridConfig, extract_grid, grid_cloud
from ptcore.keypoints.match import MatchResult, match
from ptcore.keypoints.points import PointsConfig, check_paired, extract_points

__all__ = [
    "METHODS",
    "default_method",
    "extract",
    "extract_pair",
    "match",
    "MatchResult",
    "AprilTagConfig",
    "GridConfig",
    "DinoConfig",
    "PointsConfig",
    "detect_tags",
    "tag_keypoints",
    "pair_tags",
    "grid_cloud",
    "extract_apriltag",
    "extract_grid",
    "extract_points",
    "extract_dino",
    "check_paired",
]

METHODS = {"apriltag": AprilTagConfig, "grid": GridConfig, "dino": DinoConfig, "points": PointsConfig}


def default_method(episode) -> tuple[str, dict]:
    """(method, config fields) for an episode by what it observed (a point cloud: grid, images: apriltag).
    A task's own recipe is its ``keypoints`` section (:mod:`ptcore.tasks`): callers that know the task pass it."""
    if getattr(episode, "point_clouds", None):
        return "grid", {}
    if getattr(episode, "cameras", None):
        return "apriltag", {}
    raise ValueError(f"{episode_name(episode)}: no /camera/color or /scene/points to take keypoints from")


def _config(method: str, config):
    if method not in METHODS:
        raise ValueError(f"keypoint method must be one of {sorted(METHODS)}, got {method!r}")
    if config is None:
        return METHODS[method]()
    if isinstance(config, dict):
        known = [f.name for f in dataclasses.fields(METHODS[method])]
        for key in config:
            if key not in known:
                raise ValueError(f"{key}: unknown option of keypoint method {method!r} (options: {', '.join(known)})")
        return METHODS[method](**config)
    if not isinstance(config, METHODS[method]):
        raise ValueError(f"config for {method!r} must be a {METHODS[method].__name__}, got {type(config).__name__}")
    return config


def extract(episode, method: str | None = None, config=None):
    """Keypoints (``ptcore.Keypoints``, in base) of one episode by ``method`` (apriltag, grid, points).

    ``config``: the method's config dataclass, a dict of its fields, or None for the defaults.
    ``method`` None: by what the episode observed (:func:`default_method`; a dict ``config`` is merged
    over its options; a task's recipe: pass its method and options). DINO correspondences need two
    images: use :func:`extract_pair`.
    """
    if method is None:
        method, opts = default_method(episode)
        if config is None or isinstance(config, dict):
            config = {**opts, **(config or {})}
    config = _config(method, config)
    if method == "apriltag":
        return extract_apriltag(episode, config)
    if method == "grid":
        return extract_grid(episode, config)
    if method == "points":
        return extract_points(episode, config)
    raise ValueError("dino keypoints are correspondences between two images: use extract_pair(source, target, 'dino')")


def extract_pair(source, target, method: str, config=None, target_config=None):
    """Paired ``(source_keypoints, target_keypoints)``: same length, row k of one matches row k of the other.

    apriltag: tags found in only one episode are dropped from both (with a warning), fewer than
    ``config.min_tags`` common tags is an error; grid: both on an n x n grid (``target_config`` may
    give the target its own ROI); points: counts must agree; dino: best-buddy matches.
    """
    config = _config(method, config)
    if method == "dino":
        return extract_dino(source, target, config)
    tcfg = config if target_config is None else _config(method, target_config)
    a, b = extract(source, method, config), extract(target, method, tcfg)
    if method == "apriltag":
        return pair_tags(a, b, min_tags=config.min_tags)
    if method == "points":
        check_paired(a, b)
    if method == "grid" and len(a) != len(b):
        raise ValueError(f"grid: source has {len(a)} nodes and target {len(b)}: use the same grid size n for both")
    return a, b
