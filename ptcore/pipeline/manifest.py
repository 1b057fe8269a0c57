"""What a batch has finished: ``OUT/.pt-batch/manifest.jsonl``, one line per completed output.

A batch that is killed (SIGKILL, a lost machine, a vanished Prefect server) and run again must
finish what is missing without redoing or refusing what it already made, while still refusing to
write over anything else. Each line says what one completed output is::

    {"output": "alpha/scene_0.mcap", "key": "<sha256 of the pair's inputs>", "intent": true}
    {"output": "alpha/scene_0.mcap", "key": "<sha256 of the pair's inputs>", "output_sha256": "...", "row": {...}}

``key`` is :func:`pair_key`: the SHA-256 of both input files' bytes (every file of a rosbag2
folder), the pipeline configuration as sorted JSON and ``ptcore.__version__``. An existing output
is *completed by this batch* only when the manifest's last line for it has the same key and the
file's bytes still hash to ``output_sha256``: a changed scene, another configuration, a new
version, or a file someone else put there is not, and the output guard treats it as it did
before (refused without ``--overwrite``). The ``intent`` line, written before a pair is started,
covers a run killed between writing an output and recording it: that file is made again.

Lines are appended with one ``write()`` on an ``O_APPEND`` file by the one process that holds the
folder's lock (:mod:`ptcore.locks`); a line cut short by a kill does not parse and is ignored.
:meth:`BatchManifest.compact` rewrites the file atomically, one line per output, at the end of a batch.
"""

from __future__ import annotations

import hashlib
import json
import os
import time
from pathlib import Path

import ptcore
from ptcore.io import atomic_write_text, jsonable
from ptcore.pipeline.batch import output_path

__all__ = [
    "MANIFEST_PATH",
    "BATCH_FILE_KEY",
    "BatchManifest",
    "input_key",
    "pair_key",
    "tree_sha256",
    "completed_outputs",
]

MANIFEST_PATH = Path(".pt-batch") / "manifest.jsonl"
BATCH_FILE_KEY = "batch-file"
"""The key of the files a batch rewrites on every run (``summary.csv``, its recording): recorded so that
a rerun may replace them only while they are the bytes a batch wrote."""


def tree_sha256(path) -> str:
    """SHA-256 of a file's bytes, or of a folder's files (relative names and bytes, sorted by name)."""
    path = Path(path)
    h = hashlib.sha256()
    files = [path] if path.is_file() else sorted(p for p in path.rglob("*") if p.is_file())
    for f in files:
        if f != path:
            h.update(f"\0{f.relative_to(path).as_posix()}\0".encode())
        with open(f, "rb") as fh:
            for block in iter(lambda: fh.read(1 << 20), b""):
                h.update(block)
    return h.hexdigest()


def input_key(path) -> str:
    """The content key of an input episode (file or rosbag2 folder): :func:`tree_sha256`."""
    return tree_sha256(path)


def pair_key(demo_key: str, scene_key: str, config: dict | None) -> str:
    """The key of one pair's output: its inputs' content keys, the configuration and ptcore's version."""
    h = hashlib.sha256(b"ptcore.batch-output/1\n")
    h.update(f"{demo_key}\n{scene_key}\n".encode())
    h.update(json.dumps(jsonable(config or {}), sort_keys=True, separators=(",", ":")).encode())
    h.update(f"\nptcore {ptcore.__version__}".encode())
    return h.hexdigest()


class BatchManifest:
    """The completed outputs of the batches writing into ``out_dir``."""

    def __init__(self, out_dir):
        self.out = Path(out_dir)
        self.path = self.out / MANIFEST_PATH

    def relative(self, output) -> str:
        p = Path(output)
        try:
            return p.resolve().relative_to(self.out.resolve()).as_posix()
        except ValueError:
            return str(p.resolve())

    def entries(self) -> dict[str, dict]:
        """{output (relative to the folder): its last complete line}."""
        found: dict[str, dict] = {}
        try:
            text = self.path.read_text(errors="replace")
        except OSError:
            return found
        for line in text.splitlines():
            try:
                e = json.loads(line)
            except ValueError:
                continue  # a line cut short by a kill
            if isinstance(e, dict) and isinstance(e.get("output"), str) and isinstance(e.get("key"), str):
                found[e["output"]] = e
        return found

    def completed(self, output, key: str, entries: dict | None = None) -> dict | None:
        """The manifest line of ``output`` if it is the completed output of inputs ``key`` and still the
        bytes that were recorded; else None."""
        e = (self.entries() if entries is None else entries).get(self.relative(output))
        if e is None or e.get("key") != key or not Path(output).exists():
            return None
        try:
            if tree_sha256(output) != e.get("output_sha256"):
                return None
        except OSError:
            return None
        return e

    def claimed(self, output, key: str, entries: dict | None = None) -> bool:
        """``output`` was being made by a run of this batch (inputs ``key``) that did not record it
        complete (killed in between): the file, if any, is that run's (the guard wrote it whole), and
        a rerun makes it again."""
        e = (self.entries() if entries is None else entries).get(self.relative(output))
        return e is not None and e.get("key") == key and e.get("intent") is True

    def intend(self, output, key: str) -> dict:
        """Append the line saying this batch is about to make ``output`` from inputs ``key``."""
        return self._append({"output": self.relative(output), "key": key, "intent": True, "time": time.time()})

    def record(self, output, key: str, row: dict) -> dict:
        """Append the line saying ``output`` is complete (call it after the output was renamed into place)."""
        return self._append(
            {
                "output": self.relative(output),
                "key": key,
                "output_sha256": tree_sha256(output),
                "row": jsonable({k: v for k, v in row.items() if k != "rerun_has"}),
                "time": time.time(),
            }
        )

    def _append(self, e: dict) -> dict:
        self.path.parent.mkdir(parents=True, exist_ok=True)
        fd = os.open(self.path, os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
        try:
            os.write(fd, (json.dumps(e, sort_keys=True) + "\n").encode())  # one write: lines never interleave
        finally:
            os.close(fd)
        return e

    def compact(self) -> None:
        """Rewrite the manifest atomically with one line per output whose file still exists."""
        entries = self.entries()
        if not self.path.exists():
            return
        lines = [
            json.dumps(e, sort_keys=True)
            for rel, e in sorted(entries.items())
            if Path(self.out, rel).exists() or Path(rel).exists()
        ]
        atomic_write_text(self.path, "".join(line + "\n" for line in lines))


def completed_outputs(out_dir, pairs, config: dict | None, output_format: str = "mcap", extra=()) -> set[Path]:
    """The outputs of ``pairs`` (and the batch files ``extra``) that an earlier run of this batch
    completed or was making when it stopped: what a rerun keeps, or makes again, without ``--overwrite``."""
    manifest = BatchManifest(out_dir)
    entries = manifest.entries()
    if not entries:
        return set()
    keys: dict[str, str] = {}

    def key(p) -> str:
        p = str(Path(p).resolve())
        if p not in keys:
            keys[p] = input_key(p)
        return keys[p]

    done = set()
    for d, s in pairs:
        target = output_path(out_dir, d, s, output_format)
        if target.exists():
            k = pair_key(key(d), key(s), config)
            if manifest.completed(target, k, entries) or manifest.claimed(target, k, entries):
                done.add(Path(target))
    for f in extra:
        if f is not None and Path(f).exists() and manifest.completed(f, BATCH_FILE_KEY, entries):
            done.add(Path(f))
    return done
