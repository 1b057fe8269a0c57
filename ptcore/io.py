"""The one output guard: every file or folder a run writes goes through :class:`OutputGuard`.

- never onto an input of the same run (same resolved path or same inode: hard links, symlinks),
- never over an existing file without ``overwrite``,
- never a file where a folder is (and the reverse), never into a folder that cannot be written,
- written to a temporary name beside the target and renamed: a crash, an error or a SIGKILL
  leaves either the complete old file, the complete new file, or nothing under the final name.

Every refusal is an :class:`OutputError` (a ``ValueError``) whose one-line message starts with the
path. A write that fails is an :class:`OutputWriteError` (also an ``OSError``); a full disk or quota is
its subclass :class:`OutputSpaceError`, ``<file>: no space left on device``, also where the writer
reports it in its own words (Rerun's ``File-writer thread shut down prematurely``): whatever fails
inside a guarded block while the target's file system has no room left is that error. Either way the
temporary file is removed and the earlier file under the target's name, if any, is kept.
:meth:`OutputGuard.all_or_nothing` keeps a command's outputs together: a run that fails leaves none.
Temporary names are ``.<name>.<pid>.<random>.tmp``; those left by a killed process are removed the
next time the same target is written.
"""

from __future__ import annotations

import contextlib
import errno
import hashlib
import json
import os
import re
import secrets
import shutil
from collections.abc import Iterable
from pathlib import Path

import numpy as np

__all__ = [
    "OutputError",
    "OutputExistsError",
    "OutputWriteError",
    "OutputSpaceError",
    "Discard",
    "OutputGuard",
    "write_error",
    "write_failure",
    "disk_full",
    "free_bytes",
    "atomic_output",
    "atomic_folder",
    "atomic_directory",
    "atomic_write_text",
    "atomic_write_bytes",
    "file_sha256",
    "jsonable",
    "read_state_json",
    "check_state_keys",
]


class OutputError(ValueError):
    """An output path that must not or cannot be written; the message starts with the path."""


class OutputExistsError(OutputError, FileExistsError):
    """The output exists and the caller did not allow replacing it."""


class OutputWriteError(OutputError, OSError):
    """Writing or renaming the output failed (disk full, permissions, a vanished folder)."""


class OutputSpaceError(OutputWriteError):
    """The output's file system (or the user's quota) is full: ``<file>: no space left on device``."""

    errno = errno.ENOSPC


class Discard(Exception):
    """Thrown into a guarded block (``__exit__(Discard, ...)``) to drop its temporary output quietly."""


#: below this many free bytes a file system counts as full (a writer's failure is then put down to it)
FULL_BELOW = 64 * 1024


def free_bytes(path) -> int | None:
    """Bytes the calling user may still write on the file system of ``path`` (None if unknown)."""
    try:
        st = os.statvfs(_existing_parent(Path(path)))
    except OSError:
        return None
    blocks = st.f_bfree if os.geteuid() == 0 else st.f_bavail  # root may use the reserved blocks
    return int(blocks) * int(st.f_frsize)


def disk_full(path) -> bool:
    free = free_bytes(path)
    return free is not None and free < FULL_BELOW


def write_error(path, exc: BaseException) -> OutputWriteError:
    """The one-line error of a failed write of ``path``: :class:`OutputSpaceError` for ENOSPC / EDQUOT or
    any failure while the file system is full, else :class:`OutputWriteError` with the reason."""
    if isinstance(exc, OutputWriteError):
        return exc
    if (isinstance(exc, OSError) and exc.errno in (errno.ENOSPC, errno.EDQUOT)) or disk_full(path):
        return OutputSpaceError(f"{path}: no space left on device")
    if isinstance(exc, OSError):
        return OutputWriteError(f"{path}: cannot write ({exc.strerror or exc})")
    return OutputWriteError(f"{path}: cannot write ({' '.join(str(exc).split()) or type(exc).__name__})")


def _identity(path: Path) -> tuple[int, int] | None:
    try:
        st = os.stat(path)
    except OSError:
        return None
    return st.st_dev, st.st_ino


def _resolved(path) -> Path:
    return Path(os.path.abspath(os.path.expanduser(os.fspath(path)))).resolve()


