"""The registry of named tasks and simulators, and :func:`resolve`: a name, a file or a table -> a Task."""

from __future__ import annotations

from pathlib import Path

from ptcore.sim.task import SimTask, register_sim_task
from ptcore.tasks.task import Task, task_from_toml

__all__ = ["register", "register_simulator", "get_task", "task_names", "simulators", "resolve", "UNKNOWN"]

_TASKS: dict[str, Task] = {}
_SIMULATORS: dict[str, SimTask] = {}


def register_simulator(sim: SimTask) -> SimTask:
    """Make the simulated task ``sim`` (its unit) a scene tasks can name, for ptcore.sim too."""
    _SIMULATORS[sim.scene] = register_sim_task(sim)
    return sim


def register(task: Task) -> Task:
    """Make ``task`` available by name (``--task NAME``, and for episodes whose metadata names it)."""
    _TASKS[task.name] = task
    return task


def simulators() -> dict[str, SimTask]:
    return dict(_SIMULATORS)


def task_names(ordered: bool = False) -> list[str]:
    """Registered task names, sorted (``ordered``: in registration order)."""
    return list(_TASKS) if ordered else sorted(_TASKS)


def scene_tasks() -> list[str]:
    """The simulated tasks with a scene of their own, in registration order (the sample dataset's
    ``data/<task>/``); variants such as ``reshelving-paper`` replay in their base task's scene."""
    return [n for n, t in _TASKS.items() if t.simulator is not None and t.simulator.scene == n]


def get_task(name: str) -> Task:
    """The registered task ``name``; an unregistered name is a task with no defaults and no simulator."""
    return _TASKS.get(name) or Task(name=name or UNKNOWN)


UNKNOWN = "unknown"


def generate_defaults() -> dict:
    """Scene name -> the generation config of the task that owns the scene (a task file naming the
    simulator starts from it)."""
    return {n: t.generate for n, t in _TASKS.items() if t.simulator is not None and t.simulator.scene == n}


def resolve(task, episode_task: str | None = None) -> Task:
    """A :class:`Task` from a name, a task-file path, a table (``Task.to_json``), a Task, or None
    (the episode's own task, by name)."""
    if isinstance(task, Task):
        return task
    if isinstance(task, dict):
        return Task.from_json(task, simulators=_SIMULATORS, generate_defaults=generate_defaults())
    if task is None or task == "":
        return get_task(episode_task or UNKNOWN)
    text = str(task)
    if text in _TASKS:
        return _TASKS[text]
    if text.endswith(".toml") or Path(text).is_file():
        return task_from_toml(text, _SIMULATORS, generate_defaults())
    raise ValueError(f"--task: {text!r} is neither a built-in task ({', '.join(task_names())}) nor a task file")
