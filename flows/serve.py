"""The scheduled deployment: ``batch`` over a watched folder on a cron schedule (``pt serve``).

Each scheduled run plans the folder afresh (new demonstrations or scenes join in) and resumes from
the map cache, so only what is new costs anything. Scheduling needs a Prefect server with its
services (the temporary in-process one has none): ``serve`` uses ``PREFECT_API_URL`` when set,
else starts ``prefect server start`` on localhost for as long as it serves.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

DEFAULT_NAME = "pt-batch-watch"


def build_deployment(
    folder,
    cron: str,
    out_dir="out/watch",
    config: dict | None = None,
    cache_dir: str = ".pt-cache",
    rerun: bool = True,
    name: str = DEFAULT_NAME,
    task_runner: str = "default",
    dask_address: str | None = None,
    workers: int | None = None,
    scenes: list[str] | None = None,
    settle: float | None = None,
    lock_timeout: float | None = 0.0,
):
    """A RunnerDeployment of :func:`flows.batch.batch` on ``cron`` over ``folder`` (absolute paths).

    Each run keeps what earlier runs completed (the output folder's manifest), leaves recordings
    still being written (``settle``: see :func:`ptcore.pipeline.batch.plan_batch`) for the next run,
    and, when another batch writes into the output folder, ends at once, ``Failed``, with one line
    naming it (``lock_timeout`` 0; None: waits for it)."""
    # heavy, imported on first use: Prefect
    from prefect.client.schemas.schedules import CronSchedule

    # heavy, imported on first use: the batch flow (Prefect and the pipeline)
    from flows.batch import batch

    folder = Path(folder).resolve()
    if not folder.exists():
        raise FileNotFoundError(f"{folder}: no such folder to watch")
    try:
        CronSchedule(cron=cron)
    except ValueError as exc:
        raise ValueError(
            f"cron: {cron!r} is not a valid cron expression ({' '.join(str(exc).split())[:120]})"
        ) from None
    out = Path(out_dir).resolve()
    cache = cache_dir if "://" in str(cache_dir) else str(Path(cache_dir).resolve())
    params = {
        "demos": [str(folder)],
        "scenes": scenes,
        "out_dir": str(out),
        "config": config or {},
        "cache_dir": cache,
        "rerun": {"mode": "save", "path": str(out / "run.rrd")} if rerun else None,
        "task_runner": "dask" if dask_address else task_runner,
        "dask_address": dask_address,
        "workers": workers,
        "settle": settle,
        "lock_timeout": lock_timeout,
    }
    return batch.to_deployment(
        name=name,
        cron=cron,
        parameters=params,
        description=f"pt batch over {folder} on '{cron}' -> {out}",
        tags=["policy-transport"],
    )


def _start_local_server(port: int = 4200, timeout: float = 120.0) -> subprocess.Popen:
    url = f"http://127.0.0.1:{port}/api"
    proc = subprocess.Popen(
        [sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1", "--port", str(port)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise ValueError(
                f"prefect server start exited with {proc.returncode} (is port {port} taken? set PREFECT_API_URL)"
            )
        try:
            with urllib.request.urlopen(f"{url}/health", timeout=2) as r:
                if r.status == 200:
                    os.environ["PREFECT_API_URL"] = url
                    return proc
        except OSError:
            time.sleep(0.5)
    proc.terminate()
    raise ValueError(f"the local Prefect server did not answer on {url} within {timeout:.0f} s")


def serve(folder, cron: str, port: int = 4200, **kwargs) -> None:
    """Serve the deployment until interrupted (Ctrl-C); starts a local server if none is configured."""
    # SIGTERM (systemd, docker stop, timeout) ends like Ctrl-C: the local server is stopped too
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(0))
    server = None
    if not os.environ.get("PREFECT_API_URL"):
        print(f"pt serve: no PREFECT_API_URL: starting a local Prefect server on http://127.0.0.1:{port}", flush=True)
        server = _start_local_server(port)
    try:
        # heavy, imported on first use: Prefect
        from prefect import serve as prefect_serve

        dep = build_deployment(folder, cron, **kwargs)
        print(
            f"pt serve: deployment 'pt-batch/{dep.name}' on '{cron}' over {Path(folder).resolve()} "
            f"(UI: {os.environ['PREFECT_API_URL'].removesuffix('/api')})",
            flush=True,
        )
        prefect_serve(dep, limit=1, print_starting_message=False)
    finally:
        if server is not None:
            server.terminate()
            try:
                server.wait(timeout=20)
            except subprocess.TimeoutExpired:
                server.kill()
