"""Every registered simulated task is one unit: it provides every part the simulation asks for, its files
and sample data exist, and no module outside its package (and the benchmarks, which take task names as
parameters) names it."""

from __future__ import annotations

import ast
import inspect
from pathlib import Path

import pytest

from ptcore import tasks
from ptcore.sim import scenes
from ptcore.sim.moving import VARIANTS, Variant
from ptcore.sim.task import SimTask, sim_task, sim_tasks

REPO = Path(__file__).resolve().parents[1]
UNITS = tasks.scene_tasks()


def test_every_scene_task_has_a_registered_unit_and_back():
    assert UNITS and set(UNITS) == set(sim_tasks())
    for name in UNITS:
        t = tasks.get_task(name)
        assert t.simulator is sim_task(name) and isinstance(t.simulator, SimTask) and t.simulator.name == name
        assert t.keypoints is t.simulator.keypoints  # one recipe: the task's and its ground truth's


@pytest.mark.parametrize("name", UNITS)
def test_the_unit_provides_every_part(name):
    unit = sim_task(name)
    folder = REPO / "ptcore" / "tasks" / name
    assert Path(unit.folder).resolve() == folder.resolve() and unit.xml.is_file()
    parts = (("scene_module", "pose"), ("expert_module", "expert"), ("truth_keypoints", "ground_truth_keypoints"))
    for part, method in parts:  # a module (or function) the base class calls, or the unit's own method
        overridden = getattr(type(unit), method) is not getattr(SimTask, method)
        assert overridden or getattr(unit, part) is not None, f"{name}: no {part} (nor its own {method})"
    assert inspect.isclass(unit.metrics) and callable(unit.metrics.update) and callable(unit.metrics.result)
    assert "contacts" in inspect.signature(unit.metrics).parameters
    assert unit.tool in ("gripper", "wiper", "ring", "none")
    assert unit.keypoints is not None and unit.sample_description and unit.table_columns
    params = scenes.default_scene_params(name)
    assert set(unit.defaults) <= set(params) and "camera" in params
    for tag_id in unit.tag_ids.values():
        assert scenes.tag_asset_path(tag_id).is_file()
        assert scenes.tag_asset_path(tag_id).parent == unit.asset_dir
    for _, overrides, far in unit.sample_scenes:
        scenes.resolve_scene_params(name, overrides)  # every sample scene's keys are the scene's own
        assert isinstance(far, bool)
    for vname, v in unit.variants.items():
        assert isinstance(v, Variant) and v.task == name and VARIANTS[vname] is v
    generate = tasks.get_task(name).generate
    assert generate.scenes.ranges, f"{name}: pt generate has no scene distribution"
    generate.scenes.check_against(params)


def test_tag_ids_are_unique_over_the_scenes():
    ids = [i for u in sim_tasks().values() for i in u.tag_ids.values()]
    assert len(ids) == len(set(ids))


@pytest.mark.parametrize("name", UNITS)
def test_the_sample_data_exists(name):
    unit = sim_task(name)
    folder = REPO / "data" / name
    expected = ["demonstration.mcap", *(f"scene_{k}.mcap" for k in range(len(unit.sample_scenes)))]
    missing = [f for f in expected if not (folder / f).is_file()]
    assert not missing, f"data/{name}: {missing} (scripts/make_sample_data.py --tasks {name})"


def _constants(path: Path):
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.lineno, node.value


def test_no_module_outside_its_unit_names_a_simulated_task():
    names = set(UNITS)
    bad = []
    for f in sorted((REPO / "ptcore").rglob("*.py")):
        rel = f.relative_to(REPO / "ptcore")
        if rel.parts[0] == "bench":  # benchmarks take task names as parameters and defaults
            continue
        own = rel.parts[1] if rel.parts[0] == "tasks" and len(rel.parts) > 2 else None
        bad += [f"{rel}:{line}: {v!r}" for line, v in _constants(f) if v in names and v != own]
    assert not bad, bad


def test_an_unknown_task_is_a_one_line_error():
    with pytest.raises(ValueError, match=r"task: 'nope' is not one of \("):
        scenes.build_scene("nope")
