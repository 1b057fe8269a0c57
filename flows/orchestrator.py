"""The Prefect orchestrator the ``pt`` commands reach through the entry-point group ``ptcore.orchestrators``
(ptcore imports nothing from :mod:`flows`; ``pip install -e .`` registers this object as ``prefect``).

Its methods import Prefect on first use, after :meth:`setup` has set Prefect's environment
defaults (:mod:`flows.env`): Prefect reads them when it is imported.
"""

from __future__ import annotations

import os


class PrefectOrchestrator:
    name = "prefect"

    def setup(self, verbose: bool = False) -> dict:
        from flows.env import prefect_defaults

        return prefect_defaults(verbose)

    def generalize(self, *args, **kwargs) -> dict:
        from flows.core import generalize

        return generalize(*args, **kwargs)

    def generalize_library(self, *args, **kwargs) -> dict:
        from flows.core import generalize_library

        return generalize_library(*args, **kwargs)

    def select_pairs(self, *args, **kwargs):
        from flows.core import select_pairs_flow

        return select_pairs_flow(*args, **kwargs)

    def batch(
        self,
        demos,
        scenes=None,
        out_dir="out/batch",
        config=None,
        cache_dir=".pt-cache",
        rerun=None,
        task_runner="default",
        dask_address=None,
        *args,
        **kwargs,
    ) -> dict:
        """The ``pt-batch`` flow; its dict also when pairs failed (the flow run is ``Failed``, the CLI exits 1).

        A Dask scheduler address (``dask_address``, or ``$DASK_SCHEDULER_ADDRESS`` with the default
        runner) is probed before Prefect starts: nothing listening there is one line, in seconds."""
        from flows.batch import DASK_ADDRESS_ENV, probe_dask_address, run_batch

        what = "--dask-address"
        if task_runner == "default" and not dask_address and os.environ.get(DASK_ADDRESS_ENV):
            dask_address, what = os.environ[DASK_ADDRESS_ENV], DASK_ADDRESS_ENV
        if dask_address and task_runner in ("default", "dask"):
            probe_dask_address(dask_address, what=what)
            task_runner = "dask"

        from flows.batch import SERVER_LOST_ENV

        os.environ.setdefault(SERVER_LOST_ENV, "1")  # a command: a lost server ends it with one line, not a hang
        return run_batch(demos, scenes, out_dir, config, cache_dir, rerun, task_runner, dask_address, *args, **kwargs)

    def generate(self, spec: dict, task_runner: str = "default", dask_address: str | None = None) -> dict:
        """The ``pt-generate`` flow (flows/generate.py); its statistics."""
        if dask_address:
            from flows.batch import probe_dask_address

            probe_dask_address(dask_address)
        from flows.generate import run_generate

        return run_generate(spec, task_runner, dask_address)

    def build_deployment(self, *args, **kwargs):
        from flows.serve import build_deployment

        return build_deployment(*args, **kwargs)

    def serve(self, *args, **kwargs) -> None:
        from flows.serve import serve

        return serve(*args, **kwargs)

    def shutdown_workers(self) -> None:
        """Stop the default runner's worker processes (kept between batches of one process); the next
        batch starts fresh ones (``pt bench batch`` times every run with its start-up, as a command has it)."""
        from flows.pool import shutdown

        shutdown()

    def worker_times(self) -> dict:
        """The default runner's workers' time since they started: calls, busy and between calls
        (:meth:`flows.pool.WorkerPool.times`; ``pt bench batch`` reports the serial section between pairs)."""
        from flows.pool import pool_times

        return pool_times()

    def noop(self, m: int) -> int:
        """Prefect's own cost per task (``pt bench batch``)."""
        from flows.bench import noop_flow

        return noop_flow(m)


ORCHESTRATOR = PrefectOrchestrator()
