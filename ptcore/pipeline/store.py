"""Where the cache keeps its bytes: one :class:`Store` interface, a local folder or an fsspec URL.

Entries are small files under relative paths (``maps/<key>/map.json``). A local write is atomic
(temp file + rename); on an object store a single put is. Readers treat an entry as complete when
its marker file (written last) exists. Events are one line per event: appended with one
``write()`` on an ``O_APPEND`` file locally, one object per event on an object store.
"""

from __future__ import annotations

import contextlib
import os
import time
import uuid
from pathlib import Path

from ptcore.io import atomic_write_bytes, write_error

__all__ = ["Store", "LocalStore", "FsspecStore", "open_store"]


class Store:
    """Bytes by relative path; ``root`` is what the user gave."""

    root: str
    is_local: bool = True

    def path(self, rel: str) -> str:
        raise NotImplementedError

    def exists(self, rel: str) -> bool:
        raise NotImplementedError

    def read_bytes(self, rel: str) -> bytes:
        raise NotImplementedError

    def write_bytes(self, rel: str, data: bytes) -> None:
        raise NotImplementedError

    def append_event(self, line: str) -> None:
        raise NotImplementedError

    def event_lines(self) -> list[str]:
        raise NotImplementedError


class LocalStore(Store):
    def __init__(self, root):
        self.root = str(root).removeprefix("file://")

    def path(self, rel: str) -> str:
        return str(Path(self.root, rel))

    def exists(self, rel: str) -> bool:
        return Path(self.root, rel).is_file()

    def read_bytes(self, rel: str) -> bytes:
        return Path(self.root, rel).read_bytes()

    def write_bytes(self, rel: str, data: bytes) -> None:
        path = Path(self.root, rel)
        try:
            atomic_write_bytes(path, data)
        except OSError:
            with contextlib.suppress(OSError):
                path.parent.rmdir()  # an entry's folder left empty by the failed write (a full disk)
            raise

    def append_event(self, line: str) -> None:
        Path(self.root).mkdir(parents=True, exist_ok=True)
        # one write() on an O_APPEND file: lines from concurrent processes never interleave
        path = Path(self.root, "events.jsonl")
        try:
            fd = os.open(path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, (line + "\n").encode())
            finally:
                os.close(fd)
        except OSError as exc:
            raise write_error(path, exc) from None

    def event_lines(self) -> list[str]:
        p = Path(self.root, "events.jsonl")
        return p.read_text().splitlines() if p.is_file() else []


class FsspecStore(Store):
    is_local = False

    def __init__(self, root: str):
        import fsspec  # optional: only for a cache on an object store

        self.root = root
        self._fs, self._base = fsspec.core.url_to_fs(root)

    def path(self, rel: str) -> str:
        return f"{self._base.rstrip('/')}/{rel}"

    def exists(self, rel: str) -> bool:
        return self._fs.exists(self.path(rel))

    def read_bytes(self, rel: str) -> bytes:
        return self._fs.cat_file(self.path(rel))

    def write_bytes(self, rel: str, data: bytes) -> None:
        self._fs.makedirs(self.path(rel).rsplit("/", 1)[0], exist_ok=True)
        self._fs.pipe_file(self.path(rel), data)

    def append_event(self, line: str) -> None:
        self.write_bytes(f"events/{time.time():.6f}-{uuid.uuid4().hex}.json", line.encode())

    def event_lines(self) -> list[str]:
        d = self.path("events")
        if not self._fs.exists(d):
            return []
        return [self._fs.cat_file(f).decode() for f in sorted(self._fs.ls(d, detail=False))]


def open_store(root) -> Store:
    """A local folder (a path or ``file://``) or any other fsspec URL (``s3://``, ``memory://``)."""
    root = str(root)
    return FsspecStore(root) if "://" in root and not root.startswith("file://") else LocalStore(root)
