"""The default runner's worker processes (flows/pool.py): pairs run in other processes, in parallel, and a
worker that dies costs only the calls in flight."""

from __future__ import annotations

import os
import time
from concurrent.futures import ThreadPoolExecutor

import pytest

from flows import pool


def _pid_after(seconds: float) -> int:
    time.sleep(seconds)
    return os.getpid()


def _span(seconds: float) -> tuple[int, float, float]:
    start = time.monotonic()
    time.sleep(seconds)
    return os.getpid(), start, time.monotonic()


@pytest.fixture
def fresh_pools():
    pool.shutdown()
    yield
    pool.shutdown()


def test_two_calls_run_at_once_in_two_worker_processes(fresh_pools):
    with ThreadPoolExecutor(2) as threads:
        seen, deadline = set(), time.monotonic() + 60  # workers start on demand (spawn + imports): not timed
        while len(seen) < 2 and time.monotonic() < deadline:
            seen |= set(threads.map(lambda _: pool.run_in_pool(2, _pid_after, 0.5), range(2)))
        spans = list(threads.map(lambda _: pool.run_in_pool(2, _span, 1.0), range(2)))
    pids = [pid for pid, _, _ in spans]
    assert len(set(pids)) == 2 and os.getpid() not in pids
    # in parallel: the two calls' sleeps overlap in time (CLOCK_MONOTONIC is one clock for all processes),
    # which holds however loaded the machine is, unlike a bound on the wall time of both
    (_, s0, e0), (_, s1, e1) = spans
    assert max(s0, s1) < min(e0, e1), f"the two 1 s calls did not overlap: {spans}"


def test_an_exception_in_a_worker_reaches_the_caller_as_it_was(fresh_pools):
    with pytest.raises(ValueError, match="^invalid literal for int"):
        pool.run_in_pool(2, int, "abc")


def test_a_dead_worker_fails_only_its_own_call_and_is_replaced(fresh_pools):
    first = pool.get_pool(2)
    with ThreadPoolExecutor(2) as threads:
        slow = threads.submit(pool.run_in_pool, 2, _pid_after, 3.0)
        time.sleep(0.5)
        with pytest.raises(pool.WorkerDied, match="died .exit code 3. while running _exit"):
            pool.run_in_pool(2, os._exit, 3)
        assert slow.result() != os.getpid()  # the other worker's call stands
    assert pool.get_pool(2) is first
    assert pool.run_in_pool(2, _pid_after, 0.0) != os.getpid()
