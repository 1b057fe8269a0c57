"""Quiet, robust Prefect defaults for the command line; call :func:`prefect_defaults` before importing Prefect.

Only sets variables the user has not set: the console shows errors only (the API, when a
server is configured, still receives every log), no analytics, and a patient start of the
temporary server on loaded 2-core machines.
"""

from __future__ import annotations

import os

DEFAULTS = {
    "PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL": "CRITICAL",  # our own progress lines say what happens
    "PREFECT_SERVER_LOGGING_LEVEL": "WARNING",
    "PREFECT_SERVER_ANALYTICS_ENABLED": "false",
    "PREFECT_SERVER_EPHEMERAL_STARTUP_TIMEOUT_SECONDS": "120",
    "PREFECT_RESULTS_PERSIST_BY_DEFAULT": "false",
}


def prefect_defaults(verbose: bool = False) -> dict:
    """Apply :data:`DEFAULTS` (``verbose``: Prefect's INFO logs on the console); returns what was set."""
    values = dict(DEFAULTS)
    if verbose:
        values["PREFECT_LOGGING_HANDLERS_CONSOLE_LEVEL"] = "INFO"
    applied = {}
    for k, v in values.items():
        if k not in os.environ:
            os.environ[k] = v
            applied[k] = v
    return applied