class OutputGuard:
    """Checks and writes the outputs of one run.

    inputs:    the files and folders the run reads (episodes, profiles, task files); no output may be
               one of them, by resolved path or by inode.
    overwrite: allow replacing existing outputs (``--overwrite``).

    ``check(path)`` refuses a bad output before any work starts (call it for every output first);
    ``file(path)`` / ``folder(path)`` yield a temporary path beside the target that is renamed onto it
    when the block ends without an exception. Two outputs of one run may not be the same path.
    """

    def __init__(self, inputs: Iterable = (), overwrite: bool = False):
        self.overwrite = bool(overwrite)
        self._inputs: list[tuple[Path, tuple[int, int] | None]] = []
        self._outputs: dict[Path, str] = {}
        self._kinds: dict[Path, tuple[Path, str]] = {}  # resolved -> (the path as given, "file" / "folder" / "outdir")
        for p in inputs:
            if p is None:
                continue
            self.add_input(p)

    def add_input(self, path) -> None:
        p = Path(path)
        self._inputs.append((_resolved(p), _identity(p)))

    # ------------------------------------------------------------------ checks
    def check(self, path, kind: str = "file", option: str | None = None) -> Path:
        """Refuse ``path`` as an output of ``kind`` ("file" or "folder"); returns it as a Path.

        ``option`` (e.g. ``"--json"``) is named in the message.
        """
        if kind not in ("file", "folder"):
            raise ValueError(f"kind must be 'file' or 'folder', got {kind!r}")
        path = Path(path)
        label = f"{path}" if option is None else f"{option} {path}"
        resolved = _resolved(path)
        ident = _identity(path)
        for src, src_id in self._inputs:
            if resolved == src or (ident is not None and ident == src_id):
                raise OutputError(f"{label}: is an input of this run ({src}); refusing to write onto it")
            if kind == "folder" and src.is_relative_to(resolved) and self.overwrite:
                raise OutputError(f"{label}: contains an input of this run ({src}); refusing to replace it")
        other = self._outputs.get(resolved)
        if other is not None and other != label:
            raise OutputError(f"{label}: is also the output {other} of this run")
        self._outputs[resolved] = label
        self._kinds[resolved] = (path, kind)
        if path.is_symlink() and not path.exists():
            raise OutputError(f"{label}: is a dangling symbolic link")
        if path.exists():
            if kind == "file" and path.is_dir():
                raise OutputError(f"{label}: is a folder, expected a file")
            if kind == "folder" and not path.is_dir():
                raise OutputError(f"{label}: is a file, expected a folder")
            if not self.overwrite:
                raise OutputExistsError(f"{label}: already exists (pass --overwrite to replace it)")
        parent = _existing_parent(path.parent)
        if not parent.is_dir():
            raise OutputError(f"{label}: {parent} is a file, not a folder")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"{label}: folder {parent} is not writable")
        return path

    def check_folder(self, path, option: str | None = None) -> Path:
        """An output folder that the run fills with files of its own (``-o OUT/``): it may exist."""
        path = Path(path)
        label = f"{path}" if option is None else f"{option} {path}"
        if path.exists() and not path.is_dir():
            raise OutputError(f"{label}: is a file, expected a folder")
        resolved = _resolved(path)
        for src, _ in self._inputs:
            if resolved == src:
                raise OutputError(f"{label}: is an input of this run; refusing to write into it")
        self._kinds.setdefault(resolved, (path, "outdir"))
        parent = _existing_parent(path)
        if not parent.is_dir():
            raise OutputError(f"{label}: {parent} is a file, not a folder")
        if not os.access(parent, os.W_OK | os.X_OK):
            raise OutputError(f"{label}: folder {parent} is not writable")
        return path

    # ------------------------------------------------------------------ a run's outputs together
    @contextlib.contextmanager
    def all_or_nothing(self):
        """The checked outputs stand only if the block succeeds.

        On an exception (a failed stage, a full disk, Ctrl-C) every checked output the block wrote
        is removed and the file or folder it replaced is put back, so that a failing command leaves
        nothing behind (its map-cache entries, valid on their own, stay). The earlier outputs are
        kept as hard links (a folder: a tree of hard links) under temporary names while the block
        runs; where a link cannot be made the new output is kept rather than losing both. An
        ``"outdir"`` (a folder the run fills with files of its own) is removed only if the block
        created it.
        """
        saved = []
        for path, kind in self._kinds.values():
            before = _identity(path)
            backup = None
            if before is not None and kind != "outdir":
                backup = _temp_name(path, ".old")
                try:
                    if path.is_dir():
                        shutil.copytree(path, backup, symlinks=True, copy_function=os.link)
                    else:
                        os.link(path, backup)
                except OSError:
                    _remove(backup)
                    backup = None
            saved.append((path, kind, before, backup))
        try:
            yield self
        except BaseException:
            for path, _kind, before, backup in saved:
                if _identity(path) == before:
                    continue  # not written by the block
                if before is None:
                    _remove(path)
                elif backup is not None:
                    _remove(path)
                    os.replace(backup, path)
            raise
        finally:
            for _, _, _, backup in saved:
                if backup is not None:
                    _remove(backup)

    # ------------------------------------------------------------------ writing
    @contextlib.contextmanager
    def file(self, path, suffix: str | None = None, option: str | None = None):
        """Yield a temporary file path beside ``path``; renamed onto ``path`` on success."""
        path = self.check(path, "file", option) if _resolved(path) not in self._outputs else Path(path)
        if path.exists() and not self.overwrite:  # appeared since the check
            raise OutputExistsError(f"{path}: already exists (pass --overwrite to replace it)")
        tmp = _temp_name(path, suffix)
        try:
            with open(tmp, "xb"):
                pass
            os.chmod(tmp, 0o666 & ~_umask())
        except OSError as exc:
            raise write_error(path, exc) from None
        try:
            with _write_errors(path):
                yield tmp
                if path.is_dir():
                    raise OutputError(f"{path}: is a folder, expected a file")
                _fsync(tmp, strict=True)
                os.replace(tmp, path)
                _fsync(path.parent)
        finally:
            with contextlib.suppress(OSError):
                tmp.unlink()

    @contextlib.contextmanager
    def folder(self, path, option: str | None = None, owned: tuple[str, ...] = ()):
        """Yield a temporary folder beside ``path``; it replaces ``path`` on success.

        ``owned``: the file names a folder written before holds (a saved state); an existing folder
        holding anything else is a user's folder and is never replaced.
        """
        path = self.check(path, "folder", option) if _resolved(path) not in self._outputs else Path(path)
        if path.exists() and not self.overwrite:
            raise OutputExistsError(f"{path}: already exists (pass --overwrite to replace it)")
        if path.is_dir() and owned:
            other = sorted(p.name for p in path.iterdir() if p.name not in owned)
            if other:
                raise OutputExistsError(
                    f"{path}: holds other files ({', '.join(other[:3])}"
                    f"{', ...' if len(other) > 3 else ''}); refusing to replace the folder"
                )
        tmp = _temp_name(path, ".tmpdir")
        try:
            tmp.mkdir()
        except OSError as exc:
            raise write_error(path, exc) from None
        try:
            with _write_errors(path):
                yield tmp
                if path.exists():
                    old = _temp_name(path, ".old")
                    os.replace(path, old)
                    os.replace(tmp, path)
                    shutil.rmtree(old, ignore_errors=True)
                else:
                    os.replace(tmp, path)
                _fsync(path.parent)
        finally:
            shutil.rmtree(tmp, ignore_errors=True)


