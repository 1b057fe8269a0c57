"""The four typed configs of a generalisation (keypoints, map, policy, replay) and their checks.

Every option is validated once, before any file is read or any map is fitted: an unknown key or a
value of the wrong type is a one-line ValueError naming the option as the command line spells it
(``--map.lengthscale``, ``--policy.noise``, ``-K tag_size``). The schema of each section is the
signature of the thing it configures (the residual map class of ``MapConfig.method``,
:class:`~ptcore.policy.GPPolicy`, :func:`ptcore.sim.replay.replay`, the extractor's config
dataclass), so a new option of any of them is accepted without touching this module.
"""

from __future__ import annotations

import dataclasses
import inspect
from dataclasses import dataclass, field

import numpy as np

from ptcore.io import jsonable
from ptcore.keypoints import METHODS as EXTRACTORS
from ptcore.maps import residual_class
from ptcore.policy import GPPolicy

__all__ = [
    "KEYPOINT_METHODS",
    "MAP_METHODS",
    "KeypointConfig",
    "MapConfig",
    "PolicyConfig",
    "ReplayConfig",
    "option_schema",
    "check_options",
    "SECTIONS",
]

# "recorded": the episode's /scene/keypoints; "given": those, else the simulator's ground truth
# (see ptcore.pipeline.keypoints)
KEYPOINT_METHODS = ("auto", *sorted(EXTRACTORS), "given", "recorded")
MAP_METHODS = ("affine", "gp", "svgp", "lwt", "enn")  # what --help lists; a new residual map is accepted too

# replay() arguments the pipeline sets itself
_REPLAY_RESERVED = {"policy", "task", "scene_params", "spec", "model_data", "video", "seed", "observer"}


def option_schema(target, exclude=()) -> dict[str, inspect.Parameter]:
    """Keyword options of a callable, a class (its ``__init__``) or a dataclass, by name."""
    if dataclasses.is_dataclass(target):
        return {
            f.name: inspect.Parameter(
                f.name,
                inspect.Parameter.KEYWORD_ONLY,
                annotation=f.type,
                default=f.default if f.default is not dataclasses.MISSING else None,
            )
            for f in dataclasses.fields(target)
            if f.name not in exclude
        }
    fn = target.__init__ if inspect.isclass(target) else target
    own = {
        n: p
        for n, p in inspect.signature(fn).parameters.items()
        if n != "self" and n not in exclude and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    }
    # a class that hands its **options on (method="auto") takes the options of those it hands them to
    for other in getattr(target, "passes_options_to", ()):
        own = {**option_schema(other, exclude), **own}
    return own


def _type_error(flag: str, value, param: inspect.Parameter) -> str | None:
    """Why ``value`` does not fit ``param`` (by its default and annotation), or None."""
    ann = str(param.annotation) if param.annotation is not inspect.Parameter.empty else ""
    default = param.default
    number = isinstance(value, (int, float)) and not isinstance(value, bool)
    if isinstance(default, bool) or ann == "bool":
        return None if isinstance(value, bool) else f"expected true or false, got {value!r}"
    if isinstance(value, (list, tuple)) and ("list" in ann or "tuple" in ann):
        flat = list(np.ravel(np.array(value, dtype=object)))
        ok = (
            all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in flat)
            if ("float" in ann or "int" in ann)
            else True
        )
        return None if ok else f"expected a list of numbers, got {value!r}"
    if isinstance(default, (int, float)) or ann.startswith(("float", "int")):
        if "str" in ann and isinstance(value, str):
            return None
        if value is None and "None" in ann:
            return None
        if not number:
            return f"expected a number, got {value!r}"
        if (
            isinstance(default, int)
            and not isinstance(default, bool)
            and "float" not in ann
            and not float(value).is_integer()
        ):
            return f"expected an integer, got {value!r}"
        return None
    if isinstance(default, str) and ann in ("str", "") and not isinstance(value, str):
        return f"expected a string, got {value!r}"
    return None


