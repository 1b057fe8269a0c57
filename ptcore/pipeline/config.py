"""The pipeline's configuration: one JSON-serialisable :class:`PipelineConfig` holding the task's
typed sections (:mod:`ptcore.configs`: keypoints, map, policy, replay), the task and the
recording profile."""

from __future__ import annotations

import hashlib
from dataclasses import dataclass, field, replace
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
from ptcore.sim.moving import check_scene_motion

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

#: the flat keyword arguments (and JSON keys) of the earlier, flat PipelineConfig: still accepted,
#: each one field of a section (``keypoints`` and ``replay`` also take a method name / a bool)
FLAT_KEYS = (
    "keypoint_options",
    "method",
    "scale",
    "rotation",
    "seed",
    "map_options",
    "policy_options",
    "replay_options",
)


def _section(cls, value, where: str):
    """A section from itself, its JSON table, or None (the default)."""
    if value is None:
        return cls() if cls is not MapConfig else MapConfig(None, None, None)
    if isinstance(value, cls):
        return replace(value)
    if isinstance(value, dict):
        value = known_keys(cls, dict(value), f"config: {where}")
        if cls is MapConfig:  # what the table leaves out is the task's
            value = {"method": None, "scale": None, "rotation": None, **value}
        return cls(**value)
    raise ValueError(f"config: {where}: expected a table, got {value!r}")


