"""The batch flow: demonstrations x scene episodes as concurrent Prefect tasks, a summary table, one recording.

``batch`` plans the pairs (ptcore), runs them in the sub-flow ``batch_pairs`` on the chosen task
runner (threads by default, or Dask: a temporary LocalCluster or an existing scheduler address),
and writes ``summary.csv`` and the merged Rerun recording. A pair that fails (corrupt file,
missing topic, degenerate keypoints) becomes a ``failed`` row naming the file; the others finish.
A rerun resumes from ptcore's map/replay cache: fitted maps and replays are never recomputed.
"""

from __future__ import annotations

import contextlib
import os
import shutil
import sys
import time
import uuid
from pathlib import Path

from prefect import flow
from prefect.futures import as_completed
from prefect.task_runners import ThreadPoolTaskRunner

from flows.core import generalize_pair
from ptcore import pipeline

TASK_RUNNERS = ("default", "dask")


def make_task_runner(kind: str = "default", dask_address: str | None = None, workers: int | None = None,
                     dask_cluster_kwargs: dict | None = None):
    """``default``: a thread pool of ``workers`` (default: CPU count); ``dask``: prefect-dask's
    DaskTaskRunner on ``dask_address`` (``tcp://host:8786``) or on a temporary LocalCluster of
    ``workers`` single-threaded processes (``dask_cluster_kwargs`` override, e.g. ``processes=False``)."""
    if kind == "default":
        if dask_address:
            raise ValueError("dask_address: only with task_runner='dask'")
        return ThreadPoolTaskRunner(max_workers=workers or os.cpu_count() or 1)
    if kind == "dask":
        from prefect_dask import DaskTaskRunner

        if dask_address:
            return DaskTaskRunner(address=dask_address)
        kwargs = {"n_workers": workers or min(2, os.cpu_count() or 1), "threads_per_worker": 1, "processes": True,
                  "dashboard_address": None}
        kwargs.update(dask_cluster_kwargs or {})
        return DaskTaskRunner(cluster_kwargs=kwargs)
    raise ValueError(f"task_runner: {kind!r} is not one of {', '.join(TASK_RUNNERS)}")


def _progress(k: int, n: int, row: dict, t0: float, stream=None) -> None:
    stream = stream or sys.stdout
    if row.get("status") == "ok":
        what = (f"rmse {row['keypoint_rmse']:.2g} m, det J>0 {row['det_positive_fraction']:.0%}, "
                f"std max {row['position_std_max']:.2g} m" + (" (cached map)" if row.get("cache_hit") else ""))
        if "replay_success" in row:
            what += f", replay {'success' if row['replay_success'] else 'FAIL'}"
    else:
        what = f"FAILED: {row.get('error', '')}"
    print(f"  [{k}/{n}] {time.perf_counter() - t0:6.1f}s  {row['pair']}: {what}", file=stream, flush=True)


@flow(name="pt-batch-pairs")
def batch_pairs(items: list[dict], config: dict | None = None, cache_dir: str | None = ".pt-cache",
                rerun: dict | None = None, use_cache: bool = True, progress: bool = True) -> list[dict]:
    """Run every item (``name``, ``demo``, ``scene``, ``output``, ``rerun_part``) as a concurrent task."""
    t0 = time.perf_counter()
    futures = {}
    for it in items:
        fut = generalize_pair.with_options(task_run_name=f"pair {it['name']}").submit(
            it["demo"], it["scene"], it["output"], config, cache_dir, rerun, it.get("rerun_part"), use_cache)
        futures[fut] = it
    rows = []
    for fut in as_completed(list(futures)):
        it = futures[fut]
        try:
            row = fut.result()
        except Exception as exc:  # the task's own exception: one line naming the file
            row = pipeline.failure_row(it["name"], it["demo"], it["scene"], f"{type(exc).__name__}: {exc}"
                                       if not isinstance(exc, (ValueError, FileNotFoundError)) else str(exc))
        rows.append(row)
        if progress:
            _progress(len(rows), len(items), row, t0)
    return rows


