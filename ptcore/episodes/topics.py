"""Which topic of a recording holds which role: the project's topics, a profile's, or topics
unambiguous by their type (:mod:`ptcore.episodes.profile`), checked against the roles' types."""

from __future__ import annotations

from pathlib import Path

from ptcore.episodes.adapters import adapter_for
from ptcore.episodes.bag_types import UnresolvedType
from ptcore.episodes.profile import ROLE_TOPICS, ROLE_TYPES, ROLES, RecordingProfile, as_profile, guess_roles
from ptcore.episodes.sources import DamagedListing, DamagedRecording, EpisodeSource, channels_of, open_source
from ptcore.episodes.streaming import EpisodeError, _container, _describe, _where, read_metadata

__all__ = ["episode_role", "resolve_roles"]

_CANONICAL = ROLE_TOPICS  # role -> the project's topic: the reader's internal key for the role


def _check_types(source: EpisodeSource, topics: list[str]) -> None:
    """In a bag, resolve the types of the topics to be read before reading (one line naming file, topic, type)."""
    container = _container(source)
    if container is None or not topics:
        return
    try:
        container.check_types(source, topics)
    except UnresolvedType as exc:
        raise EpisodeError(exc.file, exc.topic, exc.what) from None
    except DamagedRecording as exc:
        raise EpisodeError(exc.file, "(no topic read)", exc.what) from None


def _channels(source: EpisodeSource) -> dict[str, tuple[str, str, str]]:
    container = _container(source)
    if container is not None:
        try:
            return container.channels(source)
        except DamagedRecording as exc:
            raise EpisodeError(exc.file, "(no topic read)", exc.what) from None
    out: dict[str, tuple[str, str, str]] = {}
    for f in source.files:
        try:
            listed = channels_of(f)
        except DamagedListing as exc:
            raise EpisodeError(
                f,
                exc.state.get("topic") or "(no topic read)",
                f"truncated or corrupt MCAP file: {_describe(exc.cause)}{_where(exc.state)}",
            ) from None
        for topic, info in listed.items():
            out.setdefault(topic, info)
    return out


def resolve_roles(path, channels: dict, profile: RecordingProfile | None):
    """(role -> topic or [topics], notes) for a file: profile first, then the project's topics, then by type.

    Raises EpisodeError for a profile topic the file lacks, a topic whose type does not fit its
    role, and a project topic with a schema we do not know.
    """
    types = {t: info[0] for t, info in channels.items()}
    roles, notes = guess_roles(types, profile)
    named = set()
    if profile is not None:
        named = {r for r in ROLES if (profile.tf_topics if r == "tf" else profile.topic(r)) is not None}
    have = ", ".join(sorted(channels)) or "none"
    # one profile serves a setup's demonstrations and scenes: a named topic the file lacks is left
    # out (the required-topic checks name it); a profile none of whose topics is there is an error
    missing = {}
    for role in list(roles):
        value = roles[role]
        if isinstance(value, str):
            if value not in channels:
                missing[role] = value
                del roles[role]
        else:
            present = [t for t in value if t in channels]
            if not present:
                missing[role] = ", ".join(value)
                del roles[role]
            else:
                roles[role] = present
    if named and missing and not any(r in named for r in roles):
        role, topic = next(iter(missing.items()))
        raise EpisodeError(
            path,
            topic,
            f"none of the profile's topics is in the file (topics in the file: {have}); "
            f"is it the profile for this recording?",
        )
    for role, topic in missing.items():
        notes[role] = f"{topic}: named in the profile, not in the file"
    for role, value in roles.items():
        for topic in [value] if isinstance(value, str) else value:
            type_name, _, encoding = channels[topic]
            if adapter_for(role, type_name) is None:
                accepted = " or ".join(ROLE_TYPES[role])
                if role in named:
                    raise EpisodeError(
                        path,
                        topic,
                        f"type {type_name or '(no schema)'!r} ({encoding}) cannot be the "
                        f"{role} role (needs {accepted}); name another topic in the profile",
                    )
                if topic == _CANONICAL.get(role):
                    raise EpisodeError(path, topic, f"unknown schema {type_name!r} (expected {accepted})")
                raise EpisodeError(path, topic, f"type {type_name!r} does not fit the {role} role (needs {accepted})")
    return roles, notes


def episode_role(path: str | Path, profile=None) -> tuple[str, str]:
    """(role, task) of an episode file or rosbag2 folder without decoding its messages.

    The file's metadata first, then the profile's ``[episode]``; a file that says nothing is a
    demonstration when one of its topics takes the pose role (the reader's rule), else a scene.
    """
    profile = as_profile(profile)
    meta = read_metadata(path)
    extra = profile.episode if profile is not None else {}
    role, task = meta.get("role", extra.get("role")), meta.get("task", extra.get("task", "unknown"))
    if role is None:
        source = open_source(path)
        roles, _ = resolve_roles(Path(path), _channels(source), profile)
        role = "demonstration" if "pose" in roles else "scene"
    return str(role), str(task)


_FRAME_ROLES = ("color", "depth", "calibration", "points", "keypoints")


_LABEL_ROLES = ("pose", "twist", "stiffness", "damping", "gripper", "pose_std", "twist_var")


_STATIC_SUFFIX = "_static"


def _wanted_roles(topics, roles: dict) -> set[str] | None:
    if topics is None:
        return None
    by_topic = {v: r for r, v in _CANONICAL.items()}
    for r, v in roles.items():
        for t in [v] if isinstance(v, str) else v:
            by_topic.setdefault(t, r)
    want = set()
    for t in topics:
        role = t if t in ROLES else by_topic.get(t)
        if role is not None:
            want.add(role)
    if want & set(_LABEL_ROLES):
        want.add("pose")  # the stamps
    if want & set(_FRAME_ROLES):
        want.add("tf")
    return want
