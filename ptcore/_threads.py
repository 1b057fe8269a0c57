"""Thread control for small dense linear algebra.

On small matrices multi-threaded OpenBLAS (and torch's intra-op pool) can be 10-100x slower than
one thread on shared machines; the GP code runs its kernels single-threaded. Benchmarks turn the
guard off with :func:`blas_guard` to show the difference."""

from __future__ import annotations

import contextlib
import os
import sys
import threading

from threadpoolctl import ThreadpoolController, threadpool_limits

_controller: ThreadpoolController | None = None
_enabled = True
# open single_threaded() blocks of this thread: only the outermost sets and restores the limits
# (an inner block would set 1 where it is 1 and restore 1), exactly as each block did before
_local = threading.local()


def _get_controller() -> ThreadpoolController:
    # Building a controller scans the loaded libraries (about a millisecond): do it once.
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()
    return _controller


@contextlib.contextmanager
def single_threaded():
    """Limit BLAS/OpenMP pools to one thread inside the block (restored afterwards)."""
    if not _enabled:
        yield
        return
    # Setting the limits costs ~0.1 ms: a block opened inside another of the same thread (the GP
    # policy queried 100 times a simulated second inside a replay) finds them set already.
    depth = getattr(_local, "depth", 0)
    if depth:
        _local.depth = depth + 1
        try:
            yield
        finally:
            _local.depth = depth
        return
    _local.depth = 1
    try:
        with _get_controller().limit(limits=1):
            yield
    finally:
        _local.depth = 0


@contextlib.contextmanager
def torch_single_threaded():
    import torch  # heavy: loaded only by the torch code paths that ask for one thread

    before = torch.get_num_threads()
    if _enabled:
        torch.set_num_threads(1)
    try:
        with single_threaded():
            yield
    finally:
        torch.set_num_threads(before)


@contextlib.contextmanager
def blas_guard(enabled: bool):
    """Turn the single-thread limit on or off inside the block (for benchmarks)."""
    global _enabled
    before = _enabled
    _enabled = enabled
    try:
        yield
    finally:
        _enabled = before


def one_thread_per_process() -> None:
    """A worker process's initializer: one BLAS/OpenMP and torch thread for the process's life (a pool
    has one process per core; more threads would only contend). torch is not imported for this (seconds
    per worker): OMP_NUM_THREADS set here holds when it is imported later."""
    os.environ["OMP_NUM_THREADS"] = "1"
    threadpool_limits(1)
    if "torch" in sys.modules:
        sys.modules["torch"].set_num_threads(1)
