"""A batch whose Prefect server stops answering: the watch that notices and what it leaves written.

The ``pt`` commands set :data:`SERVER_LOST_ENV`: the batch then writes summary.csv of what is complete
(from the manifest) and exits with one line; a rerun resumes from the manifest and the cache.
"""

from __future__ import annotations

import os
import sys
import threading
import urllib.error
import urllib.request
from pathlib import Path

from ptcore import pipeline
from ptcore.pipeline.manifest import BATCH_FILE_KEY

__all__ = ["SERVER_LOST_ENV", "SERVER_LOST_ROW", "ServerWatch", "written_so_far"]

SERVER_LOST_ENV = "PT_EXIT_WHEN_SERVER_LOST"
"""Set (to 1) by the ``pt`` commands: a batch whose Prefect server stops answering writes what it has and exits."""


class ServerWatch:
    """Polls the Prefect server's ``/health`` while a batch runs (every ``period`` s, in a thread).

    When the server stops answering (``misses`` connection failures in a row) and ``exit_on_loss``,
    the batch cannot finish its flow run (Prefect's client retries every call and event for minutes,
    then fails): ``on_loss()`` writes what is complete (summary.csv from the manifest) and returns
    the one line to print, and the process exits with status 1. A rerun resumes from the manifest
    and the cache. Without ``exit_on_loss`` (Python callers) the loss is only logged."""

    def __init__(self, api_url: str | None, on_loss, exit_on_loss: bool, period: float = 2.0, misses: int = 3):
        self.api_url, self.on_loss, self.exit_on_loss = api_url, on_loss, exit_on_loss
        self.period, self.misses = period, misses
        self._stop = threading.Event()
        self._thread = None

    def alive(self) -> bool:
        try:
            with urllib.request.urlopen(f"{self.api_url.rstrip('/')}/health", timeout=self.period):
                return True
        except urllib.error.HTTPError:
            return True  # it answers (an API without /health, a proxy): not lost
        except (OSError, ValueError):
            return False

    def _watch(self) -> None:
        missed = 0
        while not self._stop.wait(self.period):
            missed = 0 if self.alive() else missed + 1
            if missed >= self.misses:
                break
        if self._stop.is_set():
            return
        try:
            line = self.on_loss()
        except Exception as exc:  # noqa: BLE001 - the line is said whatever happened
            line = f"the Prefect server at {self.api_url} stopped answering ({type(exc).__name__}: {exc})"
        print(f"\npt batch: error: {line}", file=sys.stderr, flush=True)  # Prefect's own last words end without one
        if self.exit_on_loss:
            sys.stdout.flush()
            os._exit(1)  # Prefect's engine would wait on the lost server for minutes

    def __enter__(self):
        if self.api_url:
            self._thread = threading.Thread(target=self._watch, name="pt-server-watch", daemon=True)
            self._thread.start()
        return self

    def __exit__(self, *exc):
        self._stop.set()


SERVER_LOST_ROW = "not run: the Prefect server stopped answering; run the batch again to finish it"


def written_so_far(running: dict, out: Path, api_url: str) -> str:
    """summary.csv of what is complete now (the manifest's rows, the other pairs as not run) and the line to say."""
    items, manifest = running.get("items"), running.get("manifest")
    if not items:
        return f"the Prefect server at {api_url} stopped answering before any pair ran: nothing written"
    entries = manifest.entries()
    rows = []
    for it in items:
        e = entries.get(manifest.relative(it["output"]))
        if e is not None and e.get("key") == it["key"] and "row" in e:  # not an intent line: a pair in flight
            rows.append(dict(e["row"], output=it["output"]))
        else:
            rows.append(pipeline.failure_row(it["name"], it["demo"], it["scene"], SERVER_LOST_ROW))
    path = pipeline.write_summary(rows, out / "summary.csv")
    manifest.record(path, BATCH_FILE_KEY, {})
    ok = sum(r.get("status") == "ok" for r in rows)
    rest = (
        "run the batch again to finish the rest from the cache" if ok < len(rows) else "its flow run could not be ended"
    )
    return f"the Prefect server at {api_url} stopped answering: {ok} of {len(rows)} pair(s) written ({path}); {rest}"
