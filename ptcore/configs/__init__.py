"""The typed sections of a generalisation (keypoints, map, policy, replay) and of ``pt generate``
(:mod:`ptcore.configs.generate`: the scene distribution and gate), and their checks.

A :class:`ptcore.tasks.Task` holds one of each (its defaults), and so does a
:class:`ptcore.pipeline.PipelineConfig` (what the user asked for, over the task's). The same
sections, with the same keys, are a task file's tables (``[map]``, ``[map.options]``), the
command line's ``--map.KEY VALUE`` flags and the ``config`` parameter of the Prefect flows.

Every option is validated once, before any file is read or any map is fitted, against the
declared fields of :mod:`ptcore.configs.options` (the map method's, the policy's, the replay's)
or of the extractor's config dataclass: an unknown key or a value of the wrong type is a
one-line ValueError naming the option as the command line spells it (``--map.lengthscale``,
``--policy.noise``, ``-K tag_size`` is ``--keypoint.tag_size``).
"""

from __future__ import annotations

from dataclasses import dataclass, field

from ptcore.configs.checks import check_options, declared_fields, known_keys, option_schema
from ptcore.configs.generate import GenerateConfig, SceneDistribution
from ptcore.configs.options import MAP_OPTIONS, PolicyOptions, ReplayOptions
from ptcore.io import jsonable
from ptcore.keypoints import METHODS as EXTRACTORS
from ptcore.maps import METHODS as RESIDUAL_MAPS

__all__ = [
    "KEYPOINT_METHODS",
    "MAP_METHODS",
    "KeypointConfig",
    "MapConfig",
    "PolicyConfig",
    "ReplayConfig",
    "GenerateConfig",
    "SceneDistribution",
    "option_schema",
    "check_options",
    "declared_fields",
    "known_keys",
    "SECTIONS",
]

# "recorded": the episode's /scene/keypoints; "given": those, else the simulator's ground truth
# (see ptcore.pipeline.keypoints)
KEYPOINT_METHODS = ("auto", *sorted(EXTRACTORS), "given", "recorded")
MAP_METHODS = ("affine", "gp", "svgp", "lwt", "enn")  # what --help lists; any registered residual map is accepted


@dataclass(frozen=True)
class _RecordedOptions:
    index: int | None = 0  # which /scene/keypoints message (None: every one)


def _keypoint_fields(method: str) -> dict:
    if method in ("given", "recorded"):
        return declared_fields(_RecordedOptions)
    if method == "auto":  # resolved per episode: any extractor's option
        out = {}
        for m in sorted(EXTRACTORS):
            out.update(declared_fields(EXTRACTORS[m]))
        return {**out, **declared_fields(_RecordedOptions)}
    return declared_fields(EXTRACTORS[method])


@dataclass
class KeypointConfig:
    """How keypoints are taken: ``method`` (see :data:`KEYPOINT_METHODS`) and its extractor's options."""

    method: str = "auto"
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.method not in KEYPOINT_METHODS:
            raise ValueError(f"--keypoints: {self.method!r} is not one of {', '.join(KEYPOINT_METHODS)}")
        check_options("keypoint", self.options, _keypoint_fields(self.method), "--keypoint.")

    @staticmethod
    def schema(method: str) -> dict:
        """The declared options of ``method``: name -> (annotation, default)."""
        return _keypoint_fields(method)

    def to_json(self) -> dict:
        return {"method": self.method, "options": jsonable(self.options)}


def _map_fields(method: str) -> dict:
    if method != "affine" and method not in RESIDUAL_MAPS:
        raise ValueError(
            f"method: unknown transport method {method!r}; choose 'affine' or one of {sorted(RESIDUAL_MAPS)}"
        )
    return declared_fields(MAP_OPTIONS.get(method))


