"""Read episodes from MCAP files, rosbag2 folders (mcap or sqlite3 storage) and ROS 1 bags, any encoding.

Reading streams: messages come one at a time from the container's reader, so memory holds the
decoded arrays, not the file. Only the topics that get a role are decoded (see
``ptcore.episodes.profile``). :func:`read_episode` runs the stages, each in its module:

- topic discovery (:mod:`ptcore.episodes.topics`): which topic holds which role, checked types;
- streaming (:mod:`ptcore.episodes.streaming`): the container's records, damage as one line;
- decoding (:mod:`ptcore.episodes.decoding`): messages to the adapters' tuples, collected by role;
- assembly (:mod:`ptcore.episodes.assembly`): the episode's identity, the required topics, the
  labels on the pose stamps and everything in the base frame.
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

from ptcore.episodes.assembly import (
    build_episode,
    check_required,
    episode_identity,
    finite_difference_angular_velocities,
    finite_difference_velocities,
)
from ptcore.episodes.decoders import Decoders
from ptcore.episodes.decoding import MessageCollector, _read_tf
from ptcore.episodes.decoding import _decode_image as _decode_image  # re-exported: tests decode images with it
from ptcore.episodes.metadata import METADATA_NAME
from ptcore.episodes.profile import as_profile
from ptcore.episodes.sources import open_source
from ptcore.episodes.streaming import EpisodeError, iter_messages, read_metadata

# re-exported for ptcore.episodes.inspect, which reads the stages one by one
from ptcore.episodes.streaming import _iter_source as _iter_source
from ptcore.episodes.streaming import source_metadata as source_metadata
from ptcore.episodes.topics import _channels as _channels
from ptcore.episodes.topics import _check_types, _wanted_roles, episode_role, resolve_roles
from ptcore.episodes.types import Episode

__all__ = [
    "EpisodeError",
    "read_episode",
    "iter_messages",
    "read_metadata",
    "resolve_roles",
    "episode_role",
    "finite_difference_velocities",
    "finite_difference_angular_velocities",
    "LABEL_TOPICS",
    "OBSERVATION_TOPICS",
    "METADATA_NAME",
]


LABEL_TOPICS = ("/ee/pose", "/ee/twist", "/ee/stiffness", "/ee/damping", "/ee/gripper", "/ee/pose_std", "/ee/twist_var")


OBSERVATION_TOPICS = ("/camera/color", "/camera/depth", "/scene/points", "/scene/keypoints")


CAMERA_TOPICS = ("/camera/color", "/camera/depth", "/camera/calibration", "/tf")


def read_episode(path: str | Path, topics: Iterable[str] | None = None, *, profile=None) -> Episode:
    """Read an episode (an MCAP file or a rosbag2 folder) into typed arrays.

    topics: read only these (the project's topic names, e.g. ``LABEL_TOPICS``, or role names;
    ``/ee/pose`` is added when any label is asked for). profile: None, a TOML path or a
    :class:`RecordingProfile` saying which topic holds which role and the base frame; without
    one, the project's topics and then topics unambiguous by type are used. Topics that get no
    role are never decoded. Raises :class:`EpisodeError` (a ValueError) with one line naming the
    file and topic for a damaged file (CRCs are checked), a missing or malformed field (with the
    message's index), a missing required topic, a topic whose type does not fit its role, an
    encoding without a decoder, a missing TF link, non-monotonic time or a NaN in a pose;
    FileNotFoundError if there is no file.
    """
    path = Path(path)
    profile = as_profile(profile)
    source = open_source(path)
    channels = _channels(source)
    roles, _notes = resolve_roles(path, channels, profile)
    want = _wanted_roles(topics, roles)
    topic_role = _topic_roles(roles, want)
    _check_types(
        source, [t for r, v in roles.items() if want is None or r in want for t in ([v] if isinstance(v, str) else v)]
    )
    base = profile.base_frame if profile is not None else "base"
    joints = profile.gripper_joints if profile is not None else ()
    name_of = {r: (v if isinstance(v, str) else ", ".join(v)) for r, v in roles.items()}
    decoders = Decoders()
    got = MessageCollector(base, joints)
    got.read(source, topic_role, decoders)
    if (
        "tf" not in topic_role.values()
        and "tf" in roles
        and any(fr not in ("", base) for key in ("/ee/pose", "/ee/twist") for fr in got.frames[key])
    ):
        _read_tf(source, roles["tf"], got.tree, base, decoders)  # a labels-only read that needs TF after all
    got.tree.finish()
    meta, role, task = episode_identity(path, profile, base, got.seen)
    check_required(path, role, want, got.seen, name_of, profile, channels)
    return build_episode(path, role, task, meta, got, base, name_of, profile)


def _topic_roles(roles: dict, want) -> dict[str, str]:
    """topic -> role of the roles to read (``want``; None: all)."""
    topic_role: dict[str, str] = {}
    for role, value in roles.items():
        if want is not None and role not in want:
            continue
        for t in [value] if isinstance(value, str) else value:
            topic_role[t] = role
    return topic_role
