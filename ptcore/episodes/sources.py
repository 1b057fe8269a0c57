"""Where an episode's messages come from: one MCAP file, or a rosbag2 folder of MCAP files.

Reading is strict: chunk CRCs are checked as each chunk is read and the data-section CRC (where
the writer stored one) before the first message; a damaged file is one line naming it. A rosbag2
folder (``metadata.yaml`` + ``.mcap`` files, as ``ros2 bag record -s mcap`` leaves it) is read file
after file in the order its metadata lists them; its ``custom_data`` counts as episode metadata.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Iterable, Iterator

__all__ = ["EpisodeSource", "open_source", "iter_raw", "is_rosbag2", "discover_episodes", "CorruptFile"]

_MAGIC = b"\x89MCAP0\r\n"
_FOOTER_LEN = 1 + 8 + 8 + 8 + 4  # opcode, length, summary_start, summary_offset_start, summary_crc
_DATA_END_LEN = 1 + 8 + 4


class CorruptFile(ValueError):
    """A CRC mismatch or a damaged record (message says which)."""


@dataclass
class EpisodeSource:
    """The MCAP files of one episode and what its container says about it."""

    path: Path
    files: list[Path]
    custom_data: dict = field(default_factory=dict)  # rosbag2 metadata.yaml custom_data (strings)
    rosbag2: bool = False


def is_rosbag2(path: str | Path) -> bool:
    path = Path(path)
    return path.is_dir() and (path / "metadata.yaml").is_file()


def open_source(path: str | Path) -> EpisodeSource:
    """The files of ``path`` (an MCAP file or a rosbag2 folder); FileNotFoundError / ValueError."""
    path = Path(path)
    if path.is_file():
        return EpisodeSource(path=path, files=[path])
    if path.is_dir():
        meta = path / "metadata.yaml"
        if not meta.is_file():
            raise ValueError(f"{path}: a folder, not an episode (a rosbag2 folder has a metadata.yaml)")
        return _rosbag2_source(path)
    raise FileNotFoundError(f"{path}: no such episode file")


def _rosbag2_source(path: Path) -> EpisodeSource:
    import yaml

    meta_path = path / "metadata.yaml"
    try:
        doc = yaml.safe_load(meta_path.read_text())
        info = doc["rosbag2_bagfile_information"]
    except (OSError, UnicodeDecodeError, yaml.YAMLError, KeyError, TypeError) as exc:
        raise ValueError(f"{meta_path}: not a rosbag2 metadata file ({type(exc).__name__}: "
                         f"{' '.join(str(exc).split())[:160]})") from None
    storage = info.get("storage_identifier", "mcap")
    if storage != "mcap":
        raise ValueError(f"{meta_path}: storage {storage!r}: only mcap storage is read "
                         "(convert with `ros2 bag convert` to storage_id mcap)")
    names = info.get("relative_file_paths") or sorted(p.name for p in path.glob("*.mcap"))
    files = []
    for name in names:
        f = path / name
        if not f.is_file():
            raise ValueError(f"{meta_path}: lists {name!r}, which is not in the folder")
        if f.suffix in (".zstd", ".lz4"):
            raise ValueError(f"{f}: file-compressed rosbag2 files are not read (decompress with "
                             "`ros2 bag decompress` or record with chunk compression)")
        files.append(f)
    if not files:
        raise ValueError(f"{path}: rosbag2 folder without .mcap files")
    custom = info.get("custom_data") or {}
    return EpisodeSource(path=path, files=files, custom_data={str(k): str(v) for k, v in custom.items()}, rosbag2=True)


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
        raise CorruptFile(f"data section CRC mismatch (stored {expected:#010x}, computed {crc:#010x}): the file is damaged")


def iter_raw(path: Path, topics: Iterable[str] | None = None, state: dict | None = None) -> Iterator[tuple]:
    """(schema, channel, message) of one MCAP file, CRCs checked; ``state`` tracks the last topic read.

    Indexed files are read chunk by chunk in log-time order; files without an index (or without a
    readable footer) linearly. Errors are raised as they come (the caller names the file).
    """
    from mcap.reader import NonSeekingReader, SeekingReader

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
            it = NonSeekingReader(f, validate_crcs=footer_error is None).iter_messages(topics=topics, log_time_order=False)
        for schema, channel, message in it:
            state["topic"] = channel.topic
            state["n"] = state.get("n", 0) + 1
            state["t"] = message.log_time
            yield schema, channel, message
        if footer_error is not None:
            state["footer_error"] = footer_error


def channels_of(path: Path) -> dict[str, tuple[str, str, str]]:
    """topic -> (schema name, schema encoding, message encoding), from the summary (or a linear scan)."""
    from mcap.reader import NonSeekingReader, SeekingReader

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
    """Episodes in a batch folder: ``.mcap`` files and rosbag2 folders.

    Returns (episode paths, skipped [(path, reason)]), both sorted. A rosbag2 folder is one
    episode (its own ``.mcap`` files are not listed again); a folder with ``.mcap`` files but no
    ``metadata.yaml`` is read as separate files; anything else that looks like a recording
    (``.db3``, ``.bag``, a ``metadata.yaml`` without ``.mcap``) is skipped with the reason.
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise ValueError(f"{folder}: not a folder")
    episodes: list[Path] = []
    skipped: list[tuple[Path, str]] = []

    def visit(d: Path, top: bool):
        if not top and is_rosbag2(d):
            try:
                open_source(d)
                episodes.append(d)
            except ValueError as exc:
                skipped.append((d, str(exc).split(": ", 1)[-1]))
            return
        for p in sorted(d.iterdir()):
            if p.name.startswith("."):
                continue  # temp files of atomic writes, hidden folders
            if p.is_dir():
                if recursive or is_rosbag2(p):
                    visit(p, False)
            elif p.suffix == ".mcap":
                episodes.append(p)
            elif p.suffix == ".db3":
                skipped.append((p, "sqlite3 rosbag2 storage is not read (convert with `ros2 bag convert` to mcap)"))
            elif p.suffix == ".bag":
                skipped.append((p, "ROS 1 .bag files are not read (convert with `mcap convert FILE.bag FILE.mcap`)"))
            elif p.name == "metadata.yaml" and top and is_rosbag2(d):
                pass
    if is_rosbag2(folder):
        try:
            open_source(folder)
            return [folder], []
        except ValueError as exc:
            return [], [(folder, str(exc).split(": ", 1)[-1])]
    visit(folder, True)
    return sorted(episodes), sorted(skipped)
