"""The batch flow: demonstrations x scene episodes as concurrent Prefect tasks, a summary table, one recording.

``batch`` plans the pairs (ptcore), runs them in the sub-flow ``batch_pairs`` on the chosen task
runner (by default threads handing the pairs to worker processes, one per core: a pair's replay
and fit are CPU-bound Python; or Dask: a temporary LocalCluster or an existing scheduler address), and writes
``summary.csv`` and the merged Rerun recording. A pair that fails (corrupt file, missing topic,
degenerate keypoints) becomes a ``failed`` row naming the file; the others finish, and the flow
run ends ``Failed`` with the failed pairs named in its state message. The flow run is named
after its work (``batch data/ 16 pairs``), each pair's task run after its pair, every finished
pair is logged (metrics, cache hits), and the summary table is a markdown artifact
(``pt-batch-summary``). A rerun resumes from ptcore's map/replay cache.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import statistics
import sys
import time
import uuid
from pathlib import Path

from prefect import flow, get_run_logger
from prefect.artifacts import create_markdown_artifact
from prefect.futures import as_completed
from prefect.runtime import flow_run
from prefect.settings import PREFECT_API_URL
from prefect.states import Failed

from flows import report
from flows.core import error_text, generalize_pairs, pairs_task_run_name
from flows.report import BatchFailed
from flows.runs import rename_flow_run, workers_share_this_server
from flows.server_watch import SERVER_LOST_ENV, SERVER_LOST_ROW, ServerWatch, written_so_far
from flows.task_runners import (
    DASK_ADDRESS_ENV,
    DASK_MESSAGE_LOG_LENGTH,
    TASK_RUNNERS,
    dask_address_from_env,
    make_task_runner,
    probe_dask_address,
    short_dask_message_logs,
)
from ptcore import pipeline
from ptcore.locks import folder_lock
from ptcore.pipeline.batch import SETTLE_SECONDS, plan_batch
from ptcore.pipeline.manifest import BATCH_FILE_KEY, BatchManifest, input_key, pair_key
from ptcore.viz import rerun_log

__all__ = [
    "batch",
    "batch_pairs",
    "run_batch",
    "BatchFailed",
    "KEPT_NOTE",
    # the task runners (flows.task_runners) and the lost-server watch (flows.server_watch), re-exported
    "TASK_RUNNERS",
    "DASK_ADDRESS_ENV",
    "DASK_MESSAGE_LOG_LENGTH",
    "dask_address_from_env",
    "probe_dask_address",
    "make_task_runner",
    "short_dask_message_logs",
    "SERVER_LOST_ENV",
    "SERVER_LOST_ROW",
    "ServerWatch",
]


def _progress(k: int, n: int, row: dict, t0: float, stream=None) -> None:
    stream = stream or sys.stdout
    if row.get("status") == "ok":
        what = (
            f"rmse {row['keypoint_rmse']:.2g} m, det J>0 {row['det_positive_fraction']:.0%}, "
            f"std max {row['position_std_max']:.2g} m" + (" (cached map)" if row.get("cache_hit") else "")
        )
        if "replay_success" in row:
            what += f", replay {'success' if row['replay_success'] else 'FAIL'}"
    else:
        what = f"FAILED: {row.get('error', '')}"
    print(f"  [{k}/{n}] {time.perf_counter() - t0:6.1f}s  {row['pair']}: {what}", file=stream, flush=True)


@flow(name="pt-batch-pairs")
def batch_pairs(
    items: list[dict],
    config: dict | None = None,
    cache_dir: str | None = ".pt-cache",
    rerun: dict | None = None,
    use_cache: bool = True,
    progress: bool = True,
    pool_workers: int | None = None,
    max_in_flight: int | None = None,
    out_dir: str | None = None,
    pairs_per_task: int | None = None,
) -> list[dict]:
    """Run every item (``name``, ``demo``, ``scene``, ``output``, ``rerun_part``, ``key``) in concurrent task
    runs of :func:`flows.core.generalize_pairs` (``generalize <pair>``, or ``generalize <first> .. <last>
    (N pairs)``; their stages in the worker processes when ``pool_workers``), at most ``max_in_flight``
    task runs submitted at a time (None: all at once). ``pairs_per_task``: the pairs a task run holds
    (None: :class:`TaskSizes` chooses, one pair a task run while pairs take seconds). Every finished pair
    is logged, and with ``out_dir`` each completed output is recorded in its manifest as it comes (a
    killed batch keeps what it finished). One row per item, whatever the runner did twice."""
    logger = get_run_logger()
    manifest = BatchManifest(out_dir) if out_dir else None
    t0 = time.perf_counter()
    window = max_in_flight or len(items)
    sizes = TaskSizes(pairs_per_task)
    todo = list(reversed(items))
    in_flight: dict = {}

    def submit_next() -> None:
        chunk = [todo.pop() for _ in range(min(sizes.next(), len(todo)))]
        if chunk:
            if manifest is not None:
                for it in chunk:
                    if it.get("key") and it.get("output"):
                        manifest.intend(it["output"], it["key"])
            fut = generalize_pairs.with_options(task_run_name=pairs_task_run_name(chunk)).submit(
                [{k: it.get(k) for k in _ITEM_KEYS} for it in chunk],
                config,
                cache_dir,
                rerun,
                use_cache,
                pool_workers,
                out_dir,
            )
            in_flight[fut] = chunk

    for _ in range(window):
        submit_next()
    rows = []
    while in_flight:
        fut = next(iter(as_completed(list(in_flight))))
        chunk = in_flight.pop(fut)
        try:
            done = fut.result(raise_on_failure=False)  # a task run with failed pairs ends Failed, its rows kept
            if isinstance(done, BaseException):
                raise done
        except Exception as exc:  # the task run itself failed (a lost worker of a Dask cluster): its pairs fail
            done = [pipeline.failure_row(it["name"], it["demo"], it["scene"], error_text(exc)) for it in chunk]
        _release(fut)
        sizes.finished(done)
        submit_next()  # a bounded number of pairs in flight: memory does not grow with the batch
        for it, row in zip(chunk, done, strict=True):
            _record(manifest, it, row, logger)
            rows.append(row)
            (logger.info if row.get("status") == "ok" else logger.error)(
                "[%d/%d] %s", len(rows), len(items), report.pair_line(row)
            )
            if progress:
                _progress(len(rows), len(items), row, t0)
    return rows


_ITEM_KEYS = ("name", "demo", "scene", "output", "rerun_part", "key")


class TaskSizes:
    """How many pairs the next task run of a batch holds: ``fixed`` if given, else about
    :data:`SECONDS_PER_TASK` of work by the median pair so far (one pair a task run until a pair is
    known, and while a pair takes that long, as a replay does), at most :data:`MAX_PAIRS_PER_TASK`.

    A task run costs the flow's process and the Prefect server about 65 ms of CPU (measured on 2 cores,
    docs/benchmarks.md): a third of a cold 400-keypoint transport, a few percent of 2 s of work."""

    def __init__(self, fixed: int | None = None):
        if fixed is not None and int(fixed) < 1:
            raise ValueError(f"pairs_per_task: {fixed} is not a positive number of pairs")
        self.fixed = None if fixed is None else int(fixed)
        self.seconds: list[float] = []

    def finished(self, rows: list[dict]) -> None:
        self.seconds += [float(r["seconds"]) for r in rows if isinstance(r.get("seconds"), (int, float))]

    def next(self) -> int:
        if self.fixed is not None:
            return self.fixed
        if not self.seconds:
            return 1
        pair = max(statistics.median(self.seconds[-200:]), 1e-3)
        return int(min(MAX_PAIRS_PER_TASK, max(1, SECONDS_PER_TASK // pair)))


SECONDS_PER_TASK = 2.0
MAX_PAIRS_PER_TASK = 16


def _record(manifest, it: dict, row: dict, logger) -> None:
    """A completed pair's output in the batch folder's manifest (as it comes: a killed batch keeps it)."""
    if row.get("status") == "ok" and manifest is not None and row.get("output") and it.get("key"):
        try:
            manifest.record(row["output"], it["key"], row)
        except OSError as exc:  # the output stands; a rerun redoes it
            logger.warning("%s: not recorded in %s (%s)", it["name"], manifest.path, exc)


KEPT_NOTE = "kept: completed by an earlier run of this batch"


def _release(fut) -> None:
    """Let Dask forget a finished pair: a Dask future still referenced keeps its result on its worker,
    and when that worker dies the scheduler computes it again (PrefectHQ/prefect#15442)."""
    release = getattr(getattr(fut, "wrapped_future", None), "release", None)
    if callable(release):
        try:
            release()
        except Exception:  # noqa: BLE001 - a client already closing
            pass


def _title(demos, n_pairs: int | None = None) -> str:
    shown = [str(d) for d in demos[:3]] + ([f"+{len(demos) - 3} more"] if len(demos) > 3 else [])
    return "batch " + " ".join(shown) + ("" if n_pairs is None else f" {n_pairs} pair{'s' if n_pairs != 1 else ''}")


def _flow_run_title() -> str:
    return _title(list(flow_run.parameters.get("demos") or []))


def _summary_artifact(rows: list[dict], title: str, summary, rrd, logger) -> None:
    try:
        create_markdown_artifact(
            report.summary_markdown(rows, title, summary, rrd),
            key=report.ARTIFACT_KEY,
            description=f"{title}: the summary table",
        )
    except Exception as exc:
        logger.warning("could not create the summary artifact: %s", exc)


@flow(name="pt-batch", flow_run_name=_flow_run_title)
def batch(
    demos: list[str],
    scenes: list[str] | None = None,
    out_dir: str = "out/batch",
    config: dict | None = None,
    cache_dir: str | None = ".pt-cache",
    rerun: dict | None = None,
    task_runner: str = "default",
    dask_address: str | None = None,
    workers: int | None = None,
    dask_cluster_kwargs: dict | None = None,
    use_cache: bool = True,
    progress: bool = True,
    pairs: list[list[str]] | None = None,
    resume: bool = True,
    lock_timeout: float | None = 0.0,
    settle: float | None = None,
    pairs_per_task: int | None = None,
) -> dict:
    """Every demonstration x every scene episode (same task) -> transported MCAPs, summary.csv, run.rrd.

    demos: demonstration files or folders (searched recursively); scenes: files, folders or globs
    (default: each demonstration's own folder). rerun: a :class:`ptcore.viz.rerun_log.RerunSink`
    dict (``mode`` save/spawn/connect). pairs: the (demonstration, scene) pairs to run instead of
    every pair ``demos`` x ``scenes`` plans (``pt batch --select best``: one per scene).
    task_runner: see :func:`make_task_runner`; with ``default`` and ``$DASK_SCHEDULER_ADDRESS``
    set, the pairs run on that scheduler. Returns ``{"summary", "rows", "outputs", "rerun", "failed",
    "kept", "incomplete"}``; when a pair failed the flow run ends ``Failed`` (message: the failed
    pairs) and a direct call raises :class:`BatchFailed` holding that dict as ``.result``
    (:func:`run_batch` returns it either way).

    resume: keep the outputs that an earlier run of this batch completed (the manifest
    ``OUT/.pt-batch/manifest.jsonl`` says so, by the inputs' content keys; :mod:`ptcore.pipeline.manifest`)
    and count their rows, instead of redoing them; False redoes every pair. lock_timeout: how long to
    wait for another run writing into ``out_dir`` (:func:`ptcore.locks.folder_lock`; 0: refuse at
    once, None: wait). settle: seconds a recording without its end must have been quiet before it is
    taken for truncated rather than still being written (default
    :data:`ptcore.pipeline.batch.SETTLE_SECONDS`); recordings still being written are left for the next run.
    pairs_per_task: the pairs one task run of ``pt-batch-pairs`` holds (None: about 2 s of work each,
    one pair a task run while pairs take that long, up to 16 cheap ones: :class:`TaskSizes`).
    """
    out = Path(out_dir).resolve()
    running: dict = {}  # the planned items and the manifest, once known: what a lost server leaves written
    api_url = PREFECT_API_URL.value()
    watch = ServerWatch(api_url, lambda: written_so_far(running, out, api_url), os.environ.get(SERVER_LOST_ENV) == "1")
    with folder_lock(out, timeout=lock_timeout, command=f"the pt-batch flow ({_title(demos)})"), watch:
        return _batch(
            demos,
            scenes,
            out,
            config,
            cache_dir,
            rerun,
            task_runner,
            dask_address,
            workers,
            dask_cluster_kwargs,
            use_cache,
            progress,
            pairs,
            resume,
            settle,
            running,
            pairs_per_task,
        )


def _input_keys(items: list[dict]) -> None:
    """Each item's ``key``: the content key of its inputs and configuration (each input hashed once)."""
    seen: dict[str, str] = {}
    for it in items:
        for p in (it["demo"], it["scene"]):
            if p not in seen:
                try:
                    seen[p] = input_key(p)
                except OSError:
                    seen[p] = ""
        it["inputs"] = [seen[it["demo"]], seen[it["scene"]]]


def _batch(
    demos,
    scenes,
    out: Path,
    config,
    cache_dir,
    rerun,
    task_runner,
    dask_address,
    workers,
    dask_cluster_kwargs,
    use_cache,
    progress,
    pairs,
    resume,
    settle,
    running: dict,
    pairs_per_task: int | None = None,
) -> dict:
    logger = get_run_logger()
    TaskSizes(pairs_per_task)  # a bad value: one line before any work
    cache_dir = str(Path(cache_dir).resolve()) if cache_dir and "://" not in str(cache_dir) else cache_dir
    dask_address = dask_address if task_runner != "default" else dask_address_from_env(dask_address)
    if dask_address:
        task_runner = "dask"
        probe_dask_address(dask_address, what="dask_address")
    incomplete: list = []
    if pairs is not None:
        pairs, unreadable = [(Path(d), Path(s)) for d, s in pairs], []
    else:
        plan = plan_batch(
            demos, scenes, profile=(config or {}).get("profile"), settle=SETTLE_SECONDS if settle is None else settle
        )
        pairs, unreadable, incomplete = plan.pairs, plan.unreadable, plan.incomplete
    title = _title(demos, len(pairs) + len(unreadable))  # an unreadable episode is a failed row
    rename_flow_run(title, logger)
    kind, runner, pool_workers, in_flight, runner_text = _pairs_runner(
        task_runner, dask_address, workers, dask_cluster_kwargs, cache_dir, len(pairs)
    )
    _announce(logger, title, task_runner, runner_text, len(pairs), unreadable, incomplete, progress)
    rerun, task_sink, run_rec, open_recordings, parts_dir = _open_rerun(rerun, out)
    items = _items(pairs, out, config, rerun, parts_dir)
    manifest = BatchManifest(out)
    _input_keys(items)
    for it in items:
        it["key"] = pair_key(*it["inputs"], config)
    rows, todo = _kept_rows(items, manifest, resume)
    if rows:
        logger.info("%d pair(s) kept: completed by an earlier run of this batch", len(rows))
        if progress:
            print(f"  {len(rows)} pair(s) kept: completed by an earlier run of this batch", flush=True)
    running.update(items=items, manifest=manifest)
    if todo:
        logs = short_dask_message_logs() if kind == "dask" else contextlib.nullcontext()
        with workers_share_this_server(), logs:
            rows += batch_pairs.with_options(task_runner=runner, flow_run_name=f"pairs of {title}")(
                todo,
                config,
                cache_dir,
                task_sink,
                use_cache,
                progress,
                pool_workers,
                in_flight,
                str(out),
                pairs_per_task,
            )
    for path, err in unreadable:
        rows.append(pipeline.failure_row(Path(path).stem, None, path, err))
    order = {it["name"]: k for k, it in enumerate(items)}
    rows.sort(key=lambda r: (order.get(r["pair"], len(order)), r["pair"]))
    summary = pipeline.write_summary(rows, out / "summary.csv")
    manifest.record(summary, BATCH_FILE_KEY, {})
    rrd = _finish_rerun(rerun, rows, parts_dir, run_rec, open_recordings, manifest)
    failed = [r["pair"] for r in rows if r.get("status") != "ok"]
    _summary_artifact(rows, title, summary, rrd, logger)
    manifest.compact()
    result = {
        "summary": str(summary),
        "rows": rows,
        "outputs": [r["output"] for r in rows if r.get("output")],
        "rerun": rrd,
        "failed": failed,
        "kept": sum(KEPT_NOTE in str(r.get("notes", "")) for r in rows),
        "incomplete": [str(p) for p in incomplete],
    }
    if failed:
        message = report.failure_message(failed, len(rows))
        logger.error(message)
        return Failed(message=message, data=BatchFailed(message, result))
    logger.info("%d/%d pair(s) ok; summary %s%s", len(rows), len(rows), summary, f"; recording {rrd}" if rrd else "")
    return result


def _pairs_runner(task_runner, dask_address, workers, dask_cluster_kwargs, cache_dir, n_pairs: int):
    """(kind, the task runner, worker processes of the default runner or None, pairs in flight, what runs them)."""
    n_workers = workers
    if not dask_address and n_pairs:
        n_workers = min(workers or os.cpu_count() or 1, n_pairs)  # no idle processes to start
    kind = task_runner
    if kind == "default" and cache_dir and str(cache_dir).startswith("memory://"):
        kind = "threads"  # an in-memory cache is per process
    runner = make_task_runner(kind, dask_address, n_workers, dask_cluster_kwargs)
    pool_workers = (n_workers or os.cpu_count() or 1) if kind == "default" else None
    pool_workers = pool_workers if pool_workers and pool_workers > 1 else None
    # pairs submitted ahead of the workers: enough to keep them busy, few enough that what each
    # submitted task holds (Dask keeps its pickled context on the scheduler) stays flat in the batch size
    in_flight = _IN_FLIGHT_PER_WORKER * n_workers if n_workers else _IN_FLIGHT_REMOTE
    n = n_workers or os.cpu_count() or 1
    if dask_address:
        runner_text = f"the Dask scheduler at {dask_address}"
    elif kind == "dask":
        runner_text = f"a Dask LocalCluster of {n} processes"
    elif kind == "default" and n > 1:
        runner_text = f"{n} worker processes"
    else:
        runner_text = f"{n} thread{'s' if n != 1 else ''}"
    return kind, runner, pool_workers, in_flight, runner_text


def _announce(logger, title, task_runner, runner_text, n_pairs: int, unreadable, incomplete, progress) -> None:
    """The run's first lines: what runs the pairs, the files skipped and those still being written."""
    logger.info("%s on %s%s", title, runner_text, f", {len(unreadable)} file(s) skipped" if unreadable else "")
    if progress:
        print(
            f"pt batch: {n_pairs} pair(s) on the {task_runner} task runner ({runner_text})"
            + (f", {len(unreadable)} file(s) skipped" if unreadable else ""),
            flush=True,
        )
        for path, err in unreadable:
            print(f"  skipped {path}: {err}", flush=True)
        for path in incomplete:
            print(f"  incomplete, will retry: {path} (still being written)", flush=True)
    for path, err in unreadable:
        logger.error("skipped %s: %s", path, err)
    for path in incomplete:
        logger.warning("incomplete, will retry: %s (still being written)", path)


def _open_rerun(rerun, out: Path):
    """(the run's sink, each pair task's sink, the run's open recording or None, what closes it, the folder of
    the pairs' parts): one recording per run, each pair its own application in it."""
    run_rec = None
    open_recordings = contextlib.ExitStack()  # the spawn/connect recording of the whole run
    parts_dir = out / ".rerun-parts"
    if rerun:
        rerun = dict(rerun)
        rerun.setdefault("recording_id", str(uuid.uuid4()))  # one recording per run
        rerun["per_pair"] = True  # each pair its own recording (application) in it, beside the index
    task_sink = rerun
    if rerun:
        if rerun.get("mode") == "spawn":  # one viewer; every task connects to it
            run_rec = open_recordings.enter_context(rerun_log.recording(rerun, name="pt batch"))
            task_sink = dict(rerun, mode="connect", url=None)
        elif rerun.get("mode") == "connect":
            run_rec = open_recordings.enter_context(rerun_log.recording(rerun, name="pt batch"))
        else:
            parts_dir.mkdir(parents=True, exist_ok=True)
            for old in parts_dir.glob("*.rrd"):
                old.unlink()
    return rerun, task_sink, run_rec, open_recordings, parts_dir


def _items(pairs, out: Path, config, rerun, parts_dir: Path) -> list[dict]:
    """One work item per (demonstration, scene) pair: its name, absolute inputs, output and Rerun part."""
    items = []
    for k, (d, s) in enumerate(pairs):
        name = pipeline.pair_name(d, s)
        items.append(
            {
                "name": name,
                "demo": str(Path(d).resolve()),
                "scene": str(Path(s).resolve()),
                "output": str(pipeline.output_path(out, d, s, (config or {}).get("output_format", "mcap"))),
                "rerun_part": str(parts_dir / f"{k:04d}.rrd") if rerun and rerun.get("mode") == "save" else None,
            }
        )
    return items


def _kept_rows(items: list[dict], manifest: BatchManifest, resume: bool) -> tuple[list, list]:
    """The rows of the items an earlier run completed (the manifest says so, by content key) and the items to do."""
    entries = manifest.entries() if resume else {}
    rows, todo = [], []
    for it in items:
        done = manifest.completed(it["output"], it["key"], entries) if resume and all(it["inputs"]) else None
        if done is None:
            todo.append(it)
            continue
        row = dict(done["row"], output=it["output"])
        row["notes"] = "; ".join(x for x in (row.get("notes"), KEPT_NOTE) if x)
        rows.append(row)
    return rows, todo


def _finish_rerun(rerun, rows, parts_dir: Path, run_rec, open_recordings, manifest: BatchManifest) -> str | None:
    """The batch's index in the recording (merged with the pairs' parts when saved): the .rrd written, or None."""
    rrd = None
    if rerun:
        merged = rerun_log.finish_batch(rerun, rows, _TABLE_COLUMNS, parts_dir, run_rec)
        if rerun.get("mode") == "save":
            rrd = str(merged)
            manifest.record(rrd, BATCH_FILE_KEY, {})
            shutil.rmtree(parts_dir, ignore_errors=True)
        else:
            open_recordings.close()
    return rrd


def run_batch(*args, **kwargs) -> dict:
    """:func:`batch` (same arguments) returning its dict also when pairs failed (``failed`` names them);
    the dict's ``state`` is the flow run's final state name (``Completed`` / ``Failed``)."""
    state = batch(*args, return_state=True, **kwargs)
    value = state.result(raise_on_failure=False)
    if isinstance(value, BatchFailed):
        value = value.result
    elif isinstance(value, BaseException):
        raise value
    return dict(value, state=state.name, state_message=state.message)


_IN_FLIGHT_PER_WORKER = 4
_IN_FLIGHT_REMOTE = 256  # a scheduler address: its worker count is not known here

_TABLE_COLUMNS = [
    "pair",
    "status",
    "n_keypoints",
    "keypoint_rmse",
    "det_positive_fraction",
    "position_std_max",
    "velocity_var_mean",
    "cache_hit",
    "replay_success",
]
