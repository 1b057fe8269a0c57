"""Dataset size 1: the source demonstration alone, replayed in its own scene and recorded.

The source demonstration holds labels, not what a learner observes (the measured robot state under
the controller). :func:`record_source` fits the GP policy on the untransported demonstration,
replays it in the demonstration's own scene (``metadata["scene_params"]``) with the recorder
``pt generate`` uses (``ptcore.sim.observation.ObservationRecorder``, no cameras) and writes that one
episode with the dataset writers (``ptcore.datasets.open_writers``, robomimic): the learner reads it
back through h5py like every generated dataset.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore import tasks
from ptcore.datasets import RecordedEpisode, existing_episodes, open_writers
from ptcore.episodes import read_episode
from ptcore.pipeline import stages
from ptcore.pipeline.config import PipelineConfig
from ptcore.policy import GPPolicy

__all__ = ["record_source"]


def record_source(demo, out, task: str | None = None, rate: float = 20.0, cameras=(), size: int = 84) -> Path:
    """Write the replayed source demonstration ``demo`` (a path) as a one-episode dataset under ``out``
    (robomimic only; with the RGB frames of ``cameras`` at ``size`` px, as ``pt generate --cameras``);
    kept when ``out`` already holds it. Returns the robomimic file."""
    from ptcore.sim.observation import ObservationRecorder
    from ptcore.sim.replay import replay, task_model

    out = Path(out)
    target = out / "robomimic" / "dataset.hdf5"
    if target.is_file() and any(e.success for e in existing_episodes(out)):
        return target
    ep = read_episode(demo)
    t = tasks.resolve(task or ep.task)
    params = ep.metadata.get("scene_params")
    if not isinstance(params, dict):
        raise ValueError(f"{demo}: metadata has no scene_params (the source scene cannot be rebuilt)")
    config = PipelineConfig.from_json({}).for_task(t)
    policy = GPPolicy(**config.policy_options).fit_episode(ep)
    sim = t.simulator.scene
    model, data, robot = task_model(sim, params)
    options = dict(config.replay_options)
    options.pop("record_rate", None)
    duration = options.get("duration") or (1.3 * policy.duration_ + 1.0)
    recorder = ObservationRecorder(
        model,
        data,
        robot,
        cameras=tuple(cameras),
        size=size,
        depth=False,
        capacity=int(np.ceil(duration * rate)) + 1,
        tail=1.0,
    )
    try:
        res = replay(
            policy, sim, params, model_data=(model, data, robot), record_rate=rate, observer=recorder, **options
        )
    finally:
        recorder.close()
    if not res.success:
        raise ValueError(f"{demo}: the source demonstration fails in its own scene; nothing to learn from")
    episode = RecordedEpisode(
        task=t.name,
        index=0,
        seed=0,
        source=str(demo),
        success=True,
        failure_reason=None,
        fps=rate,
        metrics=stages.replay_metrics_row(res),
        env_args={
            "env_name": f"pt-{sim}",
            "type": "ptcore.sim",
            "env_kwargs": {"task": t.name, "scene": sim, "scene_params": params, "rate_hz": rate, "method": "none"},
        },
        **recorder.arrays(),
    )
    with open_writers(out, formats=("robomimic",), fps=rate) as writers:
        writers.add_episode(episode)
    return target
