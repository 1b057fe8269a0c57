"""Prefect orchestration of :mod:`ptcore.pipeline` (thin wrappers: all computation is in ptcore).

Flows: :func:`flows.core.ingest_flow`, :func:`flows.core.fit_map_flow`, :func:`flows.core.generalize`,
:func:`flows.batch.batch`; the scheduled deployment in :mod:`flows.serve`. See docs/flows.md.
Importing :mod:`flows.env` alone does not import Prefect (set the environment first).
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ingest_task": "flows.core",
    "stage_task": "flows.core",
    "PrefectHooks": "flows.core",
    "generalize_pair": "flows.core",
    "generalize_pairs": "flows.core",
    "ingest_flow": "flows.core",
    "fit_map_flow": "flows.core",
    "generalize": "flows.core",
    "batch": "flows.batch",
    "batch_pairs": "flows.batch",
    "make_task_runner": "flows.batch",
    "run_batch": "flows.batch",
    "probe_dask_address": "flows.batch",
    "BatchFailed": "flows.report",
    "build_deployment": "flows.serve",
    "serve": "flows.serve",
}

__all__ = sorted(_EXPORTS)


def __getattr__(name: str):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'flows' has no attribute {name!r}")
