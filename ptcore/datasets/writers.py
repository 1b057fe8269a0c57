"""The dataset folder: one writer per format and split, committed together (see ``ptcore.datasets``)."""

from __future__ import annotations

import contextlib
import json
import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ptcore.datasets import lerobot, mcap_episodes, robomimic
from ptcore.datasets.episode import RecordedEpisode
from ptcore.datasets.lerobot import video_codec_available
from ptcore.datasets.parts import remove_stale_temps
from ptcore.io import OutputGuard
from ptcore.locks import FolderLockedError, folder_lock

FORMATS = ("lerobot", "robomimic", "mcap")
SPLITS = {"success": "", "failed": "failed"}  # split -> sub-folder of DATASET
JOURNAL = ".commit.json"  # an open commit of one split: what to remove if it never ends


@dataclass(frozen=True)
class ExistingEpisode:
    """One committed episode of a dataset folder.

    index:         the generator's attempt index (``RecordedEpisode.index``)
    seed:          the scene seed
    success:       False for the episodes under DATASET/failed/
    dataset_index: its number in its split (LeRobot episode_index, robomimic demo_<k>, MCAP episode_<k>)
    formats:       the formats that hold it
    """

    index: int
    seed: int
    success: bool
    dataset_index: int
    formats: tuple[str, ...]


def open_writers(
    root,
    formats: Iterable[str] = FORMATS,
    *,
    fps: float | None = None,
    tasks: dict[str, str] | None = None,
    robot_type: str = "panda",
    commit_every: int = 25,
    valid_fraction: float = 0.1,
    image_format: str = "png",
    video_codec: str | None = None,
    guard: OutputGuard | None = None,
    image_size=None,
    image_encoding: str = "json",
) -> DatasetWriters:
    """Open (create or append to) the dataset folder ``root`` for the given formats.

    formats:        any of "lerobot", "robomimic", "mcap" (default all three)
    fps:            the recording rate (LeRobot needs a whole number); None takes the first episode's
    tasks:          task name -> natural-language description (LeRobot's tasks.parquet); default the name
    robot_type:     LeRobot's info.json robot_type
    commit_every:   commit after this many episodes (each commit closes the part files and updates the indices)
    valid_fraction: robomimic's mask/valid share (every round(1/f)-th demo; stable when appending)
    image_format:   MCAP images, "png" (lossless) or "jpeg"
    image_encoding: MCAP images as "json" (foxglove.CompressedImage in the project's JSON layout, default) or
                    "protobuf" (the same schema as Foxglove's protobuf, which Rerun also decodes into images)
    video_codec:    LeRobot videos, None: libsvtav1 when PyAV has it, else libx264
    image_size:     the cameras' size (an int or (H, W)), optional: checked here, before any work, as the
                    episodes would be (the LeRobot video needs even sides)
    guard:          the run's OutputGuard: the folder may not be one of its inputs (the files under the folder
                    are the writers' own, and the index files are replaced at each commit whatever its overwrite)

    An existing dataset is appended to: earlier episodes keep their numbers and files. The parts of a
    commit that a killed run left unfinished are removed first. Raises ValueError (one line) for an
    unknown format, a bad option or a folder that is not a dataset of these formats.
    """
    return DatasetWriters(
        root,
        formats,
        fps=fps,
        tasks=tasks,
        robot_type=robot_type,
        commit_every=commit_every,
        valid_fraction=valid_fraction,
        image_format=image_format,
        video_codec=video_codec,
        guard=guard,
        image_size=image_size,
        image_encoding=image_encoding,
    )


def existing_episodes(root, formats: Iterable[str] = FORMATS) -> list[ExistingEpisode]:
    """The committed episodes of the dataset folder ``root`` (successes and failures), read only.

    An episode is listed when every one of ``formats`` that the folder holds has it (an episode that a
    kill left in one format only is not listed: the generator makes it again, and the writers then add it
    only to the formats that lack it). Empty for a folder that does not exist. An unfinished commit is
    ignored (its parts are not counted).
    """
    return _existing(Path(root), _check_formats(formats))


