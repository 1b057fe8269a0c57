"""What the batch and generation flows do to their own flow run: its name, and the Prefect server its workers use."""

from __future__ import annotations

import contextlib

__all__ = ["rename_flow_run", "workers_share_this_server"]


def rename_flow_run(name: str, logger) -> None:
    """Name the running flow run after its work once the pairs are planned (its name at start has no count)."""
    # heavy, imported on first use: Prefect
    from prefect.client.orchestration import get_client
    from prefect.runtime import flow_run

    try:
        with get_client(sync_client=True) as client:
            client.update_flow_run(flow_run.id, name=name)
    except Exception as exc:  # a name is not worth failing the run for
        logger.warning("could not rename the flow run to %r: %s", name, exc)


@contextlib.contextmanager
def workers_share_this_server():
    """Point worker processes at this process's temporary Prefect server.

    Without ``PREFECT_API_URL`` every process that runs a task starts a temporary server of its
    own (a second or more of start-up and ~0.3 GB each, and their task runs and logs are lost
    with it): inside this block the setting names the running one, and the process-pool and Dask
    runners hand their settings to the workers."""
    # heavy, imported on first use: Prefect
    from prefect.settings import PREFECT_API_URL, temporary_settings

    if PREFECT_API_URL.value():
        yield
        return
    # heavy, imported on first use: Prefect
    from prefect.server.api.server import SubprocessASGIServer

    server = SubprocessASGIServer()
    if not server.running:
        yield
        return
    with temporary_settings({PREFECT_API_URL: server.api_url}):
        yield
