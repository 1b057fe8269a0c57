"""Where an episode's messages come from: one recording, in any of the containers ROS users have.

- an MCAP file, or a rosbag2 folder of MCAP files (``ros2 bag record -s mcap``): read here, chunk
  by chunk; chunk CRCs are checked as each chunk is read and the data-section CRC (where the
  writer stored one) before the first message;
- a rosbag2 folder with sqlite3 storage (``.db3``, Humble's default; also a lone ``.db3``):
  :mod:`ptcore.episodes.rosbag2_sqlite3`;
- a ROS 1 bag (v2.0, ``.bag``): :mod:`ptcore.episodes.rosbag1`.

Every container yields the same ``(file, schema, channel, message)`` records (the MCAP library's,
or :class:`BagSchema` / :class:`BagChannel` / :class:`BagMessage` with the same fields), so the
roles, adapters and strict checks of the reader are one code path. A damaged file is one line
naming it. A rosbag2 folder is read file after file in the order its metadata lists them; its
``custom_data`` counts as episode metadata.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Iterable, Iterator
from pathlib import Path

from mcap.reader import NonSeekingReader, SeekingReader

from ptcore.episodes.records import (
    RECORDING_KINDS,
    BagChannel,
    BagMessage,
    BagSchema,
    CorruptFile,
    DamagedRecording,
    EpisodeSource,
)
from ptcore.episodes.rosbag1 import check_version
from ptcore.episodes.rosbag2_sqlite3 import check_file

__all__ = [
    "EpisodeSource",
    "open_source",
    "iter_raw",
    "is_rosbag2",
    "recording_kind",
    "discover_episodes",
    "CorruptFile",
    "DamagedRecording",
    "BagSchema",
    "BagChannel",
    "BagMessage",
    "RECORDING_KINDS",
]

_MAGIC = b"\x89MCAP0\r\n"
_ROS1_MAGIC = b"#ROSBAG V"
_SQLITE_MAGIC = b"SQLite format 3\x00"
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END_LEN = 1 + 8 + 4


def is_rosbag2(path: str | Path) -> bool:
    path = Path(path)
    return path.is_dir() and (path / "metadata.yaml").is_file()


def _head(path: Path, n: int = 16) -> bytes:
    try:
        with open(path, "rb") as f:
            return f.read(n)
    except OSError:
        return b""


def recording_kind(path: str | Path) -> str | None:
    """Which recording ``path`` is (a key of :data:`RECORDING_KINDS`), or None when it is none of them.

    By content, not by name: a file's first bytes (MCAP magic, ``#ROSBAG V``, SQLite's header) and a
    folder's ``metadata.yaml`` storage. A ``.mcap`` file whose magic is damaged is still ``mcap``
    (reading it says what is damaged). Nothing is decoded; a folder's kind is not a promise that
    it reads (``open_source`` checks its files).
    """
    path = Path(path)
    if path.is_dir():
        if not is_rosbag2(path):
            return None
        try:
            storage = _rosbag2_info(path).get("storage_identifier", "mcap")
        except ValueError:
            return "rosbag2"  # a damaged metadata.yaml: open_source names the damage
        return "rosbag2-sqlite3" if storage == "sqlite3" else "rosbag2"
    if not path.is_file():
        return None
    head = _head(path)
    if head.startswith(_MAGIC):
        return "mcap"
    if head.startswith(_ROS1_MAGIC):
        return "ros1"  # whatever its name: a valid bag is never read as a damaged MCAP file
    if head.startswith(_SQLITE_MAGIC) and path.suffix in (".db3", ".db"):
        return "rosbag2-sqlite3"
    return "mcap" if path.suffix == ".mcap" else None


def open_source(path: str | Path) -> EpisodeSource:
    """The files of ``path`` (any recording :func:`recording_kind` knows); FileNotFoundError / ValueError."""
    path = Path(path)
    if path.is_file():
        kind = recording_kind(path)
        if kind == "mcap":
            return EpisodeSource(path=path, files=[path])
        if kind == "ros1":
            check_version(path)
            return EpisodeSource(path=path, files=[path], kind="ros1")
        if kind == "rosbag2-sqlite3":
            check_file(path)
            return EpisodeSource(path=path, files=[path], rosbag2=True, kind="rosbag2-sqlite3")
        head = _head(path, 12)
        what = "an empty file" if not head else f"it starts with {head!r}"
        raise ValueError(f"{path}: not an MCAP file, a ROS 1 bag (v2.0) or a rosbag2 recording ({what})")
    if path.is_dir():
        meta = path / "metadata.yaml"
        if not meta.is_file():
            raise ValueError(f"{path}: a folder, not an episode (a rosbag2 folder has a metadata.yaml)")
        return _rosbag2_source(path)
    raise FileNotFoundError(f"{path}: no such episode file")


def _rosbag2_info(path: Path) -> dict:
    # heavy, imported on first use: PyYAML
    import yaml

    meta_path = path / "metadata.yaml"
    try:
        doc = yaml.safe_load(meta_path.read_text())
        info = doc["rosbag2_bagfile_information"]
        if not isinstance(info, dict):
            raise TypeError("rosbag2_bagfile_information is not a mapping")
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise ValueError(
            f"{meta_path}: not a rosbag2 metadata file ({type(exc).__name__}: {' '.join(str(exc).split())[:160]})"
        ) from None
    return info


def _rosbag2_source(path: Path) -> EpisodeSource:
    meta_path = path / "metadata.yaml"
    info = _rosbag2_info(path)
    storage = info.get("storage_identifier", "mcap")
    if storage not in ("mcap", "sqlite3"):
        raise ValueError(
            f"{meta_path}: storage {storage!r}: only mcap and sqlite3 storage are read "
            "(convert with `ros2 bag convert` to storage_id mcap)"
        )
    version = info.get("version")
    if storage == "sqlite3" and isinstance(version, int) and not 1 <= version <= 9:
        raise ValueError(f"{meta_path}: rosbag2 metadata version {version}: versions 1-9 are read")
    suffix = ".mcap" if storage == "mcap" else ".db3"
    names = info.get("relative_file_paths") or sorted(p.name for p in path.glob(f"*{suffix}"))
    files = []
    for name in names:
        f = path / Path(str(name)).name
        if not f.is_file():
            raise ValueError(f"{meta_path}: lists {name!r}, which is not in the folder")
        if storage == "mcap" and f.suffix in (".zstd", ".lz4"):
            raise ValueError(
                f"{f}: file-compressed rosbag2 files are not read (decompress with "
                "`ros2 bag decompress` or record with chunk compression)"
            )
        files.append(f)
    if not files:
        raise ValueError(f"{path}: rosbag2 folder without {suffix} files")
    if storage == "sqlite3":
        for f in files:
            if f.suffix != ".zstd":  # file-compressed: rosbags decompresses it to a temp folder first
                check_file(f)
    custom = info.get("custom_data") or {}
    return EpisodeSource(
        path=path,
        files=files,
        custom_data={str(k): str(v) for k, v in custom.items()},
        rosbag2=True,
        kind="rosbag2" if storage == "mcap" else "rosbag2-sqlite3",
    )


def check_data_crc(f, path) -> None:
    """Compare the data-section CRC in the DataEnd record with the bytes (a writer may store 0 = none)."""
    f.seek(0, 2)
    size = f.tell()
    if size < len(_MAGIC) * 2 + _FOOTER_LEN + _DATA_END_LEN:
        return
    f.seek(size - len(_MAGIC) - _FOOTER_LEN)
    footer = f.read(_FOOTER_LEN)
    if footer[0] != 0x02 or f.read(len(_MAGIC)) != _MAGIC:
        return  # no footer: the linear reader reports the damage
    summary_start = struct.unpack_from("<Q", footer, 9)[0]
    end = summary_start if summary_start else size - len(_MAGIC) - _FOOTER_LEN
    if end < _DATA_END_LEN or end > size:
        raise CorruptFile(f"footer points outside the file (summary start {summary_start})")
    f.seek(end - _DATA_END_LEN)
    rec = f.read(_DATA_END_LEN)
    if rec[0] != 0x0F or struct.unpack_from("<Q", rec, 1)[0] != 4:
        return  # DataEnd with padding or extensions: leave it to the linear reader
    expected = struct.unpack_from("<I", rec, 9)[0]
    if expected == 0:
        return
    f.seek(0)
    crc, left = 0, end - _DATA_END_LEN
    while left > 0:
        block = f.read(min(left, 1 << 22))
        if not block:
            break
        crc = zlib.crc32(block, crc)
        left -= len(block)
    if crc != expected:
        raise CorruptFile(
            f"data section CRC mismatch (stored {expected:#010x}, computed {crc:#010x}): the file is damaged"
        )


def iter_raw(path: Path, topics: Iterable[str] | None = None, state: dict | None = None) -> Iterator[tuple]:
    """(schema, channel, message) of one MCAP file, CRCs checked; ``state`` tracks the last topic read.

    Indexed files are read chunk by chunk in log-time order; files without an index (or without a
    readable footer) linearly. Errors are raised as they come (the caller names the file).
    """
    state = state if state is not None else {}
    topics = list(topics) if topics is not None else None
    with open(path, "rb") as f:
        footer_error = None
        try:
            reader = SeekingReader(f, validate_crcs=True)
            summary = reader.get_summary()
        except Exception as exc:  # no magic, no footer: truncated or not an MCAP file
            footer_error, summary = exc, None
        if summary is not None and summary.chunk_indexes:
            check_data_crc(f, path)
            # heap-ordered by log time, one chunk at a time (log_time_order=False would queue every
            # chunk of the file before the first message: mcap's insert-order queue)
            it = reader.iter_messages(topics=topics, log_time_order=True)
        else:
            # no index: read linearly (log_time_order=True would sort the whole file in memory)
            f.seek(0)
            it = NonSeekingReader(f, validate_crcs=footer_error is None).iter_messages(
                topics=topics, log_time_order=False
            )
        for schema, channel, message in it:
            state["topic"] = channel.topic
            state["n"] = state.get("n", 0) + 1
            state["t"] = message.log_time
            yield schema, channel, message
        if footer_error is not None:
            state["footer_error"] = footer_error


def channels_of(path: Path) -> dict[str, tuple[str, str, str]]:
    """topic -> (schema name, schema encoding, message encoding), from the summary (or a linear scan)."""
    out: dict[str, tuple[str, str, str]] = {}
    with open(path, "rb") as f:
        try:
            summary = SeekingReader(f).get_summary()
        except Exception:
            summary = None
        if summary is not None and summary.channels:
            for ch in summary.channels.values():
                s = summary.schemas.get(ch.schema_id)
                out.setdefault(ch.topic, (s.name if s else "", s.encoding if s else "", ch.message_encoding))
            return out
        f.seek(0)
        state = {"n": 0, "topic": None}
        try:
            for s, ch, m in NonSeekingReader(f).iter_messages(log_time_order=False):
                out.setdefault(ch.topic, (s.name if s else "", s.encoding if s else "", ch.message_encoding))
                state.update(topic=ch.topic, n=state["n"] + 1, t=m.log_time)
        except Exception as exc:
            raise DamagedListing(exc, state) from None
    return out


class DamagedListing(ValueError):
    """Listing a file's channels met damage: ``cause`` and ``state`` (last topic, count, log time)."""

    def __init__(self, cause: Exception, state: dict):
        self.cause, self.state = cause, state
        super().__init__(str(cause))


