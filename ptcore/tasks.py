"""Per-task defaults of the pipeline, in one place for `pt replay`, `pt generalize`, `pt batch`
and `pt demo`. Explicit options given by the user always win over these.

- map options: the tag tasks start the GP lengthscale search at 10 cm (the authors' kernels for
  reshelving and dressing: RBF(0.1)); cleaning uses the default search. Dressing bounds the
  lengthscales below at 15 cm (the arm's tags are 10-24 cm apart): its segment keypoints are
  interpolations 5 cm apart, not observations, and the default bound (the median keypoint
  spacing) lets the map bend within a segment (the replay at the 100-degree elbow then fails).
- policy options: the cleaning zig-zag is dense (strokes 5 cm apart), where a nearly noise-free
  GP policy swings 2 cm off the labels; more noise and a shorter phase scale keep it on them.
- keypoints: see :data:`ptcore.keypoints.TASK_DEFAULTS`.
"""

from __future__ import annotations

MAP_OPTIONS: dict[str, dict] = {
    "reshelving": {"lengthscale": 0.1},
    "dressing": {"lengthscale": 0.1, "min_lengthscale": 0.15},
    "cleaning": {},
}

POLICY_OPTIONS: dict[str, dict] = {
    "cleaning": {"noise": 0.03, "phase_length_scale": 0.02},
}


def map_options(task: str, explicit: dict | None = None) -> dict:
    return {**MAP_OPTIONS.get(task, {}), **(explicit or {})}


def policy_options(task: str, explicit: dict | None = None) -> dict:
    return {**POLICY_OPTIONS.get(task, {}), **(explicit or {})}
