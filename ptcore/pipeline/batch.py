"""Batch planning: which (demonstration, scene) pairs a folder holds, and where their outputs go.

A recording that is still being written (an MCAP without its footer yet, the ``<bag>_<n>.mcap`` of a
rosbag2 folder whose ``metadata.yaml`` is not written yet) is *incomplete*: left out of this run
and planned again by the next once it is complete, never a failed pair. A recording that has not
changed for ``settle`` seconds and still has no end is what it looks like, truncated: the reader
reports it as unreadable, by name.
"""

from __future__ import annotations

import glob
import os
import re
import time
from dataclasses import dataclass, field
from pathlib import Path

from ptcore.episodes import discover_episodes, episode_role, is_rosbag2
from ptcore.pipeline.stages import pair_name

__all__ = [
    "episode_role",
    "find_episodes",
    "plan_pairs",
    "plan_batch",
    "BatchPlan",
    "recording_state",
    "SETTLE_SECONDS",
    "pair_name",
    "output_path",
]

SETTLE_SECONDS = 120.0
"""A recording without its end that changed within this many seconds is still being written."""

_MCAP_MAGIC = b"\x89MCAP0\r\n"
INCOMPLETE = "incomplete (still being written): will retry on the next run"


def _mcap_has_end(path: Path) -> bool:
    """The file starts and ends with the MCAP magic (a writer puts the end magic after the footer, last)."""
    try:
        with open(path, "rb") as f:
            head = f.read(8)
            f.seek(0, os.SEEK_END)
            if f.tell() < 16:
                return False
            f.seek(-8, os.SEEK_END)
            return head == _MCAP_MAGIC and f.read(8) == _MCAP_MAGIC
    except OSError:
        return False


def _newest_change(paths) -> float:
    newest = 0.0
    for p in paths:
        try:
            newest = max(newest, p.stat().st_mtime)
        except OSError:
            pass
    return newest


def recording_state(path, settle: float = SETTLE_SECONDS, now: float | None = None) -> str:
    """``"complete"``, ``"incomplete"`` (no end yet and changed within ``settle`` s: being written) or
    ``"truncated"`` (no end, and quiet for longer) for an MCAP file or a rosbag2 folder."""
    path = Path(path)
    now = time.time() if now is None else now
    if path.is_dir():
        files = sorted(path.glob("*.mcap"))
        if is_rosbag2(path) and all(_mcap_has_end(f) for f in files):
            return "complete"
        recent = now - _newest_change([path, *path.iterdir()]) < settle
        return "incomplete" if recent else "truncated"
    if path.suffix != ".mcap":
        return "complete"
    parent = path.parent
    if re.fullmatch(re.escape(parent.name) + r"_\d+", path.stem) and not is_rosbag2(parent):
        # a rosbag2 recorder's split file in a bag folder whose metadata.yaml is not there (yet)
        if now - _newest_change([parent, *parent.iterdir()]) < settle:
            return "incomplete"
    if _mcap_has_end(path):
        return "complete"
    return "incomplete" if now - _newest_change([path]) < settle else "truncated"


@dataclass
class BatchPlan:
    """What a batch will do: ``pairs`` (demonstration, scene), ``unreadable`` [(path, reason)] (failed
    rows), ``incomplete`` [path] (still being written: left for the next run)."""

    pairs: list = field(default_factory=list)
    unreadable: list = field(default_factory=list)
    incomplete: list = field(default_factory=list)


def output_path(out_dir, demo_path, scene_path, output_format: str = "mcap") -> Path:
    """Where a batch writes the transported episode of a pair: ``OUT/<demo label>/<scene stem>.mcap``
    (a rosbag2 folder ``OUT/<demo label>/<scene stem>/`` with ``output_format="ros2"``)."""
    name = pair_name(demo_path, scene_path)
    return Path(out_dir) / (name if output_format == "ros2" else f"{name}.mcap")


