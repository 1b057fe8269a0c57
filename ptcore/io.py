"""Atomic file output: write to a temporary file in the target folder, then rename.

A crash or an error never leaves a partial file under the final name, and an existing file is
only replaced when the caller says so."""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
import tempfile
from pathlib import Path

import numpy as np


@contextlib.contextmanager
def atomic_output(path, overwrite: bool = True, suffix: str | None = None):
    """Yield a temporary path next to ``path``; on success it is renamed to ``path``.

    With ``overwrite=False`` an existing ``path`` raises FileExistsError before anything is written.
    """
    path = Path(path)
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: already exists (refusing to overwrite)")
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=suffix or ".tmp", dir=path.parent)
    os.close(fd)
    tmp = Path(tmp)
    os.chmod(tmp, 0o666 & ~_umask())  # mkstemp creates 0600; give the file the usual permissions
    try:
        yield tmp
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()


@contextlib.contextmanager
def atomic_directory(path, overwrite: bool = False, owned: tuple[str, ...] = ()):
    """Yield an empty temporary directory beside ``path``; on success it takes the place of ``path``.

    For a saved state made of several files (npz + JSON) that must appear together or not at all.
    An existing ``path`` is replaced only with ``overwrite`` (or when it is an empty folder), and
    only when it holds nothing but the file names in ``owned`` (a state written before, never a
    user's folder); a file at ``path`` is refused. On any error the temporary directory is removed
    and ``path`` is left as it was.
    """
    path = Path(path)
    if path.exists() or path.is_symlink():
        if not path.is_dir() or path.is_symlink():
            raise FileExistsError(f"{path}: exists and is not a directory")
        if not overwrite and any(path.iterdir()):
            raise FileExistsError(f"{path}: already exists (pass overwrite=True to replace it)")
        if owned:
            other = sorted(p.name for p in path.iterdir() if p.name not in owned)
            if other:
                raise FileExistsError(f"{path}: holds other files ({', '.join(other[:3])}"
                                      f"{', ...' if len(other) > 3 else ''}); refusing to replace the folder")
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", dir=path.parent))
    os.chmod(tmp, 0o777 & ~_umask())
    try:
        yield tmp
        if path.exists():
            old = path.with_name(f".{path.name}.old-{os.getpid()}")
            os.replace(path, old)
            os.replace(tmp, path)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(tmp, path)
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def file_sha256(path) -> str:
    """Hex SHA-256 of a file's bytes (recorded beside an npz so that a modified array is noticed)."""
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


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


def _umask() -> int:
    mask = os.umask(0)
    os.umask(mask)
    return mask


def atomic_write_text(path, text: str, overwrite: bool = True) -> Path:
    with atomic_output(path, overwrite=overwrite) as tmp:
        tmp.write_text(text)
    return Path(path)


def atomic_write_bytes(path, data: bytes, overwrite: bool = True) -> Path:
    with atomic_output(path, overwrite=overwrite) as tmp:
        tmp.write_bytes(data)
    return Path(path)
