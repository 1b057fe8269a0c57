"""Moving scenes (ptcore.sim.moving): the motion moves what it says, deterministically; a replay without
motion is untouched by the new plumbing; the keypoint camera is the recipe on the true poses (+ seeded
noise), freezing what the gripper holds; on a conveyor the one-shot transport fails where the online
policy succeeds; ``pt replay --moving`` end to end with its Rerun recording."""

import json
from pathlib import Path

import mujoco
import numpy as np
import pytest

from ptcore import pipeline
from ptcore.sim import scenes
from ptcore.sim.moving import VARIANTS, KeypointCamera, SceneMotion, check_scene_motion, motion_from_text
from ptcore.sim.replay import replay, task_model
from ptcore.tasks import get_task

DATA = Path(__file__).resolve().parents[1] / "data"


def _run_motion(motion, task="reshelving", seconds=1.0, params=None):
    model, data, robot = task_model(task, params, scene_motion=motion)
    mujoco.mj_forward(model, data)
    m = SceneMotion(motion, model, data, robot.prefix)
    out = []
    for i in range(int(round(seconds / model.opt.timestep))):
        m.step(i * model.opt.timestep)
        mujoco.mj_step(model, data)
        if i % 100 == 0:
            out.append(np.concatenate([data.xpos.ravel(), data.xquat.ravel()]))
    return model, data, np.array(out)


def test_motion_moves_what_it_says_and_is_deterministic():
    motion = {
        "moves": [
            {"body": "box", "velocity": [0.05, -0.02, 0.0], "start": 0.2},
            {"body": "shelf", "translation": [0.03, 0.01, 0.0], "yaw_deg": 10.0, "start": 0.3, "duration": 0.4},
        ]
    }
    model, data, trace = _run_motion(motion, seconds=1.0)
    p = scenes.resolve_scene_params("reshelving", None)
    box = data.xpos[model.body("box").id]
    # carried from t = 0.2 to the last step set (t = 0.999): 0.799 s at the belt's velocity
    np.testing.assert_allclose(box[:2], np.array(p["box"]["position"]) + 0.799 * np.array([0.05, -0.02]), atol=2e-4)
    shelf = model.body("shelf").id
    np.testing.assert_allclose(data.xpos[shelf][:2], np.array(p["shelf"]["position"]) + [0.03, 0.01], atol=1e-12)
    R = data.xmat[shelf].reshape(3, 3)
    assert np.degrees(np.arctan2(R[1, 0], R[0, 0])) == pytest.approx(10.0, abs=1e-9)
    # the slot site rides on the shelf: the tracker measures against where it is
    slot = data.site_xpos[model.site("slot").id]
    np.testing.assert_allclose(slot[:2], data.xpos[shelf][:2], atol=1e-12)
    _, _, again = _run_motion(motion, seconds=1.0)
    np.testing.assert_array_equal(trace, again)

    # the dressing arm rotates about the shoulder by the yaw, the hand tip on a circle
    arm = VARIANTS["arm-rotate"].motion
    model, data, _ = _run_motion(arm, task="dressing", seconds=3.6)
    gt0 = scenes.ground_truth("dressing")
    sh, tip0 = np.array(gt0["arm"]["shoulder"]), np.array(gt0["arm"]["hand_tip"])
    tip = data.site_xpos[model.site("hand_tip").id]
    a = np.arctan2(*(tip - sh)[1::-1]) - np.arctan2(*(tip0 - sh)[1::-1])
    assert np.degrees(a) == pytest.approx(8.0, abs=1e-6)
    np.testing.assert_allclose(np.linalg.norm(tip - sh), np.linalg.norm(tip0 - sh), atol=1e-9)


