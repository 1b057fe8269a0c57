"""One generalisation, without any orchestrator: demonstration + scene -> transported episode -> metrics.

    ingest(demo), ingest(scene)        read + validate an episode, extract its keypoints
    pair_keypoints(src, tgt)           ordered, equal-length source / target sets
    MapCache.fit(src, tgt, config)     fit PolicyTransport, or load it (content-hash cache on disk)
    transport_episode(tp, demo, ...)   every label through phi: an Episode with /ee/pose_std, /ee/twist_var
    replay_episode(episode, ...)       refit a policy on it and replay it in MuJoCo (issue-5 API, cached)
    generalize(demo, scene, ...)       all of the above, writes the MCAP, returns a PairResult

The map cache key is the SHA-256 of both keypoint arrays (bytes and shapes), the map
configuration as JSON with sorted keys and ``ptcore.__version__``: the same inputs never refit,
any changed input or a new version does. :mod:`flows` wraps these functions in Prefect tasks.
"""

from __future__ import annotations

import hashlib
import json
import os
import tempfile
import threading
import time
import uuid
import warnings
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from ptcore.io import jsonable as _jsonable
import ptcore
from ptcore.episodes import Episode, read_episode, read_metadata, write_episode
from ptcore.types import Keypoints

__all__ = [
    "PipelineConfig", "Ingested", "PairResult", "MapCache", "cache_key", "content_key",
    "ingest", "extract_keypoints", "pair_keypoints", "transport_episode", "transport_metrics",
    "replay_episode", "fit_pair", "transport_pair", "generalize", "ingest_cached", "run_pair", "pair_name",
    "output_path", "plan_pairs", "find_episodes", "write_summary", "read_summary", "failure_row",
    "SUMMARY_COLUMNS", "KEYPOINT_METHODS", "TASK_KEYPOINTS",
]

KEYPOINT_METHODS = ("auto", "apriltag", "grid", "dino", "points", "given")

# The paper's choice per task (reshelving: tag centre + cube corners, dressing: tag centres,
# cleaning: a 20 x 20 grid of the surface point cloud); used by ``keypoints="auto"``.
TASK_KEYPOINTS: dict[str, tuple[str, dict]] = {
    "reshelving": ("apriltag", {}),
    "dressing": ("apriltag", {"center_only": True}),
    "cleaning": ("grid", {}),
}

# metadata that belongs to the scene an episode was recorded in, not to the skill
_SCENE_KEYS = ("scene_params", "ground_truth", "velocities_computed", "angular_velocities_computed",
               "resampled_topics", "tag_size")


# --------------------------------------------------------------------------------------- config


@dataclass
class PipelineConfig:
    """What one generalisation does; JSON-serialisable (it travels as a Prefect parameter).

    keypoints:        "auto" | "apriltag" | "grid" | "dino" | "points" | "given"
    keypoint_options: passed to the extractor (e.g. ``tag_size``, ``center_only``, ``n``)
    method, scale, rotation, seed, map_options: the :class:`~ptcore.PolicyTransport` arguments
    replay:           refit a policy on the transported labels and replay it in MuJoCo
    policy_options:   :class:`~ptcore.policy.GPPolicy` arguments; replay_options: ``replay()`` ones
    """

    keypoints: str = "auto"
    keypoint_options: dict = field(default_factory=dict)
    method: str = "gp"
    scale: bool = False
    rotation: bool = True
    seed: int = 0
    map_options: dict = field(default_factory=dict)
    replay: bool = False
    policy_options: dict = field(default_factory=dict)
    replay_options: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.keypoints not in KEYPOINT_METHODS:
            raise ValueError(f"keypoints: {self.keypoints!r} is not one of {', '.join(KEYPOINT_METHODS)}")
        if self.method != "affine":
            from ptcore.maps import residual_class

            residual_class(self.method)  # one-line ValueError for an unknown method

    def for_task(self, task: str) -> "PipelineConfig":
        """This configuration with the task's defaults (:mod:`ptcore.tasks`) under its own options."""
        from ptcore import tasks

        map_opts = tasks.map_options(task, self.map_options) if self.method == "gp" else self.map_options
        return replace(self, map_options=map_opts, policy_options=tasks.policy_options(task, self.policy_options))

    def map_config(self) -> dict:
        """The part of the configuration that determines the fitted map (goes into the cache key)."""
        return {"method": self.method, "scale": bool(self.scale), "rotation": bool(self.rotation),
                "seed": int(self.seed), "options": _jsonable(self.map_options)}

    def to_json(self) -> dict:
        return _jsonable(asdict(self))

    @classmethod
    def from_json(cls, data: dict | None) -> "PipelineConfig":
        if isinstance(data, PipelineConfig):
            return data
        data = dict(data or {})
        unknown = set(data) - set(cls.__dataclass_fields__)
        if unknown:
            raise ValueError(f"config: unknown keys {sorted(unknown)}")
        return cls(**data)


# --------------------------------------------------------------------------------------- hashing


def _update_array(h, name: str, a) -> None:
    a = np.ascontiguousarray(np.asarray(a, dtype="<f8"))
    h.update(f"{name}:{a.shape}:".encode())
    h.update(a.tobytes())


