"""A simulated task as one unit (robosuite's registered environments are the model): :class:`SimTask`.

Everything one simulated task knows lives in its unit (a package under ``ptcore/tasks/``): its MJCF and
tag textures, its default scene parameters and camera, how ``scene_params`` pose the scene, what its
ground truth holds, its expert, its metric tracker, its tool, its moving variants, its sample scenes and
the keypoints its ground truth gives. The generic machinery of :mod:`ptcore.sim` (scenes, replay, experts,
sample data, moving scenes) asks the unit; it never names a task.

Units register here (:func:`register_sim_task`) when their package is imported; the built-in ones are
imported with :mod:`ptcore.tasks`. A name looked up before any unit registered loads the built-in task
package first (:data:`BUILTIN_TASKS`, by its name: the simulator sits below the tasks and imports none of
their modules; the task package registering its units is a plug-in, as an entry point would be).
"""

from __future__ import annotations

import importlib
from collections.abc import Iterator, MutableMapping
from pathlib import Path
from typing import Any

__all__ = ["SimTask", "register_sim_task", "sim_task", "sim_tasks", "UnitTable", "BUILTIN_TASKS"]

BUILTIN_TASKS = "ptcore.tasks"  # the package whose import registers the built-in units

_UNITS: dict[str, SimTask] = {}
_LOADED: list[bool] = []  # whether the built-in task package was imported (once)


class SimTask:
    """The contract of a simulated task's unit; a task subclasses it and registers one instance.

    Attributes (class attributes of the subclass):

    name:           the scene's name (``data/<name>/``, ``replay(policy, name)``)
    folder:         the unit's folder: its MJCF ``scene.xml`` and tag textures ``assets/*.png``
    defaults:       the default scene parameters (the demonstration's scene), without the camera
    camera:         the fixed camera's ``position`` and ``target`` (base frame)
    tag_ids:        {object name: tag36h11 id} of the tags in the scene (ids unique over all tasks)
    tool:           the Panda's tool (:data:`ptcore.sim.panda.TOOLS`)
    metrics:        the metric tracker class: ``(model, data, robot, contacts=None, **options)`` with
                    ``update(t)`` and ``result() -> dict`` holding a boolean ``success``
                    (:mod:`ptcore.sim.metrics`)
    keypoints:      the keypoint recipe the scene's ground truth gives (a ``ptcore.configs.KeypointConfig``)
    table_columns:  the metrics ``pt bench replay --table`` shows
    headline:       the metric ``pt bench sim`` reports per scene
    moving_columns: what ``pt bench moving`` adds for a moving variant of this task
    variants:       {name: :class:`ptcore.sim.moving.Variant`} of moving scenes (``pt replay --moving``)
    sample_scenes:  [(description, scene_params overrides, far from the demonstration?)] of the sample data
    sample_description: the task as the sample episodes' metadata describes it
    scene_module:   the unit's scene module: ``pose(spec, params)``, ``truth(model, data, params, out)``
    expert_module:  the unit's expert module: ``demonstrate(params, rate_hz=, t0=)``
    truth_keypoints: ``(episode, KeypointConfig) -> Keypoints`` from the episode's ground truth (a
                    ``staticmethod``); :meth:`pose`, :meth:`truth`, :meth:`expert` and
                    :meth:`ground_truth_keypoints` call these three, or a unit overrides the method
    """

    name: str = ""
    folder: Path = Path()
    defaults: dict = {}
    camera: dict = {}
    tag_ids: dict = {}
    tool: str = "gripper"
    metrics: Any = None
    keypoints: Any = None
    table_columns: tuple = ()
    headline: str = "success"
    moving_columns: tuple = ()
    variants: dict = {}
    sample_scenes: list = []
    sample_description: str = ""
    scene_module: Any = None
    expert_module: Any = None
    truth_keypoints: Any = None

    @property
    def scene(self) -> str:
        """The scene's name (a task file's ``simulator = NAME``)."""
        return self.name

    @property
    def xml(self) -> Path:
        return Path(self.folder) / "scene.xml"

    @property
    def asset_dir(self) -> Path:
        return Path(self.folder) / "assets"

    def pose(self, spec, params: dict) -> None:
        """Move the objects of ``scene.xml`` (a ``mujoco.MjSpec``) to the resolved ``params``."""
        if self.scene_module is None:
            raise NotImplementedError(f"{type(self).__name__}.pose: no scene_module")
        self.scene_module.pose(spec, params)

    def truth(self, model, data, params: dict, out: dict) -> None:
        """Add the scene's own entries (beyond the tags) to the ground-truth dict ``out``."""
        if self.scene_module is not None:
            self.scene_module.truth(model, data, params, out)

    def expert(self, params: dict, rate_hz: float, t0: float):
        """The expert's :class:`ptcore.sim.experts.Labels` in the scene ``params`` (resolved)."""
        if self.expert_module is None:
            raise NotImplementedError(f"{type(self).__name__}.expert: no expert_module")
        return self.expert_module.demonstrate(params, rate_hz=rate_hz, t0=t0)

    def ground_truth_keypoints(self, episode, keypoints):
        """The keypoints of a simulated ``episode`` from its ``ground_truth`` metadata, by the recipe
        ``keypoints`` (``--keypoints given``)."""
        if self.truth_keypoints is None:
            raise NotImplementedError(f"{type(self).__name__}.ground_truth_keypoints: no truth_keypoints")
        return self.truth_keypoints(episode, keypoints)

    def point_clouds(self, params: dict, frame) -> list:
        """The point clouds an observation of the scene records beside the camera frame (none)."""
        return []

    def replay_scene_params(self, params: dict, surface_resolution) -> dict:
        """The resolved ``params`` as a replay builds them (``task_model``'s ``surface_resolution``)."""
        return params

    def attach_tool(self, spec, prefix: str) -> None:
        """Add what the tool holds to the attached robot (``spec`` after ``attach_robot``; nothing)."""

    def __repr__(self) -> str:
        return f"<simulated task {self.name!r}>"