def test_scene_motion_bad_input_is_one_line():
    with pytest.raises(ValueError, match=r"moves\[0\]: the scene has no body 'crate'"):
        task_model("reshelving", scene_motion={"moves": [{"body": "crate", "translation": [0.1, 0, 0]}]})
    with pytest.raises(ValueError, match=r"moves\[0\]\.velocity: expected 3 finite numbers"):
        check_scene_motion({"moves": [{"body": "box", "velocity": [0.1, "x", 0]}]})
    with pytest.raises(ValueError, match="must be a child of the world without joints"):
        task_model("reshelving", scene_motion={"moves": [{"body": "box", "translation": [0.1, 0, 0]}]})
    with pytest.raises(ValueError, match="no free joint"):
        task_model_and_motion = task_model("reshelving")
        SceneMotion({"moves": [{"body": "shelf", "velocity": [0.1, 0, 0]}]}, *task_model_and_motion[:2])
    with pytest.raises(ValueError, match="neither a variant"):
        motion_from_text("conveyer")
    with pytest.raises(ValueError, match=r"^--moving: scene_motion\.moves\[0\]\.velocity: expected 3"):
        motion_from_text('{"moves": [{"body": "box", "velocity": [1]}]}')
    with pytest.raises(ValueError, match=r"^--replay\.scene_motion\.moves\[0\]: unknown keys \['speed'\]"):
        pipeline.PipelineConfig(replay_options={"scene_motion": {"moves": [{"body": "box", "speed": 1}]}})


def test_keypoint_camera_is_the_recipe_on_the_true_poses_plus_seeded_noise():
    params = scenes.resolve_scene_params("reshelving", {"box": {"position": [0.5, -0.12], "yaw_deg": 20.0}})
    model, data, robot = task_model("reshelving", params)
    mujoco.mj_forward(model, data)
    kp = KeypointCamera("reshelving", model, data, robot.prefix).observe(0.0)
    episode = type("E", (), {"path": None, "metadata": {"ground_truth": scenes.ground_truth("reshelving", params)}})
    truth = get_task("reshelving").simulator.ground_truth_keypoints(episode, get_task("reshelving").keypoints)
    assert kp.ids == truth.ids and len(kp) == 18
    np.testing.assert_allclose(kp.points, truth.points, atol=1e-9)
    noisy = [
        KeypointCamera("reshelving", model, data, robot.prefix, noise=0.002, seed=s).observe(0.0).points
        for s in (3, 3, 4)
    ]
    np.testing.assert_array_equal(noisy[0], noisy[1])
    err = np.linalg.norm(noisy[0] - truth.points, axis=1)
    assert 2e-4 < np.sqrt(np.mean(err**2)) < 1e-2 and not np.allclose(noisy[0], noisy[2])


def test_no_motion_replay_is_unchanged_by_the_camera_and_an_empty_motion():
    from ptcore.policy import GPPolicy
    from ptcore.sim.scripted import reshelving_demo

    policy = GPPolicy().fit(**reshelving_demo())
    a = replay(policy, "reshelving", duration=2.0)
    b = replay(policy, "reshelving", duration=2.0, scene_motion={"moves": []}, camera_rate=10.0)
    for k in ("positions", "orientations", "attractors", "qpos", "forces"):
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k))
    assert a.metrics == {k: v for k, v in b.metrics.items() if k in a.metrics}
    assert a.keypoints.size == 0 and a.mocap_pos.size == 0 and b.keypoints.shape == (20, 18, 3)


def test_conveyor_one_shot_fails_and_online_succeeds():
    motion = VARIANTS["conveyor-2"].motion
    cfg = {"replay": True, "replay_options": {"scene_motion": motion, "camera_rate": 20.0}}
    demo, scene = DATA / "reshelving" / "demonstration.mcap", DATA / "reshelving" / "scene_0.mcap"
    one = pipeline.run(pipeline.PairSpec(demo, scene, None, cfg, None, use_cache=False)).metrics
    res = pipeline.run(pipeline.PairSpec(demo, scene, None, cfg, None, use_cache=False, online=True))
    on = res.metrics
    # the one-shot reaches for the box where it was: no grasp, the box rides on
    assert not one["replay_success"] and not one["replay_grasp_success"]
    assert np.isnan(one["replay_motion_box_held_t"]) and one["replay_position_error"] > 0.2
    # the online policy follows the box, grasps it off the belt and places it in the slot
    assert on["replay_success"] and on["replay_grasp_success"]
    assert on["replay_position_error"] < 0.015 and on["replay_yaw_error_deg"] < 3.0
    held = on["replay_motion_box_held_t"]
    assert 3.0 < held < 4.5 and on["replay_map_updates"] >= 40
    r = res.replay
    # the box was carried 2 cm/s until held; its keypoints froze when the gripper took it
    box = r.body_names.index("box")
    x0 = r.body_pos[0, box, 0]
    k = np.searchsorted(r.record_t, held) - 5
    assert r.body_pos[k, box, 0] - x0 == pytest.approx(0.02 * r.record_t[k], abs=2e-3)
    after = r.keypoint_t > held + 0.06
    box_kp = [i for i, n in enumerate(r.keypoint_ids) if n == "0" or n.startswith("0/")]
    assert np.ptp(r.keypoints[after][:, box_kp], axis=0).max() == 0.0
    assert np.ptp(r.keypoints[r.keypoint_t < held - 0.1][:, box_kp, 0], axis=0).min() > 0.05