def cache_key(source, target, map_config: dict) -> str:
    """SHA-256 (hex) of both keypoint arrays' bytes and shapes, the map config and ptcore's version."""
    h = hashlib.sha256(b"ptcore.map-cache/1\n")
    _update_array(h, "source", source)
    _update_array(h, "target", target)
    h.update(json.dumps(_jsonable(map_config), sort_keys=True, separators=(",", ":")).encode())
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
    h.update(json.dumps(_jsonable(params), sort_keys=True, separators=(",", ":")).encode())
    h.update(f"\nptcore {ptcore.__version__}".encode())
    return h.hexdigest()


# --------------------------------------------------------------------------------------- cache


class MapCache:
    """Fitted maps on disk, by content hash: ``<root>/maps/<key>/`` (``PolicyTransport.save``).

    root: a folder (default ``.pt-cache``) or an fsspec URL (``s3://bucket/pt-cache``,
    ``memory://...``) for a cache shared between machines. Saving is atomic on a local folder
    (the core's temp-dir + rename; a concurrent writer of the same key loses harmlessly); on
    an object store ``map.json`` is written last, and a map is only read when both files exist.
    Every fit is recorded in ``<root>/events.jsonl`` (one JSON line; ``fit_count()`` counts them)
    and in the in-process counter ``fits``. A corrupt entry is refitted with a warning.
    Replay results are cached beside the maps under ``<root>/replays/<key>/``.
    """

    def __init__(self, root: str | os.PathLike = ".pt-cache"):
        self.root = str(root)
        self.fits = 0
        self.hits = 0
        self._lock = threading.Lock()
        self._fs = None
        if "://" in self.root and not self.root.startswith("file://"):
            import fsspec

            self._fs, self._fs_root = fsspec.core.url_to_fs(self.root)
        else:
            self.root = self.root.removeprefix("file://")

    def __repr__(self) -> str:
        return f"MapCache({self.root!r})"

    @property
    def is_local(self) -> bool:
        return self._fs is None

    def _join(self, *parts: str) -> str:
        if self._fs is None:
            return str(Path(self.root, *parts))
        return "/".join([self._fs_root.rstrip("/"), *parts])

    def map_path(self, key: str) -> str:
        return self._join("maps", key)

    # ---- maps
    def load(self, key: str):
        """The cached map for ``key``, or None (absent or corrupt)."""
        from ptcore.transport import PolicyTransport

        path = self.map_path(key)
        try:
            if self._fs is None:
                if not Path(path, "map.json").is_file():
                    return None
                return PolicyTransport.load(path)
            if not (self._fs.exists(f"{path}/map.json") and self._fs.exists(f"{path}/arrays.npz")):
                return None
            with tempfile.TemporaryDirectory(prefix="pt-cache-") as tmp:
                for name in ("map.json", "arrays.npz"):
                    self._fs.get_file(f"{path}/{name}", str(Path(tmp, name)))
                return PolicyTransport.load(tmp)
        except Exception as exc:  # corrupt, or written by an incompatible ptcore: refit
            warnings.warn(f"{path}: corrupt cache entry, refitting ({type(exc).__name__}: {' '.join(str(exc).split())})",
                          stacklevel=2)
            return None

    def save(self, key: str, tp) -> str:
        path = self.map_path(key)
        if self._fs is None:
            try:
                # overwrite: we only fit when the entry is absent or corrupt
                tp.save(path, overwrite=True)
            except OSError:
                # a concurrent writer of the same key won the rename: fine if its entry is complete
                if not (Path(path, "map.json").is_file() and Path(path, "arrays.npz").is_file()):
                    raise
            return path
        with tempfile.TemporaryDirectory(prefix="pt-cache-") as tmp:
            local = tp.save(Path(tmp, "map"))
            self._fs.makedirs(path, exist_ok=True)
            self._fs.put_file(str(local / "arrays.npz"), f"{path}/arrays.npz")
            self._fs.put_file(str(local / "map.json"), f"{path}/map.json")  # last: marks the entry complete
        return path

    def fit(self, source, target, map_config: dict, use_cache: bool = True):
        """(tp, key, hit): the fitted map for these keypoints and config, from the cache when possible."""
        from ptcore.transport import PolicyTransport

        key = cache_key(source, target, map_config)
        if use_cache:
            tp = self.load(key)
            if tp is not None:
                with self._lock:
                    self.hits += 1
                return tp, key, True
        cfg = dict(map_config)
        t0 = time.perf_counter()
        tp = PolicyTransport(method=cfg["method"], scale=cfg["scale"], rotation=cfg["rotation"], seed=cfg["seed"],
                             **cfg.get("options", {})).fit(source, target)
        seconds = time.perf_counter() - t0
        self.save(key, tp)
        with self._lock:
            self.fits += 1
        self.record("fit", key=key, seconds=round(seconds, 6), n_keypoints=int(np.shape(source)[0]), method=cfg["method"])
        return tp, key, False

    # ---- events and small JSON results
    def record(self, event: str, **info) -> None:
        line = json.dumps({"event": event, "time": time.time(), "pid": os.getpid(), "version": ptcore.__version__, **info})
        if self._fs is None:
            Path(self.root).mkdir(parents=True, exist_ok=True)
            # one write() on an O_APPEND file: lines from concurrent processes never interleave
            fd = os.open(Path(self.root, "events.jsonl"), os.O_WRONLY | os.O_APPEND | os.O_CREAT, 0o644)
            try:
                os.write(fd, (line + "\n").encode())
            finally:
                os.close(fd)
        else:
            self._fs.makedirs(self._join("events"), exist_ok=True)
            with self._fs.open(self._join("events", f"{time.time():.6f}-{uuid.uuid4().hex}.json"), "w") as f:
                f.write(line)

    def events(self, event: str | None = None) -> list[dict]:
        if self._fs is None:
            p = Path(self.root, "events.jsonl")
            lines = p.read_text().splitlines() if p.is_file() else []
        else:
            d = self._join("events")
            lines = [self._fs.cat_file(f).decode() for f in sorted(self._fs.ls(d, detail=False))] if self._fs.exists(d) else []
        out = [json.loads(x) for x in lines if x.strip()]
        return [e for e in out if event is None or e.get("event") == event]

    def fit_count(self) -> int:
        """Number of fits ever recorded in this cache (all processes)."""
        return len(self.events("fit"))

    def get_json(self, kind: str, key: str) -> dict | None:
        path = self._join(kind, key, "result.json")
        try:
            if self._fs is None:
                return json.loads(Path(path).read_text()) if Path(path).is_file() else None
            return json.loads(self._fs.cat_file(path)) if self._fs.exists(path) else None
        except (OSError, ValueError) as exc:
            warnings.warn(f"{path}: corrupt cache entry, recomputing ({exc})", stacklevel=2)
            return None

    def put_json(self, kind: str, key: str, data: dict, arrays: dict[str, np.ndarray] | None = None) -> None:
        """Write ``arrays.npz`` (optional) then ``result.json`` (atomically on a local folder)."""
        text = json.dumps(_jsonable(data), allow_nan=True)
        if self._fs is None:
            from ptcore.io import atomic_output, atomic_write_text

            d = Path(self.root, kind, key)
            d.mkdir(parents=True, exist_ok=True)
            if arrays:
                with atomic_output(d / "arrays.npz", suffix=".npz") as tmp:
                    np.savez(tmp, **arrays)
            atomic_write_text(d / "result.json", text)
            return
        d = self._join(kind, key)
        self._fs.makedirs(d, exist_ok=True)
        if arrays:
            with self._fs.open(f"{d}/arrays.npz", "wb") as f:
                np.savez(f, **arrays)
        with self._fs.open(f"{d}/result.json", "w") as f:
            f.write(text)

    def get_arrays(self, kind: str, key: str) -> dict[str, np.ndarray] | None:
        path = self._join(kind, key, "arrays.npz")
        try:
            if self._fs is None:
                if not Path(path).is_file():
                    return None
                with np.load(path, allow_pickle=False) as z:
                    return {k: z[k] for k in z.files}
            if not self._fs.exists(path):
                return None
            import io

            with np.load(io.BytesIO(self._fs.cat_file(path)), allow_pickle=False) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError):
            return None