@flow(name="pt-batch")
def batch(demos: list[str], scenes: list[str] | None = None, out_dir: str = "out/batch", config: dict | None = None,
          cache_dir: str | None = ".pt-cache", rerun: dict | None = None, task_runner: str = "default",
          dask_address: str | None = None, workers: int | None = None, dask_cluster_kwargs: dict | None = None,
          use_cache: bool = True, progress: bool = True, pairs: list[list[str]] | None = None) -> dict:
    """Every demonstration x every scene episode (same task) -> transported MCAPs, summary.csv, run.rrd.

    demos: demonstration files or folders (searched recursively); scenes: files, folders or globs
    (default: each demonstration's own folder). rerun: a :class:`ptcore.viz.rerun_log.RerunSink`
    dict (``mode`` save/spawn/connect). pairs: the (demonstration, scene) pairs to run instead of
    every pair ``demos`` x ``scenes`` plans (``pt batch --select best``: one per scene).
    Returns ``{"summary", "rows", "outputs", "rerun", "failed"}``.
    """
    out = Path(out_dir).resolve()
    cache_dir = str(Path(cache_dir).resolve()) if cache_dir and "://" not in str(cache_dir) else cache_dir
    if pairs is not None:
        pairs, unreadable = [(Path(d), Path(s)) for d, s in pairs], []
    else:
        pairs, unreadable = pipeline.plan_pairs(demos, scenes, profile=(config or {}).get("profile"))
    runner = make_task_runner(task_runner, dask_address, workers, dask_cluster_kwargs)
    if progress:
        print(f"pt batch: {len(pairs)} pair(s) on the {task_runner} task runner"
              + (f", {len(unreadable)} file(s) skipped" if unreadable else ""), flush=True)
        for path, err in unreadable:
            print(f"  skipped {path}: {err}", flush=True)

    run_rec = None
    open_recordings = contextlib.ExitStack()  # the spawn/connect recording of the whole run
    parts_dir = out / ".rerun-parts"
    if rerun:
        rerun = dict(rerun)
        rerun.setdefault("recording_id", str(uuid.uuid4()))  # one recording per run
    task_sink = rerun
    if rerun:
        from ptcore.viz import rerun_log

        if rerun.get("mode") == "spawn":  # one viewer; every task connects to it
            run_rec = open_recordings.enter_context(rerun_log.recording(rerun, name="pt batch"))
            task_sink = dict(rerun, mode="connect", url=None)
        elif rerun.get("mode") == "connect":
            run_rec = open_recordings.enter_context(rerun_log.recording(rerun, name="pt batch"))
        else:
            parts_dir.mkdir(parents=True, exist_ok=True)
            for old in parts_dir.glob("*.rrd"):
                old.unlink()
    items = []
    for k, (d, s) in enumerate(pairs):
        name = pipeline.pair_name(d, s)
        items.append({"name": name, "demo": str(Path(d).resolve()), "scene": str(Path(s).resolve()),
                      "output": str(pipeline.output_path(out, d, s, (config or {}).get("output_format", "mcap"))),
                      "rerun_part": str(parts_dir / f"{k:04d}.rrd") if rerun and rerun.get("mode") == "save" else None})
    rows = batch_pairs.with_options(task_runner=runner)(items, config, cache_dir, task_sink, use_cache, progress) if items else []
    for path, err in unreadable:
        rows.append(pipeline.failure_row(Path(path).stem, None, path, err))
    order = {it["name"]: k for k, it in enumerate(items)}
    rows.sort(key=lambda r: (order.get(r["pair"], len(order)), r["pair"]))
    summary = pipeline.write_summary(rows, out / "summary.csv")

    rrd = None
    if rerun:
        from ptcore.viz import rerun_log

        bp = rerun_log.run_blueprint([(r["pair"], r.get("rerun_has")) for r in rows if r.get("status") == "ok"])
        if rerun.get("mode") == "save":
            with rerun_log.recording(rerun, path=parts_dir / "run.rrd", blueprint=bp, name="pt batch") as head:
                rerun_log.log_summary(head, rows, _TABLE_COLUMNS)
            rrd = str(rerun_log.merge_recordings(sorted(parts_dir.glob("*.rrd")), rerun["path"]))
            shutil.rmtree(parts_dir, ignore_errors=True)
        else:
            rerun_log.log_summary(run_rec, rows, _TABLE_COLUMNS)
            run_rec.send_blueprint(bp)
            open_recordings.close()
    failed = [r for r in rows if r.get("status") != "ok"]
    return {"summary": str(summary), "rows": rows, "outputs": [r["output"] for r in rows if r.get("output")],
            "rerun": rrd, "failed": [r["pair"] for r in failed]}


_TABLE_COLUMNS = ["pair", "status", "n_keypoints", "keypoint_rmse", "det_positive_fraction", "position_std_max",
                  "velocity_var_mean", "cache_hit", "replay_success"]
