"""Prefect around :func:`ptcore.pipeline.run`: a hook that makes each stage a task run, and the single-pair flows.

Tasks keep results in memory (no Prefect result persistence, no Prefect cache): the map cache is
ptcore's own content-hash cache (:class:`ptcore.pipeline.MapCache`), shared by every runner.
Input errors (ValueError, FileNotFoundError: corrupt file, missing topic, ...) are not retried;
anything else (a lost worker, a shared-cache hiccup) is retried once.
"""

from __future__ import annotations

import os
import shutil
from pathlib import Path

from prefect import flow, get_run_logger, task
from prefect.cache_policies import NO_CACHE
from prefect.runtime import flow_run
from prefect.states import Failed

from flows import report
from flows.pool import PoolExecutor, WorkerError, get_pool
from flows.report import pair_line
from ptcore import pipeline
from ptcore.pipeline.library import select_pairs
from ptcore.pipeline.manifest import BatchManifest
from ptcore.viz.hooks import rerun_hooks


def _transient(task, task_run, state) -> bool:
    """Retry unless the failure is a deterministic input error."""
    try:
        state.result()
    except (ValueError, FileNotFoundError, FileExistsError):
        return False
    except Exception:
        return True
    return False


_TASK = dict(cache_policy=NO_CACHE, persist_result=False)


def _pair_run_name(verb: str):
    """A flow-run name callable: ``<verb> <pair>`` (``fit-map cleaning/scene_3``) from the run's parameters."""

    def name() -> str:
        p = flow_run.parameters
        return f"{verb} {pipeline.pair_name(p['demo'], p['scene'])}"

    return name


def _ingest_run_name() -> str:
    return f"ingest {Path(flow_run.parameters['path']).name}"


@task(name="stage", retries=1, retry_condition_fn=_transient, **_TASK)
def stage_task(fn, args: tuple, kwargs: dict):
    """One stage of :func:`ptcore.pipeline.run` (its name is the task run's name)."""
    return fn(*args, **kwargs)


class PrefectHooks(pipeline.Hooks):
    """Runs every stage of :func:`ptcore.pipeline.run` as a Prefect task run named ``<stage> <pair>``."""

    def __init__(self, name: str = ""):
        self.name = name

    def call(self, stage: str, fn, *args, **kwargs):
        return stage_task.with_options(name=stage, task_run_name=f"{stage} {self.name}".strip())(fn, args, kwargs)


@task(name="ingest", task_run_name="ingest {path}", **_TASK)
def ingest_task(path: str, keypoints: str = "auto", options: dict | None = None) -> pipeline.Ingested:
    """Read + validate an episode and extract its keypoints."""
    return pipeline.ingest(path, keypoints, options)


class InputChangedError(ValueError):
    """An input file changed while the pair read it (a recorder still writing it): retried by the next run."""


def _snapshot(paths) -> list:
    """(size, mtime, inode) of every input file (every file of a rosbag2 folder)."""
    shot = []
    for p in paths:
        p = Path(p)
        for f in [p] if not p.is_dir() else sorted(x for x in p.rglob("*") if x.is_file()):
            try:
                st = f.stat()
                shot.append((str(f), st.st_size, st.st_mtime_ns, st.st_ino))
            except OSError:
                shot.append((str(f), None, None, None))
    return shot