# --------------------------------------------------------------------------------------- ingest


@dataclass
class Ingested:
    """An episode read, validated and reduced to its keypoints (``method`` says which extractor)."""

    path: Path | None
    episode: Episode
    keypoints: Keypoints
    method: str

    @property
    def name(self) -> str:
        return str(self.path) if self.path is not None else f"<{self.episode.role}>"


def _episode_name(episode: Episode) -> str:
    return str(episode.path) if episode.path is not None else f"<{episode.role} {episode.task}>"


class ExtractorUnavailable(ValueError):
    """The keypoint extractor asked for is not part of this installation (yet)."""


def resolve_keypoint_method(episode: Episode, method: str = "auto", options: dict | None = None) -> tuple[str, dict]:
    """(method, options) for an episode: ``auto`` reads metadata ``keypoints`` / the task table."""
    options = dict(options or {})
    if method != "auto":
        return method, options
    meta = episode.metadata.get("keypoints")
    if isinstance(meta, str) and meta in KEYPOINT_METHODS and meta != "auto":
        return meta, {**dict(episode.metadata.get("keypoint_options") or {}), **options}
    try:
        from ptcore.keypoints import TASK_DEFAULTS as table
    except ImportError:
        table = TASK_KEYPOINTS
    if episode.task in table:
        m, opts = table[episode.task]
        return m, {**opts, **options}
    if episode.keypoints:
        return "given", options
    if episode.cameras:
        return "apriltag", options
    if episode.point_clouds:
        return "points", options
    raise ValueError(f"{_episode_name(episode)}: no observation to take keypoints from "
                     "(/scene/keypoints, /camera/color or /scene/points)")


def _tag_sizes(episode: Episode):
    """Printed tag sizes: metadata ``tag_size``, else the sizes listed in ``ground_truth.tags``."""
    if episode.metadata.get("tag_size") is not None:
        return episode.metadata["tag_size"]
    tags = (episode.metadata.get("ground_truth") or {}).get("tags") if isinstance(episode.metadata.get("ground_truth"), dict) else None
    if tags:
        try:
            return {int(k): float(v["size"]) for k, v in tags.items()}
        except (KeyError, TypeError, ValueError):
            return None
    return None


