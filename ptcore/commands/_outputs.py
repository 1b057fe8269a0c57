"""Every output path of a command, checked by the one output guard before any work starts."""

from __future__ import annotations

from pathlib import Path

from ptcore.io import OutputGuard


def guard(inputs, outputs, overwrite: bool) -> OutputGuard:
    """An :class:`~ptcore.io.OutputGuard` over ``inputs`` that has already checked ``outputs``.

    outputs: ``(path or None, kind, option)`` with kind ``"file"``, ``"folder"`` (written whole) or
    ``"outdir"`` (a folder the command fills with files of its own).
    """
    g = OutputGuard(inputs=[p for p in inputs if p is not None], overwrite=overwrite)
    for path, kind, option in outputs:
        if path is None:
            continue
        if kind == "outdir":
            g.check_folder(path, option)
        else:
            g.check(path, kind, option)
    return g


def run_inputs(args) -> list[Path]:
    """The files a pipeline command reads besides its episodes: the recording profile and a task file."""
    out = []
    if getattr(args, "profile", None):
        out.append(Path(args.profile))
    task = getattr(args, "task", None)
    if isinstance(task, (str, Path)) and Path(task).suffix == ".toml":
        out.append(Path(task))
    return out
