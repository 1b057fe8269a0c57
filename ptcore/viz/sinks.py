"""Where a Rerun recording goes and how one is opened, closed, named, merged and pictured.

Sinks: a ``.rrd`` file (default), ``spawn`` (a local viewer) or ``connect`` (a running viewer's
gRPC URL). A batch records each pair as a recording of its own (:func:`pair_recording_id`) in one
application per group of pairs (:func:`pair_application_id`); the parts are merged into one file
with ``rerun rrd merge`` (:func:`merge_recordings`).
"""

from __future__ import annotations

import contextlib
import os
import re
import shutil
import socket
import subprocess
import sys
import time
import uuid
from pathlib import Path
from urllib.parse import urlsplit

from ptcore.io import Discard, OutputGuard, OutputSpaceError, atomic_output, disk_full

APP_ID = "policy-transport"


class RerunSink(dict):
    """Where a recording goes, as a plain dict (it travels to Prefect/Dask tasks):
    ``{"mode": "save", "path": ...}`` | ``{"mode": "spawn"}`` | ``{"mode": "connect", "url": ...}``,
    plus ``recording_id``."""

    @classmethod
    def from_args(
        cls,
        path=None,
        spawn: bool = False,
        connect: str | None = None,
        recording_id: str | None = None,
        rate: float | None = None,
    ):
        rid = recording_id or str(uuid.uuid4())
        extra = {} if rate is None else {"rate": float(rate)}
        if connect:
            return cls(mode="connect", url=connect, recording_id=rid, **extra)
        if spawn:
            return cls(mode="spawn", recording_id=rid, **extra)
        if path:
            return cls(mode="save", path=str(path), recording_id=rid, **extra)
        return None


def check_sink(sink: dict | None) -> None:
    """Refuse, in one line and before any work, a sink that would silently drop the data:
    ``spawn`` with no viewer executable, ``connect`` with nothing listening at the address."""
    if not sink:
        return
    mode = sink.get("mode", "save")
    if mode == "spawn" and shutil.which("rerun") is None:  # what rr.spawn looks for
        raise ValueError(
            "--spawn: no Rerun viewer on PATH (the `rerun` command of rerun-sdk); "
            "write a file with --rerun FILE.rrd and open it with pt view"
        )
    if mode == "connect":
        url = sink.get("url") or "rerun+http://127.0.0.1:9876/proxy"
        parts = urlsplit(url)
        host, port = parts.hostname or "127.0.0.1", parts.port or 9876
        try:
            socket.create_connection((host, port), timeout=2.0).close()
        except OSError as exc:
            raise ValueError(
                f"--connect {url}: no Rerun viewer listening at {host}:{port} ({exc.strerror or exc}); "
                "start one with `rerun` or write a file with --rerun FILE.rrd"
            ) from None


# a file recording streams into a temporary file beside its target and is renamed when closed
_FILE_TARGETS: dict[int, tuple[Path, Path]] = {}


def open_recording(
    sink: dict,
    path: str | os.PathLike | None = None,
    blueprint=None,
    name: str | None = None,
    application_id: str | None = None,
):
    """A ``rr.RecordingStream`` for ``sink`` (``path`` overrides the sink's file, e.g. a part file);
    ``application_id`` (default :data:`APP_ID`) picks the blueprint it shares (one per application).

    A file recording is written to a temporary file beside its target: :func:`close_recording`
    renames it into place (``keep=False`` discards it), so an interrupted run leaves no partial ``.rrd``.
    """
    import rerun as rr

    rec = rr.RecordingStream(application_id or APP_ID, recording_id=sink.get("recording_id"))
    mode = sink.get("mode", "save")
    if mode == "save" or path is not None:
        target = Path(path if path is not None else sink["path"])
        writer = OutputGuard(overwrite=True).file(target, suffix=".rrd")
        tmp = writer.__enter__()
        try:
            rec.save(str(tmp), default_blueprint=blueprint)
        except Exception as exc:  # e.g. "Failed to encode LogMsg: ... No space left on device"
            writer.__exit__(type(exc), exc, exc.__traceback__)  # the guard's one line where it has one
            raise
        _FILE_TARGETS[id(rec)] = (writer, target)
    elif mode == "spawn":
        rec.spawn(default_blueprint=blueprint)
    elif mode == "connect":
        rec.connect_grpc(sink.get("url") or None, default_blueprint=blueprint)
    else:
        raise ValueError(f"rerun sink: mode {mode!r} is not one of save, spawn, connect")
    if name:
        rec.send_recording_name(name)
    return rec


def close_recording(rec, keep: bool = True) -> None:
    """Finish ``rec``; a file recording is renamed into place (``keep``) or removed.

    A file sink that failed (Rerun's ``File-writer thread shut down prematurely`` on a full disk)
    is the output guard's one-line error naming the ``.rrd``, and its temporary file is removed."""
    writer, _ = _FILE_TARGETS.pop(id(rec), (None, None))
    try:
        rec.flush()
        rec.disconnect()  # finishes the file sink (footer)
    except Exception as exc:
        if writer is None:
            raise
        writer.__exit__(type(exc), exc, exc.__traceback__)  # raises the guard's error where it has one
        raise
    if writer is not None:
        if keep:
            writer.__exit__(None, None, None)
        else:
            writer.__exit__(Discard, Discard("discarded"), None)