def extract_keypoints(episode: Episode, method: str, options: dict | None = None) -> Keypoints:
    """Keypoints of ``episode`` by ``method``: the issue-4 extractors (``ptcore.keypoints``);
    ``given`` = the recorded ``/scene/keypoints``, else the simulator's ``ground_truth`` metadata."""
    options = dict(options or {})
    name = _episode_name(episode)
    if method == "given":
        if episode.keypoints:
            return episode.keypoints[int(options.get("index", 0))]
        if isinstance(episode.metadata.get("ground_truth"), dict):
            from ptcore.sim.pipeline import given_keypoints

            return given_keypoints(episode, episode.task)
        raise ValueError(f"{name}: /scene/keypoints: no keypoints recorded and no ground_truth metadata "
                         "(--keypoints given needs one of them)")
    if method == "apriltag" and options.get("tag_size") is None:
        sizes = _tag_sizes(episode)
        if sizes is not None:
            options["tag_size"] = sizes
    try:
        from ptcore.keypoints import extract
    except ImportError:
        extract = None
    if extract is not None:
        return extract(episode, method, options)
    if method == "apriltag":  # before ptcore.keypoints.extract lands
        from ptcore.keypoints.apriltag import AprilTagConfig, extract_apriltag

        known = set(AprilTagConfig.__dataclass_fields__)
        return extract_apriltag(episode, AprilTagConfig(**{k: v for k, v in options.items() if k in known}))
    if method == "points":
        if not episode.point_clouds:
            raise ValueError(f"{name}: /scene/points: no point cloud recorded")
        pc = episode.point_clouds[0]
        return Keypoints(ids=list(range(len(pc.points))), points=pc.points, source="points", stamp=pc.stamp)
    raise ExtractorUnavailable(f"{name}: keypoint method {method!r} is not available in this installation")


def ingest(path_or_episode, keypoints: str = "auto", options: dict | None = None) -> Ingested:
    """Read and validate an episode, extract its keypoints: an :class:`Ingested`.

    With ``keypoints="auto"`` an extractor missing from the installation falls back to ``given``
    (with a warning); ``Ingested.method`` says which one was used.
    """
    if isinstance(path_or_episode, Episode):
        ep = path_or_episode
    else:
        ep = read_episode(path_or_episode)
    ep.validate(_episode_name(ep))
    method, opts = resolve_keypoint_method(ep, keypoints, options)
    if method == "dino":  # correspondences between two images: extracted per pair in fit_pair
        return Ingested(path=ep.path, episode=ep, keypoints=Keypoints(ids=[], points=np.zeros((0, 3)), source="dino"),
                        method=method)
    try:
        kp = extract_keypoints(ep, method, opts)
    except ExtractorUnavailable as exc:
        if keypoints != "auto":
            raise
        warnings.warn(f"{exc}; using the given keypoints instead", stacklevel=2)
        method = "given"
        kp = extract_keypoints(ep, method, options)
    if len(kp) == 0:
        raise ValueError(f"{_episode_name(ep)}: {method}: no keypoints found")
    if not np.all(np.isfinite(kp.points)):
        raise ValueError(f"{_episode_name(ep)}: {method}: NaN or inf in the keypoints")
    return Ingested(path=ep.path, episode=ep, keypoints=kp, method=method)


def pair_keypoints(source: Keypoints, target: Keypoints, method: str = "given", options: dict | None = None,
                   names: tuple[str, str] = ("source", "target")) -> tuple[Keypoints, Keypoints]:
    """Ordered, equal-length (source, target): tags by id, equal ids as they are, else by common ids or order."""
    options = options or {}
    if method == "apriltag":
        from ptcore.keypoints.apriltag import pair_tags

        return pair_tags(source, target, min_tags=int(options.get("min_tags", 1)))
    sid, tid = [str(i) for i in source.ids], [str(i) for i in target.ids]
    if sid == tid:
        return source, target
    common = set(sid) & set(tid)
    if common and len(set(sid)) == len(sid) and len(set(tid)) == len(tid):
        dropped = (len(sid) - len(common)) + (len(tid) - len(common))
        if dropped:
            warnings.warn(f"{names[0]} / {names[1]}: {dropped} keypoint(s) without a partner dropped", stacklevel=2)
        t_index = {i: k for k, i in enumerate(tid)}
        ks = [k for k, i in enumerate(sid) if i in common]
        kt = [t_index[sid[k]] for k in ks]
        return _subset(source, ks), _subset(target, kt)
    if len(source) == len(target):
        return source, target
    raise ValueError(f"{names[1]}: {len(target)} keypoints do not pair with the {len(source)} of {names[0]} "
                     "(no common ids): use --keypoints grid or match the sets first (ptcore.keypoints.match)")


def _subset(kp: Keypoints, keep: list[int]) -> Keypoints:
    return Keypoints(ids=[kp.ids[k] for k in keep], points=kp.points[keep], frame_id=kp.frame_id, source=kp.source,
                     stamp=kp.stamp, extra=dict(kp.extra))


# --------------------------------------------------------------------------------------- transport


