"""The pipeline's configuration: one JSON-serialisable :class:`PipelineConfig` holding the typed
sections of :mod:`ptcore.configs`, the task and the recording profile."""

from __future__ import annotations

import hashlib
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

from ptcore.configs import (
    KEYPOINT_METHODS,
    MAP_METHODS,
    SECTIONS,
    KeypointConfig,
    MapConfig,
    PolicyConfig,
    ReplayConfig,
    check_options,
    known_keys,
    option_schema,
)
from ptcore.episodes import OUTPUT_FORMATS
from ptcore.episodes.ros2 import ROS2_STORAGES
from ptcore.io import jsonable

__all__ = [
    "PipelineConfig",
    "KEYPOINT_METHODS",
    "MAP_METHODS",
    "SECTIONS",
    "KeypointConfig",
    "MapConfig",
    "PolicyConfig",
    "ReplayConfig",
    "check_options",
    "option_schema",
]


@dataclass
class PipelineConfig:
    """What one generalisation does; JSON-serialisable (it travels as a Prefect parameter).

    task:             None (the episodes' own task), a built-in task name, a task file path, or a
                      task's table (:meth:`ptcore.tasks.Task.to_json`): defaults under the options below
    profile:          path of a recording-profile TOML handed to ``read_episode(path, profile=...)``
    output_format:    ``"mcap"`` (the project's JSON layout) or ``"ros2"`` (a rosbag2 folder of standard
                      ROS 2 messages on the profile's topics, for ``ros2 bag play``)
    output_storage:   the rosbag2 storage of ``"ros2"`` output: ``"mcap"`` or ``"sqlite3"`` (Humble's default)
    keypoints, keypoint_options:  :class:`KeypointConfig`
    method, scale, rotation, seed, map_options:  :class:`MapConfig` (None: the task's, else gp / no scale / rotation)
    replay:           refit a policy on the transported labels and replay it in MuJoCo
    policy_options:   :class:`PolicyConfig`; replay_options: :class:`ReplayConfig`

    Options given here win over the task's; the task's map options apply when ``method`` is the
    task's own map method (they are that method's options).
    """

    keypoints: str = "auto"
    keypoint_options: dict = field(default_factory=dict)
    method: str | None = None
    scale: bool | None = None
    rotation: bool | str | None = None
    seed: int = 0
    map_options: dict = field(default_factory=dict)
    replay: bool = False
    policy_options: dict = field(default_factory=dict)
    replay_options: dict = field(default_factory=dict)
    task: str | dict | None = None
    profile: str | None = None
    output_format: str = "mcap"
    output_storage: str = "mcap"

    def __post_init__(self):
        if self.output_format not in OUTPUT_FORMATS:
            raise ValueError(f"--output-format: {self.output_format!r} is not one of {', '.join(OUTPUT_FORMATS)}")
        if self.output_storage not in ROS2_STORAGES:
            raise ValueError(f"--storage: {self.output_storage!r} is not one of {', '.join(ROS2_STORAGES)}")
        if self.output_storage != "mcap" and self.output_format != "ros2":
            raise ValueError(
                f"--storage {self.output_storage}: the storage of a rosbag2 output; give it with --output-format ros2"
            )
        self.keypoint_config()
        self.map_cfg()
        PolicyConfig(self.policy_options)
        if self.replay_options:
            ReplayConfig(self.replay_options)
        if self.profile is not None and not Path(self.profile).is_file():
            raise ValueError(f"--profile: {self.profile}: no such recording-profile file")

    # typed views
    def keypoint_config(self) -> KeypointConfig:
        return KeypointConfig(self.keypoints, dict(self.keypoint_options))

    def map_cfg(self) -> MapConfig:
        return MapConfig(
            self.method or "gp",
            bool(self.scale) if self.scale is not None else False,
            self.rotation if self.rotation is not None else True,
            int(self.seed),
            dict(self.map_options),
        )

    def map_config(self) -> dict:
        """The part of the configuration that determines the fitted map (goes into the cache key)."""
        return self.map_cfg().to_key()

    def profile_hash(self) -> str | None:
        """SHA-256 of the recording profile's bytes (it changes what is read: part of the cache key)."""
        return None if self.profile is None else hashlib.sha256(Path(self.profile).read_bytes()).hexdigest()

    def for_task(self, task) -> PipelineConfig:
        """This configuration with ``task``'s map, policy and replay defaults (a :class:`ptcore.tasks.Task`)
        under its own options; the task's keypoint recipe is applied per episode (:mod:`ptcore.pipeline.keypoints`)."""
        mc = task.map
        method = self.method or mc.method
        map_opts = {**mc.options, **self.map_options} if method == mc.method else dict(self.map_options)
        return replace(
            self,
            method=method,
            map_options=map_opts,
            scale=mc.scale if self.scale is None else self.scale,
            rotation=mc.rotation if self.rotation is None else self.rotation,
            policy_options={**task.policy.options, **self.policy_options},
            replay_options={**task.replay.options, **self.replay_options},
        )

    def to_json(self) -> dict:
        return jsonable(asdict(self))

    @classmethod
    def from_json(cls, data: dict | None) -> PipelineConfig:
        if isinstance(data, PipelineConfig):
            return data
        return cls(**known_keys(cls, dict(data or {}), "config"))