@contextlib.contextmanager
def recording(
    sink: dict | None,
    path: str | os.PathLike | None = None,
    blueprint=None,
    name: str | None = None,
    application_id: str | None = None,
):
    """The one recording lifecycle: open for ``sink`` (None: yields None), always flushed and closed;
    a file recording appears under its name only when the block ends without an exception."""
    if not sink:
        yield None
        return
    rec = open_recording(sink, path=path, blueprint=blueprint, name=name, application_id=application_id)
    ok = False
    try:
        yield rec
        ok = True
    finally:
        close_recording(rec, keep=ok)


def pair_group(name: str) -> str:
    """The group of pair ``name`` (``<demo label>/<scene>`` -> ``<demo label>``: its task's demonstration)."""
    return str(name).rsplit("/", 1)[0] if "/" in str(name) else str(name)


def pair_application_id(name: str) -> str:
    """The application id of pair ``name``'s own recording in a batch: one per group
    (``policy-transport-<demo label>``). Rerun gives each application one blueprint, shared by its
    recordings: a batch logs each pair as its own recording under ``pairs/<group>``, so that one
    blueprint per group shows any of its pairs, picked in the viewer's sources panel."""
    # what Rerun accepts as an entry name
    return re.sub(r"[^A-Za-z0-9_-]+", "-", f"{APP_ID}-{pair_group(name)}").strip("-")


def pair_recording_id(run_id: str | None, name: str) -> str:
    """The recording id of pair ``name`` in the batch run ``run_id`` (the same for every rerun of that run)."""
    return str(uuid.uuid5(uuid.NAMESPACE_URL, f"{run_id or ''}/{name}"))


def pair_prefix(name: str) -> str:
    import rerun as rr

    return "pairs/" + "/".join(rr.escape_entity_path_part(p) for p in str(name).split("/") if p)


def rerun_executable() -> list[str]:
    """The ``rerun`` CLI shipped with rerun-sdk (the venv's, else PATH's)."""
    exe = Path(sys.executable).with_name("rerun")
    if exe.is_file():
        return [str(exe)]
    found = shutil.which("rerun")
    if found:
        return [found]
    return [sys.executable, "-m", "rerun"]


def merge_recordings(parts: list[str | os.PathLike], output: str | os.PathLike) -> Path:
    """Merge ``.rrd`` / ``.rbl`` parts into ``output`` (atomically) with ``rerun rrd merge``."""
    parts = [str(p) for p in parts if Path(p).is_file() and Path(p).stat().st_size > 0]
    if not parts:
        raise ValueError(f"{output}: no recording parts to merge")
    with atomic_output(output, suffix=".rrd") as tmp:
        proc = subprocess.run(
            [*rerun_executable(), "rrd", "merge", *parts, "-o", str(tmp)], capture_output=True, text=True
        )
        if proc.returncode != 0:
            if disk_full(Path(output).parent):
                raise OutputSpaceError(f"{output}: no space left on device")
            raise ValueError(f"{output}: rerun rrd merge failed: {' '.join(proc.stderr.split())[-300:]}")
    return Path(output)


def screenshot(rrd, png, wait: float = 8.0, port: int = 9877, timeout: float = 60.0, at: float | None = None) -> Path:
    """Render a recording headless (Rerun's offscreen viewer, 1920x1080) to ``png``; returns the path.

    Needs a Vulkan driver (Mesa's lavapipe on machines without a GPU); waits until the viewer has
    loaded everything, puts the time cursor at ``at`` seconds (paused) when given, then waits
    ``wait`` more seconds for the views to draw.
    """
    from rerun.experimental import ViewerClient

    exe = rerun_executable()
    client = ViewerClient.spawn(
        headless=True, port=port, hide_welcome_screen=True, executable_path=exe[0] if len(exe) == 1 else None
    )
    try:
        deadline = time.monotonic() + timeout
        while True:
            try:
                client.open(str(Path(rrd).resolve()))
                break
            except Exception:  # the viewer is still starting
                if time.monotonic() > deadline:
                    raise
                time.sleep(0.5)
        while client.get_state().loading and time.monotonic() < deadline:
            time.sleep(0.5)
        if at is not None:
            client.set_time("time", duration=float(at), play_state="paused")
        time.sleep(wait)
        with atomic_output(png, suffix=".png") as tmp:
            client.save_screenshot(str(tmp))
            for _ in range(100):  # the viewer writes the file asynchronously
                if tmp.stat().st_size > 0:
                    break
                time.sleep(0.1)
            if tmp.stat().st_size == 0:
                raise ValueError(f"{png}: the headless viewer wrote no screenshot")
    finally:
        client.quit()
    return Path(png)