def check_options(section: str, options: dict, schema: dict[str, inspect.Parameter], flag: str) -> dict:
    """``options`` if every key is in ``schema`` with a value of its type; else a one-line ValueError."""
    if not isinstance(options, dict):
        raise ValueError(f"{flag}: expected a table of options, got {options!r}")
    for key, value in options.items():
        name = f"{flag}{key}" if flag.endswith(".") else f"{flag} {key}"
        if key not in schema:
            raise ValueError(f"{name}: unknown {section} option (known: {', '.join(sorted(schema)) or 'none'})")
        why = _type_error(name, value, schema[key])
        if why:
            raise ValueError(f"{name}: {why}")
    return dict(options)


@dataclass
class KeypointConfig:
    """How keypoints are taken: ``method`` (see :data:`KEYPOINT_METHODS`) and its extractor's options."""

    method: str = "auto"
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.method not in KEYPOINT_METHODS:
            raise ValueError(f"--keypoints: {self.method!r} is not one of {', '.join(KEYPOINT_METHODS)}")
        check_options("keypoint", self.options, self.schema(self.method), "--keypoint.")

    @staticmethod
    def schema(method: str) -> dict:
        if method in ("given", "recorded"):
            return {
                "index": inspect.Parameter("index", inspect.Parameter.KEYWORD_ONLY, default=0, annotation="int | None")
            }
        if method == "auto":  # resolved per episode: any extractor's option
            out = {}
            for m in sorted(EXTRACTORS):
                out.update(option_schema(EXTRACTORS[m]))
            return {**out, **KeypointConfig.schema("given")}
        return option_schema(EXTRACTORS[method])


@dataclass
class MapConfig:
    """The transport map: :class:`~ptcore.PolicyTransport` arguments; ``options`` go to the residual map."""

    method: str = "gp"
    scale: bool = False
    rotation: bool | str = True  # True, False or "auto" (chosen by what the keypoints determine)
    seed: int = 0
    options: dict = field(default_factory=dict)

    def __post_init__(self):
        if not (isinstance(self.rotation, bool) or self.rotation == "auto"):
            raise ValueError(f'--map.rotation: expected true, false or "auto", got {self.rotation!r}')
        if self.method != "affine":
            residual_class(self.method)  # "method: unknown transport method ..." in one line
        check_options("map", self.options, self.schema(self.method), "--map.")

    @staticmethod
    def schema(method: str) -> dict:
        return {} if method == "affine" else option_schema(residual_class(method), exclude=("seed",))

    def to_key(self) -> dict:
        """The part that determines the fitted map (goes into the cache key)."""
        return {
            "method": self.method,
            "scale": bool(self.scale),
            "rotation": self.rotation if self.rotation == "auto" else bool(self.rotation),
            "seed": int(self.seed),
            "options": jsonable(self.options),
        }


@dataclass
class PolicyConfig:
    """:class:`~ptcore.policy.GPPolicy` options for the refit on the transported labels."""

    options: dict = field(default_factory=dict)

    def __post_init__(self):
        check_options("policy", self.options, option_schema(GPPolicy), "--policy.")


@dataclass
class ReplayConfig:
    """:func:`ptcore.sim.replay.replay` options (``duration``, ``settle``, ``start_noise``, ...)."""

    options: dict = field(default_factory=dict)

    def __post_init__(self):
        check_options("replay", self.options, self.schema(), "--replay.")
        d = self.options.get("duration")
        if d is not None and not d > 0:
            raise ValueError(f"--replay.duration: must be a positive number of seconds, got {d!r}")
        if self.options.get("scene_motion"):
            from ptcore.sim.moving import check_scene_motion

            try:
                check_scene_motion(self.options["scene_motion"])
            except ValueError as exc:
                raise ValueError(f"--replay.{exc}") from None

    @staticmethod
    def schema() -> dict:
        from ptcore.sim.replay import replay  # MuJoCo: deferred until an option needs checking

        return option_schema(replay, exclude=_REPLAY_RESERVED)


SECTIONS = {"keypoint": KeypointConfig, "map": MapConfig, "policy": PolicyConfig, "replay": ReplayConfig}


def known_keys(cls, data: dict, where: str) -> dict:
    """``data`` if its keys are fields of the dataclass ``cls``; else a one-line ValueError."""
    unknown = set(data) - {f.name for f in dataclasses.fields(cls)}
    if unknown:
        raise ValueError(
            f"{where}: unknown keys {sorted(unknown)} (known: {', '.join(f.name for f in dataclasses.fields(cls))})"
        )
    return data
