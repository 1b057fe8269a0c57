"""Freed heap handed back to the operating system between attempts (glibc's ``malloc_trim``).

An attempt allocates and frees tens of MB (its frames, the recorder's buffers, the pickled outcome
sent to the main process, which unpickles and frees it after writing). glibc's malloc raises its
mmap threshold to the size of the largest block freed (up to 32 MB), so after the first attempts
these blocks come from the heap, and the pages they freed stay resident, fragmented among live
blocks: a worker measured 180-245 MB of PSS between attempts without a trim and 135 MB with one,
flat. ``malloc_trim(0)`` gives every wholly free page of every arena back (``madvise``): 31 ms for
170 MB freed in 6,000 frame-sized holes, 2.6 ms with nothing to free; it changes no result.
Elsewhere than glibc it does nothing.
"""

from __future__ import annotations

import ctypes
import functools
import sys

__all__ = ["release_freed_heap"]


@functools.cache
def _malloc_trim():
    if not sys.platform.startswith("linux"):
        return None
    try:
        trim = ctypes.CDLL(None).malloc_trim  # glibc's; absent on musl
    except (OSError, AttributeError):
        return None
    trim.argtypes, trim.restype = [ctypes.c_size_t], ctypes.c_int
    return trim


def release_freed_heap() -> bool:
    """Give the heap's free pages back to the operating system; True when some were (glibc only)."""
    trim = _malloc_trim()
    return bool(trim(0)) if trim is not None else False
