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
import socket
import sys
import threading
import time
import uuid
from pathlib import Path
from urllib.parse import urlsplit

from prefect import flow, get_run_logger
from prefect.futures import as_completed
from prefect.states import Failed
from prefect.task_runners import ThreadPoolTaskRunner

from flows import report
from flows.core import generalize_pair
from flows.report import BatchFailed
from flows.runs import rename_flow_run, workers_share_this_server
from ptcore import pipeline
from ptcore.locks import folder_lock
from ptcore.pipeline.batch import SETTLE_SECONDS, plan_batch
from ptcore.pipeline.manifest import BATCH_FILE_KEY, BatchManifest, input_key, pair_key
from ptcore.viz import rerun_log

TASK_RUNNERS = ("default", "threads", "dask")
DASK_ADDRESS_ENV = "DASK_SCHEDULER_ADDRESS"


def dask_address_from_env(dask_address: str | None = None) -> str | None:
    """``dask_address``, else ``$DASK_SCHEDULER_ADDRESS`` (Dask's own variable), else None."""
    return dask_address or os.environ.get(DASK_ADDRESS_ENV) or None


def probe_dask_address(address: str, timeout: float = 3.0, what: str = "--dask-address") -> None:
    """Fail fast, in one line, when nothing listens at a Dask scheduler address (``tcp://host:port``).

    A TCP connection with a short timeout, before any flow starts: Dask's own client would retry
    for its 30 s connect timeout and end in a long traceback. Schemes other than tcp/tls are not probed.
    """
    parts = urlsplit(address if "://" in address else f"tcp://{address}")
    if parts.scheme not in ("tcp", "tls"):
        return
    try:
        host, port = parts.hostname, parts.port or 8786
    except ValueError:
        raise ValueError(f"{what}: {address!r} is not a scheduler address (tcp://HOST:PORT)") from None
    if not host:
        raise ValueError(f"{what}: {address!r} is not a scheduler address (tcp://HOST:PORT)")
    try:
        with socket.create_connection((host, port), timeout=timeout):
            pass
    except TimeoutError:
        raise ValueError(f"{what}: no Dask scheduler answers at {address} (no answer within {timeout:g} s)") from None
    except OSError as exc:
        reason = exc.strerror or type(exc).__name__
        raise ValueError(f"{what}: no Dask scheduler answers at {address} ({reason})") from None


def make_task_runner(
    kind: str = "default",
    dask_address: str | None = None,
    workers: int | None = None,
    dask_cluster_kwargs: dict | None = None,
):
    """The task runner of the pairs.

    ``default``: a pool of ``workers`` threads (default: one per core) whose tasks hand each pair
    to as many single-threaded worker processes (:mod:`flows.pool`; :func:`batch` does this, and
    runs in-process when ``workers`` is 1); ``threads``: the same threads, the pairs computed in
    them (sharing the GIL: for an in-memory cache, or cheap pairs); ``dask``: prefect-dask's
    DaskTaskRunner on ``dask_address`` (``tcp://host:8786``, default ``$DASK_SCHEDULER_ADDRESS``)
    or on a temporary LocalCluster of ``workers`` single-threaded processes (default: one per
    core; ``dask_cluster_kwargs`` override, e.g. ``processes=False``)."""
    cores = os.cpu_count() or 1
    if workers is not None and workers < 1:
        raise ValueError(f"workers: {workers} is not a positive number of workers")
    if kind not in TASK_RUNNERS:
        raise ValueError(f"task_runner: {kind!r} is not one of {', '.join(TASK_RUNNERS)}")
    if kind != "dask" and dask_address:
        raise ValueError("dask_address: only with task_runner='dask'")
    if kind in ("default", "threads"):
        return ThreadPoolTaskRunner(max_workers=workers or cores)
    from prefect_dask import DaskTaskRunner

    if dask_address:
        return DaskTaskRunner(address=dask_address)
    kwargs = {"n_workers": workers or cores, "threads_per_worker": 1, "processes": True, "dashboard_address": None}
    kwargs.update(dask_cluster_kwargs or {})
    return DaskTaskRunner(cluster_kwargs=kwargs)


