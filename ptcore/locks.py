"""One writer per output folder: :func:`folder_lock`, an advisory ``flock`` on ``<folder>/.pt-lock``.

Two runs into the same output (two ``pt batch -o OUT``, ``pt generate`` into one dataset folder, a
scheduled run of ``pt serve`` beside a manual one) would interleave their writes: the second
deletes the first's Rerun parts, both append to its manifest. The lock makes the second one wait
(``timeout``) or refuse in one line naming the holder.

The lock is the kernel's ``flock`` on an open file, so a holder that dies in any way (SIGKILL, the
OOM killer, a lost machine on a local disk) releases it with its last file descriptor: nothing is
ever left stuck. The file holds the holder's pid, host, command and start time, for the message
only. A holder removes it on release (while still holding it; a waiter that then gets the lock of
the removed file sees that it is no longer the file at that path and takes the new one), and
removes the folders it made for it when the run left nothing in them: a refused run leaves nothing.
A process that holds a folder's lock may take it again (re-entrant per process: the ``pt batch`` command and the flow it
runs both take it), except for ``exclusive=True`` holds, which refuse each other inside one process too
(the dataset writers of ``ptcore.datasets``: two open writers of one folder in one process would
interleave their commits as two processes would), while a plain hold around them (``pt generate``'s) is fine.
"""

from __future__ import annotations

import contextlib
import fcntl
import json
import os
import socket
import sys
import threading
import time
from pathlib import Path

__all__ = ["LOCK_NAME", "FolderLockedError", "folder_lock", "lock_holder"]

LOCK_NAME = ".pt-lock"

_HELD: dict[str, list] = {}  # resolved lock path -> [depth, exclusive holds]: this process's locks
_HELD_LOCK = threading.Lock()


class FolderLockedError(OSError, ValueError):
    """Another process holds the folder's lock (or, for an ``exclusive`` hold, this one does); the one-line
    message names the folder and the holder. A ValueError too: the dataset writers raised ValueError for a
    folder being written before they took this lock, and callers that catch it keep working."""

    def __init__(self, message: str, holder: dict | None = None):
        super().__init__(message)
        self.holder = holder or {}


def lock_holder(folder) -> dict:
    """What ``<folder>/.pt-lock`` says about its last holder (``pid``, ``host``, ``command``,
    ``since``); {} when there is none or it cannot be read. It may be stale: only the flock counts."""
    try:
        return json.loads((Path(folder) / LOCK_NAME).read_text() or "{}")
    except (OSError, ValueError):
        return {}


def _describe(folder: Path, holder: dict, what: str) -> str:
    who = holder.get("command") or "another run"
    bits = [
        f"pid {holder['pid']}" if holder.get("pid") else None,
        f"on {holder['host']}" if holder.get("host") and holder.get("host") != socket.gethostname() else None,
        f"since {holder['since']}" if holder.get("since") else None,
    ]
    detail = ", ".join(b for b in bits if b)
    return (
        f"{folder}: in use by {who}"
        + (f" ({detail})" if detail else "")
        + f"; {what}wait for it to finish or write elsewhere"
    )


@contextlib.contextmanager
def folder_lock(
    folder,
    timeout: float | None = 0.0,
    command: str | None = None,
    poll: float = 0.5,
    exclusive: bool = False,
):
    """Hold the lock of output folder ``folder`` (made if missing) for the block.

    timeout: 0 (default) refuses at once when another process holds it; a number of seconds waits
    that long first; None waits as long as it takes. A refusal is :class:`FolderLockedError`
    (one line: ``OUT: in use by pt batch (pid 4242, since 2026-12-23T23:40:02Z); wait for it ...``).
    command: what the holder is, for that message (default: this process's command line).
    exclusive: also refuse (at once, whatever ``timeout``) when another exclusive hold of this process
    has it; a plain hold of this process does not stop it.
    Yields the lock file's path.
    """
    folder = Path(folder)
    made = [] if folder.is_dir() else [p for p in [folder, *folder.parents] if not p.exists()]
    folder.mkdir(parents=True, exist_ok=True)
    path = folder / LOCK_NAME
    key = str(path.resolve())
    with _HELD_LOCK:
        held = _HELD.get(key)
        if held is not None:
            if exclusive and held[1]:
                raise FolderLockedError(
                    f"{folder}: already being written by this process (writers of this folder not yet closed); "
                    "close them first or write elsewhere",
                    lock_holder(folder),
                )
            held[0] += 1
            held[1] += int(exclusive)
    if held is not None:  # this process holds it already
        try:
            yield path
        finally:
            with _HELD_LOCK:
                held[0] -= 1
                held[1] -= int(exclusive)
        return
    deadline = None if timeout is None else time.monotonic() + max(0.0, timeout)
    fd = -1
    try:
        while True:
            fd = os.open(path, os.O_RDWR | os.O_CREAT | os.O_CLOEXEC, 0o666)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
                if _same_file(fd, path):
                    break
                # its holder removed the file on release after we opened it: take the new one
            except BlockingIOError:
                if deadline is not None and time.monotonic() >= deadline:
                    holder = lock_holder(folder)
                    waited = f"waited {timeout:g} s; " if timeout else ""
                    raise FolderLockedError(_describe(folder, holder, waited), holder) from None
                time.sleep(poll)
            os.close(fd)
            fd = -1
        info = {
            "pid": os.getpid(),
            "host": socket.gethostname(),
            "command": command or " ".join([Path(sys.argv[0]).name] + sys.argv[1:3]).strip(),
            "since": time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime()),
        }
        os.ftruncate(fd, 0)
        os.pwrite(fd, json.dumps(info).encode(), 0)
        with _HELD_LOCK:
            _HELD[key] = [1, int(exclusive)]
        try:
            yield path
        finally:
            with _HELD_LOCK:
                _HELD.pop(key, None)
            with contextlib.suppress(OSError):
                os.unlink(path)  # while still held: a waiter that locks the unlinked file sees it and retries
            for d in made:  # the folders made for the lock, when the run left nothing in them
                with contextlib.suppress(OSError):
                    d.rmdir()
    finally:
        if fd >= 0:
            os.close(fd)  # closing the last descriptor releases the flock


def _same_file(fd: int, path: Path) -> bool:
    try:
        a, b = os.fstat(fd), os.stat(path)
    except OSError:
        return False
    return (a.st_dev, a.st_ino) == (b.st_dev, b.st_ino)
