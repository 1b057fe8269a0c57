"""The contract of one format's writer (LeRobot, robomimic, MCAP): :class:`FormatWriter`.

One constructor for every format, in scikit-learn's manner: ``__init__`` takes the folder, the split and
every option of ``open_writers`` by keyword and stores each unchanged under its own name (a format reads
the options it uses and ignores the others), then opens what the folder already holds. What a writer
derives from the folder lives in private attributes. The split's commit drives the rest of the
protocol, in this order for each commit::

    plan()            what the next commit will write (the journal records it before the first part)
    add(ep)           stream an episode into the open parts; its number in the split, None if held already
    finish_parts()    rename the parts onto their names
    write_index()     replace the index files atomically
    rollback(plan)    remove the parts an interrupted commit's journal names and reload (at open)
    abort()           remove the temporary files of parts not finished (at close)

and two class-level reads that need no writer: ``present(folder)`` (the folder holds this format) and
``committed(folder, plan)`` ((dataset_index, attempt_index, seed) of the committed episodes, without the
parts of the unfinished commit ``plan``).
"""

from __future__ import annotations

import abc
from pathlib import Path
from typing import ClassVar

from ptcore.datasets.episode import RecordedEpisode

__all__ = ["FormatWriter", "WRITER_OPTIONS"]

# the options every format's constructor takes (``open_writers``'s), beside folder, success and guard
WRITER_OPTIONS = ("fps", "tasks", "robot_type", "valid_fraction", "image_format", "video_codec", "image_encoding")


class FormatWriter(abc.ABC):
    """One format's writer of one split folder (``DATASET/<format>/`` or ``DATASET/failed/<format>/``).

    folder:         the format's folder (made at the first commit)
    success:        True for the successes' split, False for DATASET/failed/
    guard:          the OutputGuard every file goes through
    fps:            the recording rate, None: the first episode's
    tasks:          task name -> description
    robot_type:     the robot's name (LeRobot's info.json)
    valid_fraction: the validation share (robomimic's mask/valid)
    image_format:   "png" or "jpeg" (MCAP images)
    video_codec:    the video encoder, None: the format's default (LeRobot videos)
    image_encoding: "json" or "protobuf" (MCAP images)
    """

    name: ClassVar[str]  # the format's name in ``FORMATS``

    def __init__(
        self,
        folder,
        *,
        success: bool,
        guard,
        fps: float | None = None,
        tasks: dict[str, str] | None = None,
        robot_type: str = "panda",
        valid_fraction: float = 0.1,
        image_format: str = "png",
        video_codec: str | None = None,
        image_encoding: str = "json",
    ):
        self.folder = Path(folder)
        self.success = success
        self.guard = guard
        self.fps = fps
        self.tasks = tasks
        self.robot_type = robot_type
        self.valid_fraction = valid_fraction
        self.image_format = image_format
        self.video_codec = video_codec
        self.image_encoding = image_encoding
        self._open()

    def get_params(self) -> dict:
        """The constructor's options as given (scikit-learn's ``get_params``), folder, success and guard included."""
        return {k: getattr(self, k) for k in ("folder", "success", "guard", *WRITER_OPTIONS)}

    @abc.abstractmethod
    def _open(self) -> None:
        """Read what the folder already holds (its committed episodes, next part numbers)."""

    @staticmethod
    @abc.abstractmethod
    def present(folder: Path) -> bool: ...

    @staticmethod
    @abc.abstractmethod
    def committed(folder: Path, plan: dict | None) -> list[tuple[int, int, int]]: ...

    @abc.abstractmethod
    def plan(self) -> dict: ...

    @abc.abstractmethod
    def add(self, ep: RecordedEpisode) -> int | None: ...

    @abc.abstractmethod
    def finish_parts(self) -> None: ...

    @abc.abstractmethod
    def write_index(self) -> None: ...

    @abc.abstractmethod
    def rollback(self, plan: dict | None) -> None: ...

    @abc.abstractmethod
    def abort(self) -> None: ...
