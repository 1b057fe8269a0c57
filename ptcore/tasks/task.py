"""A :class:`Task`: everything task-specific, as data. A task file (TOML) holds the same keys.

name = "dressing"
simulator = "dressing"            # a registered simulator scene; leave out for a real-robot task
[keypoints]                        # ptcore.configs.KeypointConfig
method = "apriltag"
[keypoints.options]
chain = "sorted"
chain_points = 4
[map]                              # ptcore.configs.MapConfig
method = "gp"
[map.options]
lengthscale = 0.1
[policy.options]                   # ptcore.configs.PolicyConfig (GPPolicy arguments)
[replay.options]                   # ptcore.configs.ReplayConfig (replay() arguments)
[generate]                         # ptcore.configs.GenerateConfig (pt generate: gate thresholds, --generate.KEY)
[generate.scenes]                  # its scene distribution: "box.yaw_deg" = [-30, 30]
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from ptcore.configs import GenerateConfig, KeypointConfig, MapConfig, PolicyConfig, ReplayConfig, known_keys
from ptcore.io import jsonable
from ptcore.sim.task import SimTask

__all__ = ["Task", "Simulator", "SimTask", "task_from_toml", "task_to_toml"]


# A task's simulator is its simulated unit (ptcore.sim.task.SimTask: scene, expert, metrics, ...); the
# name is kept for task files (``simulator = NAME``) and callers.
Simulator = SimTask


@dataclass(frozen=True)
class Task:
    """name, description, the four configs (defaults under the user's options), an optional simulator
    (the simulated task's unit, :class:`ptcore.sim.task.SimTask`) and, for a simulated task, what
    ``pt generate`` draws its scenes from (``generate``)."""

    name: str
    keypoints: KeypointConfig = field(default_factory=KeypointConfig)
    map: MapConfig = field(default_factory=MapConfig)
    policy: PolicyConfig = field(default_factory=PolicyConfig)
    replay: ReplayConfig = field(default_factory=ReplayConfig)
    simulator: SimTask | None = None
    description: str = ""
    generate: GenerateConfig = field(default_factory=GenerateConfig)

    def to_json(self) -> dict:
        """The task as a plain table (the keys of a task file; the simulator by its scene name)."""
        out = {"name": self.name}
        if self.description:
            out["description"] = self.description
        if self.simulator is not None:
            out["simulator"] = self.simulator.scene
        out["keypoints"] = {"method": self.keypoints.method, "options": dict(self.keypoints.options)}
        out["map"] = {
            "method": self.map.method,
            "scale": self.map.scale,
            "rotation": self.map.rotation,
            "seed": self.map.seed,
            "options": dict(self.map.options),
        }
        out["policy"] = {"options": dict(self.policy.options)}
        out["replay"] = {"options": dict(self.replay.options)}
        if self.generate != GenerateConfig():
            out["generate"] = self.generate.to_json()
        return jsonable(out)

    @classmethod
    def from_json(
        cls, data: dict, where: str = "task", simulators: dict | None = None, generate_defaults: dict | None = None
    ) -> Task:
        """A task from its table; ``simulators``: scene name -> :class:`SimTask` (the registered ones);
        ``generate_defaults``: scene name -> the :class:`GenerateConfig` its ``[generate]`` keys go over."""
        if not isinstance(data, dict):
            raise ValueError(f"{where}: expected a table, got {type(data).__name__}")
        data = dict(data)
        known_keys(_FileKeys, data, where)
        name = data.get("name")
        if not isinstance(name, str) or not name:
            raise ValueError(f"{where}: name: a task needs a name (a string)")
        sim = data.get("simulator")
        simulator = None
        if sim is not None:
            if sim not in (simulators or {}):
                raise ValueError(
                    f"{where}: simulator: {sim!r} is not a simulated scene "
                    f"(known: {', '.join(sorted(simulators or {})) or 'none'}); leave it out for a real-robot task"
                )
            simulator = simulators[sim]

        def section(key, cls_):
            d = data.get(key) or {}
            if not isinstance(d, dict):
                raise ValueError(f"{where}: [{key}]: expected a table")
            try:
                return cls_(**known_keys(cls_, dict(d), f"{where}: [{key}]"))
            except ValueError as exc:
                raise ValueError(f"{where}: [{key}]: {exc}") from None

        gen = data.get("generate") or {}
        if not isinstance(gen, dict):
            raise ValueError(f"{where}: [generate]: expected a table")
        try:
            generate = GenerateConfig.from_json(gen, (generate_defaults or {}).get(sim), where=f"{where}: [generate]")
        except ValueError as exc:
            text = str(exc)
            raise ValueError(text if text.startswith(where) else f"{where}: {text}") from None
        return cls(
            name=name,
            description=str(data.get("description", "")),
            simulator=simulator,
            keypoints=section("keypoints", KeypointConfig),
            map=section("map", MapConfig),
            policy=section("policy", PolicyConfig),
            replay=section("replay", ReplayConfig),
            generate=generate,
        )


@dataclass
class _FileKeys:  # the top-level keys of a task file
    name: str = ""
    description: str = ""
    simulator: str | None = None
    keypoints: dict | None = None
    map: dict | None = None
    policy: dict | None = None
    replay: dict | None = None
    generate: dict | None = None


def task_from_toml(path, simulators: dict | None = None, generate_defaults: dict | None = None) -> Task:
    """Read a task file; errors name the file and the key."""
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text())
    except FileNotFoundError:
        raise FileNotFoundError(f"{path}: no such task file") from None
    except (tomllib.TOMLDecodeError, UnicodeDecodeError) as exc:
        raise ValueError(f"{path}: not a TOML task file ({' '.join(str(exc).split())})") from None
    return Task.from_json(data, where=str(path), simulators=simulators, generate_defaults=generate_defaults)


def _toml_value(v) -> str:
    if isinstance(v, bool):
        return "true" if v else "false"
    if isinstance(v, (int, float, str)):
        return json.dumps(v)
    if isinstance(v, list):
        return "[" + ", ".join(_toml_value(x) for x in v) + "]"
    raise ValueError(f"task file: cannot write {v!r} in TOML")


def _toml_key(key: str) -> str:
    """A bare TOML key, or quoted (a scene-distribution path such as "box.position.0" has dots)."""
    return key if key and all(c.isalnum() or c in "_-" for c in key) else json.dumps(key)


def task_to_toml(task: Task) -> str:
    """The task as a task file's text (None values are left out: they are the defaults)."""
    data = task.to_json()
    lines = []
    for k, v in data.items():
        if not isinstance(v, dict):
            lines.append(f"{k} = {_toml_value(v)}")
    for k, v in data.items():
        if isinstance(v, dict):
            lines.append(f"\n[{k}]")
            for kk, vv in v.items():
                if not isinstance(vv, dict) and vv is not None:
                    lines.append(f"{kk} = {_toml_value(vv)}")
            for kk, vv in v.items():
                if isinstance(vv, dict):
                    lines.append(f"\n[{k}.{kk}]")
                    lines.extend(f"{_toml_key(a)} = {_toml_value(b)}" for a, b in vv.items() if b is not None)
    return "\n".join(lines) + "\n"
