"""The one place the stages are sequenced: :func:`run` (a :class:`PairSpec`, hooks) -> :class:`PairResult`.

Every command and flow goes through here: ``pt generalize``, ``pt batch``, ``pt demo``,
``pt replay`` (``transport=False``: the demonstration's own policy), ``pt bench replay`` and the
Prefect flows. Hooks see every stage: ``call(stage, fn, *args)`` runs it (Prefect wraps it in a
task run there), ``done(stage, value, **context)`` observes its result (the Rerun logger).
"""

from __future__ import annotations

import json
import threading
import time
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

from ptcore import tasks
from ptcore.configs import KeypointConfig
from ptcore.episodes import Episode
from ptcore.io import OutputGuard, jsonable
from ptcore.pipeline import stages
from ptcore.pipeline.cache import MapCache
from ptcore.pipeline.config import PipelineConfig
from ptcore.pipeline.stages import Ingested, pair_name
from ptcore.types import Keypoints
from ptcore.viz.hooks import LoggerHooks, rerun_hooks

__all__ = [
    "STAGES",
    "Hooks",
    "PairSpec",
    "PairResult",
    "run",
    "generalize",
    "run_pair",
    "ingest",
    "ingest_cached",
    "fit_pair",
    "transport_pair",
    "replay_episode",
    "no_simulator_note",
]

STAGES = ("ingest", "keypoints", "pair", "fit", "transport", "refit", "replay", "metrics")


class Hooks:
    """The identity hook: subclass and override either method."""

    def call(self, stage: str, fn, *args, **kwargs):
        return fn(*args, **kwargs)

    def done(self, stage: str, value, **context) -> None:
        pass


class _Chain(Hooks):
    def __init__(self, hooks):
        self.hooks = [h for h in (hooks if isinstance(hooks, (list, tuple)) else [hooks]) if h is not None]
        self._runner = next(
            (h for h in self.hooks if type(h).call is not Hooks.call and getattr(type(h), "wraps_stages", True)), None
        )

    def call(self, stage, fn, *args, **kwargs):
        if self._runner is not None:  # the hook that wraps stages runs them (at most one should)
            return self._runner.call(stage, fn, *args, **kwargs)
        return fn(*args, **kwargs)

    def done(self, stage, value, **context):
        for h in self.hooks:
            h.done(stage, value, **context)


class OnePair:
    """How :func:`run` fits and transports a pair: stages pair + fit (each through the hooks), then
    stage transport, and for the replay stage refit on the transported labels. The library's fusion
    (:mod:`ptcore.pipeline.library`) is another plan: several sources transported, one fused policy."""

    t_start: float | None = None  # when the pair's work began (None: when run began)

    def fit(self, h, d, s, config, spec):
        if spec.fitted is not None:  # the map of an earlier fit stage
            return spec.paired or h.call("pair", stages.pair, d, s, config), spec.fitted
        paired = h.call("pair", stages.pair, d, s, config)
        return paired, h.call("fit", stages.fit, paired, config, spec.cache, spec.use_cache, spec.task_name)

    def transport(self, h, d, s, paired, fitted, config, spec, task):
        return h.call("transport", stages.transport, d, s, paired, fitted, config, spec.output, spec.overwrite)

    def refit(self, h, episode, d, paired, fitted, sim, scene_params, config, spec):
        if spec.online and fitted is not None:
            return h.call("refit", stages.online, d.episode, paired, fitted, config, spec.online_options)
        cache = spec.cache if spec.use_cache else None
        return h.call("refit", stages.refit, episode, sim, scene_params, config, cache)

    def finish(self, h, metrics) -> None:
        """Before the metrics stage (the fusion reports its ranking here)."""


@dataclass
class PairSpec:
    """One generalisation: demonstration and scene (paths, Episodes or :class:`Ingested`) and what to do.

    until:          the last stage to run (``"fit"``, ``"transport"``; None: every stage)
    task_defaults:  False: ``config`` as given (the task's map, policy and replay defaults are not added)
    paired, fitted: the pair and map of earlier pair / fit stages (those stages are then not run)
    replay_scene:   (simulated scene, scene_params) to replay in (None: the scene episode's own)
    plan:           how the pair is fitted, transported and refitted (None: :class:`OnePair`)
    """

    demo: Any
    scene: Any
    output: str | Path | None = None
    config: PipelineConfig | dict | None = None
    cache: MapCache | None = None
    use_cache: bool = True
    overwrite: bool = True
    transport: bool = True  # False: refit and replay the demonstration's labels as they are
    video: str | Path | None = None
    online: bool = False  # replay the online policy (stages.online) instead of the refitted one
    online_options: dict | None = None  # its keyword arguments (ptcore.online.OnlinePolicy: blend_time)
    until: str | None = None
    task_defaults: bool = True
    paired: Any = None
    fitted: Any = None
    replay_scene: tuple | None = None
    plan: Any = None
    task_name: str | None = field(default=None, repr=False)  # set by run: the task the map is cached under


