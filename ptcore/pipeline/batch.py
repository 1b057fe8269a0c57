"""Batch planning: which (demonstration, scene) pairs a folder holds, and where their outputs go."""

from __future__ import annotations

import glob
import os
from pathlib import Path

from ptcore.episodes import iter_messages, read_metadata
from ptcore.pipeline.stages import pair_name

__all__ = ["episode_role", "find_episodes", "plan_pairs", "pair_name", "output_path"]


def output_path(out_dir, demo_path, scene_path) -> Path:
    """Where a batch writes the transported episode of a pair: ``OUT/<demo label>/<scene stem>.mcap``."""
    return Path(out_dir) / f"{pair_name(demo_path, scene_path)}.mcap"


def episode_role(path) -> tuple[str, str]:
    """(role, task) from an MCAP's metadata record without reading its messages."""
    meta = read_metadata(path)
    role = meta.get("role")
    if role is None:
        # no metadata: a file with /ee/pose is a demonstration (the reader's rule)
        role = "scene"
        for topic, *_ in iter_messages(path, ["/ee/pose"]):
            role = "demonstration"
            break
    return str(role), str(meta.get("task", "unknown"))


def find_episodes(specs, role: str | None = None) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Expand folders (recursive ``*.mcap``), globs and files; keep ``role`` episodes.

    Returns (paths, unreadable): an unreadable file is reported (path, one-line error), not raised.
    """
    found: list[Path] = []
    for spec in ([specs] if isinstance(specs, (str, os.PathLike)) else specs):
        p = Path(spec)
        if p.is_dir():
            found += sorted(p.rglob("*.mcap"))
        elif any(c in str(spec) for c in "*?["):
            found += sorted(Path(x) for x in glob.glob(str(spec), recursive=True))
        elif p.is_file():
            found.append(p)
        else:
            raise FileNotFoundError(f"{spec}: no such file, folder or matching files")
    seen, paths, bad = set(), [], []
    for p in found:
        if p.name.startswith(".") or p.resolve() in seen:
            continue
        seen.add(p.resolve())
        if role is None:
            paths.append(p)
            continue
        try:
            r, _ = episode_role(p)
        except ValueError as exc:
            bad.append((p, " ".join(str(exc).split())))
            continue
        if r == role:
            paths.append(p)
    return paths, bad


def plan_pairs(demos, scenes=None) -> tuple[list[tuple[Path, Path]], list[tuple[Path, str]]]:
    """(pairs, unreadable): every demonstration x every scene episode of the same task.

    ``demos``: demonstration files, or folders searched recursively for them; ``scenes``: files,
    folders or globs (default: the scenes in each demonstration's own folder). Tasks must match
    when both are known. Unreadable episode files are returned with a one-line error, not raised.
    """
    bad: dict[Path, str] = {}
    demo_paths: list[Path] = []
    for spec in ([demos] if isinstance(demos, (str, os.PathLike)) else demos):
        p = Path(spec)
        if p.is_dir():
            ds, dbad = find_episodes([p], role="demonstration")
            bad.update({q: e for q, e in dbad})
            if not ds and not dbad:
                raise FileNotFoundError(f"{p}: no demonstration episode in this folder")
            demo_paths += ds
        elif p.is_file():
            demo_paths.append(p)
        else:
            raise FileNotFoundError(f"{spec}: no such demonstration file or folder")
    pairs = []
    for dp in demo_paths:
        try:
            _, dtask = episode_role(dp)
        except ValueError as exc:
            bad[dp] = " ".join(str(exc).split())
            continue
        sc, sbad = find_episodes(scenes if scenes else [dp.parent], role="scene")
        bad.update({q: e for q, e in sbad})
        for sp in sc:
            _, stask = episode_role(sp)
            if dtask != "unknown" and stask != "unknown" and dtask != stask:
                continue
            pairs.append((dp, sp))
    return pairs, sorted(bad.items())
