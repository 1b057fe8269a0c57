"""Batch planning: which (demonstration, scene) pairs a folder holds, and where their outputs go."""

from __future__ import annotations

import glob
import os
from pathlib import Path

from ptcore.episodes import discover_episodes, episode_role, is_rosbag2
from ptcore.pipeline.stages import pair_name

__all__ = ["episode_role", "find_episodes", "plan_pairs", "pair_name", "output_path"]


def output_path(out_dir, demo_path, scene_path, output_format: str = "mcap") -> Path:
    """Where a batch writes the transported episode of a pair: ``OUT/<demo label>/<scene stem>.mcap``
    (a rosbag2 folder ``OUT/<demo label>/<scene stem>/`` with ``output_format="ros2"``)."""
    name = pair_name(demo_path, scene_path)
    return Path(out_dir) / (name if output_format == "ros2" else f"{name}.mcap")


def find_episodes(specs, role: str | None = None, profile=None) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Expand folders (recursive: ``.mcap`` files and rosbag2 folders), globs and paths; keep ``role`` episodes.

    Returns (paths, skipped): a file or folder that is not read (unreadable, another kind of
    recording, a ``.db3`` bag) is reported as (path, one-line reason), not raised. A glob that
    matches nothing and a path that does not exist are errors.
    """
    found: list[Path] = []
    skipped: list[tuple[Path, str]] = []
    for spec in ([specs] if isinstance(specs, (str, os.PathLike)) else specs):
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
    seen, paths = set(), []
    for p in found:
        if p.name.startswith(".") or p.resolve() in seen:
            continue
        seen.add(p.resolve())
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
    return paths, skipped


def plan_pairs(demos, scenes=None, profile=None) -> tuple[list[tuple[Path, Path]], list[tuple[Path, str]]]:
    """(pairs, skipped): every demonstration x every scene episode of the same task.

    ``demos``: demonstration files, or folders searched recursively for them; ``scenes``: files,
    folders or globs (default: the scenes in each demonstration's own folder). Tasks must match
    when both are known. Files and folders that are not read are returned with the reason, not raised.
    ``profile``: the recording profile (its ``[episode]`` table says the role/task a file does not).
    """
    bad: dict[Path, str] = {}
    demo_paths: list[Path] = []
    for spec in ([demos] if isinstance(demos, (str, os.PathLike)) else demos):
        p = Path(spec)
        if p.is_dir() and not is_rosbag2(p):
            ds, dbad = find_episodes([p], role="demonstration", profile=profile)
            bad.update({q: e for q, e in dbad})
            if not ds:
                why = f" (skipped: {'; '.join(f'{q.name}: {e}' for q, e in dbad[:3])})" if dbad else ""
                raise FileNotFoundError(f"{p}: no demonstration episode in this folder{why}")
            demo_paths += ds
        elif p.exists():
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
        sc, sbad = find_episodes(scenes if scenes else [dp.parent], role="scene", profile=profile)
        bad.update({q: e for q, e in sbad})
        for sp in sc:
            _, stask = episode_role(sp, profile)
            if dtask != "unknown" and stask != "unknown" and dtask != stask:
                continue
            pairs.append((dp, sp))
    return pairs, sorted(bad.items())
