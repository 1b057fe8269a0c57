"""A no-op flow for ``pt bench batch``: Prefect's own cost per task, without any work in it."""

from __future__ import annotations

from prefect import flow, task
from prefect.cache_policies import NO_CACHE


@task(name="noop", cache_policy=NO_CACHE, persist_result=False)
def noop(i: int) -> int:
    return i


@flow(name="pt-bench-noop")
def noop_flow(m: int) -> int:
    """Map ``noop`` over ``m`` items on the default task runner."""
    return sum(f.result() for f in noop.map(range(m)))