@dataclass
class PairResult:
    """Outcome of :func:`run`: the summary row ``metrics`` and the objects behind it."""

    name: str
    metrics: dict
    transported: Episode | None
    transport: Any  # ptcore.TransportResult
    map: Any  # the fitted PolicyTransport
    demo: Ingested
    scene: Ingested | None
    source: Keypoints | None  # paired keypoints the map was fitted on
    target: Keypoints | None
    output: Path | None = None
    trajectory: dict | None = None  # replay trajectory (t, positions, orientations[, forces])
    task: Any = None  # the ptcore.tasks.Task it ran as
    notes: list = field(default_factory=list)
    replay: Any = None  # ptcore.sim.replay.ReplayResult (None when cached)
    fitted: Any = None  # stages.Fitted: the map with its cache key, cache hit and fit time
    replayed: Any = None  # stages.Replayed: the replay's own metrics and trajectory


def no_simulator_note(task) -> str:
    return f"task {task.name!r} has no simulator to replay it in: transported only"


def _name(x) -> str | None:
    if isinstance(x, Ingested):
        return str(x.path) if x.path else None
    if isinstance(x, Episode):
        return str(x.path) if x.path else None
    return str(x)


def run(spec: PairSpec, hooks=None) -> PairResult:
    """Run the stages (:data:`STAGES`) for one pair.

    A pair that fails after its transported episode was written (a replay that cannot run, a full
    disk) leaves no ``spec.output``: the file (or rosbag2 folder) is removed, and one it replaced is
    put back (:meth:`ptcore.io.OutputGuard.all_or_nothing`)."""
    if spec.until is not None and spec.until not in STAGES:
        raise ValueError(f"until: {spec.until!r} is not one of {', '.join(STAGES)}")
    if spec.output is None:
        return _run_stages(spec, hooks)
    config = PipelineConfig.from_json(spec.config)
    outputs = OutputGuard(overwrite=True)  # only to roll back: the transport stage's writer refuses what it must
    outputs.check(spec.output, "folder" if config.output_format == "ros2" else "file")
    with outputs.all_or_nothing():
        return _run_stages(spec, hooks)


def _ingest_stage(spec: PairSpec, h, config: PipelineConfig):
    """Stage ingest (for what is not ingested yet): (demo episode, scene episode, task, config for the task)."""
    d_ep = spec.demo.episode if isinstance(spec.demo, Ingested) else h.call("ingest", stages.ingest, spec.demo, config)
    s_ep = (
        spec.scene.episode if isinstance(spec.scene, Ingested) else h.call("ingest", stages.ingest, spec.scene, config)
    )
    task = tasks.resolve(config.task, d_ep.task if d_ep.task not in ("", tasks.UNKNOWN) else s_ep.task)
    return d_ep, s_ep, task, (config.for_task(task) if spec.task_defaults else config)


def _as_is(spec: PairSpec, d_ep, s_ep, name):
    """``transport=False``: the demonstration's labels as they are, and the row of a pair that was not transported."""
    empty = Keypoints(ids=[], points=stages.np.zeros((0, 3)))
    d = spec.demo if isinstance(spec.demo, Ingested) else Ingested(d_ep.path, d_ep, empty, "none")
    s = spec.scene if isinstance(spec.scene, Ingested) else Ingested(s_ep.path, s_ep, empty, "none")
    if d_ep.role != "demonstration" or d_ep.positions is None:
        raise ValueError(f"{d.name}: not a demonstration (needs /ee/pose labels)")
    metrics = {
        "pair": name,
        "task": d_ep.task,
        "demo": d.name,
        "scene": s.name,
        "status": "ok",
        "keypoints": "none",
        "method": "none",
    }
    return d, s, metrics


