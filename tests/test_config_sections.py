"""The config sections: declared option fields match what they configure, one shape on every surface
(constructor, JSON / Prefect parameter, task file, command line), one-line errors naming the key."""

from __future__ import annotations

import argparse
import dataclasses
import inspect
import json

import numpy as np
import pytest

from ptcore import tasks
from ptcore.cli import build_parser
from ptcore.commands._pipeline_args import add_config_arguments, config_from_args, parse_section_flags
from ptcore.commands.generate import spec_from_args
from ptcore.configs import (
    SECTIONS,
    GenerateConfig,
    MapConfig,
    ReplayConfig,
    SceneDistribution,
    declared_fields,
    options,
)
from ptcore.generate.run import GenerateSpec
from ptcore.pipeline import PipelineConfig
from ptcore.tasks import generate as old_module


def _signature(target, exclude=()) -> dict:
    fn = target.__init__ if inspect.isclass(target) else target
    return {
        n: p.default
        for n, p in inspect.signature(fn).parameters.items()
        if n not in ("self", *exclude) and p.kind not in (p.VAR_POSITIONAL, p.VAR_KEYWORD)
    }


def _declared(cls) -> dict:
    return {f.name: f.default for f in dataclasses.fields(cls)}


def _same(declared: dict, actual: dict):
    assert sorted(declared) == sorted(actual)
    for name, default in actual.items():
        if isinstance(default, (float, np.floating)):
            assert declared[name] == pytest.approx(float(default), rel=1e-12), name
        else:
            assert declared[name] == default, name


@pytest.mark.parametrize("method", ["gp", "svgp", "lwt", "enn", "auto"])
def test_declared_map_options_are_the_residual_maps_arguments(method):
    from ptcore.maps import residual_class

    cls = residual_class(method)
    actual = _signature(cls, exclude=("seed",))
    for other in getattr(cls, "passes_options_to", ()):
        actual = {**_signature(other, exclude=("seed",)), **actual}
    _same(_declared(options.MAP_OPTIONS[method]), actual)


def test_every_registered_map_method_declares_its_options():
    from ptcore.maps import METHODS

    assert set(METHODS) | {"affine"} == set(options.MAP_OPTIONS)


def test_declared_policy_and_replay_options_are_the_signatures():
    from ptcore.policy import GPPolicy
    from ptcore.sim.replay import replay

    _same(_declared(options.PolicyOptions), _signature(GPPolicy))
    _same(_declared(options.ReplayOptions), _signature(replay, exclude=options.REPLAY_RESERVED))


def test_one_shape_in_the_constructor_json_and_the_flat_keys():
    nested = PipelineConfig(
        keypoints={"method": "apriltag", "options": {"tag_size": 0.04}},
        map={"method": "gp", "rotation": "auto", "options": {"lengthscale": 0.1}},
        policy={"options": {"noise": 0.01}},
        replay={"enabled": True, "options": {"duration": 2.0}},
    )
    flat = PipelineConfig(
        keypoints="apriltag",
        keypoint_options={"tag_size": 0.04},
        method="gp",
        rotation="auto",
        map_options={"lengthscale": 0.1},
        replay=True,
        policy_options={"noise": 0.01},
        replay_options={"duration": 2.0},
    )
    assert nested == flat
    data = json.loads(json.dumps(nested.to_json()))
    assert set(data) >= {"keypoints", "map", "policy", "replay"}
    assert data["map"] == {
        "method": "gp",
        "scale": None,
        "rotation": "auto",
        "seed": 0,
        "options": {"lengthscale": 0.1},
    }
    assert PipelineConfig.from_json(data) == nested
    assert PipelineConfig.from_json(json.loads(json.dumps(PipelineConfig().to_json()))) == PipelineConfig()
    # the earlier flat JSON keys still read, and go over the sections' fields
    old = {"keypoints": "apriltag", "keypoint_options": {"tag_size": 0.04}, "method": "gp", "replay": True}
    cfg = PipelineConfig.from_json(old)
    assert cfg.keypoints.method == "apriltag" and cfg.map.method == "gp" and cfg.replay.enabled is True
    assert PipelineConfig.from_json({**data, "seed": 3}).map == MapConfig("gp", None, "auto", 3, {"lengthscale": 0.1})
    # the earlier names read the sections
    assert (flat.method, flat.map_options, flat.keypoint_options, flat.replay_options) == (
        "gp",
        {"lengthscale": 0.1},
        {"tag_size": 0.04},
        {"duration": 2.0},
    )