@contextlib.contextmanager
def short_dask_message_logs(length: int | None = None):
    """Keep Dask's developer logs of recent messages short while a Dask client or cluster starts in this block.

    Every comm's ``BatchedSend`` (client -> scheduler, scheduler -> each worker, worker -> scheduler),
    the scheduler's transition log and each worker's state-machine log keep their last
    ``distributed.admin.low-level-log-length`` entries (Dask's default: 1,000), every message under
    1 MB whole. A Prefect task's message carries its pickled run context (the flow function by
    value, ~42 kB, and the sub-flow's parameters twice: every pair of the batch, ~0.35 kB a pair),
    so those logs held up to 1,000 x 0.4 MB at 1,000 pairs: the memory that grew with the batch.
    ``length`` (default :data:`DASK_MESSAGE_LOG_LENGTH`) is the most each log keeps; a shorter
    setting of the user's is kept. The setting is read when each comm, scheduler and worker is
    made (worker processes get the setting from their nanny), and restored on leaving."""
    import dask

    length = DASK_MESSAGE_LOG_LENGTH if length is None else length
    current = dask.config.get("distributed.admin.low-level-log-length", None)
    length = length if current is None else min(current, length)
    with dask.config.set({"distributed.admin.low-level-log-length": length}):
        yield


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
) -> list[dict]:
    """Run every item (``name``, ``demo``, ``scene``, ``output``, ``rerun_part``, ``key``) as a concurrent task
    (task run ``generalize <pair>``; its stages in the worker processes when ``pool_workers``), at
    most ``max_in_flight`` submitted at a time (None: all at once); every finished pair is logged,
    and with ``out_dir`` each completed output is recorded in its manifest as it comes (a killed
    batch keeps what it finished). One row per item, whatever the runner did twice."""
    logger = get_run_logger()
    manifest = BatchManifest(out_dir) if out_dir else None
    t0 = time.perf_counter()
    window = max_in_flight or len(items)
    todo = iter(items)
    in_flight: dict = {}

    def submit_next() -> None:
        it = next(todo, None)
        if it is not None:
            if manifest is not None and it.get("key") and it.get("output"):
                manifest.intend(it["output"], it["key"])
            fut = generalize_pair.with_options(task_run_name=f"generalize {it['name']}").submit(
                it["demo"],
                it["scene"],
                it["output"],
                config,
                cache_dir,
                rerun,
                it.get("rerun_part"),
                use_cache,
                pool_workers,
                it.get("key"),
                out_dir,
            )
            in_flight[fut] = it

    for _ in range(window):
        submit_next()
    rows = []
    while in_flight:
        fut = next(iter(as_completed(list(in_flight))))
        it = in_flight.pop(fut)
        submit_next()  # a bounded number of pairs in flight: memory does not grow with the batch
        try:
            row = fut.result()
        except Exception as exc:  # the task's own exception: one line naming the file
            row = pipeline.failure_row(it["name"], it["demo"], it["scene"], _error_text(exc))
        _release(fut)
        if row.get("status") == "ok" and manifest is not None and row.get("output") and it.get("key"):
            try:
                manifest.record(row["output"], it["key"], row)
            except OSError as exc:  # the output stands; a rerun redoes it
                logger.warning("%s: not recorded in %s (%s)", it["name"], manifest.path, exc)
        rows.append(row)
        (logger.info if row.get("status") == "ok" else logger.error)(
            "[%d/%d] %s", len(rows), len(items), report.pair_line(row)
        )
        if progress:
            _progress(len(rows), len(items), row, t0)
    return rows


KEPT_NOTE = "kept: completed by an earlier run of this batch"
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
        import urllib.error
        import urllib.request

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


def _error_text(exc: BaseException) -> str:
    from flows.pool import WorkerError

    if isinstance(exc, (ValueError, FileNotFoundError, WorkerError)):
        return str(exc)
    return f"{type(exc).__name__}: {exc}"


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
    from prefect.runtime import flow_run

    return _title(list(flow_run.parameters.get("demos") or []))


def _summary_artifact(rows: list[dict], title: str, summary, rrd, logger) -> None:
    from prefect.artifacts import create_markdown_artifact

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
    """
    from prefect.settings import PREFECT_API_URL

    out = Path(out_dir).resolve()
    running: dict = {}  # the planned items and the manifest, once known: what a lost server leaves written
    api_url = PREFECT_API_URL.value()
    watch = ServerWatch(api_url, lambda: _written_so_far(running, out, api_url), os.environ.get(SERVER_LOST_ENV) == "1")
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
        )


def _written_so_far(running: dict, out: Path, api_url: str) -> str:
    """summary.csv of what is complete now (the manifest's rows, the other pairs as not run) and the line to say."""
    items, manifest = running.get("items"), running.get("manifest")
    if not items:
        return f"the Prefect server at {api_url} stopped answering before any pair ran: nothing written"
    entries = manifest.entries()
    rows = []
    for it in items:
        e = entries.get(manifest.relative(it["output"]))
        if e is not None and e.get("key") == it["key"]:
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
) -> dict:
    logger = get_run_logger()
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
    n_workers = workers
    if not dask_address and pairs:
        n_workers = min(workers or os.cpu_count() or 1, len(pairs))  # no idle processes to start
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
    logger.info("%s on %s%s", title, runner_text, f", {len(unreadable)} file(s) skipped" if unreadable else "")
    if progress:
        print(
            f"pt batch: {len(pairs)} pair(s) on the {task_runner} task runner ({runner_text})"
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
    manifest = BatchManifest(out)
    _input_keys(items)
    for it in items:
        it["key"] = pair_key(*it["inputs"], config)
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
    if rows:
        logger.info("%d pair(s) kept: completed by an earlier run of this batch", len(rows))
        if progress:
            print(f"  {len(rows)} pair(s) kept: completed by an earlier run of this batch", flush=True)
    running.update(items=items, manifest=manifest)
    if todo:
        logs = short_dask_message_logs() if kind == "dask" else contextlib.nullcontext()
        with workers_share_this_server(), logs:
            rows += batch_pairs.with_options(task_runner=runner, flow_run_name=f"pairs of {title}")(
                todo, config, cache_dir, task_sink, use_cache, progress, pool_workers, in_flight, str(out)
            )
    for path, err in unreadable:
        rows.append(pipeline.failure_row(Path(path).stem, None, path, err))
    order = {it["name"]: k for k, it in enumerate(items)}
    rows.sort(key=lambda r: (order.get(r["pair"], len(order)), r["pair"]))
    summary = pipeline.write_summary(rows, out / "summary.csv")
    manifest.record(summary, BATCH_FILE_KEY, {})

    rrd = None
    if rerun:
        merged = rerun_log.finish_batch(rerun, rows, _TABLE_COLUMNS, parts_dir, run_rec)
        if rerun.get("mode") == "save":
            rrd = str(merged)
            manifest.record(rrd, BATCH_FILE_KEY, {})
            shutil.rmtree(parts_dir, ignore_errors=True)
        else:
            open_recordings.close()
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


DASK_MESSAGE_LOG_LENGTH = 10  # entries per Dask developer log (debugging only) during a Dask batch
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
