"""The generation flow ``pt-generate``: :func:`ptcore.generate.run.generate` with its attempts as Prefect task runs.

Thin: ptcore plans, resumes, writes the dataset and the statistics; this flow hands each attempt to
the task runner (by default threads handing them to the single-threaded worker processes of
:mod:`flows.pool`, as ``pt batch`` does; or Dask, through the same :func:`flows.batch.make_task_runner`),
a bounded number in flight so that memory stays flat, logs every attempt, names the flow run after
its work and leaves the statistics as a markdown artifact (``pt-generate-stats``).
"""

from __future__ import annotations

import contextlib
import os
import time

from prefect import flow, get_run_logger, task
from prefect.artifacts import create_markdown_artifact
from prefect.cache_policies import NO_CACHE
from prefect.futures import as_completed
from prefect.runtime import flow_run

from flows.batch import make_task_runner, short_dask_message_logs
from flows.core import _transient
from flows.pool import run_in_pool
from flows.runs import rename_flow_run, workers_share_this_server
from ptcore.commands.generate import progress_line
from ptcore.generate import run as gen
from ptcore.generate.episode import attempt

ARTIFACT_KEY = "pt-generate-stats"
_IN_FLIGHT_PER_WORKER = 2


@task(name="generate-attempt", retries=1, retry_condition_fn=_transient, cache_policy=NO_CACHE, persist_result=False)
def attempt_task(job: dict, pool_workers: int | None = None) -> dict:
    """One attempt (:func:`ptcore.generate.episode.attempt`), in the worker pool when ``pool_workers``."""
    if pool_workers:
        return run_in_pool(pool_workers, attempt, job)
    return attempt(job)


def stats_markdown(stats: dict, title: str) -> str:
    """The statistics as the artifact shows them (MimicGen's numbers first)."""
    r = stats["run"]
    rows = [
        ("attempts", stats["attempts"]),
        ("gated", stats["gated"]),
        ("rejected (keypoints)", stats["rejected"]),
        ("simulated", stats["simulated"]),
        ("successes", stats["successes"]),
        ("failures", stats["failures"]),
        ("success rate", f"{stats['success_rate']:.1%}"),
        ("success rate of the simulated", f"{stats['success_rate_simulated']:.1%}"),
        ("this run: wall s", f"{r['wall_s']:.1f}"),
        ("this run: validated episodes / hour", f"{r['episodes_per_hour']:.0f}"),
        ("seed", stats["seed"]),
    ]
    lines = [f"# {title}", "", "| | |", "|---|---|", *[f"| {k} | {v} |" for k, v in rows], ""]
    if stats["failure_reasons"]:
        lines += [
            "## Failure reasons",
            "",
            "| reason | count |",
            "|---|---|",
            *[f"| {k} | {v} |" for k, v in stats["failure_reasons"].items()],
            "",
        ]
    ev = stats.get("gate_evaluation")
    if ev:
        lines += [
            "## Gate",
            "",
            f"{ev['note']}: would reject {ev['would_reject_success']} success(es) and "
            f"{ev['would_reject_failure']} failure(s); would let through {ev['would_pass_success']} success(es) "
            f"and {ev['would_pass_failure']} failure(s).",
            "",
        ]
    lines += [f"statistics: `{stats['stats_path']}`"]
    if stats.get("rerun"):
        lines += [f"recording: [{stats['rerun']}](file://{stats['rerun']}) (`pt view {stats['rerun']}`)"]
    return "\n".join(lines)


def _title(spec: dict) -> str:
    return f"generate {spec['n']} {os.path.basename(str(spec['demos'][0]))} -> {spec['out']}"


def _flow_run_title() -> str:
    return _title(flow_run.parameters["spec"])


@flow(name="pt-generate", flow_run_name=_flow_run_title)
def generate(spec: dict, pool_workers: int | None = None, in_flight: int = 4, progress: bool = True) -> dict:
    """Run ``spec`` (a :class:`ptcore.generate.run.GenerateSpec` table) with its attempts on this flow's task runner."""
    logger = get_run_logger()
    s = gen.GenerateSpec(**spec)
    title = _title(spec)

    def map_fn(fn, jobs):
        todo = iter(jobs)
        running = {}

        def submit():
            job = next(todo, None)
            if job is not None:
                fut = attempt_task.with_options(
                    task_run_name=f"attempt {job['index']} seed {job['scene_seed']}"
                ).submit(job, pool_workers)
                running[fut] = job

        for _ in range(in_flight):
            submit()
        while running:
            fut = next(iter(as_completed(list(running))))
            running.pop(fut)
            submit()
            yield fut.result()

    def log(k, n, o, elapsed):
        logger.info(
            "[%d/%d] episode %s seed %s: %s%s",
            k,
            n,
            o["index"],
            o["scene_seed"],
            o["status"],
            f" ({o['reason']})" if o.get("reason") else "",
        )
        if progress:
            progress_line(k, n, o, elapsed)

    def artifact(stats):
        try:
            create_markdown_artifact(stats_markdown(stats, title), key=ARTIFACT_KEY, description=f"{title}: statistics")
        except Exception as exc:  # an artifact is not worth failing the run for
            logger.warning("could not create the statistics artifact: %s", exc)

    p = gen.plan(s)
    rename_flow_run(f"{title} ({len(p.todo)} to do)", logger)
    stats = gen.generate(s, map_fn=map_fn, progress=log, artifact=artifact)
    logger.info(
        "%d successes of %d attempts; %.0f validated episodes/hour",
        stats["successes"],
        stats["attempts"],
        stats["episodes_per_hour"],
    )
    return stats


def run_generate(spec: dict, task_runner: str = "default", dask_address: str | None = None) -> dict:
    """The flow on the chosen task runner (:func:`flows.batch.make_task_runner`): ``default``, threads handing
    the attempts to ``spec['workers']`` worker processes; ``dask``, a LocalCluster or ``dask_address``."""
    workers = spec.get("workers") or os.cpu_count() or 1
    kind = "dask" if dask_address else task_runner
    runner = make_task_runner(kind, dask_address, workers)
    pool = workers if kind == "default" and workers > 1 else None
    in_flight = _IN_FLIGHT_PER_WORKER * workers
    logs = short_dask_message_logs() if kind == "dask" else contextlib.nullcontext()
    t0 = time.perf_counter()
    with workers_share_this_server(), logs:
        stats = generate.with_options(task_runner=runner)(spec, pool, in_flight)
    stats["flow_wall_s"] = time.perf_counter() - t0
    return stats
