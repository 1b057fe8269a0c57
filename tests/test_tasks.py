"""Tasks as data and the one pipeline: a task file gives the built-in result exactly, a task with no
simulator transports and says so, pt replay and pt generalize --replay agree, options fail early."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from ptcore import tasks
from ptcore.cli import main
from ptcore.episodes import Episode, read_episode, write_episode
from ptcore.sim import scenes
from ptcore.sim.scripted import reshelving_demo

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
needs_data = pytest.mark.skipif(
    not (DATA / "dressing" / "demonstration.mcap").is_file(), reason="sample dataset data/ absent"
)


def test_task_file_round_trip_and_errors(tmp_path):
    for name in tasks.task_names():
        t = tasks.resolve(name)
        f = tmp_path / f"{name}.toml"
        f.write_text(tasks.task_to_toml(t))
        assert tasks.resolve(str(f)) == t
    bad = tmp_path / "bad.toml"
    bad.write_text('name = "x"\n[map.options]\nmax_iter = "abc"\n')
    with pytest.raises(ValueError, match=r"bad\.toml: \[map\]: --map\.max_iter: expected a number, got 'abc'"):
        tasks.resolve(str(bad))
    bad.write_text('name = "x"\nsimulator = "moon"\n')
    with pytest.raises(ValueError, match="simulator: 'moon' is not a simulated scene"):
        tasks.resolve(str(bad))
    with pytest.raises(ValueError, match="neither a built-in task"):
        tasks.resolve("nope")


def test_unknown_or_ill_typed_options_fail_in_one_line_before_any_work(tmp_path, capsys):
    args = [
        "generalize",
        str(tmp_path / "d.mcap"),
        str(tmp_path / "s.mcap"),
        "-o",
        str(tmp_path / "o.mcap"),
        "--no-prefect",
    ]
    (tmp_path / "d.mcap").write_bytes(b"x")
    (tmp_path / "s.mcap").write_bytes(b"x")  # never read: the options fail first
    for extra, msg in (
        (["--map.lenghtscale", "0.1"], "--map.lenghtscale: unknown map option"),
        (["--policy.noise", "abc"], "--policy.noise: expected a number, got 'abc'"),
        (["-M", "bogus=1"], "--map.bogus: unknown map option"),
        (["--replay.duration", "-2"], "--replay.duration: must be a positive number"),
        (["--frobnicate.x", "1"], "--frobnicate.x: unknown option"),
    ):
        assert main(args + extra) == 1
        err = capsys.readouterr().err
        assert msg in err and err.count("\n") == 1, err
    assert not (tmp_path / "o.mcap").exists()


def _reshelving_pair(tmp_path):
    p0 = scenes.default_scene_params("reshelving")
    t = tasks.get_task("reshelving")
    demo = Episode(
        path=None,
        role="demonstration",
        task="reshelving",
        metadata={"scene_params": p0, "ground_truth": scenes.ground_truth("reshelving", p0)},
    )
    for k, v in reshelving_demo().items():
        setattr(demo, k, v)
    new = {"box": {"position": [0.5, -0.12], "yaw_deg": 20.0}}
    scene = Episode(
        path=None,
        role="scene",
        task="reshelving",
        metadata={"scene_params": new, "ground_truth": scenes.ground_truth("reshelving", new)},
    )
    scene.keypoints = [t.simulator.ground_truth_keypoints(scene, t.keypoints)]
    return write_episode(tmp_path / "demo.mcap", demo), write_episode(tmp_path / "scene.mcap", scene)


def test_pt_replay_and_pt_generalize_replay_give_equal_metrics(tmp_path):
    demo, scene = _reshelving_pair(tmp_path)
    common = ["--keypoints", "given", "--no-cache", "--cache", str(tmp_path / "c")]
    assert main(["replay", str(demo), str(scene), "--json", str(tmp_path / "r.json"), *common]) == 0
    assert (
        main(
            [
                "generalize",
                str(demo),
                str(scene),
                "-o",
                str(tmp_path / "o.mcap"),
                "--replay",
                "--no-prefect",
                "--json",
                str(tmp_path / "g.json"),
                *common,
            ]
        )
        == 0
    )
    r = json.loads((tmp_path / "r.json").read_text())
    g = json.loads((tmp_path / "g.json").read_text())
    assert r["success"] is True and g["replay_success"] is True
    compared = 0
    for k, v in r.items():
        if f"replay_{k}" in g and k not in ("wall_seconds", "cache_hit"):
            assert g[f"replay_{k}"] == v, k
            compared += 1
    assert compared >= 8 and r["keypoint_rmse"] == g["keypoint_rmse"]


@needs_data
def test_builtin_dressing_task_written_as_a_file_gives_the_builtin_result_exactly(tmp_path):
    f = tmp_path / "dressing.toml"
    f.write_text(tasks.task_to_toml(tasks.resolve("dressing")))
    d, s = DATA / "dressing" / "demonstration.mcap", DATA / "dressing" / "scene_0.mcap"
    outs = []
    for k, task in enumerate(("dressing", str(f))):
        out = tmp_path / f"o{k}.mcap"
        assert (
            main(
                [
                    "generalize",
                    str(d),
                    str(s),
                    "-o",
                    str(out),
                    "--task",
                    task,
                    "--no-prefect",
                    "--no-cache",
                    "--cache",
                    str(tmp_path / f"c{k}"),
                    "--json",
                    str(tmp_path / f"m{k}.json"),
                ]
            )
            == 0
        )
        outs.append((read_episode(out), json.loads((tmp_path / f"m{k}.json").read_text())))
    (a, ma), (b, mb) = outs
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.orientations, b.orientations)
    np.testing.assert_array_equal(a.position_std, b.position_std)
    assert a.keypoints[0].ids == b.keypoints[0].ids and any("-" in str(i) for i in a.keypoints[0].ids)  # chain points
    for k in ("keypoint_rmse", "det_positive_fraction", "n_keypoints", "position_std_max"):
        assert ma[k] == mb[k], k


@needs_data
def test_a_task_the_project_does_not_know_transports_and_says_there_is_no_simulator(tmp_path, capsys):
    paths = []
    for name in ("demonstration", "scene_1"):
        ep = read_episode(DATA / "reshelving" / f"{name}.mcap")
        ep.task = "unknown"
        ep.metadata = {
            k: v
            for k, v in ep.metadata.items()
            if k not in ("task", "ground_truth", "scene_params", "tag_size", "description")
        }
        paths.append(write_episode(tmp_path / f"{name}.mcap", ep))
    f = tmp_path / "shelf_stocking.toml"
    f.write_text(
        'name = "shelf_stocking"\n\n[keypoints]\nmethod = "apriltag"\n\n[keypoints.options]\n'
        'tag_size = 0.056\n\n[map]\nmethod = "gp"\n\n[map.options]\nlengthscale = 0.1\n'
    )
    out = tmp_path / "out.mcap"
    assert (
        main(
            [
                "generalize",
                str(paths[0]),
                str(paths[1]),
                "-o",
                str(out),
                "--task",
                str(f),
                "--replay",
                "--no-prefect",
                "--cache",
                str(tmp_path / "c"),
                "--json",
                str(tmp_path / "m.json"),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "task 'shelf_stocking' has no simulator to replay it in" in text
    m = json.loads((tmp_path / "m.json").read_text())
    assert m["task"] == "shelf_stocking" and m["replay"] == "no simulator" and "replay_success" not in m
    assert m["n_keypoints"] == 18 and m["keypoint_rmse"] < 1e-3 and m["det_positive_fraction"] == 1.0
    ep = read_episode(out)
    assert ep.positions.shape == read_episode(paths[0]).positions.shape
    # pt replay has nothing to replay in: one line saying so
    assert main(["replay", str(paths[0]), str(paths[1]), "--task", str(f), "--cache", str(tmp_path / "c")]) == 1
    assert "no simulator to replay it in" in capsys.readouterr().err


def test_a_recording_profile_goes_to_read_episode_and_into_the_map_cache_key(tmp_path, monkeypatch):
    from ptcore.pipeline import PipelineConfig, stages

    prof = tmp_path / "profile.toml"
    prof.write_text('base_frame = "base"\n')
    cfg = PipelineConfig(profile=str(prof))
    k1 = stages._map_key(cfg, "x")
    prof.write_text('base_frame = "fr3_link0"\n')
    k2 = stages._map_key(cfg, "x")
    assert len(k1["profile"]) == 64 and k1 != k2 and "profile" not in stages._map_key(PipelineConfig(), "x")
    seen = {}

    def fake_read(path, profile=None):
        seen["profile"] = profile
        raise ValueError("stop")

    monkeypatch.setattr(stages, "read_episode", fake_read)
    with pytest.raises(ValueError, match="stop"):
        stages.ingest(tmp_path / "e.mcap", cfg)
    assert seen["profile"] == str(prof)
    with pytest.raises(ValueError, match="--profile: .*no such recording-profile file"):
        PipelineConfig(profile=str(tmp_path / "nope.toml"))


def test_a_task_file_travels_in_the_serve_deployment_and_the_cache_key(tmp_path, capsys):
    from ptcore.pipeline import PipelineConfig, stages

    f = tmp_path / "mine.toml"
    f.write_text('name = "mine"\n[map.options]\nmax_iter = 50\n')
    assert (
        main(
            [
                "serve",
                str(tmp_path),
                "--cron",
                "*/5 * * * *",
                "--dry-run",
                "--task",
                str(f),
                "--cache",
                str(tmp_path / "c"),
                "-o",
                str(tmp_path / "o"),
            ]
        )
        == 0
    )
    params = json.loads(capsys.readouterr().out)["parameters"]
    task = params["config"]["task"]
    assert task["name"] == "mine" and task["map"]["options"] == {"max_iter": 50}  # the table: no file needed
    cfg = PipelineConfig.from_json(params["config"]).for_task(tasks.resolve(task))
    assert cfg.map_options == {"max_iter": 50} and stages._map_key(cfg, "mine")["task"] == "mine"


def test_paper_variant_uses_the_authors_keypoints_and_kernel(tmp_path):
    from ptcore import pipeline

    data = Path(__file__).resolve().parents[1] / "data" / "reshelving"
    res = pipeline.generalize(
        data / "demonstration.mcap", data / "scene_0.mcap", None, {"task": "reshelving-paper"}, None
    )
    assert res.metrics["n_keypoints"] == 2 * 13  # centre + 12 square points per tag
    assert res.map.rotation is False and res.map.options["isotropic"] is True
    assert res.metrics["rotation"] is False
    ids = [str(i) for i in res.source.ids]
    assert sum(i.endswith("/s11") for i in ids) == 2
