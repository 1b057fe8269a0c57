"""The content-hash cache of fitted maps and replays (npz + JSON entries in a :class:`~ptcore.pipeline.store.Store`).

The map cache key is the SHA-256 of both keypoint arrays (bytes and shapes), the map
configuration as JSON with sorted keys and ``ptcore.__version__``: the same inputs never refit,
any changed input or a new version does.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
import tempfile
import threading
import time
import warnings
from pathlib import Path
from typing import Any

import numpy as np

import ptcore
from ptcore.io import jsonable
from ptcore.pipeline.store import Store, open_store
from ptcore.transport import PolicyTransport

__all__ = ["MapCache", "cache_key", "content_key"]

_MAP_FILES = ("arrays.npz", "map.json")  # map.json last: it marks the entry complete


def _update_array(h, name: str, a) -> None:
    a = np.ascontiguousarray(np.asarray(a, dtype="<f8"))
    h.update(f"{name}:{a.shape}:".encode())
    h.update(a.tobytes())


def cache_key(source, target, map_config: dict) -> str:
    """SHA-256 (hex) of both keypoint arrays' bytes and shapes, the map config and ptcore's version."""
    h = hashlib.sha256(b"ptcore.map-cache/1\n")
    _update_array(h, "source", source)
    _update_array(h, "target", target)
    h.update(json.dumps(jsonable(map_config), sort_keys=True, separators=(",", ":")).encode())
    h.update(f"\nptcore {ptcore.__version__}".encode())  # read at call time: a new version refits
    return h.hexdigest()


def content_key(kind: str, arrays: dict[str, Any], params: dict) -> str:
    """SHA-256 of named arrays (None allowed), JSON params and ptcore's version (replay cache)."""
    h = hashlib.sha256(f"ptcore.{kind}/1\n".encode())
    for name in sorted(arrays):
        if arrays[name] is None:
            h.update(f"{name}:none;".encode())
        else:
            _update_array(h, name, arrays[name])
    h.update(json.dumps(jsonable(params), sort_keys=True, separators=(",", ":")).encode())
    h.update(f"\nptcore {ptcore.__version__}".encode())
    return h.hexdigest()