def _replay_stages(spec, h, plan, task, config, episode, d, s, paired, fitted, metrics, notes):
    """Stages refit + replay, when the configuration replays and the task and scene allow it; the Replayed or None."""
    if not config.replay.enabled:
        return None
    if task.simulator is None:
        notes.append(no_simulator_note(task))
        metrics["replay"] = "no simulator"
        return None
    found = spec.replay_scene or stages.scene_for_replay(task, s, required=False)
    if found is None:
        notes.append(stages.NO_SCENE_NOTE)
        metrics["replay"] = "no simulated scene"
        return None
    sim, scene_params = found
    cache = spec.cache if spec.use_cache else None
    r = plan.refit(h, episode, d, paired, fitted, sim, scene_params, config, spec)
    replayed = h.call("replay", stages.replay, r, sim, scene_params, config, cache, spec.video)
    metrics.update({f"replay_{k}": v for k, v in replayed.metrics.items()})
    h.done(
        "replay",
        replayed,
        scene=sim,
        scene_params=scene_params,
        scene_motion=config.replay_options.get("scene_motion"),
    )
    return replayed


def _run_stages(spec: PairSpec, hooks=None) -> PairResult:
    h = _Chain(hooks or [])
    plan = spec.plan or OnePair()
    t_start = plan.t_start or time.perf_counter()
    name = pair_name(_name(spec.demo) or "demo", _name(spec.scene) or "scene")
    d_ep, s_ep, task, config = _ingest_stage(spec, h, PipelineConfig.from_json(spec.config))
    spec = replace(spec, task_name=task.name)
    h.done("ingest", (d_ep, s_ep), task=task, config=config, name=name)

    d = spec.demo if isinstance(spec.demo, Ingested) else None
    s = spec.scene if isinstance(spec.scene, Ingested) else None
    paired = fitted = tr = units = replayed = None
    notes: list[str] = []
    if spec.transport:
        d = d or h.call("keypoints", stages.keypoints, d_ep, config, task)
        s = s or h.call("keypoints", stages.keypoints, s_ep, config, task)
        h.done("keypoints", (d, s), config=config)
        paired, fitted = plan.fit(h, d, s, config, spec)
        h.done("fit", fitted, paired=paired)
        units = stages.units_note(paired, d, s)  # also for a map served from the cache (fit warns only when fitting)
        if spec.until != "fit":
            tr = plan.transport(h, d, s, paired, fitted, config, spec, task)
            h.done("transport", tr, demo=d, map=fitted.map)
        episode, metrics = (tr.episode, tr.metrics) if tr else (None, {"pair": name})
    else:
        d, s, metrics = _as_is(spec, d_ep, s_ep, name)
        episode = d_ep
    metrics["task"] = task.name if task.name != tasks.UNKNOWN else metrics.get("task")
    notes += [units] if units else []
    if spec.until not in ("fit", "transport"):
        replayed = _replay_stages(spec, h, plan, task, config, episode, d, s, paired, fitted, metrics, notes)
        plan.finish(h, metrics)
        metrics["seconds"] = float(time.perf_counter() - t_start)
        h.done("metrics", metrics)
    output = getattr(tr, "output", tr.episode.path if tr and spec.output else None)
    return PairResult(
        name=name,
        metrics=metrics,
        transported=tr.episode if tr else None,
        transport=tr.result if tr else None,
        map=fitted.map if fitted else None,
        demo=d,
        scene=s,
        source=paired.source if paired else None,
        target=paired.target if paired else None,
        output=output,
        trajectory=replayed.trajectory if replayed else None,
        task=task,
        notes=notes,
        replay=replayed.result if replayed else None,
        fitted=fitted,
        replayed=replayed,
    )


# ----------------------------------------------------------------------------- the API people call


def generalize(
    demo,
    scene,
    output=None,
    config: PipelineConfig | dict | None = None,
    cache: MapCache | None = None,
    logger=None,
    overwrite: bool = True,
    use_cache: bool = True,
    hooks=None,
) -> PairResult:
    """Demonstration + scene (paths, Episodes or :class:`Ingested`) -> :class:`PairResult` (:func:`run`).

    Writes the transported episode to ``output`` (MCAP, atomically) when given. ``logger``: an
    object with ``ingest / fit / transport / replay / metrics`` methods called after each stage
    (e.g. :class:`ptcore.viz.rerun_log.PairLogger`). ``cache``: a :class:`MapCache` (None: no caching).
    """
    hs = list(hooks) if isinstance(hooks, (list, tuple)) else [hooks]
    if logger is not None:
        hs.append(LoggerHooks(logger))
    return run(PairSpec(demo, scene, output, config, cache, use_cache, overwrite), hs)