@contextlib.contextmanager
def _write_errors(path: Path):
    """A guarded block's failure as :func:`write_failure` makes it (the guard's own refusals as they are)."""
    try:
        yield
    except (OutputError, Discard):
        raise
    except Exception as exc:
        err = write_failure(path, exc)
        if err is exc:
            raise
        raise err from None


def write_failure(path, exc: Exception) -> Exception:
    """What a guarded block's failure becomes: an OSError, or a writer's own error (Rerun's
    RuntimeError) while the disk is full, the one-line :func:`write_error`; a ValueError or TypeError
    (bad data, not the disk) and any other error on a disk with room pass through unchanged."""
    if isinstance(exc, OSError):
        return write_error(path, exc)
    if not isinstance(exc, (ValueError, TypeError)) and disk_full(Path(path).parent):
        return write_error(path, exc)
    return exc


_TEMP = re.compile(r"^\.(?P<name>.+)\.(?P<pid>\d+)\.[0-9a-f]{8}\.(tmp(\.[^.]+)?|tmpdir|old)$")


def _temp_name(path: Path, suffix: str | None) -> Path:
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise OutputWriteError(f"{path}: cannot create its folder ({exc.strerror or exc})") from None
    _remove_stale_temps(path)
    # the suffix stays last: np.savez appends ".npz" and matplotlib picks the format by it
    kind = suffix if suffix in (".tmpdir", ".old") else ".tmp" + (suffix or "")
    return path.parent / f".{path.name}.{os.getpid()}.{secrets.token_hex(4)}{kind}"


def _remove_stale_temps(path: Path) -> None:
    """Temporary files of ``path`` left by processes that no longer run (a SIGKILL mid-write)."""
    try:
        entries = list(os.scandir(path.parent))
    except OSError:
        return
    for e in entries:
        m = _TEMP.match(e.name)
        if m is None or m["name"] != path.name or _alive(int(m["pid"])):
            continue
        with contextlib.suppress(OSError):
            shutil.rmtree(e.path) if e.is_dir(follow_symlinks=False) else os.unlink(e.path)