def find_episodes(specs, role: str | None = None, profile=None) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Expand folders (recursive: ``.mcap`` files and rosbag2 folders), globs and paths; keep ``role`` episodes.

    Returns (paths, skipped): a file or folder that is not read (unreadable, another kind of
    recording, a ``.db3`` bag, one still being written) is reported as (path, one-line reason), not
    raised. A glob that matches nothing and a path that does not exist are errors.
    """
    paths, skipped, incomplete = _find_episodes(specs, role, profile)
    return paths, sorted(skipped + [(p, f"{p}: {INCOMPLETE}") for p in incomplete])


def _find_episodes(specs, role=None, profile=None, settle: float = SETTLE_SECONDS):
    found: list[Path] = []
    skipped: list[tuple[Path, str]] = []
    for spec in [specs] if isinstance(specs, (str, os.PathLike)) else specs:
        p = Path(spec)
        if p.is_dir() and not is_rosbag2(p):
            eps, skip = discover_episodes(p)
            found += eps
            skipped += skip
        elif any(c in str(spec) for c in "*?["):
            matched = sorted(Path(x) for x in glob.glob(str(spec), recursive=True))
            if not matched:
                raise FileNotFoundError(f"{spec}: no file matches this pattern")
            found += matched
        elif p.exists():
            found.append(p)
        else:
            raise FileNotFoundError(f"{spec}: no such file, folder or matching files")
    seen, paths, incomplete = set(), [], []
    in_progress = {q.resolve() for q, _ in skipped if recording_state(q, settle) == "incomplete"}
    skipped = [(q, e) for q, e in skipped if q.resolve() not in in_progress]
    incomplete += sorted(in_progress)
    for p in found:
        if p.name.startswith(".") or p.resolve() in seen:
            continue
        seen.add(p.resolve())
        if recording_state(p, settle) == "incomplete":
            incomplete.append(p)
            continue
        if role is None:
            paths.append(p)
            continue
        try:
            r, _ = episode_role(p, profile)
        except ValueError as exc:
            skipped.append((p, " ".join(str(exc).split())))
            continue
        if r == role:
            paths.append(p)
    return paths, skipped, incomplete


def plan_pairs(demos, scenes=None, profile=None) -> tuple[list[tuple[Path, Path]], list[tuple[Path, str]]]:
    """(pairs, skipped): every demonstration x every scene episode of the same task.

    ``demos``: demonstration files, or folders searched recursively for them; ``scenes``: files,
    folders or globs (default: the scenes in each demonstration's own folder). Tasks must match
    when both are known. Files and folders that are not read are returned with the reason, not raised
    (recordings still being written among them: :func:`plan_batch` tells those apart).
    ``profile``: the recording profile (its ``[episode]`` table says the role/task a file does not).
    """
    plan = plan_batch(demos, scenes, profile)
    return plan.pairs, sorted(plan.unreadable + [(p, f"{p}: {INCOMPLETE}") for p in plan.incomplete])


def plan_batch(demos, scenes=None, profile=None, settle: float = SETTLE_SECONDS) -> BatchPlan:
    """:func:`plan_pairs`, with the recordings still being written (:func:`recording_state`) apart in
    ``incomplete``: not paired, not failed, planned again by the next run."""
    bad: dict[Path, str] = {}
    waiting: set[Path] = set()
    demo_paths: list[Path] = []
    for spec in [demos] if isinstance(demos, (str, os.PathLike)) else demos:
        p = Path(spec)
        if p.is_dir() and not is_rosbag2(p):
            ds, dbad, dinc = _find_episodes([p], role="demonstration", profile=profile, settle=settle)
            bad.update({q: e for q, e in dbad})
            waiting.update(dinc)
            if not ds and dinc and not dbad:
                continue  # only demonstrations still being recorded: nothing to do yet
            if not ds:
                why = f" (skipped: {'; '.join(f'{q.name}: {e}' for q, e in dbad[:3])})" if dbad else ""
                raise FileNotFoundError(f"{p}: no demonstration episode in this folder{why}")
            demo_paths += ds
        elif p.exists():
            if recording_state(p, settle) == "incomplete":
                waiting.add(p)
            else:
                demo_paths.append(p)
        else:
            raise FileNotFoundError(f"{spec}: no such demonstration file or folder")
    pairs = []
    for dp in demo_paths:
        try:
            _, dtask = episode_role(dp, profile)
        except ValueError as exc:
            bad[dp] = " ".join(str(exc).split())
            continue
        sc, sbad, sinc = _find_episodes(scenes if scenes else [dp.parent], role="scene", profile=profile, settle=settle)
        bad.update({q: e for q, e in sbad})
        waiting.update(sinc)
        for sp in sc:
            _, stask = episode_role(sp, profile)
            if dtask != "unknown" and stask != "unknown" and dtask != stask:
                continue
            pairs.append((dp, sp))
    waiting = {q for q in waiting if q not in bad}
    return BatchPlan(pairs, sorted(bad.items()), sorted(waiting))
