"""What every recording container yields and how a damaged one is reported.

The MCAP library yields ``(schema, channel, message)`` records; a bag's are :class:`BagSchema`,
:class:`BagChannel` and :class:`BagMessage` with the same fields, so the reader has one code path
(:mod:`ptcore.episodes.sources` opens the containers, :mod:`ptcore.episodes.bag_types` decodes the bags').
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "RECORDING_KINDS",
    "EpisodeSource",
    "CorruptFile",
    "DamagedRecording",
    "BagSchema",
    "BagChannel",
    "BagMessage",
]

# what recording_kind() answers, and what each is called in messages
RECORDING_KINDS = {
    "mcap": "MCAP file",
    "rosbag2": "rosbag2 folder (mcap storage)",
    "rosbag2-sqlite3": "rosbag2 recording (sqlite3 storage)",
    "ros1": "ROS 1 bag",
}


class CorruptFile(ValueError):
    """A CRC mismatch or a damaged record (message says which)."""


class DamagedRecording(ValueError):
    """A bag that cannot be read further: ``file`` (the damaged file) and ``what`` (one line)."""

    def __init__(self, file, what: str):
        self.file, self.what = Path(file), " ".join(str(what).split())
        super().__init__(f"{self.file}: {self.what}")


@dataclass
class EpisodeSource:
    """The files of one episode and what its container says about it.

    kind: a key of :data:`RECORDING_KINDS`; ``files``: the MCAP files (``mcap``, ``rosbag2``), the
    ``.db3`` files (``rosbag2-sqlite3``) or the ``.bag`` (``ros1``).
    """

    path: Path
    files: list[Path]
    custom_data: dict = field(default_factory=dict)  # rosbag2 metadata.yaml custom_data (strings)
    rosbag2: bool = False
    kind: str = "mcap"

    @property
    def container(self) -> str:
        return RECORDING_KINDS[self.kind]


@dataclass(frozen=True)
class BagSchema:
    """A bag connection's type, as the MCAP reader's Schema: ``name`` (the bag's own type name),
    ``encoding`` (``ros1msg``, ``ros2msg``, ``ros2idl`` or ``""`` when the bag has no definition),
    ``data`` (the definition text). ``make_decoder()`` -> ``bytes -> message`` (raises
    :class:`ptcore.episodes.decoders.DecoderUnavailable` when the type cannot be resolved)."""

    id: int
    name: str
    encoding: str
    data: bytes
    make_decoder: Callable = field(compare=False, repr=False)


@dataclass(frozen=True)
class BagChannel:
    id: int
    topic: str
    message_encoding: str
    schema_id: int


@dataclass(frozen=True)
class BagMessage:
    log_time: int
    data: bytes