def _remove(path: Path) -> None:
    with contextlib.suppress(OSError):
        if path.is_dir() and not path.is_symlink():
            shutil.rmtree(path)
        elif path.exists() or path.is_symlink():
            path.unlink()


def _alive(pid: int) -> bool:
    if pid == os.getpid():
        return True
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _existing_parent(path: Path) -> Path:
    path = Path(os.path.abspath(path))
    while not path.exists() and path != path.parent:
        path = path.parent
    return path


def _fsync(path: Path, strict: bool = False) -> None:
    """Flush a file's or a folder's entries to disk (a rename is durable only after both).

    ``strict``: a failing fsync of a file (ENOSPC, EIO of delayed allocation) raises, so that the
    file is not renamed into place incomplete; a folder's fsync is best effort."""
    try:
        fd = os.open(path, os.O_RDONLY)
    except OSError:
        return
    try:
        os.fsync(fd)
    except OSError as exc:
        if strict and exc.errno not in (errno.EINVAL, errno.EROFS, errno.ENOTSUP):
            raise
    finally:
        os.close(fd)


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


@contextlib.contextmanager
def atomic_output(path, overwrite: bool = True, suffix: str | None = None, inputs: Iterable = ()):
    """Yield a temporary path next to ``path``; on success it is renamed to ``path``.

    With ``overwrite=False`` an existing ``path`` raises :class:`OutputExistsError` (a
    FileExistsError) before anything is written. ``inputs``: paths that ``path`` must not be.
    """
    with OutputGuard(inputs, overwrite=overwrite).file(path, suffix=suffix) as tmp:
        yield tmp


@contextlib.contextmanager
def atomic_folder(path, overwrite: bool = True, inputs: Iterable = (), owned: tuple[str, ...] = ()):
    """Yield a temporary folder next to ``path``; on success it replaces ``path`` (see ``OutputGuard.folder``)."""
    with OutputGuard(inputs, overwrite=overwrite).folder(path, owned=owned) as tmp:
        yield tmp


@contextlib.contextmanager
def atomic_directory(path, overwrite: bool = False, owned: tuple[str, ...] = ()):
    """A saved state of several files (npz + JSON) that appear together or not at all."""
    with atomic_folder(path, overwrite=overwrite, owned=owned) as tmp:
        yield tmp


def atomic_write_text(path, text: str, overwrite: bool = True) -> Path:
    with atomic_output(path, overwrite=overwrite) as tmp:
        tmp.write_text(text)
    return Path(path)


def atomic_write_bytes(path, data: bytes, overwrite: bool = True) -> Path:
    with atomic_output(path, overwrite=overwrite) as tmp:
        tmp.write_bytes(data)
    return Path(path)


def file_sha256(path) -> str:
    """Hex SHA-256 of a file's bytes (recorded beside an npz so that a modified array is noticed)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def read_state_json(path, fmt: str) -> dict:
    """The JSON object of a saved state (map, policy) at ``path``, whose ``format`` must be ``fmt``;
    anything else is a one-line ValueError naming the file."""
    path = Path(path)
    try:
        meta = json.loads(path.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: corrupt JSON ({' '.join(str(exc).split())})") from None
    if not isinstance(meta, dict):
        raise ValueError(f"{path}: expected a JSON object, got a JSON {type(meta).__name__}")
    if meta.get("format") != fmt:
        raise ValueError(f"{path}: format is {meta.get('format')!r}, expected {fmt!r}")
    return meta


def check_state_keys(path, meta: dict, kinds: dict) -> None:
    """Every key of ``kinds`` in ``meta`` with a value of that type (a bool is a number only where the
    type names bool); else a one-line ValueError naming the file."""
    for key, kind in kinds.items():
        if key not in meta:
            raise ValueError(f"{path}: missing key {key!r}")
        value = meta[key]
        allowed = kind if isinstance(kind, tuple) else (kind,)
        if not isinstance(value, kind) or (isinstance(value, bool) and bool not in allowed):
            raise ValueError(f"{path}: {key!r} is {value!r}, of the wrong type")


def jsonable(value):
    """``value`` with numpy arrays/scalars, tuples and paths turned into plain JSON types."""
    if isinstance(value, dict):
        return {str(k): jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    if isinstance(value, np.ndarray):
        return jsonable(value.tolist())
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, Path):
        return str(value)
    return value