def test_pt_replay_moving_end_to_end(tmp_path, capsys):
    from rerun.chunk import RrdReader

    from ptcore.cli import main
    from ptcore.viz.rerun_log import pair_prefix

    out, rrd = tmp_path / "moving.json", tmp_path / "moving.rrd"
    demo, scene = DATA / "reshelving" / "demonstration.mcap", DATA / "reshelving" / "scene_1.mcap"
    rc = main(
        [
            "replay",
            str(demo),
            str(scene),
            "--moving",
            "shelf-bump",
            "--json",
            str(out),
            "--rerun",
            str(rrd),
            "--no-cache",
        ]
    )
    row = json.loads(out.read_text())
    assert rc == 0 and row["moving"] == "shelf-bump" and row["scene_motion"] == VARIANTS["shelf-bump"].motion
    assert not row["one_shot_success"] and row["online_success"]
    assert row["one_shot"]["position_error"] > 0.03 > 0.015 > row["online"]["position_error"]
    assert row["online"]["map_updates"] >= 3
    times: dict = {}
    for chunk in RrdReader(rrd).stream().to_chunks():
        b = chunk.to_record_batch()
        if not chunk.is_static and "time" in b.schema.names:
            times.setdefault(chunk.entity_path.lstrip("/"), []).extend(b.column("time").cast("int64").to_numpy() / 1e9)
    online = pair_prefix("reshelving/scene_1/online").lstrip("/")
    stream = np.array(times[f"{online}/world/stream/keypoints"])
    assert len(stream) > 250 and stream.max() > 15.0
    lattice = np.array(times[f"{online}/world/deformation/online"])
    # the first frame (ground truth vs the detected tags), then while the shelf moves
    assert lattice.min() == 0.0 and np.sum((lattice >= 5.0) & (lattice <= 5.35)) >= 5 and lattice.max() < 6.0
    shelf = np.array(times[f"{online}/world/sim/bodies/shelf"])
    assert shelf.max() > 15.0  # the bumped shelf moves on the timeline
    capsys.readouterr()
    assert main(["replay", str(demo), str(scene), "--moving", "conveyor", "--no-transport"]) == 1
    assert main(["replay", str(demo), str(scene), "--moving", '{"moves": [{"body": "crate", "yaw_deg": 3}]}']) == 1
    err = capsys.readouterr().err.splitlines()
    assert err == [
        "pt replay: error: --moving: compares transports; it cannot run with --no-transport",
        "pt replay: error: scene_motion.moves[0]: the scene has no body 'crate'",
    ]


def test_bench_moving_table_counts_the_rescues_and_refuses_an_existing_json(tmp_path):
    from ptcore.bench.moving import format_table
    from ptcore.cli import main

    def row(scene, policy, ok):
        return {
            "variant": "conveyor-5",
            "scene": scene,
            "policy": policy,
            "success": ok,
            "position_error": 0.01,
            "yaw_error_deg": 1.0,
            "grasp_success": ok,
            "motion_box_held_t": 3.6,
            "map_updates": 309.0,
        }

    rows = [
        row("scene_0", "one-shot", False),
        row("scene_0", "online", True),
        row("scene_1", "one-shot", False),
        row("scene_1", "online", False),
        row("scene_2", "one-shot", True),
        row("scene_2", "online", True),
    ]
    text = format_table(rows)
    assert "| scene_1 | online | NO | 0.01 | 1 | False | 3.6 | 309 |" in text
    assert (
        "one-shot: 1/3 successful; online: 2/3; online succeeds where the one-shot fails: 1/2 (not on scene_1)" in text
    )
    out = tmp_path / "bench.json"
    out.write_text("{}")
    assert main(["bench", "moving", "--json", str(out)]) == 1 and out.read_text() == "{}"
