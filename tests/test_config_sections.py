"""The config sections: declared option fields match what they configure, one shape on every surface
(constructor, JSON / Prefect parameter, task file, command line), one-line errors naming the key."""

from __future__ import annotations

import dataclasses
import inspect
import json

import numpy as np
import pytest

from ptcore.configs import MapConfig, ReplayConfig, options
from ptcore.pipeline import PipelineConfig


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