def transport_episode(tp, demo: Episode, source: Keypoints, target: Keypoints, scene: Episode | None = None,
                      info: dict | None = None):
    """(Episode, TransportResult): every label of ``demo`` pushed through the fitted map ``tp``.

    Same time stamps; positions, orientations, velocities (+ angular, rotated by polar(J)),
    stiffness, damping transported; gripper copied; ``position_std`` and ``velocity_var`` added;
    ``keypoints`` = [source, target] (the pair the map was fitted on). Metadata: the demonstration's
    (minus its scene), the scene's ``scene_params`` / ``ground_truth``, and ``transport`` (``info``).
    """
    from ptcore.rotations import project_to_so3

    name = _episode_name(demo)
    if demo.positions is None or demo.stamps is None:
        raise ValueError(f"{name}: /ee/pose: the demonstration has no pose labels to transport")
    out = tp.transport(demo.positions, velocities=demo.velocities, orientations=demo.orientations,
                       stiffness=demo.stiffness, damping=demo.damping)
    angular = None
    if demo.angular_velocities is not None:
        Jr = project_to_so3(out.jacobian)
        angular = np.einsum("mij,mj->mi", Jr, demo.angular_velocities)
    meta = {k: v for k, v in demo.metadata.items() if k not in _SCENE_KEYS}
    if scene is not None:
        for k in ("scene_params", "ground_truth", "tag_size"):
            if k in scene.metadata:
                meta[k] = scene.metadata[k]
    meta["transport"] = _jsonable({
        "demonstration": str(demo.path) if demo.path else None,
        "scene": str(scene.path) if scene is not None and scene.path else None,
        "keypoint_messages": ["source", "target"],
        **(info or {}),
    })
    t0 = float(demo.stamps[0]) if len(demo.stamps) else 0.0

    def kp_at(kp: Keypoints) -> Keypoints:
        return Keypoints(ids=list(kp.ids), points=kp.points, frame_id=kp.frame_id, source=kp.source, stamp=t0)

    ep = Episode(
        path=None, role="demonstration", task=demo.task, metadata=meta, stamps=demo.stamps,
        positions=out.positions, orientations=out.orientations, velocities=out.velocities,
        angular_velocities=angular, stiffness=out.stiffness, damping=out.damping,
        gripper=None if demo.gripper is None else demo.gripper.copy(),
        position_std=out.position_std, velocity_var=out.velocity_var,
        keypoints=[kp_at(source), kp_at(target)],
    )
    return ep, out


def transport_metrics(tp, out) -> dict:
    """Keypoint RMSE (property i), det J > 0 fraction (property ii) and the uncertainty of the transport."""
    std_norm = np.linalg.norm(out.position_std, axis=1) if len(out.position_std) else np.zeros(1)
    vv = out.velocity_var if out.velocity_var is not None else np.zeros((1, 3))
    return {
        "n_keypoints": int(len(tp.source_)),
        "n_labels": int(len(out.positions)),
        "keypoint_rmse": float(tp.keypoint_rmse),
        "det_positive_fraction": float(out.det_positive_fraction),
        "jacobian_det_min": float(np.min(out.jacobian_det)) if len(out.jacobian_det) else float("nan"),
        "position_std_mean": float(np.mean(std_norm)),
        "position_std_max": float(np.max(std_norm)),
        "velocity_var_mean": float(np.mean(np.sum(vv, axis=1))),
    }


# --------------------------------------------------------------------------------------- replay


def replay_episode(episode: Episode, task: str | None = None, scene_params: dict | None = None,
                   policy_options: dict | None = None, replay_options: dict | None = None,
                   cache: MapCache | None = None):
    """(metrics dict, trajectory dict): refit a GP policy on ``episode`` and replay it in its scene.

    Uses ``ptcore.policy.GPPolicy`` and ``ptcore.sim.replay.replay`` (issue 5). Cached in
    ``cache`` by the content of the labels, the scene parameters and the options. The trajectory
    dict holds ``t``, ``positions``, ``orientations`` (and ``forces`` when the replay has them).
    """
    task = task or episode.task
    scene_params = scene_params if scene_params is not None else episode.metadata.get("scene_params")
    params = {"task": task, "scene_params": scene_params, "policy": policy_options or {}, "replay": replay_options or {}}
    key = None
    if cache is not None:
        key = content_key("replay", {f: getattr(episode, f) for f in (
            "stamps", "positions", "orientations", "velocities", "stiffness", "damping", "gripper", "velocity_var")}, params)
        hit = cache.get_json("replays", key)
        if hit is not None:
            return dict(hit, cache_hit=True), cache.get_arrays("replays", key) or {}
    try:
        from ptcore.policy import GPPolicy
        from ptcore.sim.replay import replay
    except ImportError as exc:
        raise ValueError(f"replay is not available in this installation ({exc})") from None
    policy = GPPolicy(**(policy_options or {})).fit_episode(episode)
    opts = dict(replay_options or {})
    probe = None
    if "model_data" not in opts and "spec" not in opts:
        from ptcore.sim.replay import task_model

        model, data, robot = task_model(task, scene_params)
        probe = _force_probe(robot)
        opts["model_data"] = (model, data, probe)
    res = replay(policy, task, scene_params, **opts)
    metrics = {"success": bool(res.success)}
    for k, v in res.metrics.items():
        if isinstance(v, (bool, np.bool_)):
            metrics[k] = bool(v)
        elif isinstance(v, (int, float, np.integer, np.floating)):
            metrics[k] = float(v)
    metrics["sim_seconds"] = float(res.sim_seconds)
    metrics["wall_seconds"] = float(res.wall_seconds)
    traj = {"t": np.asarray(res.t, float), "positions": np.asarray(res.positions, float),
            "orientations": np.asarray(res.orientations, float), "uncertainty": np.asarray(res.uncertainty, float)}
    if probe is not None and probe.force_t:
        traj["forces"] = np.asarray(probe.forces, float)
        import inspect

        settle = opts.get("settle", inspect.signature(replay).parameters["settle"].default)
        traj["force_t"] = np.asarray(probe.force_t, float) - float(settle)  # replay t = 0 when the policy starts
        keep = traj["force_t"] >= 0
        traj["forces"], traj["force_t"] = traj["forces"][keep], traj["force_t"][keep]
    if cache is not None:
        cache.put_json("replays", key, metrics, traj)
    return dict(metrics, cache_hit=False), traj