def ingest(
    path_or_episode,
    keypoints: str | KeypointConfig = "auto",
    options: dict | None = None,
    task=None,
    profile: str | None = None,
) -> Ingested:
    """Read and validate an episode and take its keypoints: an :class:`Ingested` (stages ingest + keypoints).

    ``keypoints``: the method's name or a :class:`ptcore.configs.KeypointConfig` (``options`` go over its own)."""
    config = PipelineConfig(keypoints=keypoints, keypoint_options=dict(options or {}), task=task, profile=profile)
    ep = stages.ingest(path_or_episode, config)
    t = tasks.resolve(config.task, ep.task)
    return stages.keypoints(ep, config, t)


_INGEST_MEMO: dict = {}
_INGEST_LOCK = threading.Lock()


def file_fingerprint(path) -> tuple:
    """What says that a file (or every file of a folder, a rosbag2 bag) is still the one read before:
    device, inode, size, mtime and ctime of each. The ctime cannot be set back: a rewrite whose mtime
    was restored (``os.utime``, ``rsync -t``, a backup's restore) still changes it, and a file
    replaced by a rename has another inode. None for a path that does not exist."""
    p = Path(path)
    try:
        st = p.stat()
    except OSError:
        return (str(p), None)
    own = (st.st_dev, st.st_ino, st.st_size, st.st_mtime_ns, st.st_ctime_ns)
    if not p.is_dir():
        return (str(p.resolve()), own)
    files = []
    for f in sorted(p.rglob("*")):
        if f.is_file():
            fs = f.stat()
            files.append((str(f.relative_to(p)), fs.st_ino, fs.st_size, fs.st_mtime_ns, fs.st_ctime_ns))
    return (str(p.resolve()), own, tuple(files))


#: a file changed less than this long ago is read again each time instead of memoised (ns)
SETTLE_NS = 1_000_000_000


def _newest_change_ns(fingerprint: tuple) -> int:
    """The latest ctime in a :func:`file_fingerprint` (0 for a missing path)."""
    own = fingerprint[1]
    if own is None:
        return 0
    return max([own[4], *(f[4] for f in (fingerprint[2] if len(fingerprint) > 2 else ()))])


def _file_argument(value) -> tuple | None:
    """The fingerprint of a task or profile given as a file (``--task FILE.toml``, ``--profile P.toml``)."""
    if isinstance(value, (str, Path)) and str(value).endswith(".toml"):
        return file_fingerprint(value)
    return None


def ingest_cached(
    path,
    keypoints: str | KeypointConfig = "auto",
    options: dict | None = None,
    maxsize: int = 8,
    task=None,
    profile: str | None = None,
) -> Ingested:
    """:func:`ingest` memoised per process by (the file's :func:`file_fingerprint`, method, options,
    task, profile, and the task and profile files' fingerprints): a batch reads each demonstration
    once per worker, not once per scene, and a long-running process (``pt serve``'s workers, a
    notebook) reads a file again once it changed, even with its size and mtime kept."""
    if isinstance(keypoints, KeypointConfig):
        keypoints, options = keypoints.method, {**keypoints.options, **(options or {})}
    p = Path(path)
    p.stat()  # a missing file: FileNotFoundError naming it
    seen_ns = time.time_ns()
    fingerprint = file_fingerprint(p)
    if seen_ns - _newest_change_ns(fingerprint) < SETTLE_NS:
        # changed a moment ago: a rewrite within the file system's timestamp granularity (a few ms)
        # would keep the same ctime, so only a file that has settled is memoised
        return ingest(p, keypoints, options, task, profile)
    key = (
        fingerprint,
        keypoints,
        json.dumps(jsonable(options or {}), sort_keys=True),
        json.dumps(jsonable(task), sort_keys=True),
        profile,
        _file_argument(task),
        _file_argument(profile),
    )
    with _INGEST_LOCK:
        lock = _INGEST_MEMO.setdefault(("lock", key), threading.Lock())
    with lock:
        hit = _INGEST_MEMO.get(key)
        if hit is None:
            hit = ingest(p, keypoints, options, task, profile)
            with _INGEST_LOCK:
                entries = [k for k in _INGEST_MEMO if k[0] != "lock"]
                for old in entries[: max(0, len(entries) - maxsize + 1)]:
                    _INGEST_MEMO.pop(old, None)
                _INGEST_MEMO[key] = hit
    return hit


