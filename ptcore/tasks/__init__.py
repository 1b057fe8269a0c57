"""Tasks as data: each built-in task is one unit (a package beside this one) registering a :class:`Task`.

>>> from ptcore import tasks
>>> tasks.resolve("dressing")              # a built-in task by name
>>> tasks.resolve("my_task.toml")          # a task file (docs/tasks.md)
>>> print(tasks.task_to_toml(tasks.resolve("dressing")))

No other module names a task: the pipeline, the commands and the benchmarks read everything
task-specific (keypoint recipe, map / policy / replay defaults, simulator) from here, and
:mod:`ptcore.sim` asks a simulated task's unit (:class:`ptcore.sim.task.SimTask`: its scene, expert,
metrics, variants, sample scenes). A new built-in task: a package beside these whose ``__init__``
calls :func:`register` (and :func:`register_simulator` for its unit), imported below
(docs/tasks.md, "Adding a simulated task").
"""

# registrations, in the order the sample dataset and `pt demo` list the tasks
from ptcore.tasks import cleaning, dressing, paper, peg_insertion, reshelving  # noqa: F401, I001
from ptcore.tasks.registry import (
    UNKNOWN,
    get_task,
    register,
    register_simulator,
    resolve,
    scene_tasks,
    simulators,
    task_names,
)
from ptcore.tasks.task import Simulator, SimTask, Task, task_from_toml, task_to_toml

__all__ = [
    "Task",
    "Simulator",
    "SimTask",
    "keypoint_recipes",
    "register",
    "register_simulator",
    "get_task",
    "task_names",
    "scene_tasks",
    "simulators",
    "resolve",
    "task_from_toml",
    "task_to_toml",
    "UNKNOWN",
    "map_options",
    "policy_options",
]


def map_options(task: str, explicit: dict | None = None) -> dict:
    """The task's map options under ``explicit`` (for the task's own map method)."""
    return {**get_task(task).map.options, **(explicit or {})}


def policy_options(task: str, explicit: dict | None = None) -> dict:
    """The task's policy options under ``explicit``."""
    return {**get_task(task).policy.options, **(explicit or {})}


def keypoint_recipes() -> dict[str, tuple[str, dict]]:
    """{task: (method, options)}: the keypoint recipe of every registered task."""
    return {n: (t.keypoints.method, dict(t.keypoints.options)) for n in task_names() for t in [get_task(n)]}