def recover(root, formats: Iterable[str] = FORMATS) -> list[ExistingEpisode]:
    """Bring a dataset folder that a killed run left back to its last commit (remove the interrupted
    commit's files and temporary files, rebuild the index files) and return its episodes. ``open_writers``
    does the same when it opens a folder; call this to read a folder with other tools before resuming."""
    writers = open_writers(root, formats)
    for name in SPLITS:
        if (writers.root / SPLITS[name]).is_dir():
            writers._split(name)
    writers.close()
    return existing_episodes(root, formats)


class DatasetWriters:
    """The writers of one dataset folder; use ``open_writers``.

    ``add_episode(ep)`` validates ``ep`` and streams it into the split its ``success`` selects (in each
    format that does not hold its ``index`` yet) and returns its number in that split;
    ``commit()`` makes every episode added so far part of the dataset; ``close()`` commits and closes.
    While open they hold the folder's lock (:func:`ptcore.locks.folder_lock`, exclusive): a second writer of
    the same folder, in another process or in this one, is refused with :class:`ptcore.locks.FolderLockedError`
    (a ValueError too); a lock left by a killed run is no obstacle (the kernel freed it).
    A context manager: leaving the block closes (commits) even on an exception.
    """

    def __init__(
        self,
        root,
        formats,
        *,
        fps,
        tasks,
        robot_type,
        commit_every,
        valid_fraction,
        image_format,
        video_codec,
        guard,
        image_size=None,
        image_encoding="json",
    ):
        self.root = Path(root)
        self.formats = _check_formats(formats)
        if fps is not None and not float(fps) > 0:
            raise ValueError(f"fps: must be positive, got {fps}")
        if int(commit_every) < 1:
            raise ValueError(f"commit_every: must be at least 1, got {commit_every}")
        if not 0.0 <= float(valid_fraction) < 1.0:
            raise ValueError(f"valid_fraction: must be in [0, 1), got {valid_fraction}")
        if "lerobot" in self.formats:
            video_codec_available(video_codec)
            if fps is not None and (abs(float(fps) - round(float(fps))) > 1e-9):
                raise ValueError(f"fps: the LeRobot format needs a whole number of frames per second, got {fps}")
            for side in np.atleast_1d(image_size if image_size is not None else []):
                if int(side) % 2:
                    raise ValueError(
                        f"image_size: the LeRobot format's yuv420p video needs an even width and "
                        f"height, got {image_size}"
                    )
        if image_format not in ("png", "jpeg"):
            raise ValueError(f"image_format: must be 'png' or 'jpeg', got {image_format!r}")
        if image_encoding not in ("json", "protobuf"):
            raise ValueError(f"image_encoding: must be 'json' or 'protobuf', got {image_encoding!r}")
        self.options = dict(
            fps=fps,
            tasks=dict(tasks or {}),
            robot_type=robot_type,
            valid_fraction=float(valid_fraction),
            image_format=image_format,
            video_codec=video_codec,
            image_encoding=image_encoding,
        )
        self.commit_every = int(commit_every)
        # the run's guard refuses a folder that is an input of the run; the files under it are the writers'
        # own, written through a guard that may replace them (the index files change at every commit,
        # whatever the run's --overwrite)
        (guard if guard is not None else OutputGuard()).check_folder(self.root, option="-o")
        self.guard = OutputGuard(overwrite=True)
        self._lock = contextlib.ExitStack()
        try:
            self._lock.enter_context(folder_lock(self.root, exclusive=True))
        except OSError as exc:
            if isinstance(exc, FolderLockedError):
                raise
            raise ValueError(f"{self.root}: cannot open the dataset folder ({exc.strerror or exc})") from None
        self._splits: dict[str, _Split] = {}
        self._closed = False

    def add_episode(self, ep: RecordedEpisode) -> int:
        if self._closed:
            raise ValueError("add_episode: the writers are closed")
        ep.validate()
        if ep.length < 1:
            raise ValueError(f"episode {ep.index}: no frames")
        split = self._split("success" if ep.success else "failed")
        k = split.add(ep)
        if split.pending >= self.commit_every:
            split.commit()
        return k

    def commit(self) -> None:
        for split in self._splits.values():
            split.commit()

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self.commit()
        finally:
            for split in self._splits.values():
                split.close()
            self._lock.close()  # releases the folder's lock

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

    def _split(self, name: str) -> _Split:
        if name not in self._splits:
            self._splits[name] = _Split(
                self.root / SPLITS[name], name == "success", self.formats, self.options, self.guard
            )
        return self._splits[name]


