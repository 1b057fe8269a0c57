"""ROS 1 bags (format v2.0: uncompressed, bz2 or lz4 chunks) as a message source, with rosbags' reader.

The bag's index is read when it is opened; messages then come chunk by chunk in time order (one
chunk decompressed at a time), so memory holds a chunk, never the file. Types come from each
connection's own message definition (:mod:`ptcore.episodes.bag_types`), named as ROS 1 names them
(``geometry_msgs/PoseStamped``, as MCAP ``ros1msg`` schemas do). A latched ``/tf_static`` is a
topic like any other: the reader holds transforms on a ``*_static`` topic for the whole episode.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Iterable, Iterator

from ptcore.episodes.bag_types import bag_channels, bag_records, check_records, iter_bag, short_error
from ptcore.episodes.sources import DamagedRecording

__all__ = ["check_version", "channels", "check_types", "iter_records"]

_VERSION = re.compile(rb"#ROSBAG V(\d+)\.(\d+)\n")


def check_version(path: Path) -> None:
    """A ``#ROSBAG V`` file of another version than 2.0 is one line saying what to do."""
    with open(path, "rb") as f:
        line = f.readline(32)
    m = _VERSION.match(line)
    if m is None:
        raise ValueError(f"{path}: a damaged ROS 1 bag header ({line[:16]!r})")
    if (int(m.group(1)), int(m.group(2))) != (2, 0):
        raise ValueError(f"{path}: ROS 1 bag version {m.group(1).decode()}.{m.group(2).decode()}: only v2.0 is read "
                         "(`rosbag fix` or `rosbag reindex` writes v2.0)")


def _open(path: Path):
    from rosbags.rosbag1 import Reader

    reader = Reader(path)
    try:
        reader.open()
    except Exception as exc:  # ReaderError (index, chunk headers), struct/Unicode errors of a torn record
        text = short_error(exc)
        if "not indexed" in text:
            raise DamagedRecording(path, "ROS 1 bag without an index (an interrupted recording?): run "
                                         "`rosbag reindex` on it") from None
        raise DamagedRecording(path, f"damaged ROS 1 bag: its index cannot be read ({text})") from None
    return reader


def channels(source) -> dict[str, tuple[str, str, str]]:
    path = source.files[0]
    reader = _open(path)
    try:
        return bag_channels(bag_records(reader.connections, 1))
    finally:
        reader.close()


def check_types(source, topics) -> None:
    """Resolve the types of ``topics`` now (DecoderUnavailable names the type), before any message is read."""
    path = source.files[0]
    reader = _open(path)
    try:
        check_records(bag_records(reader.connections, 1), topics, path)
    finally:
        reader.close()


def iter_records(source, topics: Iterable[str] | None, state: dict) -> Iterator[tuple]:
    """(file, schema, channel, message) in time order; ``state`` tracks the last topic read."""
    path = source.files[0]
    reader = _open(path)
    try:
        yield from iter_bag(reader, bag_records(reader.connections, 1), topics, state, path,
                            "damaged ROS 1 bag: a chunk cannot be read")
    finally:
        reader.close()