class _PairRun:
    """One batch item's run: its inputs' snapshot taken when it starts, its stages in the worker pool
    (``pool_workers``) or in this thread, and the check that the inputs did not change meanwhile."""

    def __init__(self, args: tuple, pool_workers: int | None):
        self.args, self.pool_workers = args, pool_workers
        self.demo, self.scene, self.output = args[0], args[1], args[2]
        self.future = None

    def start(self) -> _PairRun:
        self.existed = self.output is not None and Path(self.output).exists()
        self.before = _snapshot([self.demo, self.scene])
        if self.pool_workers:  # queued in the pool now: the pairs of a task run share its workers
            self.future = get_pool(self.pool_workers).submit(pipeline.run_pair, *self.args)
        return self

    def result(self) -> dict:
        """The pair's row; its exception, or InputChangedError (its new output removed) when an input changed."""
        try:
            return self.future.result() if self.future is not None else pipeline.run_pair(*self.args)
        finally:
            self._check_inputs()

    def _check_inputs(self) -> None:
        after = _snapshot([self.demo, self.scene])
        changed = [f for (f, *a), (_, *b) in zip(self.before, after, strict=False) if a != b]
        if len(after) != len(self.before):
            changed = changed or [self.scene]
        if changed:
            output = self.output
            if output and not self.existed and Path(output).exists():
                shutil.rmtree(output) if Path(output).is_dir() else Path(output).unlink()
            raise InputChangedError(
                f"{changed[0]}: changed while it was read (still being written?); not used: the next run takes it up"
            )


def _completed_row(output: str | None, key: str | None, out_dir: str | None, entries=None) -> dict | None:
    """The row of an output that the batch folder's manifest records as completed for ``key``, else None."""
    if key and out_dir and output and Path(output).exists():
        done = BatchManifest(out_dir).completed(output, key, entries)
        if done is not None:
            return dict(done["row"], output=output)
    return None


@task(name="generalize-pair", retries=1, retry_condition_fn=_transient, **_TASK)
def generalize_pair(
    demo: str,
    scene: str,
    output: str | None,
    config: dict,
    cache_dir: str | None,
    rerun: dict | None = None,
    rerun_part: str | None = None,
    use_cache: bool = True,
    pool_workers: int | None = None,
    key: str | None = None,
    out_dir: str | None = None,
) -> dict:
    """One batch item (all stages in one task): its summary row, also logged to the task run (metrics,
    map and replay cache hits). ``pool_workers``: run the stages in the pool of that many worker
    processes (:mod:`flows.pool`), else in this thread. :func:`generalize_pairs` runs several in one task run.

    ``key``, ``out_dir``: the pair's content key and the batch's folder; an output that the folder's
    manifest already records as completed for ``key`` is not made again (a runner that runs a
    finished task twice, as Dask does for the tasks of a worker that died, writes nothing twice).
    An input that changes while it is read fails the pair (InputChangedError, its output removed):
    the next run, which plans it afresh, takes it up."""
    done = _completed_row(output, key, out_dir)
    if done is not None:
        get_run_logger().info("%s: already completed by this batch; not made again", done.get("pair"))
        return done
    args = (demo, scene, output, config, cache_dir, rerun, rerun_part, use_cache)
    row = _PairRun(args, pool_workers).start().result()
    get_run_logger().info(pair_line(row))
    return row


def error_text(exc: BaseException) -> str:
    """A failed pair's one-line error: an input error's message as it is, else with its type."""
    if isinstance(exc, (ValueError, FileNotFoundError, WorkerError)):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


def _retried(exc: BaseException) -> bool:
    """What :func:`generalize_pair`'s retry runs again: anything but a deterministic input error."""
    return not isinstance(exc, (ValueError, FileNotFoundError, FileExistsError))


def pairs_task_run_name(items: list[dict]) -> str:
    """``generalize <pair>`` for one pair; ``generalize <first> .. <last> (N pairs)`` for several."""
    if len(items) == 1:
        return f"generalize {items[0]['name']}"
    return f"generalize {items[0]['name']} .. {items[-1]['name']} ({len(items)} pairs)"


