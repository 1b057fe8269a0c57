"""Replays on the task scenes: determinism, per-task metrics, transport + refit + replay, pt replay.

Scripted stand-in demonstrations (ptcore.sim.scripted) on the scenes of ptcore.sim.scenes keep
these independent of the generated sample dataset; the full dataset table is a benchmark
(``pt bench replay --table``)."""

import json

import numpy as np
import pytest

from ptcore import pipeline
from ptcore.episodes import Episode
from ptcore.policy import GPPolicy
from ptcore.sim import scenes
from ptcore.sim.replay import replay
from ptcore.sim.scripted import cleaning_demo, dressing_demo, reshelving_demo


@pytest.fixture(scope="module")
def reshelving_policy():
    return GPPolicy().fit(**reshelving_demo())


def episode(task, role, params, labels=None):
    ep = Episode(
        path=None,
        role=role,
        task=task,
        metadata={"scene_params": params, "ground_truth": scenes.ground_truth(task, params)},
    )
    for k, v in (labels or {}).items():
        setattr(ep, k, v)
    return ep


def test_replay_is_deterministic_for_a_seed(reshelving_policy):
    kw = dict(duration=0.3, settle=0.05, start_noise=0.01)
    a = replay(reshelving_policy, "reshelving", seed=3, **kw)
    b = replay(reshelving_policy, "reshelving", seed=3, **kw)
    c = replay(reshelving_policy, "reshelving", seed=4, **kw)
    np.testing.assert_array_equal(a.positions, b.positions)
    np.testing.assert_array_equal(a.orientations, b.orientations)
    assert a.metrics == b.metrics
    assert np.abs(a.positions - c.positions).max() > 1e-3


def test_reshelving_default_scene_places_the_box(reshelving_policy):
    r = replay(reshelving_policy, "reshelving")
    m = r.metrics
    assert r.success and m["grasp_success"]
    assert m["position_error"] < 0.02 and m["yaw_error_deg"] < 5.0
    assert m["max_lift"] > 0.1
    assert r.positions.shape == (len(r.t), 3) and r.orientations.shape == (len(r.t), 4)
    assert r.sim_seconds == pytest.approx(0.3 + 1.3 * reshelving_policy.duration_ + 1.0, abs=2e-3)


def test_reference_keeps_the_fingers_centred_over_the_box(reshelving_policy):
    # the fingers clear the 7 cm box by 5 mm a side: evaluated on the measured tcp the policy let
    # it drift ~7 mm off the labels before the grasp (a pad then lands on the box's top edge)
    p = scenes.default_scene_params("reshelving")
    box, top = np.asarray(p["box"]["position"]), p["box"]["size"][2]

    def lateral_at_box_top(r):
        low = r.positions[:, 2] < top + 0.03
        assert low.any(), "the tcp never came down to the box"
        i = int(np.argmax(low))
        return float(np.linalg.norm(r.positions[i, :2] - box))

    with_ref = replay(reshelving_policy, "reshelving", duration=4.0)
    measured = replay(reshelving_policy, "reshelving", duration=4.0, reference_limit=None)
    assert lateral_at_box_top(with_ref) < 0.003
    assert lateral_at_box_top(measured) > 0.005
    with pytest.raises(ValueError, match="reference_limit"):
        replay(reshelving_policy, "reshelving", duration=0.1, reference_limit=-1.0)


def test_transport_refit_replay_beats_untransported():
    p0 = scenes.default_scene_params("reshelving")
    demo = episode("reshelving", "demonstration", p0, reshelving_demo())
    new = {"box": {"position": [0.40, -0.25], "yaw_deg": 30.0}, "shelf": {"position": [0.6, 0.15], "height": 0.2}}
    scene = episode("reshelving", "scene", new)
    from ptcore import tasks

    t = tasks.get_task("reshelving")
    scene.keypoints = [t.simulator.ground_truth_keypoints(scene, t.keypoints)]  # a scene episode needs an observation
    moved = pipeline.run(pipeline.PairSpec(demo, scene, config={"keypoints": "given", "replay": True}))
    m = moved.metrics
    assert m["replay_success"], m
    assert m["keypoint_rmse"] < 1e-3 and m["det_positive_fraction"] == 1.0
    assert m["replay_yaw_error_deg"] < 5.0
    as_is = pipeline.run(
        pipeline.PairSpec(demo, scene, transport=False, config={"replay": True, "replay_options": {"duration": 8.0}})
    ).metrics
    assert not as_is["replay_success"] and not as_is["replay_grasp_success"]


