"""The orchestrator the pipeline commands hand their work to, found through the entry-point group
``ptcore.orchestrators`` (the flows package registers ``prefect``): ptcore never imports it."""

from __future__ import annotations

from importlib.metadata import entry_points

GROUP = "ptcore.orchestrators"


def orchestrator(name: str = "prefect", verbose: bool = False):
    """The installed orchestrator ``name``, set up (``setup(verbose)``); a one-line ValueError when absent."""
    found = {ep.name: ep for ep in entry_points(group=GROUP)}
    if name not in found:
        raise ValueError(
            f"orchestrator {name!r}: not installed (no entry point {name!r} in the group {GROUP}; "
            "`pip install -e .` registers the flows package's) - `pt generalize --no-prefect` runs without it"
        )
    orch = found[name].load()
    orch.setup(verbose)
    return orch
