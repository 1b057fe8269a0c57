"""The worker processes of the default runner: a pair's CPU-bound work (fit, transport, refit, replay) on every core.

The Prefect task runs of a batch stay in threads of the flow's process (cheap, about 6 ms each,
and their logs and states go to the server as usual); each task hands its pair to this pool
of single-threaded processes (spawned, one per core), so the Python parts of replays run in
parallel instead of taking turns on one GIL. Prefect's own ProcessPoolTaskRunner would run the
whole task engine in the worker for every task: measured at about 0.35 s per task on 2 cores,
more than a cheap pair costs. The pool is kept between batches of the same process (``pt
serve``, benchmarks); when a worker dies (killed, out of memory) the pairs in flight fail with
BrokenProcessPool, the pool is replaced and the task's retry runs them once more.
"""

from __future__ import annotations

import multiprocessing
import os
import threading
import time
from concurrent.futures import ProcessPoolExecutor
from concurrent.futures.process import BrokenProcessPool

__all__ = ["PoolExecutor", "run_in_pool", "get_pool", "shutdown", "BrokenProcessPool"]

_POOLS: dict[int, ProcessPoolExecutor] = {}
_LOCK = threading.Lock()


def _exit_with_parent(parent: int, period: float = 1.0) -> None:
    while True:
        time.sleep(period)
        if os.getppid() != parent:  # the flow's process is gone (SIGKILL, OOM killer): no orphans left behind
            os._exit(1)


def _worker_init() -> None:
    """In each worker process: one BLAS/OpenMP/torch thread (the pool has one process per core), and an
    exit when the parent dies."""
    import numpy  # noqa: F401  (their BLAS libraries loaded first: threadpoolctl limits only what is loaded)
    import scipy.linalg  # noqa: F401
    from threadpoolctl import threadpool_limits

    threading.Thread(target=_exit_with_parent, args=(os.getppid(),), daemon=True).start()

    threadpool_limits(1)
    try:
        import torch

        torch.set_num_threads(1)
    except ImportError:
        pass


def get_pool(workers: int) -> ProcessPoolExecutor:
    """The process pool of ``workers`` processes (made on first use, kept for the process's life)."""
    with _LOCK:
        pool = _POOLS.get(workers)
        if pool is None:
            pool = ProcessPoolExecutor(max_workers=workers, mp_context=multiprocessing.get_context("spawn"),
                                       initializer=_worker_init)
            _POOLS[workers] = pool
        return pool


def _discard(workers: int, pool: ProcessPoolExecutor) -> None:
    with _LOCK:
        if _POOLS.get(workers) is pool:
            del _POOLS[workers]
    pool.shutdown(wait=False, cancel_futures=True)


def run_in_pool(workers: int, fn, *args, **kwargs):
    """``fn(*args, **kwargs)`` in a worker process of the pool of ``workers``; its result or its exception.

    A broken pool (a worker died) is replaced and :class:`BrokenProcessPool` raised for this call."""
    pool = get_pool(workers)
    try:
        return pool.submit(fn, *args, **kwargs).result()
    except BrokenProcessPool:
        _discard(workers, pool)
        raise


class PoolExecutor:
    """The pool of ``workers`` processes as an executor (``submit(fn, *args) -> Future``) for ptcore's
    ``executor`` options (the library's ranking fits): the batch's own worker processes, kept between
    calls. A worker that died breaks the pool: it is replaced and the call's future fails with
    :class:`BrokenProcessPool` (the Prefect task's retry runs it again)."""

    def __init__(self, workers: int):
        self.workers = int(workers)

    def submit(self, fn, /, *args, **kwargs):
        pool = get_pool(self.workers)
        try:
            future = pool.submit(fn, *args, **kwargs)
        except BrokenProcessPool:
            _discard(self.workers, pool)
            raise

        def discard_if_broken(f):
            if not f.cancelled() and isinstance(f.exception(), BrokenProcessPool):
                _discard(self.workers, pool)

        future.add_done_callback(discard_if_broken)
        return future


def shutdown() -> None:
    """Stop every pool's workers (tests; the interpreter does it at exit)."""
    with _LOCK:
        pools = list(_POOLS.values())
        _POOLS.clear()
    for pool in pools:
        pool.shutdown(wait=True, cancel_futures=True)
