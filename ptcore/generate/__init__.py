"""``pt generate``: training data from a few demonstrations (docs/generate.md).

    run.py      GenerateSpec, plan (every check before any work), generate (resume, writers, statistics)
    episode.py  attempt(job): scene seed -> drawn scene -> render -> keypoints -> transport -> gate -> replay
                with recording -> a ptcore.datasets.RecordedEpisode

The scene distribution and the gate's defaults are the task's (``Task.generate``,
:mod:`ptcore.tasks.generate`); the recorder is :mod:`ptcore.sim.observation`; the writers are
:mod:`ptcore.datasets`; the Prefect flow is ``flows/generate.py``.
"""

from ptcore.generate.episode import attempt, failure_reason, gate_decision, gate_values, scene_params
from ptcore.generate.run import GenerateSpec, generate, plan, scene_seed, statistics

__all__ = [
    "GenerateSpec",
    "generate",
    "plan",
    "scene_seed",
    "statistics",
    "attempt",
    "scene_params",
    "gate_values",
    "gate_decision",
    "failure_reason",
]
