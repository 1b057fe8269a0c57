"""Files of an open commit: written under a temporary name through the output guard, renamed at the commit."""

from __future__ import annotations

import contextlib
import json
import os
import shutil
from pathlib import Path

from ptcore.io import _TEMP, OutputGuard, _alive  # the guard's own temporary-name pattern and liveness test


class PartFile:
    """A file written under a temporary name beside ``path`` (``OutputGuard.file``) and renamed onto
    ``path`` by ``finish()``; ``abort()`` removes the temporary file. ``tmp`` is the path to write."""

    def __init__(self, guard: OutputGuard, path: Path, suffix: str | None = None):
        self.path = Path(path)
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._stack = contextlib.ExitStack()
        self.tmp: Path = self._stack.enter_context(guard.file(self.path, suffix=suffix))

    def finish(self) -> Path:
        self._stack.close()
        return self.path

    def abort(self) -> None:
        exc = RuntimeError(f"{self.path}: not committed")
        self._stack.__exit__(RuntimeError, exc, None)


def write_json(guard: OutputGuard, path: Path, obj) -> None:
    """Replace ``path`` with ``obj`` as indented JSON, atomically."""
    Path(path).parent.mkdir(parents=True, exist_ok=True)
    with guard.file(path) as tmp:
        Path(tmp).write_text(json.dumps(obj, indent=4) + "\n")


def remove(path: Path) -> None:
    """Remove a file or do nothing when it is not there."""
    with contextlib.suppress(FileNotFoundError):
        os.unlink(path)


def remove_stale_temps(folder: Path) -> int:
    """Remove, under ``folder``, the temporary files of processes that no longer run (a killed run's
    unfinished parts); returns how many."""
    n = 0
    if not Path(folder).is_dir():
        return 0
    for dirpath, dirnames, filenames in os.walk(folder):
        for name in filenames + dirnames:
            m = _TEMP.match(name)
            if m is None or _alive(int(m["pid"])):
                continue
            path = Path(dirpath) / name
            with contextlib.suppress(OSError):
                shutil.rmtree(path) if path.is_dir() and not path.is_symlink() else os.unlink(path)
                n += 1
    return n
