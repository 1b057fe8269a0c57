"""Thin adapters from an :class:`~ptcore.episodes.Episode` to the array-level extractors."""

from __future__ import annotations

from contextlib import contextmanager

import numpy as np

__all__ = ["context", "episode_name", "camera_frames", "point_cloud"]


def episode_name(episode) -> str:
    path = getattr(episode, "path", None)
    return (
        str(path)
        if path is not None
        else f"<{getattr(episode, 'role', 'episode')} {getattr(episode, 'task', '')}>".replace(" >", ">")
    )


@contextmanager
def context(episode, topic: str, index: int | None = None):
    """Re-raise any ValueError as a one-line ``"<episode>: <topic>[index]: message"``."""
    try:
        yield
    except ValueError as exc:
        where = f"{topic}[{index}]" if index is not None else topic
        msg = " ".join(str(exc).split())
        prefix = f"{episode_name(episode)}: {where}: "
        if msg.startswith(episode_name(episode) + ":"):
            raise
        raise ValueError(prefix + msg) from exc


_TOPIC = {"color": "/camera/color", "depth": "/camera/depth", "K": "/camera/calibration", "T_base_camera": "/tf"}


def camera_frames(episode, frame, need=("color",)) -> list:
    """``[(index, CameraFrame)]`` for ``frame`` (an index or ``"all"``), checking the fields in ``need``."""
    cams = list(getattr(episode, "cameras", None) or [])
    if not cams:
        with context(episode, "/camera/color"):
            raise ValueError("episode has no camera frames")
    if frame == "all":
        chosen = list(enumerate(cams))
    else:
        try:
            i = int(frame)
        except (TypeError, ValueError):
            with context(episode, "/camera/color"):
                raise ValueError(f"frame must be an index or 'all', got {frame!r}") from None
        if not -len(cams) <= i < len(cams):
            with context(episode, "/camera/color"):
                raise ValueError(f"frame {i} out of range: the episode has {len(cams)} camera frame(s)")
        chosen = [(i % len(cams), cams[i])]
    for i, cam in chosen:
        for name in need:
            if getattr(cam, name, None) is None:
                with context(episode, _TOPIC.get(name, name), i):
                    raise ValueError(f"camera frame has no {name}")
    return chosen


def point_cloud(episode, frame=0):
    """Points (P, 3) of ``/scene/points`` message ``frame`` (or all clouds stacked for ``"all"``), in base."""
    clouds = list(getattr(episode, "point_clouds", None) or [])
    if not clouds:
        with context(episode, "/scene/points"):
            raise ValueError("episode has no point cloud")
    if frame == "all":
        chosen = clouds
    else:
        try:
            i = int(frame)
        except (TypeError, ValueError):
            with context(episode, "/scene/points"):
                raise ValueError(f"cloud must be an index or 'all', got {frame!r}") from None
        if not -len(clouds) <= i < len(clouds):
            with context(episode, "/scene/points"):
                raise ValueError(f"cloud {i} out of range: the episode has {len(clouds)} point cloud(s)")
        chosen = [clouds[i]]
    for c in chosen:
        if getattr(c, "frame_id", "base") not in ("base", "", None):
            with context(episode, "/scene/points"):
                raise ValueError(f"point cloud is in frame {c.frame_id!r}, expected 'base'")
    pts = np.concatenate([np.asarray(c.points, dtype=np.float64).reshape(-1, 3) for c in chosen])
    return pts, chosen[0].stamp