def _force_probe(robot, rate: float = 100.0):
    """The replay's Robot, recording the contact force on the arm + tool at ``rate`` Hz.

    ``ReplayResult`` carries no force series (its trackers keep aggregates), so this wraps the
    ``Robot`` passed to ``replay(model_data=...)``: each time the loop reads the tcp position it
    sums ``mj_contactForce`` over contacts between robot geoms and the rest of the scene (world
    frame, force on the robot; read-only, so the replay is unchanged). ``force_t`` are sim seconds.
    """
    import mujoco

    model = robot.model
    names = [model.body(int(b)).name for b in model.geom_bodyid]
    mine = np.array([n.startswith(robot.prefix) for n in names], dtype=bool)
    base = type(robot)

    class ForceProbe(base):
        def tcp_position(self):
            d = self.data
            if not self.force_t or d.time >= self.force_t[-1] + 1.0 / rate - 1e-9:
                total, f6 = np.zeros(3), np.zeros(6)
                for i in range(d.ncon):
                    c = d.contact[i]
                    g1, g2 = mine[c.geom1], mine[c.geom2]
                    if g1 == g2:
                        continue
                    mujoco.mj_contactForce(model, d, i, f6)
                    fw = c.frame.reshape(3, 3).T @ f6[:3]   # force of geom1 on geom2, world frame
                    total += fw if g2 else -fw
                self.force_t.append(float(d.time))
                self.forces.append(total)
            return base.tcp_position(self)

    probe = ForceProbe(robot.model, robot.data, robot.prefix)
    probe.force_t, probe.forces = [], []
    return probe


# --------------------------------------------------------------------------------------- one pair


@dataclass
class PairResult:
    """Outcome of :func:`generalize`: the summary row ``metrics`` and the objects behind it."""

    name: str
    metrics: dict
    transported: Episode
    transport: Any                       # ptcore.TransportResult
    map: Any                             # the fitted PolicyTransport
    demo: Ingested
    scene: Ingested
    source: Keypoints                    # paired keypoints the map was fitted on
    target: Keypoints
    output: Path | None = None
    trajectory: dict | None = None       # replay trajectory (t, positions, orientations[, forces])


def pair_name(demo_path, scene_path) -> str:
    """``<demo label>/<scene stem>``; the demo label is its folder for ``demonstration.mcap``."""
    d = Path(demo_path)
    label = d.parent.name if d.stem == "demonstration" and d.parent.name else d.stem
    return f"{label}/{Path(scene_path).stem}"


def output_path(out_dir, demo_path, scene_path) -> Path:
    """Where a batch writes the transported episode of a pair: ``OUT/<demo label>/<scene stem>.mcap``."""
    return Path(out_dir) / f"{pair_name(demo_path, scene_path)}.mcap"


def fit_pair(d: Ingested, s: Ingested, config: PipelineConfig, cache: MapCache | None = None, use_cache: bool = True) -> dict:
    """Pair the keypoints of two ingested episodes and fit (or load) the map.

    Returns ``{"source", "target", "map", "cache_key", "cache_hit", "fit_seconds"}``.
    """
    if d.method != s.method:
        raise ValueError(f"{s.name}: keypoints by {s.method!r} cannot pair with the demonstration's {d.method!r}")
    if d.method == "dino":
        from ptcore.keypoints import extract_pair

        src, tgt = extract_pair(d.episode, s.episode, "dino", dict(config.keypoint_options))
    else:
        src, tgt = pair_keypoints(d.keypoints, s.keypoints, d.method, config.keypoint_options, names=(d.name, s.name))
    t0 = time.perf_counter()
    mc = config.map_config()
    if cache is not None:
        tp, key, hit = cache.fit(src.points, tgt.points, mc, use_cache=use_cache)
    else:
        from ptcore.transport import PolicyTransport

        tp = PolicyTransport(method=mc["method"], scale=mc["scale"], rotation=mc["rotation"], seed=mc["seed"],
                             **mc["options"]).fit(src.points, tgt.points)
        key, hit = cache_key(src.points, tgt.points, mc), False
    return {"source": src, "target": tgt, "map": tp, "cache_key": key, "cache_hit": bool(hit),
            "fit_seconds": float(time.perf_counter() - t0)}