@dataclass
class MapConfig:
    """The transport map: :class:`~ptcore.PolicyTransport` arguments; ``options`` go to the residual map.

    In a :class:`ptcore.pipeline.PipelineConfig`, ``method``, ``scale`` and ``rotation`` may be None:
    the task's (else gp, no scale, rotation)."""

    method: str | None = "gp"
    scale: bool | None = False
    rotation: bool | str | None = True  # True, False or "auto" (chosen by what the keypoints determine)
    seed: int = 0
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        if not (self.rotation is None or isinstance(self.rotation, bool) or self.rotation == "auto"):
            raise ValueError(f'--map.rotation: expected true, false or "auto", got {self.rotation!r}')
        if self.scale is not None and not isinstance(self.scale, bool):
            raise ValueError(f"--map.scale: expected true or false, got {self.scale!r}")
        if isinstance(self.seed, bool) or not isinstance(self.seed, int):
            raise ValueError(f"--seed: expected an integer, got {self.seed!r}")
        check_options("map", self.options, _map_fields(self.method or "gp"), "--map.")

    @staticmethod
    def schema(method: str) -> dict:
        """The declared options of ``method``: name -> (annotation, default)."""
        return _map_fields(method)

    def resolved(self) -> MapConfig:
        """This map with what is left to the task filled with the defaults (gp, no scale, rotation)."""
        return MapConfig(
            self.method or "gp",
            False if self.scale is None else bool(self.scale),
            True if self.rotation is None else self.rotation,
            int(self.seed),
            dict(self.options),
        )

    def over(self, task_map: MapConfig) -> MapConfig:
        """These settings over ``task_map``'s (a task's defaults); the task's options apply when the
        method is the task's own (they are that method's options)."""
        method = self.method or task_map.method
        options = {**task_map.options, **self.options} if method == task_map.method else dict(self.options)
        return MapConfig(
            method,
            task_map.scale if self.scale is None else self.scale,
            task_map.rotation if self.rotation is None else self.rotation,
            int(self.seed),
            options,
        )

    def to_key(self) -> dict:
        """The part that determines the fitted map (goes into the cache key)."""
        r = self.resolved()
        return {
            "method": r.method,
            "scale": bool(r.scale),
            "rotation": r.rotation if r.rotation == "auto" else bool(r.rotation),
            "seed": int(r.seed),
            "options": jsonable(r.options),
        }

    def to_json(self) -> dict:
        return {
            "method": self.method,
            "scale": self.scale,
            "rotation": self.rotation,
            "seed": self.seed,
            "options": jsonable(self.options),
        }


@dataclass
class PolicyConfig:
    """:class:`~ptcore.policy.GPPolicy` options for the refit on the transported labels
    (:class:`ptcore.configs.options.PolicyOptions`)."""

    options: dict = field(default_factory=dict)

    def __post_init__(self):
        check_options("policy", self.options, PolicyOptions, "--policy.")

    def over(self, task_policy: PolicyConfig) -> PolicyConfig:
        return PolicyConfig({**task_policy.options, **self.options})

    def to_json(self) -> dict:
        return {"options": jsonable(self.options)}


@dataclass
class ReplayConfig:
    """Whether and how the policy is replayed: ``enabled`` (``--replay``; None: the task's, else no)
    and :func:`ptcore.sim.replay.replay` options (:class:`ptcore.configs.options.ReplayOptions`:
    ``duration``, ``settle``, ``start_noise``, ...). A ``scene_motion`` table is checked by the
    pipeline's configuration (:mod:`ptcore.sim.moving` knows the bodies)."""

    options: dict = field(default_factory=dict)
    enabled: bool | None = None

    def __post_init__(self):
        if self.enabled is not None and not isinstance(self.enabled, bool):
            raise ValueError(f"--replay: expected true or false, got {self.enabled!r}")
        check_options("replay", self.options, ReplayOptions, "--replay.")
        d = self.options.get("duration")
        if d is not None and not d > 0:
            raise ValueError(f"--replay.duration: must be a positive number of seconds, got {d!r}")

    @staticmethod
    def schema() -> dict:
        """The declared options: name -> (annotation, default)."""
        return declared_fields(ReplayOptions)

    def over(self, task_replay: ReplayConfig) -> ReplayConfig:
        enabled = task_replay.enabled if self.enabled is None else self.enabled
        return ReplayConfig({**task_replay.options, **self.options}, bool(enabled))

    def to_json(self) -> dict:
        return {"options": jsonable(self.options), "enabled": self.enabled}


SECTIONS = {
    "keypoint": KeypointConfig,
    "map": MapConfig,
    "policy": PolicyConfig,
    "replay": ReplayConfig,
    "generate": GenerateConfig,
}