def test_the_task_defaults_go_under_the_given_sections():
    from ptcore import tasks

    task = tasks.get_task("dressing")
    cfg = PipelineConfig(map_options={"max_iter": 7}).for_task(task)
    assert cfg.map.method == task.map.method and cfg.map.rotation == task.map.rotation
    assert cfg.map.options == {**task.map.options, "max_iter": 7}
    other = PipelineConfig(method="gp", map_options={"max_iter": 7}).for_task(task)
    assert other.map.options == {"max_iter": 7}  # the task's options are its own method's
    assert PipelineConfig().for_task(task).replay.enabled is False


@pytest.mark.parametrize(
    ("make", "message"),
    [
        (lambda: MapConfig("gp", options={"lenghtscale": 0.1}), r"^--map\.lenghtscale: unknown map option \(known: "),
        (lambda: MapConfig("gp", options={"max_iter": 1.5}), r"^--map\.max_iter: expected an integer"),
        (lambda: MapConfig("lwt", options={"beta": "x"}), r"^--map\.beta: expected a number"),
        (lambda: MapConfig("nope"), r"^method: unknown transport method 'nope'"),
        (lambda: ReplayConfig({"duration": -1}), r"^--replay\.duration: must be a positive"),
        (lambda: ReplayConfig({"nope": 1}), r"^--replay\.nope: unknown replay option"),
        (lambda: PipelineConfig(policy={"options": {"nois": 1}}), r"^--policy\.nois: unknown policy option"),
        (lambda: PipelineConfig(map={"methd": "gp"}), r"^config: map: unknown keys \['methd'\]"),
    ],
)
def test_a_bad_option_is_one_line_naming_the_key(make, message):
    with pytest.raises(ValueError, match=message) as err:
        make()
    assert "\n" not in str(err.value)


def test_the_command_line_sets_the_same_sections(tmp_path):
    import argparse

    from ptcore.commands._pipeline_args import add_config_arguments, config_from_args, parse_section_flags

    p = argparse.ArgumentParser()
    add_config_arguments(p)
    args, extra = p.parse_known_args(
        ["--method", "gp", "-M", "max_iter=5", "--map.lengthscale", "0.2", "--map.rotation=false", "--replay"]
        + ["--keypoints.method", "points", "--replay.duration", "3"]
    )
    args.section_options = parse_section_flags(extra)
    cfg = PipelineConfig.from_json(config_from_args(args))
    assert cfg.map == MapConfig("gp", None, False, 0, {"max_iter": 5, "lengthscale": 0.2})
    assert cfg.keypoints.method == "points" and cfg.replay == ReplayConfig({"duration": 3}, True)
    with pytest.raises(ValueError, match=r"^--mapp\.x: unknown option"):
        parse_section_flags(["--mapp.x", "1"])


# ----------------------------------------------------------------------------- the generate section


def test_the_generate_section_declares_its_fields_and_is_the_tasks():
    assert SECTIONS["generate"] is GenerateConfig
    assert (old_module.GenerateConfig, old_module.SceneDistribution) == (GenerateConfig, SceneDistribution)
    fields = declared_fields(GenerateConfig)
    assert sorted(fields) == ["gate_det_min", "gate_distance", "gate_std", "scenes"]
    assert (fields["gate_std"][1], fields["gate_det_min"][1], fields["gate_distance"][1]) == (None, 0.0, None)
    assert fields["scenes"][1] == SceneDistribution()
    assert isinstance(tasks.get_task("reshelving").generate, GenerateConfig)
    # a table over a base: its gates by name, its ranges key by key
    base = tasks.get_task("reshelving").generate
    cfg = GenerateConfig.from_json({"gate_std": 0.03, "scenes": {"box.yaw_deg": 5}}, base, where="--generate")
    assert cfg.gate_std == 0.03 and cfg.gate_det_min == base.gate_det_min
    assert cfg.scenes.ranges == {**base.scenes.ranges, "box.yaw_deg": (5.0, 5.0)}
    assert GenerateConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg


@pytest.mark.parametrize(
    ("table", "message"),
    [
        ({"gat_std": 0.1}, r"^--generate\.gat_std: unknown generate option \(known: scenes, gate_std, "),
        ({"gate_std": -1}, r"^--generate\.gate_std: must be > 0 m, got -1$"),
        ({"gate_distance": "far"}, r"^--generate\.gate_distance: expected a number or nothing, got 'far'$"),
        ({"scenes": [1, 2]}, r"^--generate\.scenes: expected a table of ranges"),
        ({"scenes": {"box.yaw_deg": [3, 1]}}, r"^--generate\.scenes 'box\.yaw_deg': empty range \[3, 1\]"),
    ],
)
def test_a_bad_generate_key_is_one_line_naming_the_flag(table, message):
    with pytest.raises(ValueError, match=message) as err:
        GenerateConfig.from_json(table, where="--generate")
    assert "\n" not in str(err.value)


def test_the_command_line_sets_the_generate_section_and_the_flow_carries_it(tmp_path):
    extra = ["--generate.gate_std", "0.03", '--generate.scenes={"box.yaw_deg": [-5, 5]}', "--map.lengthscale", "0.2"]
    sections = parse_section_flags(extra)
    assert sections["generate"] == {"gate_std": 0.03, "scenes": {"box.yaw_deg": [-5, 5]}}
    args, rest = build_parser().parse_known_args(["generate", "demo.mcap", "-o", str(tmp_path / "D"), "--n", "2"])
    assert rest == []
    args.section_options = sections
    spec = spec_from_args(args)
    assert spec.generate == sections["generate"] and spec.gate_std is None
    assert PipelineConfig.from_json(spec.config).map.options == {"lengthscale": 0.2}
    # the flow's spec parameter: the same keys, through JSON
    data = json.loads(json.dumps(spec.to_json()))
    assert data["generate"] == {"gate_std": 0.03, "scenes": {"box.yaw_deg": [-5, 5]}}
    assert GenerateSpec(**data).generate == spec.generate
    # the other pipeline commands have no generate section: one line, not silently ignored

    p = argparse.ArgumentParser()
    add_config_arguments(p)
    other, _ = p.parse_known_args([])
    other.section_options = parse_section_flags(["--generate.gate_std", "0.03"])
    with pytest.raises(ValueError, match=r"^--generate\.gate_std: only pt generate takes the generate section$"):
        config_from_args(other)


def test_a_task_files_generate_section_round_trips(tmp_path):
    path = tmp_path / "gated.toml"
    path.write_text(
        'name = "gated"\nsimulator = "reshelving"\n[generate]\ngate_std = 0.05\ngate_distance = 0.3\n'
        '[generate.scenes]\n"box.yaw_deg" = [-10, 10]\n'
    )
    t = tasks.resolve(str(path))
    base = tasks.get_task("reshelving").generate
    assert (t.generate.gate_std, t.generate.gate_distance, t.generate.gate_det_min) == (0.05, 0.3, base.gate_det_min)
    assert t.generate.scenes.ranges == {**base.scenes.ranges, "box.yaw_deg": (-10.0, 10.0)}
    again = tmp_path / "again.toml"
    again.write_text(tasks.task_to_toml(t))
    assert tasks.resolve(str(again)).generate == t.generate
    with pytest.raises(ValueError, match=r"gated\.toml: \[generate\]: unknown keys \['gate'\]") as err:
        path.write_text('name = "g"\nsimulator = "reshelving"\n[generate]\ngate = 1\n')
        tasks.resolve(str(path))
    assert "\n" not in str(err.value)