@task(name="generalize-pairs", **_TASK)
def generalize_pairs(
    items: list[dict],
    config: dict,
    cache_dir: str | None,
    rerun: dict | None = None,
    use_cache: bool = True,
    pool_workers: int | None = None,
    out_dir: str | None = None,
):
    """Several batch items (``name``, ``demo``, ``scene``, ``output``, ``rerun_part``, ``key``) in one task
    run: one row each, in order, as :func:`generalize_pair` makes it (a pair that fails is a failed row
    naming the file; anything but an input error is run once more, as that task's retry does). With
    ``pool_workers`` the pairs are queued in the worker pool at once, so they run on every worker.
    Each pair's line is logged in the task run as it finishes; when a pair failed, the task run ends
    ``Failed`` with the failed pairs in its message (its rows still returned)."""
    logger = get_run_logger()
    entries = None
    if out_dir and any(it.get("key") and it.get("output") and Path(it["output"]).exists() for it in items):
        entries = BatchManifest(out_dir).entries()  # read once for the task run's pairs
    runs: list = []
    for it in items:
        done = _completed_row(it.get("output"), it.get("key"), out_dir, entries or {})
        if done is not None:
            logger.info("%s: already completed by this batch; not made again", done.get("pair"))
        args = (it["demo"], it["scene"], it["output"], config, cache_dir, rerun, it.get("rerun_part"), use_cache)
        runs.append(done if done is not None else _PairRun(args, pool_workers).start())
    rows = []
    for it, run in zip(items, runs, strict=True):
        rows.append(run if isinstance(run, dict) else _pair_row(it, run, logger))
    failed = [r["pair"] for r in rows if r.get("status") != "ok"]
    if failed:
        return Failed(message=report.failure_message(failed, len(rows)), data=rows)
    return rows


def _pair_row(item: dict, run: _PairRun, logger) -> dict:
    """The row of one started pair of :func:`generalize_pairs` (run again once after a transient failure)."""
    for attempt in (1, 2):
        try:
            row = run.result()
            break
        except Exception as exc:  # the pair's own failure: a row naming the file
            if attempt == 1 and _retried(exc):
                logger.warning("%s: %s; running it again", item["name"], error_text(exc))
                run.start()
                continue
            row = pipeline.failure_row(item["name"], item["demo"], item["scene"], error_text(exc))
    (logger.info if row.get("status") == "ok" else logger.error)(pair_line(row))
    return row


@flow(name="pt-ingest", flow_run_name=_ingest_run_name)
def ingest_flow(path: str, keypoints: str = "auto", options: dict | None = None) -> dict:
    """Ingest one episode; returns its keypoints as JSON (+ role, task, label count)."""
    ing = ingest_task(path, keypoints, options)
    return {
        "path": str(path),
        "role": ing.episode.role,
        "task": ing.episode.task,
        "method": ing.method,
        "n_labels": len(ing.episode),
        "keypoints": ing.keypoints.to_json(),
    }


@flow(name="pt-fit-map", flow_run_name=_pair_run_name("fit-map"))
def fit_map_flow(demo: str, scene: str, config: dict | None = None, cache_dir: str = ".pt-cache") -> dict:
    """Fit (or fetch) the map of one pair; returns its cache entry."""
    cfg = dict(pipeline.PipelineConfig.from_json(config).to_json(), replay=False)
    cache = pipeline.MapCache(cache_dir)
    name = pipeline.pair_name(demo, scene)
    res = pipeline.run(pipeline.PairSpec(str(demo), str(scene), None, cfg, cache), PrefectHooks(name))
    key = res.transported.metadata["transport"]["cache_key"]
    return {
        "cache_key": key,
        "cache_hit": res.metrics["cache_hit"],
        "map": cache.map_path(key),
        "keypoint_rmse": res.map.keypoint_rmse,
    }


