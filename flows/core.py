"""Prefect tasks over the stages of :mod:`ptcore.pipeline`, and the single-pair flows.

Tasks keep results in memory (no Prefect result persistence, no Prefect cache): the map cache is
ptcore's own content-hash cache (:class:`ptcore.pipeline.MapCache`), shared by every runner.
Input errors (ValueError, FileNotFoundError: corrupt file, missing topic, ...) are not retried;
anything else (a lost worker, a shared-cache hiccup) is retried once.
"""

from __future__ import annotations

from pathlib import Path

from prefect import flow, task
from prefect.cache_policies import NO_CACHE

from ptcore import pipeline


def _transient(task, task_run, state) -> bool:
    """Retry unless the failure is a deterministic input error."""
    try:
        state.result()
    except (ValueError, FileNotFoundError, FileExistsError):
        return False
    except Exception:
        return True
    return False


_TASK = dict(cache_policy=NO_CACHE, persist_result=False)


@task(name="ingest", task_run_name="ingest {path}", **_TASK)
def ingest_task(path: str, keypoints: str = "auto", options: dict | None = None) -> pipeline.Ingested:
    """Read + validate an episode and extract its keypoints."""
    return pipeline.ingest(path, keypoints, options)


@task(name="fit-map", retries=1, retry_condition_fn=_transient, **_TASK)
def fit_map_task(demo: pipeline.Ingested, scene: pipeline.Ingested, config: dict, cache_dir: str | None = ".pt-cache",
                 use_cache: bool = True) -> dict:
    """Pair the keypoints and fit the map, or load it from the content-hash cache."""
    cache = pipeline.MapCache(cache_dir) if cache_dir else None
    return pipeline.fit_pair(demo, scene, pipeline.PipelineConfig.from_json(config), cache, use_cache)


@task(name="transport", **_TASK)
def transport_task(demo: pipeline.Ingested, scene: pipeline.Ingested, fitted: dict, config: dict, output: str | None):
    """Push every label through the map; write the transported MCAP."""
    return pipeline.transport_pair(demo, scene, fitted, pipeline.PipelineConfig.from_json(config), output)


@task(name="replay", retries=1, retry_condition_fn=_transient, **_TASK)
def replay_task(episode, task_name: str, scene_params: dict | None, config: dict, cache_dir: str | None = ".pt-cache"):
    """Refit a policy on the transported labels and replay it in MuJoCo (cached)."""
    cfg = pipeline.PipelineConfig.from_json(config)
    cache = pipeline.MapCache(cache_dir) if cache_dir else None
    return pipeline.replay_episode(episode, task_name, scene_params, cfg.policy_options, cfg.replay_options, cache)


@task(name="generalize-pair", retries=1, retry_condition_fn=_transient, **_TASK)
def generalize_pair(demo: str, scene: str, output: str | None, config: dict, cache_dir: str | None,
                    rerun: dict | None = None, rerun_part: str | None = None, use_cache: bool = True) -> dict:
    """One batch item (all stages in one task, so a pair is the unit of concurrency): its summary row."""
    return pipeline.run_pair(demo, scene, output, config, cache_dir, rerun, rerun_part, use_cache)


@flow(name="pt-ingest")
def ingest_flow(path: str, keypoints: str = "auto", options: dict | None = None) -> dict:
    """Ingest one episode; returns its keypoints as JSON (+ role, task, label count)."""
    ing = ingest_task(path, keypoints, options)
    return {"path": str(path), "role": ing.episode.role, "task": ing.episode.task, "method": ing.method,
            "n_labels": len(ing.episode), "keypoints": ing.keypoints.to_json()}


@flow(name="pt-fit-map")
def fit_map_flow(demo: str, scene: str, config: dict | None = None, cache_dir: str = ".pt-cache") -> dict:
    """Fit (or fetch) the map of one pair; returns its cache entry."""
    cfg = pipeline.PipelineConfig.from_json(config)
    d = ingest_task.submit(demo, cfg.keypoints, cfg.keypoint_options)
    s = ingest_task.submit(scene, cfg.keypoints, cfg.keypoint_options)
    fitted = fit_map_task(d.result(), s.result(), cfg.to_json(), cache_dir)
    cache = pipeline.MapCache(cache_dir)
    return {"cache_key": fitted["cache_key"], "cache_hit": fitted["cache_hit"], "map": cache.map_path(fitted["cache_key"]),
            "keypoint_rmse": fitted["map"].keypoint_rmse}


@flow(name="pt-generalize")
def generalize(demo: str, scene: str, output: str | None = None, config: dict | None = None,
               cache_dir: str | None = ".pt-cache", rerun: dict | None = None, use_cache: bool = True) -> dict:
    """Demonstration + scene -> transported MCAP (+ replay) -> metrics, one task per stage.

    ``rerun``: a :class:`ptcore.viz.rerun_log.RerunSink` dict; every stage is logged as it ends.
    """
    import time

    cfg = pipeline.PipelineConfig.from_json(config)
    t0 = time.perf_counter()
    d_fut = ingest_task.submit(str(demo), cfg.keypoints, cfg.keypoint_options)
    s_fut = ingest_task.submit(str(scene), cfg.keypoints, cfg.keypoint_options)
    d, s = d_fut.result(), s_fut.result()
    cfg = cfg.for_task(d.episode.task)  # the task's defaults (ptcore.tasks), as pipeline.generalize does
    rec = logger = None
    if rerun:
        from ptcore.viz import rerun_log

        name = pipeline.pair_name(demo, scene)
        has = rerun_log.expected_has(d, s, cfg.replay)
        rec = rerun_log.open_recording(rerun, blueprint=rerun_log.run_blueprint([(name, has)], summary=False), name=name)
        logger = rerun_log.PairLogger(rec, name)
    try:
        if logger:
            logger.ingest("source", d)
            logger.ingest("target", s)
        fitted = fit_map_task(d, s, cfg.to_json(), cache_dir, use_cache)
        if logger:
            logger.fit(fitted["map"], fitted["source"], fitted["target"])
        ep, out, metrics = transport_task(d, s, fitted, cfg.to_json(), None if output is None else str(output))
        if logger:
            logger.transport(d.episode, ep, out, fitted["map"])
        if cfg.replay:
            rm, traj = replay_task(ep, d.episode.task, s.episode.metadata.get("scene_params"), cfg.to_json(),
                                   cache_dir if use_cache else None)
            metrics.update({f"replay_{k}": v for k, v in rm.items()})
            if logger:
                logger.replay(rm, traj)
        metrics["seconds"] = time.perf_counter() - t0
        if logger:
            logger.metrics(metrics)
    finally:
        if rec is not None:
            from ptcore.viz import rerun_log

            rerun_log.close_recording(rec)
    if rerun and rerun.get("mode") == "save":
        metrics["rerun"] = str(Path(rerun["path"]))
    return metrics