def run_pair(
    demo,
    scene,
    output=None,
    config: dict | None = None,
    cache_dir=".pt-cache",
    rerun: dict | None = None,
    rerun_part=None,
    use_cache: bool = True,
    hooks=None,
) -> dict:
    """One batch item with plain arguments and a plain result (for Prefect / Dask tasks).

    Returns the pair's summary row; ``rerun_has`` says what the Rerun logger recorded. Raises on
    failure (the message names the file). ``rerun``: a :class:`ptcore.viz.rerun_log.RerunSink`
    dict; ``rerun_part``: this pair's own ``.rrd`` file when the sink saves (merged later).
    """
    config = PipelineConfig.from_json(config)
    cache = MapCache(cache_dir) if cache_dir else None
    d = ingest_cached(demo, config.keypoints, task=config.task, profile=config.profile)
    part = rerun_part if rerun and rerun.get("mode") == "save" else None
    with rerun_hooks(rerun, path=part, blueprint=False) as rr_hooks:
        res = run(PairSpec(d, scene, output, config, cache, use_cache), [hooks, rr_hooks])
    row = dict(res.metrics)
    if rr_hooks is not None and rr_hooks.logger is not None:
        row["rerun_has"] = dict(rr_hooks.logger.has)
    if res.notes:
        row["notes"] = "; ".join(res.notes)
    return row


def replay_episode(
    episode: Episode,
    task: str | None = None,
    scene_params: dict | None = None,
    policy_options: dict | None = None,
    replay_options: dict | None = None,
    cache: MapCache | None = None,
    hooks=None,
):
    """(metrics dict, trajectory dict): stages refit + replay of one episode in its task's simulator
    (:func:`run` with ``transport=False``)."""
    t = tasks.resolve(task, episode.task)
    if t.simulator is None:
        raise ValueError(f"{episode.path}: {no_simulator_note(t)}")
    scene_params = scene_params if scene_params is not None else episode.metadata.get("scene_params")
    config = PipelineConfig(
        policy_options=dict(policy_options or {}), replay_options=dict(replay_options or {}), replay=True, task=task
    )
    spec = PairSpec(
        episode, episode, None, config, cache, transport=False, replay_scene=(t.simulator.scene, scene_params)
    )
    out = run(spec, hooks).replayed
    return out.metrics, out.trajectory


def fit_pair(
    d: Ingested,
    s: Ingested,
    config: PipelineConfig,
    cache: MapCache | None = None,
    use_cache: bool = True,
    hooks=None,
) -> dict:
    """Stages pair + fit for two ingested episodes (:func:`run` up to the fit), as a dict: ``{"source",
    "target", "map", "cache_key", "cache_hit", "fit_seconds"}`` (``config`` as given: no task defaults
    are added here)."""
    spec = PairSpec(d, s, None, PipelineConfig.from_json(config), cache, use_cache, until="fit", task_defaults=False)
    res = run(spec, hooks)
    f = res.fitted
    return {
        "source": res.source,
        "target": res.target,
        "map": f.map,
        "cache_key": f.cache_key,
        "cache_hit": f.cache_hit,
        "fit_seconds": f.fit_seconds,
    }


def transport_pair(
    d: Ingested, s: Ingested, fitted: dict, config: PipelineConfig, output=None, overwrite: bool = True, hooks=None
):
    """Stage transport on :func:`fit_pair`'s dict (:func:`run` up to the transport, with that map):
    (transported Episode, TransportResult, metrics row)."""
    f = stages.Fitted(fitted["map"], fitted["cache_key"], fitted["cache_hit"], fitted["fit_seconds"])
    spec = PairSpec(
        d,
        s,
        output,
        PipelineConfig.from_json(config),
        overwrite=overwrite,
        until="transport",
        task_defaults=False,
        paired=stages.Paired(fitted["source"], fitted["target"]),
        fitted=f,
    )
    res = run(spec, hooks)
    return res.transported, res.transport, res.metrics