def test_dressing_passes_the_arm_and_measures_clearance():
    gt = scenes.ground_truth("dressing")["arm"]
    pol = GPPolicy().fit(**dressing_demo(gt["hand_tip"], gt["wrist"], gt["elbow"], gt["shoulder"]))
    r = replay(pol, "dressing")
    m = r.metrics
    assert r.success, m
    assert all(m[f"passed_{k}"] for k in ("hand_tip", "wrist", "elbow", "shoulder"))
    assert m["min_distance"] > -0.005 and m["peak_contact_force"] < 20.0
    # the same policy in a scene with the arm moved 15 cm does not dress it
    r2 = replay(pol, "dressing", scene_params={"shoulder": [0.45, 0.15, 0.2]}, duration=6.0)
    assert not r2.success and not r2.metrics["passed_elbow"]


def test_cleaning_on_a_tilted_surface_keeps_contact_and_alignment():
    params = {"surface": {"size": [0.2, 0.16], "height": 0.06, "slope_deg": [10.0, 0.0]}}
    s = scenes.resolve_scene_params("cleaning", params)["surface"]
    lab = cleaning_demo(center=(0.55, 0.0, 0.0), half=(0.06, 0.045), strokes=3)
    # put the demonstration on the tilted surface (the tcp on it, the tool along -normal)
    from scipy.spatial.transform import Rotation

    P = lab["positions"].copy()
    on = P[:, 2] < 0.05
    P[:, 2] += scenes.surface_height(s, P[:, 0], P[:, 1])
    n = scenes.surface_normal(s, 0.55, 0.0)
    R = Rotation.align_vectors([-n], [[0, 0, 1.0]])[0]
    lab.update(
        positions=P, velocities=np.gradient(P, lab["stamps"], axis=0), orientations=np.tile(R.as_quat(), (len(P), 1))
    )
    from ptcore import tasks

    pol = GPPolicy(**tasks.get_task("cleaning").policy.options).fit(**lab)
    r = replay(pol, "cleaning", scene_params=params)
    m = r.metrics
    assert on.any()
    assert m["coverage"] > 0.5, m
    assert m["alignment_deg_mean"] < 5.0
    assert 0.5 < m["sponge_force_mean"] < 15.0
    assert m["contact_fraction"] > 0.3


def test_cli_replay_writes_metrics_json(tmp_path):
    from ptcore.cli import main
    from ptcore.episodes import write_episode

    p0 = scenes.default_scene_params("reshelving")
    write_episode(tmp_path / "demo.mcap", episode("reshelving", "demonstration", p0, reshelving_demo()))
    new = {"box": {"position": [0.5, -0.12], "yaw_deg": 20.0}}
    scene = episode("reshelving", "scene", new)
    from ptcore import tasks

    t = tasks.get_task("reshelving")
    scene.keypoints = [t.simulator.ground_truth_keypoints(scene, t.keypoints)]  # a scene episode needs an observation
    write_episode(tmp_path / "scene.mcap", scene)
    rc = main(
        [
            "replay",
            str(tmp_path / "demo.mcap"),
            str(tmp_path / "scene.mcap"),
            "--keypoints",
            "given",
            "--json",
            str(tmp_path / "m.json"),
            "--trajectory",
            str(tmp_path / "t.npz"),
        ]
    )
    out = json.loads((tmp_path / "m.json").read_text())
    assert rc == 0 and out["task"] == "reshelving" and out["success"] is True
    assert out["keypoints"] in ("given/given", "given/recorded", "apriltag/given") or "given" in out["keypoints"]
    for k in ("position_error", "yaw_error_deg", "grasp_success", "keypoint_rmse"):
        assert k in out
    with np.load(tmp_path / "t.npz") as z:
        assert z["positions"].shape[1] == 3
    assert main(["replay", str(tmp_path / "nope.mcap"), str(tmp_path / "scene.mcap")]) == 1


def test_video_frames(tmp_path, reshelving_policy):
    pytest.importorskip("mujoco")
    try:
        r = replay(
            reshelving_policy, "reshelving", duration=0.2, settle=0.0, video=tmp_path / "frames", video_size=(120, 160)
        )
    except Exception as exc:  # no EGL/OSMesa on this machine
        pytest.skip(f"no offscreen rendering: {exc}")
    frames = sorted((tmp_path / "frames").glob("frame_*.png"))
    assert len(frames) == 5 and r.t.size > 0