def register_sim_task(unit: SimTask) -> SimTask:
    """Make ``unit`` the simulated task of its name."""
    if not isinstance(unit, SimTask) or not unit.name:
        raise ValueError(f"register_sim_task: expected a named SimTask, got {unit!r}")
    _UNITS[unit.name] = unit
    return unit


def _load_builtin() -> None:
    if not _LOADED:
        _LOADED.append(True)
        importlib.import_module(BUILTIN_TASKS)


def sim_tasks() -> dict[str, SimTask]:
    """Every registered simulated task by name, in registration order."""
    _load_builtin()
    return dict(_UNITS)


def sim_task(task) -> SimTask:
    """The unit of ``task``: a :class:`SimTask`, or a registered name (one-line error otherwise)."""
    if isinstance(task, SimTask):
        return task
    if task not in _UNITS:
        _load_builtin()
    if task not in _UNITS:
        raise ValueError(f"task: {task!r} is not one of {tuple(_UNITS)}")
    return _UNITS[task]


class UnitTable(MutableMapping):
    """A name-keyed view of one attribute of every registered unit (``TRACKERS``: name -> tracker
    class): reading asks the units, setting an entry sets the unit's attribute (a test's monkeypatch)."""

    def __init__(self, attribute: str):
        self.attribute = attribute

    def __getitem__(self, name):
        units = sim_tasks()
        if name not in units:
            raise KeyError(name)
        return getattr(units[name], self.attribute)

    def __setitem__(self, name, value) -> None:
        setattr(sim_task(name), self.attribute, value)

    def __delitem__(self, name) -> None:
        unit = sim_task(name)
        if self.attribute in vars(unit):
            delattr(unit, self.attribute)  # back to the class's own

    def __iter__(self) -> Iterator[str]:
        return iter(sim_tasks())

    def __len__(self) -> int:
        return len(sim_tasks())

    def __repr__(self) -> str:
        return f"UnitTable({self.attribute!r}: {dict(self)!r})"
