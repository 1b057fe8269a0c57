"""The ``generate`` section: what ``pt generate`` draws for a simulated task (its scene distribution) and
its uncertainty gate, as data.

A :class:`SceneDistribution` is a table of ranges over the task scene's parameters
(``ptcore.sim.scenes`` ``scene_params``), each key a dotted path into them, a list index as a
number (``"box.position.0"``: the box's x), each value ``[low, high]`` drawn uniformly, or one
number (fixed). A scene is drawn with its own seed, so episode i of a run is the same scene
whatever else runs. In a task file::

    [generate]
    gate_std = 0.02                    # m: reject a pair whose transported position std passes it
    [generate.scenes]
    "box.position.0" = [0.40, 0.52]
    "box.yaw_deg" = [-30, 30]

A task file naming a built-in simulator takes that task's distribution and gate under its own keys.
The same keys are ``pt generate``'s ``--generate.KEY VALUE`` flags (``--generate.gate_std 0.03``,
``--generate.scenes '{"box.yaw_deg": [-10, 10]}'``) and the ``generate`` table of the flow's ``spec``
parameter (:class:`ptcore.generate.run.GenerateSpec`), over the task's.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SceneDistribution", "GenerateConfig", "GATES"]


def _number(v) -> bool:
    return isinstance(v, (int, float, np.integer, np.floating)) and not isinstance(v, bool)


@dataclass(frozen=True)
class SceneDistribution:
    """ranges: dotted scene-parameter path -> (low, high) (uniform) or a number (fixed). Validated on
    construction: a range whose low exceeds its high (empty) or that is not finite is a one-line
    ValueError naming the key."""

    ranges: dict = field(default_factory=dict)

    def __post_init__(self):
        if not isinstance(self.ranges, dict):
            raise ValueError(f"[generate.scenes]: expected a table of ranges, got {self.ranges!r}")
        clean = {}
        for key, r in self.ranges.items():
            where = f"[generate.scenes] {key!r}"
            if not isinstance(key, str) or not key or any(not p for p in key.split(".")):
                raise ValueError(f"{where}: expected a dotted scene-parameter path such as 'box.yaw_deg'")
            if _number(r):
                r = (float(r), float(r))
            if not (isinstance(r, (list, tuple)) and len(r) == 2 and all(_number(v) for v in r)):
                raise ValueError(f"{where}: expected [low, high] (two numbers) or one number, got {r!r}")
            lo, hi = float(r[0]), float(r[1])
            if not (math.isfinite(lo) and math.isfinite(hi)):
                raise ValueError(f"{where}: range [{lo:g}, {hi:g}] is not finite")
            if lo > hi:
                raise ValueError(f"{where}: empty range [{lo:g}, {hi:g}] (low > high)")
            clean[key] = (lo, hi)
        object.__setattr__(self, "ranges", clean)

    def check_against(self, defaults: dict, where: str = "[generate.scenes]") -> None:
        """Every key names a number of the scene's parameters (``defaults``: the resolved defaults)."""
        for key in self.ranges:
            _get(defaults, key, f"{where} {key!r}")

    def sample(self, seed: int, defaults: dict) -> dict:
        """The scene parameters of scene ``seed``: ``defaults`` (resolved, not changed) with every
        ranged key drawn uniformly, keys in sorted order from ``numpy.random.default_rng(seed)``."""
        params = copy.deepcopy(defaults)
        rng = np.random.default_rng(int(seed))
        for key in sorted(self.ranges):
            lo, hi = self.ranges[key]
            u = float(rng.random())  # drawn for a fixed key too: adding a range does not shift the others' draws
            _set(params, key, lo + (hi - lo) * u if hi > lo else lo)
        return params

    def points(self, params_list: list[dict]) -> tuple[list[str], np.ndarray]:
        """(keys, (S, K) array) of the ranged values of drawn scenes: the distribution as points."""
        keys = sorted(self.ranges)
        return keys, np.array([[float(_get(p, k, k)) for k in keys] for p in params_list], dtype=float).reshape(
            -1, len(keys)
        )

    def to_json(self) -> dict:
        return {k: [lo, hi] for k, (lo, hi) in self.ranges.items()}


def _walk(params, key: str, where: str):
    parts = key.split(".")
    node = params
    for p in parts[:-1]:
        node = _child(node, p, where)
    return node, parts[-1]


