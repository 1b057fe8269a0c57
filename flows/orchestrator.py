"""The Prefect orchestrator the ``pt`` commands reach through the entry-point group ``ptcore.orchestrators``
(ptcore imports nothing from :mod:`flows`; ``pip install -e .`` registers this object as ``prefect``).

Its methods import Prefect on first use, after :meth:`setup` has set Prefect's environment
defaults (:mod:`flows.env`): Prefect reads them when it is imported.
"""

from __future__ import annotations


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

    def batch(self, *args, **kwargs) -> dict:
        from flows.batch import batch

        return batch(*args, **kwargs)

    def build_deployment(self, *args, **kwargs):
        from flows.serve import build_deployment

        return build_deployment(*args, **kwargs)

    def serve(self, *args, **kwargs) -> None:
        from flows.serve import serve

        return serve(*args, **kwargs)

    def noop(self, m: int) -> int:
        """Prefect's own cost per task (``pt bench batch``)."""
        from flows.bench import noop_flow

        return noop_flow(m)


ORCHESTRATOR = PrefectOrchestrator()