def discover_episodes(folder: str | Path, recursive: bool = True) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Episodes in a batch folder: ``.mcap`` files, ROS 1 ``.bag`` files, rosbag2 folders (mcap or
    sqlite3 storage) and lone ``.db3`` files.

    Returns (episode paths, skipped [(path, reason)]), both sorted. A rosbag2 folder is one
    episode (its own files are not listed again); a folder with ``.mcap`` files but no
    ``metadata.yaml`` is read as separate files; a file named like a recording (``.bag``,
    ``.db3``) that is not one, or a rosbag2 folder that cannot be opened, is skipped with the reason.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder")
    episodes: list[Path] = []
    skipped: list[tuple[Path, str]] = []

    def take(p: Path):
        try:
            open_source(p)
            episodes.append(p)
        except ValueError as exc:
            skipped.append((p, str(exc).split(": ", 1)[-1]))

    def visit(d: Path):
        for p in sorted(d.iterdir()):
            if p.name.startswith("."):
                continue  # temp files of atomic writes, hidden folders
            if p.is_dir():
                if is_rosbag2(p):
                    take(p)
                elif recursive:
                    visit(p)
            elif p.suffix == ".mcap":
                episodes.append(p)
            elif p.suffix in (".bag", ".db3"):
                take(p)

    if is_rosbag2(folder):
        take(folder)
        return episodes, skipped
    visit(folder)
    return sorted(episodes), sorted(skipped)
