"""The worker processes of the default runner: a pair's CPU-bound work (fit, transport, refit, replay) on every core.

The Prefect task runs of a batch stay in threads of the flow's process (cheap, about 6 ms each,
and their logs and states go to the server as usual); each task hands its pair to this pool
of single-threaded processes (spawned, one per core), so the Python parts of replays run in
parallel instead of taking turns on one GIL. Prefect's own ProcessPoolTaskRunner would run the
whole task engine in the worker for every task: measured at about 0.35 s per task on 2 cores,
more than a cheap pair costs. The pool is kept between batches of the same process (``pt
serve``, benchmarks).

Faults stay with the call that met them. Each worker process runs one call at a time over a pipe
of its own (not ``concurrent.futures.ProcessPoolExecutor``, where one dead worker breaks every
call in flight and one exception that does not unpickle breaks the whole pool):

- an exception raised in the worker reaches the caller as it was when it pickles both ways,
  else as the same kind (``ValueError`` / ``FileNotFoundError``, so that input errors stay input
  errors) or :class:`WorkerError` with its type and message;
- a worker that dies (SIGKILL, ``os._exit``, a crash in native code, the OOM killer) fails only
  the call it was running, with :class:`WorkerDied` (a ``BrokenProcessPool``: the Prefect task's
  retry runs it again), and is replaced for the next call.
"""

from __future__ import annotations

import atexit
import multiprocessing
import multiprocessing.util  # noqa: F401  (its exit handler is registered before ours: ours runs first)
import os
import pickle
import queue
import signal
import sys
import threading
import time
from concurrent.futures import Future
from concurrent.futures.process import BrokenProcessPool

from threadpoolctl import threadpool_limits

__all__ = [
    "PoolExecutor",
    "WorkerPool",
    "WorkerDied",
    "WorkerError",
    "run_in_pool",
    "get_pool",
    "pool_times",
    "shutdown",
    "BrokenProcessPool",
]

_POOLS: dict[int, WorkerPool] = {}
_LOCK = threading.Lock()


class WorkerDied(BrokenProcessPool):
    """The worker process running this call died before it answered (the call's own failure only)."""


class WorkerError(RuntimeError):
    """An exception of the worker that could not be sent back as it was: ``<Type>: <message>``."""


def _exit_with_parent(parent: int, period: float = 1.0) -> None:
    while True:
        time.sleep(period)
        if os.getppid() != parent:  # the flow's process is gone (SIGKILL, OOM killer): no orphans left behind
            os._exit(1)


def _worker_init() -> None:
    """In each worker process: one BLAS/OpenMP/torch thread (the pool has one process per core), and an
    exit when the parent dies.

    torch is not imported here: it costs ~150 MB of private memory a worker (measured: PSS 5 -> 175 MB)
    and most calls never load it (a generation attempt with the GP map, a replay). ``OMP_NUM_THREADS=1``
    gives it one intra-op thread when a call loads it (torch reads it at import); ptcore's torch code
    runs inside ``torch_single_threaded`` besides."""
    os.environ["OMP_NUM_THREADS"] = "1"
    import numpy  # noqa: F401  (their BLAS libraries loaded first: threadpoolctl limits only what is loaded)
    import scipy.linalg  # noqa: F401

    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()

    threadpool_limits(1)
    torch = sys.modules.get("torch")  # loaded already (an initializer of the caller's): set it directly
    if torch is not None:
        torch.set_num_threads(1)


def portable_exception(exc: BaseException) -> BaseException:
    """``exc`` if it survives a pickle round trip as the same type, else a stand-in with its message:
    the same built-in kind for input errors (FileNotFoundError, ValueError), else :class:`WorkerError`."""
    try:  # SystemExit, KeyboardInterrupt: the worker's, never to be raised in the caller as they are
        back = pickle.loads(pickle.dumps(exc)) if isinstance(exc, Exception) else None
        if type(back) is type(exc):
            return exc
    except Exception:  # noqa: BLE001 - any failure to pickle or unpickle: replaced below
        pass
    message = " ".join(str(exc).split())
    for kind in (FileNotFoundError, FileExistsError, ValueError):
        if isinstance(exc, kind):
            return kind(message)
    return WorkerError(f"{type(exc).__name__}: {message}" if message else type(exc).__name__)