def _child(node, p: str, where: str):
    if isinstance(node, dict):
        if p not in node:
            raise ValueError(f"{where}: no scene parameter {p!r} (known: {', '.join(sorted(node))})")
        return node[p]
    if isinstance(node, list):
        try:
            return node[int(p)]
        except (ValueError, IndexError):
            raise ValueError(f"{where}: {p!r} is not an index of a list of {len(node)}") from None
    raise ValueError(f"{where}: {p!r} is below a number")


def _get(params, key: str, where: str):
    node, last = _walk(params, key, where)
    value = _child(node, last, where)
    if not _number(value):
        raise ValueError(f"{where}: the scene parameter is {value!r}, not a number")
    return value


def _set(params, key: str, value: float) -> None:
    node, last = _walk(params, key, key)
    if isinstance(node, list):
        node[int(last)] = value
    else:
        node[last] = value


GATES = ("gate_std", "gate_det_min", "gate_distance")


def _key(where: str, name: str) -> str:
    """A key as its surface spells it: ``--generate.gate_std`` on the command line, else ``[generate] gate_std``."""
    return f"{where}.{name}" if where.startswith("--") else f"{where} {name}"


def _check_gate(name: str, v, where: str) -> None:
    if v is not None and not (_number(v) and not math.isnan(float(v))):
        raise ValueError(f"{_key(where, name)}: expected a number or nothing, got {v!r}")
    if v is not None and name != "gate_det_min" and not float(v) > 0:
        raise ValueError(f"{_key(where, name)}: must be > 0 m, got {v!r}")


@dataclass(frozen=True)
class GenerateConfig:
    """The task's generation defaults (the ``[generate]`` section).

    scenes:         the :class:`SceneDistribution` new scenes are drawn from (empty: the task cannot generate)
    gate_std:       m; a pair whose largest transported position std (norm over axes, over the labels)
                    passes it is rejected before simulation (None: no std gate)
    gate_det_min:   a pair whose smallest det J over the labels is below it is rejected (a folded map;
                    None: no det gate)
    gate_distance:  m; a pair whose keypoints moved farther than this (largest |target - source|)
                    is rejected (None: no distance gate)
    """

    scenes: SceneDistribution = field(default_factory=SceneDistribution)
    gate_std: float | None = None
    gate_det_min: float | None = 0.0
    gate_distance: float | None = None

    def __post_init__(self):
        if isinstance(self.scenes, dict):
            object.__setattr__(self, "scenes", SceneDistribution(self.scenes))
        for name in GATES:
            _check_gate(name, getattr(self, name), "[generate]")

    def to_json(self) -> dict:
        out = {"scenes": self.scenes.to_json()}
        for name in GATES:
            if getattr(self, name) is not None:
                out[name] = float(getattr(self, name))
        return out

    @classmethod
    def from_json(
        cls, data: dict | None, base: GenerateConfig | None = None, where: str = "[generate]"
    ) -> GenerateConfig:
        """A section's table over ``base`` (its ranges key by key, its gates by name); a bad key or value
        is a one-line ValueError naming it as ``where`` spells it (``--generate``: the flag)."""
        if data is not None and not isinstance(data, dict):
            raise ValueError(f"{where}: expected a table, got {data!r}")
        data = dict(data or {})
        known = ("scenes", *GATES)
        for key in data:
            if key not in known:
                if where.startswith("--"):
                    raise ValueError(f"{_key(where, key)}: unknown generate option (known: {', '.join(known)})")
                raise ValueError(f"{where}: unknown keys {sorted(set(data) - set(known))} (known: {', '.join(known)})")
        base = base or cls()
        scenes = data.get("scenes") or {}
        if not isinstance(scenes, dict):
            raise ValueError(f"{_key(where, 'scenes')}: expected a table of ranges, got {scenes!r}")
        kwargs = {k: data.get(k, getattr(base, k)) for k in GATES}
        for name, v in kwargs.items():
            _check_gate(name, v, where)
        try:
            dist = SceneDistribution({**base.scenes.to_json(), **scenes})
        except ValueError as exc:  # named as this surface spells the key
            raise ValueError(str(exc).replace("[generate.scenes]", _key(where, "scenes"), 1)) from None
        return cls(scenes=dist, **kwargs)
