"""The scenes a learned policy is trained and evaluated in: their keypoints, and the held-out seeds.

Keypoints. A generated episode's scene is its seed's draw from the task's scene distribution
(``ptcore.generate.scene_params``); its keypoints are extracted as ``pt generate`` extracts them (the
scene rendered by the task camera, the task's extractor on that image and depth; never the
simulator's ground truth) and paired with the source demonstration's, so that every scene gives the
same K points in the same order. They are cached in one JSON file (seed -> points) beside the
datasets, since a render and an extraction cost ~0.3 s.

Held-out seeds. Generation draws attempt i of a run seeded S from ``SeedSequence([S, i])``
(:func:`ptcore.generate.scene_seed`); evaluation scene i draws from ``SeedSequence([S, i, EVAL_WORD])``,
another entropy, and :func:`eval_seeds` then drops every seed that a training dataset holds (a
32-bit collision), so that the evaluation scenes and the generation scenes are disjoint by
construction, not by chance.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ptcore import tasks
from ptcore.generate import scene_params
from ptcore.generate.episode import scene_episode, tag_sizes  # the generator's own scene rendering
from ptcore.io import atomic_write_text
from ptcore.pipeline import stages
from ptcore.pipeline.config import PipelineConfig
from ptcore.pipeline.runner import ingest_cached

__all__ = ["EVAL_WORD", "eval_seeds", "SceneKeypoints", "SOURCE_KEY"]

EVAL_WORD = 0x6576616C  # "eval": the third word of an evaluation scene's SeedSequence
SOURCE_KEY = "source"  # the keypoint cache's key of the source demonstration's own scene


def eval_seeds(seed: int, n: int, exclude=()) -> list[int]:
    """``n`` evaluation scene seeds of a run seeded ``seed`` (module docstring), none in ``exclude``."""
    taken = {int(s) for s in exclude}
    out, i = [], 0
    while len(out) < n:
        s = int(np.random.SeedSequence([int(seed) & 0xFFFFFFFF, i, EVAL_WORD]).generate_state(1)[0])
        if s not in taken and s not in out:
            out.append(s)
        i += 1
    return out


@dataclass
class SceneKeypoints:
    """Keypoints of ``task``'s scenes, paired with the source demonstration ``demo`` (a path), cached in
    ``cache`` (a JSON file; None: not cached)."""

    task: str
    demo: str
    cache: Path | None = None

    def __post_init__(self):
        self._task = tasks.resolve(self.task)
        self._config = PipelineConfig.from_json({}).for_task(self._task)
        self._demo = ingest_cached(self.demo, self._config.keypoints, self._config.keypoint_options, task=self.task)
        self._memo: dict[str, list] = {}
        if self.cache is not None and Path(self.cache).is_file():
            self._memo = json.loads(Path(self.cache).read_text())["keypoints"]
        self._dirty = False

    @property
    def source(self) -> np.ndarray:
        """The source demonstration's own keypoints (K, 3), as extracted from its recording."""
        if SOURCE_KEY not in self._memo:
            paired = stages.pair(self._demo, self._demo, self._config)
            self._memo[SOURCE_KEY] = np.asarray(paired.source.points, float).tolist()
            self._dirty = True
        return np.asarray(self._memo[SOURCE_KEY])

    def params(self, seed: int) -> dict:
        return scene_params(self._task, int(seed))

    def of_seed(self, seed: int) -> np.ndarray:
        """The target keypoints (K, 3) of scene ``seed``, in the source's order; ValueError when the
        scene's keypoints cannot be extracted or paired (a tag out of view)."""
        key = str(int(seed))
        if key not in self._memo:
            scene = scene_episode(self._task, self.params(seed), tag_sizes(self._demo.episode))
            s = stages.keypoints(scene, self._config, self._task)
            paired = stages.pair(self._demo, s, self._config)
            pts = np.asarray(paired.target.points, float)
            if pts.shape != self.source.shape:
                raise ValueError(f"scene {seed}: {len(pts)} keypoints paired, the source has {len(self.source)}")
            self._memo[key] = pts.tolist()
            self._dirty = True
        return np.asarray(self._memo[key])

    def of_key(self, key: str) -> np.ndarray:
        return self.source if key == SOURCE_KEY else self.of_seed(int(key))

    def save(self) -> None:
        if self.cache is not None and self._dirty:
            body = {"task": self.task, "demo": str(self.demo), "keypoints": self._memo}
            atomic_write_text(self.cache, json.dumps(body))
            self._dirty = False