def transport_pair(d: Ingested, s: Ingested, fitted: dict, config: PipelineConfig, output=None, overwrite: bool = True):
    """(transported Episode, TransportResult, metrics row); writes the MCAP to ``output`` when given."""
    if d.episode.role != "demonstration" or d.episode.positions is None:
        raise ValueError(f"{d.name}: not a demonstration (needs /ee/pose labels)")
    tp, key = fitted["map"], fitted["cache_key"]
    name = pair_name(d.path or "demo", s.path or "scene")
    info = {"cache_key": key, "keypoints": d.method, "map": config.map_config(), "ptcore_version": ptcore.__version__}
    ep, out = transport_episode(tp, d.episode, fitted["source"], fitted["target"], s.episode, info)
    metrics = {"pair": name, "task": d.episode.task, "demo": d.name, "scene": s.name, "status": "ok",
               "keypoints": d.method, "method": config.method, **transport_metrics(tp, out),
               "cache_hit": fitted["cache_hit"], "cache_key": key[:16], "fit_seconds": fitted["fit_seconds"]}
    ep.metadata["transport"].update({k: metrics[k] for k in ("keypoint_rmse", "det_positive_fraction", "position_std_max")})
    if output is not None:
        output = Path(output)
        write_episode(output, ep, overwrite=overwrite, protect=[p for p in (d.path, s.path) if p is not None])
        ep.path = output
        metrics["output"] = str(output)
    return ep, out, metrics


def generalize(demo, scene, output=None, config: PipelineConfig | dict | None = None, cache: MapCache | None = None,
               logger=None, overwrite: bool = True, use_cache: bool = True) -> PairResult:
    """Demonstration + scene (paths, Episodes or :class:`Ingested`) -> :class:`PairResult`.

    Writes the transported episode to ``output`` (MCAP, atomically) when given. ``logger``: an
    object with ``ingest / fit / transport / replay / metrics`` methods called after each stage
    (e.g. :class:`ptcore.viz.rerun_log.PairLogger`). ``cache``: a :class:`MapCache` (None: no caching).
    """
    config = PipelineConfig.from_json(config)
    t_start = time.perf_counter()
    d = demo if isinstance(demo, Ingested) else ingest(demo, config.keypoints, config.keypoint_options)
    s = scene if isinstance(scene, Ingested) else ingest(scene, config.keypoints, config.keypoint_options)
    if logger is not None:
        logger.ingest("source", d)
        logger.ingest("target", s)
    config = config.for_task(d.episode.task)
    fitted = fit_pair(d, s, config, cache, use_cache)
    if logger is not None:
        logger.fit(fitted["map"], fitted["source"], fitted["target"])
    ep, out, metrics = transport_pair(d, s, fitted, config, output, overwrite)
    if logger is not None:
        logger.transport(d.episode, ep, out, fitted["map"])
    traj = None
    if config.replay:
        rm, traj = replay_episode(ep, d.episode.task, s.episode.metadata.get("scene_params"),
                                  config.policy_options, config.replay_options, cache if use_cache else None)
        metrics.update({f"replay_{k}": v for k, v in rm.items()})
        if logger is not None:
            logger.replay(rm, traj)
    metrics["seconds"] = float(time.perf_counter() - t_start)
    if logger is not None:
        logger.metrics(metrics)
    return PairResult(name=metrics["pair"], metrics=metrics, transported=ep, transport=out, map=fitted["map"], demo=d,
                      scene=s, source=fitted["source"], target=fitted["target"], output=ep.path if output else None,
                      trajectory=traj)


_INGEST_MEMO: dict = {}
_INGEST_LOCK = threading.Lock()


def ingest_cached(path, keypoints: str = "auto", options: dict | None = None, maxsize: int = 8) -> Ingested:
    """:func:`ingest` memoised per process by (file, size, mtime, method, options): a batch reads
    each demonstration once per worker, not once per scene."""
    p = Path(path)
    st = p.stat()
    key = (str(p.resolve()), st.st_size, st.st_mtime_ns, keypoints, json.dumps(_jsonable(options or {}), sort_keys=True))
    with _INGEST_LOCK:
        lock = _INGEST_MEMO.setdefault(("lock", key), threading.Lock())
    with lock:
        hit = _INGEST_MEMO.get(key)
        if hit is None:
            hit = ingest(p, keypoints, options)
            with _INGEST_LOCK:
                entries = [k for k in _INGEST_MEMO if k[0] != "lock"]
                for old in entries[: max(0, len(entries) - maxsize + 1)]:
                    _INGEST_MEMO.pop(old, None)
                _INGEST_MEMO[key] = hit
    return hit


def run_pair(demo, scene, output=None, config: dict | None = None, cache_dir=".pt-cache", rerun: dict | None = None,
             rerun_part=None, use_cache: bool = True) -> dict:
    """One batch item with plain arguments and a plain result (for Prefect / Dask tasks).

    Returns the pair's summary row; ``rerun_has`` says what the Rerun logger recorded. Raises on
    failure (the message names the file). ``rerun``: a :class:`ptcore.viz.rerun_log.RerunSink`
    dict; ``rerun_part``: this pair's own ``.rrd`` file when the sink saves (merged later).
    """
    config = PipelineConfig.from_json(config)
    cache = MapCache(cache_dir) if cache_dir else None
    d = ingest_cached(demo, config.keypoints, config.keypoint_options)
    rec = logger = None
    if rerun:
        from ptcore.viz import rerun_log

        rec = rerun_log.open_recording(rerun, path=rerun_part if rerun.get("mode") == "save" else None)
        logger = rerun_log.PairLogger(rec, pair_name(demo, scene))
    try:
        res = generalize(d, scene, output, config, cache, logger=logger, use_cache=use_cache)
    finally:
        if rec is not None:
            from ptcore.viz import rerun_log

            rerun_log.close_recording(rec)
    row = dict(res.metrics)
    if logger is not None:
        row["rerun_has"] = dict(logger.has)
    return row