def _worker_main(conn, initializer) -> None:
    """A worker process: run each ``(fn, args, kwargs)`` received, send back ``("ok", value)`` or
    ``("error", exception)``; exit when the pipe closes."""
    if initializer is not None:
        initializer()
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the flow's to handle; it ends the workers
    while True:
        try:
            fn, args, kwargs = conn.recv()
        except (EOFError, OSError):
            return
        try:
            reply = ("ok", fn(*args, **kwargs))
        except BaseException as exc:  # noqa: BLE001 - every failure is the call's, never the worker's
            reply = ("error", portable_exception(exc))
        try:
            conn.send(reply)
        except Exception as exc:  # noqa: BLE001 - a result that does not pickle
            conn.send(
                (
                    "error",
                    WorkerError(f"the result of {_name(fn)} could not be sent back ({type(exc).__name__}: {exc})"),
                )
            )


def _name(fn) -> str:
    return getattr(fn, "__qualname__", None) or repr(fn)


def _death(proc) -> str:
    code = proc.exitcode
    if code is not None and code < 0:
        try:
            return f"killed by {signal.Signals(-code).name}"
        except ValueError:
            return f"killed by signal {-code}"
    return f"exit code {code}"


class _Job:
    __slots__ = ("future", "fn", "args", "kwargs")

    def __init__(self, fn, args, kwargs):
        self.future, self.fn, self.args, self.kwargs = Future(), fn, args, kwargs


class WorkerPool:
    """``workers`` worker processes (spawned on first use), each running one call at a time.

    ``submit(fn, *args, **kwargs) -> Future``: the call's value or its exception; a worker that dies
    fails its own call with :class:`WorkerDied` and is started again for the next one.
    """

    def __init__(self, workers: int, initializer=_worker_init, poll: float = 0.2):
        self.workers = int(workers)
        self._initializer = initializer
        self._poll = poll
        self._jobs: queue.SimpleQueue = queue.SimpleQueue()
        self._closed = False
        self._procs: list = []
        self._ctx = multiprocessing.get_context("spawn")
        self._times = [dict(_NO_TIMES) for _ in range(self.workers)]
        self._threads = [
            threading.Thread(target=self._serve, args=(k,), name=f"pt-pool-{k}", daemon=True)
            for k in range(self.workers)
        ]
        for t in self._threads:
            t.start()

    def submit(self, fn, /, *args, **kwargs) -> Future:
        if self._closed:
            raise RuntimeError("the worker pool was shut down")
        job = _Job(fn, args, kwargs)
        self._jobs.put(job)
        return job.future

    def pids(self) -> list[int]:
        """The worker processes running now (tests, diagnostics)."""
        return [p.pid for p in list(self._procs) if p is not None and p.is_alive()]

    def _start(self):
        parent, child = self._ctx.Pipe(duplex=True)
        proc = self._ctx.Process(target=_worker_main, args=(child, self._initializer), name="pt-worker")
        proc.start()
        child.close()
        self._procs.append(proc)
        return proc, parent

    def _stop(self, proc, conn) -> None:
        if proc is None:
            return
        try:
            conn.close()
        except OSError:
            pass
        proc.join(timeout=5)
        if proc.is_alive():
            proc.kill()
            proc.join(timeout=5)
        if proc in self._procs:
            self._procs.remove(proc)

    def times(self) -> dict:
        """The workers' time so far, summed over them: ``calls``; ``busy_s``, from sending a call to its answer;
        ``between_s``, from an answer to the same worker's next call (waiting for work: the pool's serial
        section between calls, and a queue left empty)."""
        return {k: sum(t[k] for t in self._times) for k in _NO_TIMES}

    def _serve(self, index: int) -> None:
        """One worker process's dispatcher thread: jobs from the shared queue, one at a time."""
        proc = conn = None
        times, answered = self._times[index], None
        while True:
            job = self._jobs.get()
            if job is None:
                break
            if not job.future.set_running_or_notify_cancel():
                continue
            try:
                if proc is None or not proc.is_alive():
                    self._stop(proc, conn)
                    proc, conn = self._start()
                    answered = None
                sent = time.perf_counter()
                if answered is not None:
                    times["between_s"] += sent - answered
                conn.send((job.fn, job.args, job.kwargs))
            except (pickle.PicklingError, TypeError, AttributeError) as exc:  # the call does not pickle
                job.future.set_exception(exc)
                continue
            except (OSError, EOFError):  # the worker died before it took the call
                job.future.set_exception(
                    WorkerDied(f"worker process {proc.pid} died ({_death(proc)}) before it ran {_name(job.fn)}")
                )
                continue
            self._wait(job, proc, conn)
            answered = time.perf_counter()
            times["busy_s"] += answered - sent
            times["calls"] += 1
            if not proc.is_alive():
                self._stop(proc, conn)
                proc = conn = None
        self._stop(proc, conn)

    def _wait(self, job: _Job, proc, conn) -> None:
        while True:
            try:
                ready = conn.poll(self._poll)
            except (OSError, EOFError):
                ready = False
            if ready:
                try:
                    status, value = conn.recv()
                except (EOFError, OSError):
                    proc.join(timeout=5)
                    job.future.set_exception(
                        WorkerDied(f"worker process {proc.pid} died ({_death(proc)}) while running {_name(job.fn)}")
                    )
                    return
                except Exception as exc:  # noqa: BLE001 - a value that does not unpickle here
                    job.future.set_exception(
                        WorkerError(f"the result of {_name(job.fn)} could not be read ({type(exc).__name__}: {exc})")
                    )
                    return
                (job.future.set_result if status == "ok" else job.future.set_exception)(value)
                return
            if not proc.is_alive():
                if conn.poll(0):  # it answered, then exited
                    continue
                job.future.set_exception(
                    WorkerDied(f"worker process {proc.pid} died ({_death(proc)}) while running {_name(job.fn)}")
                )
                return

    def shutdown(self, wait: bool = True, cancel_futures: bool = True) -> None:
        """Stop the workers: queued calls are cancelled (``cancel_futures``), running ones finish (``wait``)."""
        self._closed = True
        if cancel_futures:
            while True:
                try:
                    job = self._jobs.get_nowait()
                except queue.Empty:
                    break
                if job is not None:
                    job.future.cancel()
        for _ in self._threads:
            self._jobs.put(None)
        if wait:
            for t in self._threads:
                t.join()