@dataclass(init=False)
class PipelineConfig:
    """What one generalisation does; JSON-serialisable (it travels as a Prefect parameter).

    keypoints:  :class:`KeypointConfig` (or its method's name): how keypoints are taken
    map:        :class:`MapConfig`; ``method`` / ``scale`` / ``rotation`` None: the task's (else gp,
                no scale, rotation)
    policy:     :class:`PolicyConfig`: the refit's GPPolicy options
    replay:     :class:`ReplayConfig` (or a bool, its ``enabled``): refit a policy on the transported
                labels and replay it in MuJoCo, with these replay() options
    task:       None (the episodes' own task), a built-in task name, a task file path, or a
                task's table (:meth:`ptcore.tasks.Task.to_json`): defaults under the sections above
    profile:    path of a recording-profile TOML handed to ``read_episode(path, profile=...)``
    output_format:  ``"mcap"`` (the project's JSON layout) or ``"ros2"`` (a rosbag2 folder of standard
                ROS 2 messages on the profile's topics, for ``ros2 bag play``)
    output_storage: the rosbag2 storage of ``"ros2"`` output: ``"mcap"`` or ``"sqlite3"`` (Humble's default)

    The earlier flat keywords (``keypoint_options``, ``method``, ``scale``, ``rotation``, ``seed``,
    ``map_options``, ``policy_options``, ``replay_options``) are accepted and read as the section
    fields they name. Options given here win over the task's (:meth:`for_task`).
    """

    keypoints: KeypointConfig = field(default_factory=KeypointConfig)
    map: MapConfig = field(default_factory=lambda: MapConfig(None, None, None))
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    task: str | dict | None = None
    profile: str | None = None
    output_format: str = "mcap"
    output_storage: str = "mcap"

    def __init__(
        self,
        keypoints: KeypointConfig | dict | str = "auto",
        keypoint_options: dict | None = None,
        method: str | None = None,
        scale: bool | None = None,
        rotation: bool | str | None = None,
        seed: int | None = None,
        map_options: dict | None = None,
        replay: ReplayConfig | dict | bool | None = None,
        policy_options: dict | None = None,
        replay_options: dict | None = None,
        task: str | dict | None = None,
        profile: str | None = None,
        output_format: str = "mcap",
        output_storage: str = "mcap",
        *,
        map: MapConfig | dict | None = None,
        policy: PolicyConfig | dict | None = None,
    ):
        kp = _section(KeypointConfig, {"method": keypoints} if isinstance(keypoints, str) else keypoints, "keypoints")
        if keypoint_options:
            kp = KeypointConfig(kp.method, {**kp.options, **keypoint_options})
        mp = _section(MapConfig, map, "map")
        given = {"method": method, "scale": scale, "rotation": rotation, "seed": seed}
        given = {k: v for k, v in given.items() if v is not None}
        if given or map_options:
            mp = MapConfig(**{**mp.__dict__, **given, "options": {**mp.options, **(map_options or {})}})
        po = _section(PolicyConfig, policy, "policy")
        if policy_options:
            po = PolicyConfig({**po.options, **policy_options})
        rp = _section(ReplayConfig, {"enabled": replay} if isinstance(replay, bool) else replay, "replay")
        if replay_options:
            rp = ReplayConfig({**rp.options, **replay_options}, rp.enabled)
        self.keypoints, self.map, self.policy, self.replay = kp, mp, po, rp
        self.task, self.profile = task, profile
        self.output_format, self.output_storage = output_format, output_storage
        self._check()

    def _check(self):
        if self.output_format not in OUTPUT_FORMATS:
            raise ValueError(f"--output-format: {self.output_format!r} is not one of {', '.join(OUTPUT_FORMATS)}")
        if self.output_storage not in ROS2_STORAGES:
            raise ValueError(f"--storage: {self.output_storage!r} is not one of {', '.join(ROS2_STORAGES)}")
        if self.output_storage != "mcap" and self.output_format != "ros2":
            raise ValueError(
                f"--storage {self.output_storage}: the storage of a rosbag2 output; give it with --output-format ros2"
            )
        motion = self.replay.options.get("scene_motion")
        if motion:
            try:
                check_scene_motion(motion)
            except ValueError as exc:
                raise ValueError(f"--replay.{exc}") from None
        if self.profile is not None and not Path(self.profile).is_file():
            raise ValueError(f"--profile: {self.profile}: no such recording-profile file")

    # the earlier flat names, read from the sections
    @property
    def keypoint_method(self) -> str:
        return self.keypoints.method

    @property
    def keypoint_options(self) -> dict:
        return self.keypoints.options

    @property
    def method(self) -> str | None:
        return self.map.method

    @property
    def scale(self) -> bool | None:
        return self.map.scale

    @property
    def rotation(self) -> bool | str | None:
        return self.map.rotation

    @property
    def seed(self) -> int:
        return self.map.seed

    @property
    def map_options(self) -> dict:
        return self.map.options

    @property
    def policy_options(self) -> dict:
        return self.policy.options

    @property
    def replay_options(self) -> dict:
        return self.replay.options

    @property
    def replays(self) -> bool:
        """Whether the policy is refitted and replayed (``replay.enabled``)."""
        return bool(self.replay.enabled)

    # deprecated views (the sections are the configuration now)
    def keypoint_config(self) -> KeypointConfig:
        """Deprecated: :attr:`keypoints`."""
        return self.keypoints

    def map_cfg(self) -> MapConfig:
        """Deprecated: :attr:`map` with what is left to the task resolved (:meth:`MapConfig.resolved`)."""
        return self.map.resolved()

    def map_config(self) -> dict:
        """The part of the configuration that determines the fitted map (goes into the cache key)."""
        return self.map.to_key()

    def profile_hash(self) -> str | None:
        """SHA-256 of the recording profile's bytes (it changes what is read: part of the cache key)."""
        return None if self.profile is None else hashlib.sha256(Path(self.profile).read_bytes()).hexdigest()

    def for_task(self, task) -> PipelineConfig:
        """This configuration with ``task``'s map, policy and replay defaults (a :class:`ptcore.tasks.Task`)
        under its own options; the task's keypoint recipe is applied per episode (:mod:`ptcore.pipeline.keypoints`)."""
        return replace(
            self,
            map=self.map.over(task.map),
            policy=self.policy.over(task.policy),
            replay=self.replay.over(task.replay),
        )

    def to_json(self) -> dict:
        """The sections as tables (the keys of a task file), plus task, profile and the output's format."""
        return jsonable(
            {
                "keypoints": self.keypoints.to_json(),
                "map": self.map.to_json(),
                "policy": self.policy.to_json(),
                "replay": self.replay.to_json(),
                "task": self.task,
                "profile": self.profile,
                "output_format": self.output_format,
                "output_storage": self.output_storage,
            }
        )

    @classmethod
    def from_json(cls, data: dict | None) -> PipelineConfig:
        """From :meth:`to_json`'s table; the earlier flat keys (:data:`FLAT_KEYS`, ``keypoints`` as a
        method name, ``replay`` as a bool) are accepted too and go over the sections' fields."""
        if isinstance(data, PipelineConfig):
            return data
        data = dict(data or {})
        known_keys(cls, data, "config", also=FLAT_KEYS)
        return cls(**data)
