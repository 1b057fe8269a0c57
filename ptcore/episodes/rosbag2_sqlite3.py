"""rosbag2 recordings with sqlite3 storage (``.db3``, Humble's default) as a message source, with rosbags' reader.

A folder (``metadata.yaml`` + ``<name>_0.db3``, ``<name>_1.db3``, ..., metadata versions 1-9) or a
lone ``.db3``. Messages come from an SQL cursor in time order, file after file, so memory holds
one message at a time. Types come from the bag's ``message_definitions`` table where it has one
(rosbag2 from Iron on); older bags have none, and their standard types come from rosbags' Humble
store (:mod:`ptcore.episodes.bag_types`). Each ``.db3`` is checked against the size its own
header gives before it is opened, so a truncated file is one line naming it.
"""

from __future__ import annotations

import struct
from collections.abc import Iterable, Iterator
from pathlib import Path

from ptcore.episodes.bag_types import bag_channels, bag_records, check_records, iter_bag, short_error
from ptcore.episodes.records import DamagedRecording

__all__ = ["check_file", "channels", "check_types", "iter_records"]

_HEADER = 100


def check_file(path: Path) -> None:
    """A ``.db3`` shorter than its header says (an interrupted copy or recording) is a DamagedRecording."""
    size = path.stat().st_size
    with open(path, "rb") as f:
        head = f.read(_HEADER)
    if len(head) < _HEADER or not head.startswith(b"SQLite format 3\x00"):
        raise DamagedRecording(path, f"truncated or not an sqlite3 database ({size} bytes, no complete sqlite3 header)")
    page = struct.unpack_from(">H", head, 16)[0]
    page = 65536 if page == 1 else page
    pages, counter, valid_for = struct.unpack_from(">I", head, 28)[0], head[24:28], head[92:96]
    if pages and counter == valid_for and size < page * pages:
        raise DamagedRecording(
            path,
            f"truncated sqlite3 database: its header gives {pages} pages of {page} bytes "
            f"({page * pages} bytes), the file has {size}",
        )


def _open(source):
    # heavy, imported on first use: rosbags
    from rosbags.rosbag2 import Reader

    for f in source.files:
        if f.suffix != ".zstd":
            check_file(f)
    where = source.files[0] if len(source.files) == 1 else source.path
    reader = Reader(source.path)
    try:
        reader.open()
    except Exception as exc:  # ReaderError, apsw's CorruptError / NotADBError
        raise DamagedRecording(
            where, f"damaged rosbag2 sqlite3 recording: it cannot be opened ({short_error(exc)})"
        ) from None
    return reader, where


def channels(source) -> dict[str, tuple[str, str, str]]:
    reader, _ = _open(source)
    try:
        return bag_channels(bag_records(reader.connections, 2))
    finally:
        reader.close()


def check_types(source, topics) -> None:
    """Resolve the types of ``topics`` now (DecoderUnavailable names the type), before any message is read."""
    reader, where = _open(source)
    try:
        check_records(bag_records(reader.connections, 2), topics, where)
    finally:
        reader.close()


def iter_records(source, topics: Iterable[str] | None, state: dict) -> Iterator[tuple]:
    """(file, schema, channel, message) in time order within each file; ``state`` tracks the last topic read."""
    reader, where = _open(source)
    try:
        yield from iter_bag(
            reader,
            bag_records(reader.connections, 2),
            topics,
            state,
            where,
            "damaged sqlite3 database: a message cannot be read",
        )
    finally:
        reader.close()