_NO_TIMES = {"calls": 0, "busy_s": 0.0, "between_s": 0.0}


def get_pool(workers: int) -> WorkerPool:
    """The pool of ``workers`` processes (made on first use, kept for the process's life)."""
    with _LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = _POOLS[workers] = WorkerPool(workers)
        return pool


def pool_times() -> dict:
    """:meth:`WorkerPool.times` of every pool of this process, summed (``pt bench batch``)."""
    with _LOCK:
        pools = list(_POOLS.values())
    return {k: sum(pool.times()[k] for pool in pools) for k in _NO_TIMES}


def run_in_pool(workers: int, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a worker process of the pool of ``workers``; its result or its exception
    (:class:`WorkerDied` when that worker died running it)."""
    return get_pool(workers).submit(fn, *args, **kwargs).result()


class PoolExecutor:
    """The pool of ``workers`` processes as an executor (``submit(fn, *args) -> Future``) for ptcore's
    ``executor`` options (the library's ranking fits): the batch's own worker processes, kept between
    calls. A worker that died fails only its call's future, with :class:`WorkerDied`."""

    def __init__(self, workers: int):
        self.workers = int(workers)

    def submit(self, fn, /, *args, **kwargs):
        return get_pool(self.workers).submit(fn, *args, **kwargs)


def shutdown() -> None:
    """Stop every pool's workers (tests, benchmarks; at exit too)."""
    with _LOCK:
        pools = list(_POOLS.values())
        _POOLS.clear()
    for pool in pools:
        pool.shutdown(wait=True, cancel_futures=True)


def _stop_at_exit() -> None:
    """At interpreter exit: queued calls cancelled, worker processes stopped without waiting for their calls
    (multiprocessing's own exit handler, which runs after this one, would wait for them forever)."""
    with _LOCK:
        pools = list(_POOLS.values())
        _POOLS.clear()
    for pool in pools:
        pool.shutdown(wait=False, cancel_futures=True)
        for proc in list(pool._procs):
            proc.kill()
            proc.join(timeout=5)


atexit.register(_stop_at_exit)
