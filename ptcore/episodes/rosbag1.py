"""ROS 1 bags (format v2.0: uncompressed, bz2 or lz4 chunks) as a message source, with rosbags' reader.

The bag's index is read when it is opened; messages then come chunk by chunk in time order (one
chunk decompressed at a time), so memory holds a chunk, never the file. Types come from each
connection's own message definition (:mod:`ptcore.episodes.bag_types`), named as ROS 1 names them
(``geometry_msgs/PoseStamped``, as MCAP ``ros1msg`` schemas do). A latched ``/tf_static`` is a
topic like any other: the reader holds transforms on a ``*_static`` topic for the whole episode.
"""

from __future__ import annotations

import functools
import os
import re
import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

from ptcore.episodes.bag_types import bag_channels, bag_records, check_records, iter_bag, short_error
from ptcore.episodes.records import DamagedRecording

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
        raise ValueError(
            f"{path}: ROS 1 bag version {m.group(1).decode()}.{m.group(2).decode()}: only v2.0 is read "
            "(`rosbag fix` or `rosbag reindex` writes v2.0)"
        )


@functools.cache
def _reader_class():
    # heavy, imported on first use: rosbags
    from rosbags.rosbag1 import Reader

    class TopicReader(Reader):
        """rosbags' reader that keeps the index of the ``topics`` connections only (None: all).

        rosbags reads every connection's index when a bag is opened, one Python object per message
        (about 140 bytes and 30 us each: 600 k messages of a 1 kHz topic hold 88 MB for 20 s). The
        index records of other connections are skipped unread; listing a bag's connections reads none.
        """

        topics: set | None = None
        _topic_of: dict | None = None

        def read_index_data(self, pos, indexes):
            offsets = self.index_data_header_offsets
            # the first record goes to rosbags: it finds the offsets of the fields in the record's header
            if self.topics is not None and offsets is not None:
                if self._topic_of is None:
                    self._topic_of = {c.id: c.topic for c in self.connections}  # read before the chunk infos
                start = self.bio.tell()
                head = self.bio.read(55)
                conn = struct.unpack_from("<I", head, offsets[0])[0] if len(head) == 55 else None
                if conn is not None and self._topic_of.get(conn) not in self.topics:
                    self.bio.seek(struct.unpack_from("<I", head, 51)[0], os.SEEK_CUR)  # its data: 12 bytes a message
                    return
                self.bio.seek(start)
            super().read_index_data(pos, indexes)

    return TopicReader


def _open(path: Path, topics=None):
    """rosbags' reader of ``path``, open, holding the index of ``topics`` only (None: all, ``()``: none)."""
    reader = _reader_class()(path)
    reader.topics = None if topics is None else set(topics)
    try:
        reader.open()
    except Exception as exc:  # ReaderError (index, chunk headers), struct/Unicode errors of a torn record
        text = short_error(exc)
        if "not indexed" in text:
            raise DamagedRecording(
                path, "ROS 1 bag without an index (an interrupted recording?): run `rosbag reindex` on it"
            ) from None
        raise DamagedRecording(path, f"damaged ROS 1 bag: its index cannot be read ({text})") from None
    return reader


def channels(source) -> dict[str, tuple[str, str, str]]:
    path = source.files[0]
    reader = _open(path, topics=())
    try:
        return bag_channels(bag_records(reader.connections, 1))
    finally:
        reader.close()


def check_types(source, topics) -> None:
    """Resolve the types of ``topics`` now (DecoderUnavailable names the type), before any message is read."""
    path = source.files[0]
    reader = _open(path, topics=())
    try:
        check_records(bag_records(reader.connections, 1), topics, path)
    finally:
        reader.close()


def iter_records(source, topics: Iterable[str] | None, state: dict) -> Iterator[tuple]:
    """(file, schema, channel, message) in time order; ``state`` tracks the last topic read."""
    path = source.files[0]
    reader = _open(path, topics=topics)
    try:
        yield from iter_bag(
            reader, bag_records(reader.connections, 1), topics, state, path, "damaged ROS 1 bag: a chunk cannot be read"
        )
    finally:
        reader.close()
