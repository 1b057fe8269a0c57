"""Thread control for small dense linear algebra.

On small matrices multi-threaded OpenBLAS (and torch's intra-op pool) can be 10-100x slower than
one thread on shared machines; the GP code runs its kernels single-threaded. Benchmarks turn the
guard off with :func:`blas_guard` to show the difference."""

from __future__ import annotations

import contextlib
import threading

from threadpoolctl import ThreadpoolController

_controller: ThreadpoolController | None = None
_enabled = True
# open single_threaded() blocks (any thread): the limits are process-wide, set when the first
# opens and restored when the last closes
_depth = 0
_limiter = None
_lock = threading.Lock()


def _get_controller() -> ThreadpoolController:
    # Building a controller scans the loaded libraries (about a millisecond): do it once.
    global _controller
    if _controller is None:
        _controller = ThreadpoolController()
    return _controller


@contextlib.contextmanager
def single_threaded():
    """Limit BLAS/OpenMP pools to one thread inside the block (restored afterwards)."""
    global _depth, _limiter
    if not _enabled:
        yield
        return
    # Setting the limits costs ~0.1 ms: a block opened inside another (the GP policy queried 100
    # times a simulated second inside a replay) finds them set already.
    with _lock:
        if _depth == 0:
            _limiter = _get_controller().limit(limits=1)
        _depth += 1
    try:
        yield
    finally:
        with _lock:
            _depth -= 1
            if _depth == 0:
                _limiter.restore_original_limits()
                _limiter = None


@contextlib.contextmanager
def torch_single_threaded():
    import torch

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
