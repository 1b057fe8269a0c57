"""One generalisation, without any orchestrator: demonstration + scene -> transported episode -> replay -> metrics.

Read in this order:

    config.py    PipelineConfig: what one generalisation does (typed sections: ptcore.configs)
    stages.py    the stages as functions on typed values: ingest, keypoints, pair, fit, transport, refit, replay
    runner.py    run(PairSpec, hooks): the one place they are sequenced; generalize(), run_pair()
    keypoints.py which keypoints an episode gives (method resolution, recorded / given, pairing)
    cache.py     MapCache: fitted maps and replays by content hash, on a store.py backend
    library.py   generalize_library: a library of demonstrations for one scene (rank, best or fused)
    batch.py     plan_pairs: the pairs a folder holds; summary.py: the CSV of a batch

Task-specific defaults come from :mod:`ptcore.tasks`; :mod:`flows` wraps the stages in Prefect
task runs through a hook; :mod:`ptcore.viz.rerun_log` logs them through another.
"""

from ptcore.pipeline.batch import episode_role, find_episodes, output_path, pair_name, plan_pairs
from ptcore.pipeline.cache import MapCache, cache_key, content_key
from ptcore.pipeline.config import KEYPOINT_METHODS, PipelineConfig
from ptcore.pipeline.keypoints import extract_keypoints, pair_keypoints, recorded_keypoints, resolve_keypoint_method
from ptcore.pipeline.library import LibraryResult, generalize_library
from ptcore.pipeline.runner import (
    STAGES,
    Hooks,
    PairResult,
    PairSpec,
    fit_pair,
    generalize,
    ingest,
    ingest_cached,
    no_simulator_note,
    replay_episode,
    run,
    run_pair,
    transport_pair,
)
from ptcore.pipeline.stages import Fitted, Ingested, Paired, Transported, transport_episode, transport_metrics
from ptcore.pipeline.summary import SUMMARY_COLUMNS, failure_row, read_summary, replay_row, write_summary

__all__ = [
    "PipelineConfig",
    "Ingested",
    "Paired",
    "Fitted",
    "Transported",
    "PairResult",
    "PairSpec",
    "Hooks",
    "STAGES",
    "MapCache",
    "cache_key",
    "content_key",
    "run",
    "ingest",
    "ingest_cached",
    "extract_keypoints",
    "pair_keypoints",
    "recorded_keypoints",
    "resolve_keypoint_method",
    "transport_episode",
    "transport_metrics",
    "replay_episode",
    "generalize",
    "run_pair",
    "fit_pair",
    "transport_pair",
    "pair_name",
    "output_path",
    "plan_pairs",
    "find_episodes",
    "episode_role",
    "write_summary",
    "read_summary",
    "replay_row",
    "failure_row",
    "SUMMARY_COLUMNS",
    "KEYPOINT_METHODS",
    "no_simulator_note",
    "generalize_library",
    "LibraryResult",
]