@flow(name="pt-generalize", flow_run_name=_pair_run_name("generalize"))
def generalize(
    demo: str,
    scene: str,
    output: str | None = None,
    config: dict | None = None,
    cache_dir: str | None = ".pt-cache",
    rerun: dict | None = None,
    use_cache: bool = True,
) -> dict:
    """Demonstration + scene -> transported MCAP (+ replay) -> metrics: :func:`ptcore.pipeline.run`, one
    task run per stage. ``rerun``: a :class:`ptcore.viz.rerun_log.RerunSink` dict; every stage is logged as it ends."""
    name = pipeline.pair_name(demo, scene)
    cache = pipeline.MapCache(cache_dir) if cache_dir else None
    with rerun_hooks(rerun) as rr_hooks:
        res = pipeline.run(
            pipeline.PairSpec(str(demo), str(scene), None if output is None else str(output), config, cache, use_cache),
            [PrefectHooks(name), rr_hooks],
        )
    metrics = dict(res.metrics)
    if res.notes:
        metrics["notes"] = "; ".join(res.notes)
    if rerun and rerun.get("mode") == "save":
        metrics["rerun"] = str(Path(rerun["path"]))
    get_run_logger().info(pair_line(metrics))
    return metrics


@flow(name="pt-generalize-library")
def generalize_library(
    demos: list[str],
    scene: str,
    output: str | None = None,
    config: dict | None = None,
    cache_dir: str | None = ".pt-cache",
    rerun: dict | None = None,
    use_cache: bool = True,
    select: str = "best",
    top_k: int = 3,
    fuse_k: int = 3,
    workers: int | None = None,
) -> dict:
    """A library of demonstrations + one scene: :func:`ptcore.pipeline.generalize_library`, one task run
    per stage (every source's pair and fit, through the map cache; then the chosen pair's or the
    fusion's stages). The top-k fits are task runs at once, each fitting in the worker pool of ``pt
    batch`` (:mod:`flows.pool`, ``workers`` processes, default one per core; 1: one after another in
    this process). Returns the metrics row with the ranking (``library``) and, fused, ``fusion``."""
    name = f"library/{Path(scene).stem}"
    cache = pipeline.MapCache(cache_dir) if cache_dir else None
    n = workers or os.cpu_count() or 1
    executor = None
    if n > 1:
        executor = PoolExecutor(n)
    with rerun_hooks(rerun) as rr_hooks:
        res = pipeline.generalize_library(
            [str(d) for d in demos],
            str(scene),
            None if output is None else str(output),
            config,
            cache,
            select=select,
            top_k=top_k,
            fuse_k=fuse_k,
            use_cache=use_cache,
            hooks=[PrefectHooks(name), rr_hooks],
            executor=executor,
        )
    metrics = dict(res.metrics)
    if res.pair.notes:
        metrics["notes"] = "; ".join(res.pair.notes)
    if rerun and rerun.get("mode") == "save":
        metrics["rerun"] = str(Path(rerun["path"]))
    return metrics


def _select_run_name() -> str:
    return f"select best of {len(flow_run.parameters['pairs'])} pairs"


@flow(name="pt-select-pairs", flow_run_name=_select_run_name)
def select_pairs_flow(
    pairs: list[list[str]],
    config: dict | None = None,
    cache_dir: str | None = ".pt-cache",
    use_cache: bool = True,
    top_k: int = 3,
    workers: int | None = None,
) -> tuple[list[list[str]], dict]:
    """``pt batch --select best``: :func:`ptcore.pipeline.library.select_pairs`, every source's pair and
    fit stage a task run (the top-k fits of a scene at once, in the worker pool of ``pt batch``:
    ``workers`` processes, default one per core). -> (pairs kept, {scene: ranking JSON})."""
    cache = pipeline.MapCache(cache_dir) if cache_dir else None
    n = workers or os.cpu_count() or 1
    executor = None
    if n > 1:
        executor = PoolExecutor(n)
    kept, rankings = select_pairs(
        [(d, s) for d, s in pairs], config, cache, use_cache, top_k, executor=executor, hooks=PrefectHooks("library")
    )
    for scene, r in rankings.items():
        if "error" not in r:
            get_run_logger().info("%s: %s (%s)", scene, r["candidates"][0]["name"], r["candidates"][0]["reason"])
    return [[str(d), str(s)] for d, s in kept], rankings