class MapCache:
    """Fitted maps by content hash: ``<root>/maps/<key>/`` (``PolicyTransport.save``'s npz + JSON).

    root: a folder (default ``.pt-cache``) or an fsspec URL (``s3://bucket/pt-cache``,
    ``memory://...``) for a cache shared between machines. Every file is written atomically and
    ``map.json`` last, so a map is only read when complete; a concurrent writer of the same key
    writes the same bytes. Every fit is recorded as an event (``fit_count()`` counts them) and in
    the in-process counter ``fits``. A corrupt entry is refitted with a warning. Replay results
    are cached beside the maps under ``<root>/replays/<key>/``.
    """

    def __init__(self, root: str | os.PathLike | Store = ".pt-cache"):
        self.store = root if isinstance(root, Store) else open_store(root)
        self.root = self.store.root
        self.fits = 0
        self.hits = 0
        self._lock = threading.Lock()

    def __repr__(self) -> str:
        return f"MapCache({self.root!r})"

    def __getstate__(self) -> dict:
        # a worker process gets the same store (its root) and counters of its own; the lock is per process
        return {"store": self.store, "root": self.root, "fits": 0, "hits": 0}

    def __setstate__(self, state: dict) -> None:
        self.__dict__.update(state)
        self._lock = threading.Lock()

    @property
    def is_local(self) -> bool:
        return self.store.is_local

    def map_path(self, key: str) -> str:
        return self.store.path(f"maps/{key}")

    # ---- maps
    def load(self, key: str):
        """The cached map for ``key``, or None (absent or corrupt)."""
        if not self.store.exists(f"maps/{key}/map.json"):
            return None
        try:
            with tempfile.TemporaryDirectory(prefix="pt-cache-") as tmp:
                for name in _MAP_FILES:
                    Path(tmp, name).write_bytes(self.store.read_bytes(f"maps/{key}/{name}"))
                return PolicyTransport.load(tmp)
        except Exception as exc:  # corrupt, or written by an incompatible ptcore: refit
            warnings.warn(
                f"{self.map_path(key)}: corrupt cache entry, refitting "
                f"({type(exc).__name__}: {' '.join(str(exc).split())})",
                stacklevel=2,
            )
            return None

    def save(self, key: str, tp) -> str:
        with tempfile.TemporaryDirectory(prefix="pt-cache-") as tmp:
            local = tp.save(Path(tmp, "map"))
            for name in _MAP_FILES:
                self.store.write_bytes(f"maps/{key}/{name}", Path(local, name).read_bytes())
        return self.map_path(key)

    def fit(self, source, target, map_config: dict, use_cache: bool = True, groups=None):
        """(tp, key, hit): the fitted map for these keypoints and config, from the cache when possible.
        ``groups``: the keypoints' observation labels (``PolicyTransport.fit``); the key must hold them
        where they change the map (``rotation="auto"``)."""
        key = cache_key(source, target, map_config)
        if use_cache:
            tp = self.load(key)
            if tp is not None:
                with self._lock:
                    self.hits += 1
                return tp, key, True
        cfg = dict(map_config)
        options = dict(cfg.get("options", {}))
        # no warm start unless asked for (--map.warm_start true): with workers fitting pairs in whatever
        # order they finish, a warm-started map depends on the pairs fitted before it (by ~1e-7 m, which
        # a cleaning replay's contacts amplify to percent-level metric changes); a cached map must be a
        # function of its key alone
        t0 = time.perf_counter()
        tp = PolicyTransport(
            method=cfg["method"],
            scale=cfg["scale"],
            rotation=cfg["rotation"],
            seed=cfg["seed"],
            **options,
        ).fit(source, target, groups=groups)
        seconds = time.perf_counter() - t0
        self.save(key, tp)
        with self._lock:
            self.fits += 1
        self.record(
            "fit", key=key, seconds=round(seconds, 6), n_keypoints=int(np.shape(source)[0]), method=cfg["method"]
        )
        return tp, key, False

    # ---- events and small results
    def record(self, event: str, **info) -> None:
        self.store.append_event(
            json.dumps({"event": event, "time": time.time(), "pid": os.getpid(), "version": ptcore.__version__, **info})
        )

    def events(self, event: str | None = None) -> list[dict]:
        out = []
        for line in self.store.event_lines():
            try:
                out.append(json.loads(line))
            except ValueError:  # a line cut short (a full disk, a killed writer): not an event
                continue
        return [e for e in out if isinstance(e, dict) and (event is None or e.get("event") == event)]

    def fit_count(self) -> int:
        """Number of fits ever recorded in this cache (all processes)."""
        return len(self.events("fit"))

    def get_json(self, kind: str, key: str) -> dict | None:
        rel = f"{kind}/{key}/result.json"
        if not self.store.exists(rel):
            return None
        try:
            return json.loads(self.store.read_bytes(rel))
        except (OSError, ValueError) as exc:
            warnings.warn(f"{self.store.path(rel)}: corrupt cache entry, recomputing ({exc})", stacklevel=2)
            return None

    def put_json(self, kind: str, key: str, data: dict, arrays: dict[str, np.ndarray] | None = None) -> None:
        """Write ``arrays.npz`` (optional) then ``result.json`` (the marker), each atomically."""
        if arrays:
            buf = io.BytesIO()
            np.savez(buf, **arrays)
            self.store.write_bytes(f"{kind}/{key}/arrays.npz", buf.getvalue())
        self.store.write_bytes(f"{kind}/{key}/result.json", json.dumps(jsonable(data), allow_nan=True).encode())

    def get_arrays(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        rel = f"{kind}/{key}/arrays.npz"
        try:
            if not self.store.exists(rel):
                return None
            with np.load(io.BytesIO(self.store.read_bytes(rel)), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError):
            return None