# --------------------------------------------------------------------------------------- batch planning


def episode_role(path) -> tuple[str, str]:
    """(role, task) from an MCAP's metadata record without reading its messages."""
    meta = read_metadata(path)
    role = meta.get("role")
    if role is None:
        # no metadata: a file with /ee/pose is a demonstration (the reader's rule)
        from ptcore.episodes import iter_messages

        role = "scene"
        for topic, *_ in iter_messages(path, ["/ee/pose"]):
            role = "demonstration"
            break
    return str(role), str(meta.get("task", "unknown"))


def find_episodes(specs, role: str | None = None) -> tuple[list[Path], list[tuple[Path, str]]]:
    """Expand folders (recursive ``*.mcap``), globs and files; keep ``role`` episodes.

    Returns (paths, unreadable): an unreadable file is reported (path, one-line error), not raised.
    """
    import glob

    found: list[Path] = []
    for spec in ([specs] if isinstance(specs, (str, os.PathLike)) else specs):
        p = Path(spec)
        if p.is_dir():
            found += sorted(p.rglob("*.mcap"))
        elif any(c in str(spec) for c in "*?["):
            found += sorted(Path(x) for x in glob.glob(str(spec), recursive=True))
        elif p.is_file():
            found.append(p)
        else:
            raise FileNotFoundError(f"{spec}: no such file, folder or matching files")
    seen, paths, bad = set(), [], []
    for p in found:
        if p.name.startswith(".") or p.resolve() in seen:
            continue
        seen.add(p.resolve())
        if role is None:
            paths.append(p)
            continue
        try:
            r, _ = episode_role(p)
        except ValueError as exc:
            bad.append((p, " ".join(str(exc).split())))
            continue
        if r == role:
            paths.append(p)
    return paths, bad


def plan_pairs(demos, scenes=None) -> tuple[list[tuple[Path, Path]], list[tuple[Path, str]]]:
    """(pairs, unreadable): every demonstration x every scene episode of the same task.

    ``demos``: demonstration files, or folders searched recursively for them; ``scenes``: files,
    folders or globs (default: the scenes in each demonstration's own folder). Tasks must match
    when both are known. Unreadable episode files are returned with a one-line error, not raised.
    """
    bad: dict[Path, str] = {}
    demo_paths: list[Path] = []
    for spec in ([demos] if isinstance(demos, (str, os.PathLike)) else demos):
        p = Path(spec)
        if p.is_dir():
            ds, dbad = find_episodes([p], role="demonstration")
            bad.update({q: e for q, e in dbad})
            if not ds and not dbad:
                raise FileNotFoundError(f"{p}: no demonstration episode in this folder")
            demo_paths += ds
        elif p.is_file():
            demo_paths.append(p)
        else:
            raise FileNotFoundError(f"{spec}: no such demonstration file or folder")
    pairs = []
    for dp in demo_paths:
        try:
            _, dtask = episode_role(dp)
        except ValueError as exc:
            bad[dp] = " ".join(str(exc).split())
            continue
        sc, sbad = find_episodes(scenes if scenes else [dp.parent], role="scene")
        bad.update({q: e for q, e in sbad})
        for sp in sc:
            _, stask = episode_role(sp)
            if dtask != "unknown" and stask != "unknown" and dtask != stask:
                continue
            pairs.append((dp, sp))
    return pairs, sorted(bad.items())


SUMMARY_COLUMNS = ["pair", "task", "status", "keypoints", "method", "n_keypoints", "keypoint_rmse",
                   "det_positive_fraction", "jacobian_det_min", "position_std_mean", "position_std_max",
                   "velocity_var_mean", "cache_hit", "fit_seconds", "seconds"]


def failure_row(name: str, demo, scene, error: str, task: str = "") -> dict:
    return {"pair": name, "task": task, "demo": str(demo) if demo else "", "scene": str(scene) if scene else "",
            "status": "failed", "error": " ".join(str(error).split())}


def write_summary(rows: list[dict], path) -> Path:
    """CSV of the summary rows (columns: :data:`SUMMARY_COLUMNS`, replay_*, output, error), atomically."""
    import csv
    import io

    from ptcore.io import atomic_write_text

    cols = list(SUMMARY_COLUMNS)
    extra = sorted({k for r in rows for k in r} - set(cols) - {"output", "error", "demo", "scene", "cache_key", "rerun_has"})
    cols += [k for k in extra if k.startswith("replay_")] + [k for k in extra if not k.startswith("replay_")]
    cols += ["cache_key", "demo", "scene", "output", "error"]
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k)) for k in cols})
    return atomic_write_text(path, buf.getvalue())


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def read_summary(path) -> list[dict]:
    import csv

    with open(path, newline="") as f:
        return list(csv.DictReader(f))
