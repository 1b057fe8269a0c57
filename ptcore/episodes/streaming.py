"""Streaming an episode's messages: the container's records one at a time (MCAP chunk by chunk
through the summary's chunk index, linearly when a file has no index; a ROS 1 bag chunk by chunk;
sqlite3 from an SQL cursor: :mod:`ptcore.episodes.sources`), damage as a one-line
:class:`EpisodeError`, and the episode's metadata record."""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from pathlib import Path

from mcap.reader import SeekingReader

from ptcore.episodes import rosbag1, rosbag2_sqlite3
from ptcore.episodes.decoders import Decoders, DecoderUnavailable
from ptcore.episodes.metadata import METADATA_NAME, _decode_metadata_value
from ptcore.episodes.sources import CorruptFile, DamagedRecording, EpisodeSource, iter_raw, open_source

__all__ = ["EpisodeError", "iter_messages", "read_metadata", "source_metadata"]


class EpisodeError(ValueError):
    """A one-line error about an episode file, naming the file and (where known) the topic."""

    def __init__(self, path, topic: str | None, what: str):
        self.path, self.topic = path, topic
        what = " ".join(str(what).split())  # one line, whatever the cause said
        super().__init__(f"{path}: {topic}: {what}" if topic else f"{path}: {what}")


def _describe(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _where(state: dict) -> str:
    if not state.get("n"):
        return "; no complete message before the damage"
    return f"; {state['n']} messages read, the last on {state['topic']} at log time {state['t'] / 1e9:.9f} s"


def _container(source: EpisodeSource):
    """The module reading a bag container (``channels``, ``iter_records``), or None for MCAP files."""
    if source.kind == "ros1":
        return rosbag1
    if source.kind == "rosbag2-sqlite3":
        return rosbag2_sqlite3
    return None


def _iter_source(source: EpisodeSource, topics: Iterable[str] | None) -> Iterator[tuple]:
    """(file, schema, channel, message) over the files of ``source``, damage as one-line EpisodeError."""
    container = _container(source)
    if container is not None:
        state: dict = {}
        try:
            yield from container.iter_records(source, topics, state)
        except DamagedRecording as exc:
            raise EpisodeError(
                exc.file, state.get("topic") or "(no topic read)", f"{exc.what}{_where(state)}"
            ) from None
        return
    for f in source.files:
        state = {}
        try:
            for schema, channel, message in iter_raw(f, topics, state):
                yield f, schema, channel, message
        except EpisodeError:
            raise
        except Exception as exc:  # mcap raises a zoo (McapError, CRC errors, EndOfFile, struct.error, zstd errors...)
            what = (
                "corrupt MCAP file"
                if isinstance(exc, CorruptFile) or "crc" in str(exc).lower()
                else "truncated or corrupt MCAP file"
            )
            raise EpisodeError(
                f, state.get("topic") or "(no topic read)", f"{what}: {_describe(exc)}{_where(state)}"
            ) from None
        if state.get("footer_error") is not None:
            raise EpisodeError(
                f,
                state.get("topic") or "(no topic read)",
                f"truncated MCAP file: no valid footer ({_describe(state['footer_error'])}){_where(state)}",
            )


def iter_messages(
    path: str | Path, topics: Iterable[str] | None = None
) -> Iterator[tuple[str, str, int, object, object]]:
    """Yield ``(topic, schema_name, log_time_ns, decoded, schema_record)`` one message at a time.

    ``decoded`` is a dict for JSON messages and the decoding library's object for CDR, protobuf
    and ROS 1 messages. ``path`` is an MCAP file or a rosbag2 folder. Indexed files are read chunk
    by chunk in log-time order, others linearly; chunk and data CRCs are checked. Damaged files and
    channels without a decoder raise :class:`EpisodeError` naming the file and the topic.
    """
    source = open_source(path)
    decoders = Decoders()
    for f, schema, channel, message in _iter_source(source, topics):
        try:
            decode = decoders.decoder_for(schema, channel)
            decoded = decode(message.data)
        except DecoderUnavailable as exc:
            raise EpisodeError(f, channel.topic, str(exc)) from None
        except Exception as exc:
            raise EpisodeError(
                f,
                channel.topic,
                f"message at log time {message.log_time} ns cannot be decoded as "
                f"{channel.message_encoding} ({_describe(exc)[:200]})",
            ) from None
        yield channel.topic, schema.name if schema is not None else "", message.log_time, decoded, schema


def read_metadata(path: str | Path) -> dict:
    """The decoded ``episode`` metadata record of ``path`` (``{}`` when absent).

    For a rosbag2 folder: its ``metadata.yaml`` ``custom_data``, then the records of its files.
    """
    return source_metadata(open_source(path))[0]


def source_metadata(source: EpisodeSource) -> tuple[dict, dict]:
    """(episode metadata, header {profile, library}) of a source: rosbag2 ``custom_data``, then the
    ``episode`` records of its MCAP files (bags other than MCAP have no such records)."""
    out = {k: _decode_metadata_value(v) for k, v in source.custom_data.items()}
    if source.kind == "ros1":
        return out, {"profile": "ros1", "library": "ROS 1 bag v2.0"}
    if source.kind == "rosbag2-sqlite3":
        return out, {"profile": "ros2", "library": "rosbag2 sqlite3 storage"}
    header: dict = {}
    for f in source.files:
        with open(f, "rb") as fh:
            try:
                reader = SeekingReader(fh)
                h = reader.get_header()
                header = header or {"profile": h.profile, "library": h.library}
                for record in reader.iter_metadata():
                    if record.name == METADATA_NAME:
                        out.update({k: _decode_metadata_value(v) for k, v in record.metadata.items()})
            except Exception as exc:
                raise EpisodeError(f, None, f"truncated or corrupt MCAP file ({_describe(exc)})") from None
    return out, header