def _check_formats(formats) -> tuple[str, ...]:
    if isinstance(formats, str):
        formats = [f for f in formats.split(",") if f]
    out = tuple(dict.fromkeys(str(f).strip() for f in formats))
    bad = [f for f in out if f not in FORMATS]
    if bad or not out:
        raise ValueError(
            f"formats: unknown format {bad[0]!r} (known: {', '.join(FORMATS)})"
            if bad
            else "formats: at least one of " + ", ".join(FORMATS)
        )
    return out


def _format_module(name: str):
    return {"lerobot": lerobot, "robomimic": robomimic}.get(name, mcap_episodes)


def _existing(root: Path, formats: tuple[str, ...]) -> list[ExistingEpisode]:
    out = []
    for split, sub in SPLITS.items():
        folder = root / sub
        journal = _read_journal(folder)
        held: dict[str, dict[int, tuple[int, int]]] = {}
        for name in formats:
            mod = _format_module(name)
            if not mod.present(folder / name):
                continue
            # index -> (dataset_index, seed), without the parts of an unfinished commit
            held[name] = {i: (k, s) for k, i, s in mod.committed(folder / name, journal.get(name))}
        if not held:
            continue
        common = set.intersection(*(set(h) for h in held.values()))
        first = held[next(iter(held))]
        for i in sorted(common, key=lambda i: first[i][0]):
            k, s = first[i]
            out.append(
                ExistingEpisode(
                    index=int(i), seed=int(s), success=split == "success", dataset_index=int(k), formats=tuple(held)
                )
            )
    return out


def _read_journal(folder: Path) -> dict:
    try:
        return json.loads((folder / JOURNAL).read_text())
    except FileNotFoundError:
        return {}
    except (OSError, ValueError) as exc:
        raise ValueError(f"{folder / JOURNAL}: unreadable commit journal ({exc})") from None


class _Split:
    """The writers of one split folder (DATASET/ or DATASET/failed/), one per format, committed together.

    A commit: (1) the journal ``.commit.json`` names the parts the commit will write (written atomically
    before the first of them); (2) each format streams its parts under temporary names and renames them;
    (3) each format atomically replaces its index files; (4) the journal is removed. Opening a split whose
    journal is still there removes the parts it names and rebuilds the index files from what remains.
    """

    def __init__(self, folder: Path, success: bool, formats, options, guard):
        self.folder = folder
        self.guard = guard
        self.writers = {}
        journal = _read_journal(folder)
        for name in formats:
            mod = _format_module(name)
            self.writers[name] = mod.Writer(folder / name, success=success, guard=guard, **options)
        if journal:
            for name, w in self.writers.items():
                w.rollback(journal.get(name))
            for name in journal:  # formats this run does not write, but the interrupted commit did
                if name not in self.writers and name in FORMATS:
                    _format_module(name).Writer(folder / name, success=success, guard=guard, **options).rollback(
                        journal[name]
                    )
            self._remove_journal()
        remove_stale_temps(folder)
        self.pending = 0
        self._journal_open = False

    def add(self, ep: RecordedEpisode) -> int:
        if not self._journal_open:
            self._write_journal({name: w.plan() for name, w in self.writers.items()})
            self._journal_open = True
        ks = [w.add(ep) for w in self.writers.values()]
        self.pending += 1
        return max(k for k in ks if k is not None) if any(k is not None for k in ks) else -1

    def commit(self) -> None:
        if not self._journal_open:
            return
        for w in self.writers.values():
            w.finish_parts()
        for w in self.writers.values():
            w.write_index()
        self._remove_journal()
        self._journal_open = False
        self.pending = 0

    def close(self) -> None:
        for w in self.writers.values():
            w.abort()

    def _write_journal(self, plan: dict) -> None:
        self.folder.mkdir(parents=True, exist_ok=True)
        with self.guard.file(self.folder / JOURNAL) as tmp:
            tmp.write_text(json.dumps(plan, indent=1))

    def _remove_journal(self) -> None:
        try:
            os.unlink(self.folder / JOURNAL)
        except FileNotFoundError:
            pass
