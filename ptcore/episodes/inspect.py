"""Summaries and schema validation of episode files (``pt episode info`` / ``pt episode validate``)."""

from __future__ import annotations

import json
from collections import defaultdict
from pathlib import Path

from ptcore.episodes.io import METADATA_NAME, EpisodeError, _decode_metadata_value, read_episode
from ptcore.episodes.schemas import SCHEMAS, TOPIC_SCHEMAS

__all__ = ["summarize", "validate_file"]


def _raw_messages(path: Path):
    """(schema, channel, message) without decoding, streaming (see io.iter_messages)."""
    from mcap.reader import NonSeekingReader, SeekingReader

    topic = None
    with open(path, "rb") as f:
        try:
            reader = SeekingReader(f)
            summary = reader.get_summary()
            if summary is not None and summary.chunk_indexes:
                it = reader.iter_messages(log_time_order=True)
            else:
                f.seek(0)
                it = NonSeekingReader(f).iter_messages(log_time_order=False)
            for schema, channel, message in it:
                topic = channel.topic
                yield schema, channel, message
        except EpisodeError:
            raise
        except Exception as exc:
            raise EpisodeError(path, topic, f"truncated or corrupt MCAP file ({type(exc).__name__}: {exc})") from None


def summarize(path: str | Path) -> dict:
    """File size, header, per-topic schema/count/time span/bytes, and the decoded ``episode`` metadata."""
    from mcap.reader import SeekingReader

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such episode file")
    topics: dict[str, dict] = {}
    for schema, channel, message in _raw_messages(path):
        t = topics.get(channel.topic)
        if t is None:
            t = topics[channel.topic] = {"schema": schema.name if schema else "", "encoding": channel.message_encoding,
                                         "count": 0, "start": message.log_time, "end": message.log_time, "bytes": 0}
        t["count"] += 1
        t["start"] = min(t["start"], message.log_time)
        t["end"] = max(t["end"], message.log_time)
        t["bytes"] += len(message.data)
    meta, header = {}, {}
    with open(path, "rb") as f:
        try:
            reader = SeekingReader(f)
            h = reader.get_header()
            header = {"profile": h.profile, "library": h.library}
            for record in reader.iter_metadata():
                if record.name == METADATA_NAME:
                    meta.update({k: _decode_metadata_value(v) for k, v in record.metadata.items()})
        except Exception as exc:
            raise EpisodeError(path, None, f"truncated or corrupt MCAP file ({type(exc).__name__}: {exc})") from None
    for t in topics.values():
        t["start"], t["end"] = t["start"] / 1e9, t["end"] / 1e9
    starts = [t["start"] for t in topics.values()]
    ends = [t["end"] for t in topics.values()]
    return {
        "path": str(path),
        "size_bytes": path.stat().st_size,
        "header": header,
        "messages": sum(t["count"] for t in topics.values()),
        "start": min(starts) if starts else None,
        "end": max(ends) if ends else None,
        "topics": topics,
        "metadata": meta,
    }


def validate_file(path: str | Path, max_errors: int = 20) -> tuple[int, list[str]]:
    """Check every message against its channel's JSON schema (and ours for known topics), then read it.

    Returns (number of messages checked, list of one-line problems); empty list = valid. Messages
    of unknown topics without a JSON schema are not counted (nothing to check them against).
    """
    import jsonschema

    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such episode file")
    problems: list[str] = []
    counts = defaultdict(int)
    validators: dict[tuple, object] = {}
    n = 0

    def report(msg):
        counts["_total"] += 1
        if len(problems) < max_errors:
            problems.append(msg)

    try:
        for schema, channel, message in _raw_messages(path):
            n += 1
            topic = channel.topic
            if channel.message_encoding != "json":
                report(f"{path}: {topic}: message encoding {channel.message_encoding!r} is not json")
                continue
            if schema is None or schema.encoding != "jsonschema":
                if topic in TOPIC_SCHEMAS:
                    report(f"{path}: {topic}: no jsonschema schema (schema encoding {getattr(schema, 'encoding', None)!r})")
                else:
                    counts["_unchecked"] += 1  # someone else's schemaless topic: nothing to check against
                continue
            if topic in TOPIC_SCHEMAS and schema.name not in TOPIC_SCHEMAS[topic]:
                report(f"{path}: {topic}: unknown schema {schema.name!r} (expected {' or '.join(TOPIC_SCHEMAS[topic])})")
                continue
            key = (schema.id, channel.id)
            if key not in validators:
                try:
                    own = json.loads(schema.data)
                    jsonschema.Draft202012Validator.check_schema(own)
                except (json.JSONDecodeError, UnicodeDecodeError, jsonschema.SchemaError) as exc:
                    report(f"{path}: {topic}: schema {schema.name!r} is not a valid JSON schema ({str(exc).splitlines()[0]})")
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
                report(f"{path}: {topic}: message at log time {message.log_time} ns is not JSON ({exc})")
                continue
            for v in validators[key]:
                err = next(iter(v.iter_errors(msg)), None)
                if err is not None:
                    where = "/".join(map(str, err.absolute_path)) or "(root)"
                    report(f"{path}: {topic}: message at t={message.log_time / 1e9:.9f} s: {where}: {err.message[:200]}")
                    break
    except EpisodeError as exc:
        report(str(exc))
    if not problems:
        try:
            read_episode(path)
        except EpisodeError as exc:
            report(str(exc))
    n -= counts["_unchecked"]
    if counts["_total"] > len(problems):
        problems.append(f"... and {counts['_total'] - len(problems)} more problems")
    return n, problems
