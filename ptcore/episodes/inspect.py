"""Summaries and validation of episode files (``pt episode info`` / ``pt episode validate``)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from ptcore.episodes.adapters import adapter_for
from ptcore.episodes.profile import ROLES, as_profile, profile_toml
from ptcore.episodes.reader import (
    EpisodeError,
    _channels,
    _check_types,
    _iter_source,
    iter_messages,
    read_episode,
    resolve_roles,
    source_metadata,
)
from ptcore.episodes.schemas import SCHEMAS, TOPIC_SCHEMAS
from ptcore.episodes.sources import open_source

__all__ = ["summarize", "validate_file", "guess_profile"]


def _roles_by_topic(roles: dict) -> dict[str, str]:
    out = {}
    for role, value in roles.items():
        for t in [value] if isinstance(value, str) else value:
            out[t] = role
    return out


def summarize(path: str | Path, profile=None) -> dict:
    """File size, header, per-topic schema/encoding/count/time span/bytes/role, and the ``episode`` metadata.

    ``topics[t]["role"]`` is the role the reader gives the topic (with ``profile``, or guessed by
    type without one), or None: the topic is skipped (never decoded). ``notes``: roles left open
    and why; ``roles_error``: why the reader would refuse the file's topics, if it would.
    """
    path = Path(path)
    profile = as_profile(profile)
    source = open_source(path)
    topics: dict[str, dict] = {}
    for _, schema, channel, message in _iter_source(source, None):
        t = topics.get(channel.topic)
        if t is None:
            t = topics[channel.topic] = {
                "schema": schema.name if schema else "",
                "encoding": channel.message_encoding,
                "count": 0,
                "start": message.log_time,
                "end": message.log_time,
                "bytes": 0,
            }
        t["count"] += 1
        t["start"] = min(t["start"], message.log_time)
        t["end"] = max(t["end"], message.log_time)
        t["bytes"] += len(message.data)
    meta, header = source_metadata(source)
    roles, notes, roles_error = {}, {}, None
    try:
        roles, notes = resolve_roles(path, _channels(source), profile)
        _check_types(source, list(_roles_by_topic(roles)))  # a bag's type without definition: said before reading
    except EpisodeError as exc:
        roles_error = str(exc)
    by_topic = _roles_by_topic(roles)
    for name, t in topics.items():
        t["start"], t["end"] = t["start"] / 1e9, t["end"] / 1e9
        t["role"] = by_topic.get(name)
    starts = [t["start"] for t in topics.values()]
    ends = [t["end"] for t in topics.values()]
    size = sum(f.stat().st_size for f in source.files)
    return {
        "path": str(path),
        "size_bytes": size,
        "rosbag2": source.rosbag2,
        "container": source.container,
        "files": [str(f) for f in source.files],
        "header": header,
        "messages": sum(t["count"] for t in topics.values()),
        "start": min(starts) if starts else None,
        "end": max(ends) if ends else None,
        "topics": topics,
        "roles": {r: roles[r] for r in ROLES if r in roles},
        "notes": notes,
        "roles_error": roles_error,
        "metadata": meta,
    }


def guess_profile(path: str | Path, profile=None) -> str:
    """A starter profile (TOML text) for ``path``: the roles the reader would give its topics, the base frame.

    The base frame is the pose topic's ``frame_id`` when the file has a pose, else the root of
    its TF tree (the one frame that is nobody's child), else ``base``.
    """
    path = Path(path)
    profile = as_profile(profile)
    source = open_source(path)
    channels = _channels(source)
    roles, notes = resolve_roles(path, channels, profile)
    base = profile.base_frame if profile is not None else None
    if base is None and "pose" in roles:
        adapt = adapter_for("pose", channels[roles["pose"]][0])
        for _, _, log_time, msg, _ in iter_messages(path, [roles["pose"]]):
            try:
                base = adapt(msg, log_time)[1] or None
            except ValueError:
                pass
            break
    if base is None and "tf" in roles:
        parents, children = set(), set()
        for _topic, schema, log_time, msg, _ in iter_messages(path, roles["tf"]):
            adapt = adapter_for("tf", schema)
            try:
                for _, parent, child, *_ in adapt(msg, log_time):
                    parents.add(parent)
                    children.add(child)
            except ValueError:
                continue
        roots = sorted(parents - children)
        base = roots[0] if len(roots) == 1 else None
    header = f"recording profile for {path.name} (guessed by `pt episode info --profile-out`: check it)"
    if notes:
        header += "\n" + "\n".join(f"{role}: {why}" for role, why in notes.items())
    episode = dict(profile.episode) if profile is not None else {}
    return profile_toml(roles, base_frame=base or "base", episode=episode, header=header)


def validate_file(path: str | Path, max_errors: int = 20, profile=None) -> tuple[int, list[str]]:
    """Check CRCs, every JSON message against its channel's JSON schema (and ours), then read it strictly.

    Returns (number of messages checked, list of one-line problems); empty list = valid. JSON
    messages are checked against their schema; then :func:`read_episode` (with ``profile``)
    decodes every topic that has a role, in any encoding, and checks each required field (the
    message's index is in the line). Messages of topics without a role and without a JSON schema
    are not counted (nothing to check them against).
    """
    # heavy, imported on first use: jsonschema
    import jsonschema

    path = Path(path)
    profile = as_profile(profile)
    source = open_source(path)
    problems: list[str] = []
    counts = defaultdict(int)
    validators: dict[tuple, object] = {}
    n = 0

    def report(msg):
        if msg in problems:
            return  # the same damage met by the listing and by the reading
        counts["_total"] += 1
        if len(problems) < max_errors:
            problems.append(msg)

    try:
        roles, _ = resolve_roles(path, _channels(source), profile)
    except EpisodeError as exc:  # a profile that does not fit, a known topic of an unknown type
        roles = {}
        report(str(exc))
    role_topics = set(_roles_by_topic(roles))

    try:
        for f, schema, channel, message in _iter_source(source, None):
            n += 1
            topic = channel.topic
            if channel.message_encoding != "json":
                if topic not in role_topics:
                    counts["_unchecked"] += 1  # not read, not checked: someone else's topic
                continue  # decoded and checked by the reader below
            if schema is None or schema.encoding != "jsonschema":
                if topic in TOPIC_SCHEMAS:
                    report(
                        f"{f}: {topic}: no jsonschema schema (schema encoding {getattr(schema, 'encoding', None)!r})"
                    )
                elif topic not in role_topics:
                    counts["_unchecked"] += 1  # someone else's schemaless topic: nothing to check against
                continue
            key = (schema.id, channel.id, str(f))
            if key not in validators:
                try:
                    own = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(own)
                except (json.JSONDecodeError, UnicodeDecodeError, jsonschema.SchemaError) as exc:
                    report(
                        f"{f}: {topic}: schema {schema.name!r} is not a valid JSON schema ({str(exc).splitlines()[0]})"
                    )
                    validators[key] = None
                    continue
                vs = [jsonschema.Draft202012Validator(own)]
                if schema.name in SCHEMAS and own != SCHEMAS[schema.name]:
                    vs.append(jsonschema.Draft202012Validator(SCHEMAS[schema.name]))  # the file's copy may differ
                validators[key] = vs
            if validators[key] is None:
                continue
            try:
                msg = json.loads(message.data)
            except (json.JSONDecodeError, UnicodeDecodeError) as exc:
                report(f"{f}: {topic}: message at log time {message.log_time} ns is not JSON ({exc})")
                continue
            for v in validators[key]:
                err = next(iter(v.iter_errors(msg)), None)
                if err is not None:
                    where = "/".join(map(str, err.absolute_path)) or "(root)"
                    report(f"{f}: {topic}: message at t={message.log_time / 1e9:.9f} s: {where}: {err.message[:200]}")
                    break
    except EpisodeError as exc:
        report(str(exc))
    if not problems:
        try:
            read_episode(path, profile=profile)
        except EpisodeError as exc:
            report(str(exc))
    n -= counts["_unchecked"]
    if counts["_total"] > len(problems):
        problems.append(f"... and {counts['_total'] - len(problems)} more problems")
    return n, problems
