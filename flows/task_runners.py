"""Which Prefect task runner runs the pairs of a batch (and the attempts of ``pt generate``): threads that
hand the work to worker processes, threads alone, or Dask (a temporary LocalCluster or a scheduler address).
"""

from __future__ import annotations

import contextlib
import os
import socket
from urllib.parse import urlsplit

from prefect.task_runners import ThreadPoolTaskRunner

__all__ = [
    "TASK_RUNNERS",
    "DASK_ADDRESS_ENV",
    "DASK_MESSAGE_LOG_LENGTH",
    "dask_address_from_env",
    "probe_dask_address",
    "make_task_runner",
    "short_dask_message_logs",
]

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
    # heavy, imported on first use: prefect-dask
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
    # heavy, imported on first use: Dask
    import dask

    length = DASK_MESSAGE_LOG_LENGTH if length is None else length
    current = dask.config.get("distributed.admin.low-level-log-length", None)
    length = length if current is None else min(current, length)
    with dask.config.set({"distributed.admin.low-level-log-length": length}):
        yield


DASK_MESSAGE_LOG_LENGTH = 10  # entries per Dask developer log (debugging only) during a Dask batch
