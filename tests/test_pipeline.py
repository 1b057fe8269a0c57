"""ptcore.pipeline without Prefect: cache keys, the map cache, one generalisation, batch planning, Rerun logging."""

from __future__ import annotations

import json
import os
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from _flows_common import demo_episode, scene_episode, write_dataset

import ptcore
from ptcore import pipeline
from ptcore.episodes import read_episode, write_episode

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
needs_data = pytest.mark.skipif(
    not (DATA / "reshelving" / "demonstration.mcap").is_file(), reason="sample dataset data/ not generated"
)

GIVEN = {"keypoints": "given"}


# ----------------------------------------------------------------------------- cache key


def test_cache_key_is_a_content_hash(monkeypatch):
    rng = np.random.default_rng(0)
    S, T = rng.normal(size=(10, 3)), rng.normal(size=(10, 3))
    cfg = pipeline.PipelineConfig().map_config()
    k = pipeline.cache_key(S, T, cfg)
    assert len(k) == 64 and k == pipeline.cache_key(S.copy(), T.tolist(), dict(reversed(list(cfg.items()))))
    S2 = S.copy()
    S2[3, 1] += 1e-12
    changed = {
        "source": pipeline.cache_key(S2, T, cfg),
        "target": pipeline.cache_key(S, T[::-1], cfg),
        "shape": pipeline.cache_key(S.reshape(15, 2), T.reshape(15, 2), cfg),
        "swap": pipeline.cache_key(T, S, cfg),
        "method": pipeline.cache_key(S, T, {**cfg, "method": "affine"}),
        "option": pipeline.cache_key(S, T, {**cfg, "options": {"lengthscale": 0.1}}),
    }
    monkeypatch.setattr(ptcore, "__version__", "999.0")
    changed["version"] = pipeline.cache_key(S, T, cfg)
    assert len(set(changed.values()) | {k}) == len(changed) + 1, changed


def test_config_round_trip_and_errors():
    cfg = pipeline.PipelineConfig(
        keypoints="apriltag", keypoint_options={"tag_size": 0.04}, method="affine", replay=True
    )
    assert pipeline.PipelineConfig.from_json(json.loads(json.dumps(cfg.to_json()))) == cfg
    with pytest.raises(ValueError, match="keypoints: 'nope'"):
        pipeline.PipelineConfig(keypoints="nope")
    with pytest.raises(ValueError, match="method"):
        pipeline.PipelineConfig(method="nope")
    with pytest.raises(ValueError, match=r"unknown keys \['bogus'\]"):
        pipeline.PipelineConfig.from_json({"bogus": 1})


# ----------------------------------------------------------------------------- map cache


def _pair(n=12, seed=0):
    rng = np.random.default_rng(seed)
    S = rng.uniform(0.0, 0.4, (n, 3))
    return S, S + 0.03 * np.sin(6 * S) + [0.1, 0.0, 0.02]


def test_map_cache_fits_once_and_loads_bit_identical(tmp_path):
    S, T = _pair()
    cfg = pipeline.PipelineConfig().map_config()
    cache = pipeline.MapCache(tmp_path / "c")
    tp1, key, hit = cache.fit(S, T, cfg)
    assert not hit and cache.fits == 1 and cache.fit_count() == 1
    assert (tmp_path / "c" / "maps" / key / "map.json").is_file()
    again = pipeline.MapCache(tmp_path / "c")  # a fresh process sees the same cache
    tp2, key2, hit2 = again.fit(S, T, cfg)
    assert hit2 and key2 == key and again.fits == 0 and again.fit_count() == 1
    x = np.random.default_rng(1).uniform(0, 0.4, (50, 3))
    np.testing.assert_array_equal(tp1.predict(x), tp2.predict(x))
    # a changed input refits
    _, key3, hit3 = again.fit(S, T + 1e-6, cfg)
    assert not hit3 and key3 != key and again.fit_count() == 2
    ev = again.events("fit")
    assert [e["key"] for e in ev] == [key, key3] and all(e["n_keypoints"] == 12 for e in ev)
    # use_cache=False refits (and rewrites) even when cached
    _, _, hit4 = again.fit(S, T, cfg, use_cache=False)
    assert not hit4 and again.fit_count() == 3


def test_map_cache_refits_a_corrupt_entry(tmp_path):
    S, T = _pair()
    cfg = pipeline.PipelineConfig().map_config()
    cache = pipeline.MapCache(tmp_path)
    _, key, _ = cache.fit(S, T, cfg)
    (tmp_path / "maps" / key / "arrays.npz").write_bytes(b"not an npz")
    with pytest.warns(UserWarning, match="corrupt cache entry"):
        tp, _, hit = cache.fit(S, T, cfg)
    assert not hit and cache.fit_count() == 2
    assert pipeline.MapCache(tmp_path).load(key) is not None  # repaired
    np.testing.assert_allclose(tp.predict(S), T, atol=1e-3)


def test_map_cache_on_an_fsspec_url():
    pytest.importorskip("fsspec")
    import uuid

    root = f"memory://pt-cache-{uuid.uuid4().hex}"
    S, T = _pair()
    cfg = pipeline.PipelineConfig().map_config()
    tp1, key, hit = pipeline.MapCache(root).fit(S, T, cfg)
    cache = pipeline.MapCache(root)
    assert not cache.is_local
    tp2, key2, hit2 = cache.fit(S, T, cfg)
    assert (hit, hit2, key2) == (False, True, key) and cache.fit_count() == 1
    np.testing.assert_array_equal(tp1.predict(S), tp2.predict(S))


# ----------------------------------------------------------------------------- one generalisation


def test_generalize_with_a_rigid_map_transports_every_label_exactly(tmp_path):
    """Affine map of a known rotation + translation: every label has a closed form."""
    from scipy.spatial.transform import Rotation

    R = Rotation.from_euler("z", 30, degrees=True)
    t = np.array([0.1, -0.05, 0.02])
    demo = demo_episode()
    scene = scene_episode(0)
    scene.keypoints[0].points = R.apply(demo.keypoints[0].points) + t
    dpath = write_episode(tmp_path / "demo.mcap", demo)
    spath = write_episode(tmp_path / "scene.mcap", scene)
    res = pipeline.generalize(dpath, spath, tmp_path / "out.mcap", {**GIVEN, "method": "affine"})
    d = read_episode(dpath)
    ep = read_episode(tmp_path / "out.mcap")
    np.testing.assert_array_equal(ep.stamps, d.stamps)
    np.testing.assert_allclose(ep.positions, R.apply(d.positions) + t, atol=1e-6)
    np.testing.assert_allclose(ep.velocities, R.apply(d.velocities), atol=1e-6)
    q = (R * Rotation.from_quat(d.orientations)).as_quat()
    np.testing.assert_allclose(np.abs(np.sum(ep.orientations * q, axis=1)), 1.0, atol=1e-6)
    Rm = R.as_matrix()
    np.testing.assert_allclose(ep.stiffness, Rm @ d.stiffness @ Rm.T, atol=1e-6)
    np.testing.assert_allclose(ep.damping, Rm @ d.damping @ Rm.T, atol=1e-6)
    np.testing.assert_array_equal(ep.gripper, d.gripper)
    np.testing.assert_array_equal(ep.position_std, 0.0)  # no residual: no uncertainty
    np.testing.assert_array_equal(ep.velocity_var, 0.0)
    assert [k.points.shape for k in ep.keypoints] == [(8, 3), (8, 3)]
    np.testing.assert_allclose(ep.keypoints[1].points, scene.keypoints[0].points, atol=1e-12)
    m = res.metrics
    assert m["status"] == "ok" and m["n_labels"] == len(d) and m["n_keypoints"] == 8
    assert m["keypoint_rmse"] < 1e-9 and m["det_positive_fraction"] == 1.0
    assert m["jacobian_det_min"] == pytest.approx(1.0, abs=1e-9)
    assert (
        ep.metadata["transport"]["cache_key"] == res.metrics["cache_key"] + ep.metadata["transport"]["cache_key"][16:]
    )
    assert ep.metadata["transport"]["scene"] == str(spath) and ep.metadata["note"] == "synthetic"


def test_generalize_gp_adds_uncertainty_and_refuses_to_overwrite_inputs(tmp_path):
    demo, scenes = write_dataset(tmp_path, 1)
    cache = pipeline.MapCache(tmp_path / "cache")
    res = pipeline.generalize(demo, scenes[0], tmp_path / "o.mcap", GIVEN, cache)
    ep = read_episode(tmp_path / "o.mcap")
    out = res.map.transport(read_episode(demo).positions)
    np.testing.assert_allclose(ep.positions, out.positions, atol=1e-9)
    np.testing.assert_allclose(ep.position_std, out.position_std, atol=1e-9)
    assert np.all(ep.position_std > 0) and np.all(ep.velocity_var >= 0)
    assert res.metrics["position_std_max"] == pytest.approx(np.linalg.norm(out.position_std, axis=1).max())
    assert res.metrics["keypoint_rmse"] == pytest.approx(res.map.keypoint_rmse)
    with pytest.raises(ValueError, match="refusing to overwrite an input"):
        pipeline.generalize(demo, scenes[0], scenes[0], GIVEN, cache)
    assert read_episode(scenes[0]).role == "scene"


def test_bad_inputs_give_one_line_errors_naming_the_file(tmp_path):
    demo, scenes = write_dataset(tmp_path, 1)
    bad = tmp_path / "synthetic" / "scene_bad.mcap"
    bad.write_bytes(scenes[0].read_bytes()[:200])  # truncated
    with pytest.raises(ValueError) as e:
        pipeline.generalize(demo, bad, None, GIVEN)
    assert str(bad) in str(e.value) and "\n" not in str(e.value)
    other = scene_episode(1)
    other.keypoints[0].ids = [f"z{i}" for i in range(8)]
    other.keypoints[0].points = other.keypoints[0].points[:5]
    other.keypoints[0].ids = other.keypoints[0].ids[:5]
    p = write_episode(tmp_path / "five.mcap", other)
    with pytest.raises(ValueError, match=r"five\.mcap: 5 keypoints do not pair with the 8"):
        pipeline.generalize(demo, p, None, GIVEN)
    with pytest.raises(ValueError, match="no keypoints recorded and no ground_truth"):
        pipeline.ingest(write_episode(tmp_path / "nokp.mcap", _scene_without_keypoints()), "given")


def _scene_without_keypoints():
    from ptcore.episodes import Episode, PointCloud

    return Episode(role="scene", task="synthetic", point_clouds=[PointCloud(stamp=0.0, points=np.zeros((4, 3)))])


def test_pair_keypoints_by_common_ids_and_by_order():
    from ptcore.types import Keypoints

    a = Keypoints(ids=["a", "b", "c", "d"], points=np.arange(12.0).reshape(4, 3))
    b = Keypoints(ids=["d", "b", "x"], points=np.arange(9.0).reshape(3, 3) + 100)
    with pytest.warns(UserWarning, match="3 keypoint"):
        s, t = pipeline.pair_keypoints(a, b)
    assert s.ids == ["b", "d"] and t.ids == ["b", "d"]
    np.testing.assert_array_equal(t.points, b.points[[1, 0]])
    c = Keypoints(ids=[10, 11, 12, 13], points=np.ones((4, 3)))
    s, t = pipeline.pair_keypoints(a, c)  # no common ids, same count: by order
    assert len(s) == len(t) == 4


# ----------------------------------------------------------------------------- sample data, end to end


@needs_data
def test_reshelving_sample_transport_lands_on_the_new_box_and_slot():
    """AprilTag keypoints from the images: the grasp and place points of the demonstration land on
    the scene's box and slot (simulator ground truth) within 5 mm."""
    d = pipeline.ingest(DATA / "reshelving" / "demonstration.mcap")
    assert d.method == "apriltag" and len(d.keypoints) == 18
    gt = d.episode.metadata["ground_truth"]
    X = d.episode.positions
    i_grasp = int(np.argmin(np.linalg.norm(X - gt["box"]["position"], axis=1)))
    i_place = int(np.argmin(np.linalg.norm(X - gt["slot"]["position"], axis=1)))
    for k in (0, 4):  # scene 4 is the one far from the demonstration
        res = pipeline.generalize(d, DATA / "reshelving" / f"scene_{k}.mcap", None, {})
        sg = res.scene.episode.metadata["ground_truth"]
        Y = res.transported.positions
        for i, what in ((i_grasp, "box"), (i_place, "slot")):
            want = np.asarray(sg[what]["position"]) + X[i] - gt[what]["position"]
            assert np.linalg.norm(Y[i] - want) < 5e-3, (k, what)
        assert res.metrics["det_positive_fraction"] == 1.0 and res.metrics["keypoint_rmse"] < 1e-3


@needs_data
def test_replay_metrics_and_contact_force_series(tmp_path):
    cache = pipeline.MapCache(tmp_path)
    res = pipeline.generalize(
        DATA / "dressing" / "demonstration.mcap", DATA / "dressing" / "scene_0.mcap", None, {"replay": True}, cache
    )
    m = res.metrics
    assert isinstance(m["replay_success"], bool) and m["replay_cache_hit"] is False
    assert 0.0 <= m["replay_progress"] <= 1.0
    tr = res.trajectory
    assert tr["positions"].shape == (len(tr["t"]), 3)
    assert tr["forces"].shape == (len(tr["force_t"]), 3) and len(tr["force_t"]) > 100
    assert np.all(np.diff(tr["force_t"]) > 0) and tr["force_t"][0] >= 0
    # the peak of the series is the tracker's peak contact force (same contacts, ring vs arm)
    assert np.linalg.norm(tr["forces"], axis=1).max() >= m["replay_peak_contact_force"] - 1e-6
    again, traj = pipeline.replay_episode(
        res.transported, "dressing", res.scene.episode.metadata["scene_params"], cache=cache
    )
    assert again["cache_hit"] is True and again["success"] == m["replay_success"]
    np.testing.assert_array_equal(traj["positions"], tr["positions"])


# ----------------------------------------------------------------------------- planning, summary, rerun


def test_plan_pairs_matches_tasks_and_reports_unreadable_files(tmp_path):
    demo_a, scenes_a = write_dataset(tmp_path, 2, task="alpha")
    demo_b, scenes_b = write_dataset(tmp_path, 1, task="beta")
    (tmp_path / "alpha" / "broken.mcap").write_bytes(b"\x89MCAP0\r\nnope")
    os.utime(tmp_path / "alpha" / "broken.mcap", (time.time() - 3600,) * 2)  # truncated, not being written
    pairs, bad = pipeline.plan_pairs([tmp_path])
    assert sorted((p[0].parent.name, p[1].name) for p in pairs) == [
        ("alpha", "scene_0.mcap"),
        ("alpha", "scene_1.mcap"),
        ("beta", "scene_0.mcap"),
    ]
    assert [p.name for p, _ in bad] == ["broken.mcap"] and "broken.mcap" in bad[0][1]
    pairs, _ = pipeline.plan_pairs([demo_a], [str(tmp_path / "*" / "scene_*.mcap")])  # glob, other task filtered
    assert len(pairs) == 2
    assert pipeline.pair_name(demo_a, scenes_a[1]) == "alpha/scene_1"
    with pytest.raises(FileNotFoundError, match="nowhere"):
        pipeline.plan_pairs([tmp_path / "nowhere"])


def test_summary_csv_round_trip(tmp_path):
    rows = [
        {"pair": "a/s0", "status": "ok", "keypoint_rmse": 1.5e-6, "cache_hit": True, "replay_success": False},
        pipeline.failure_row("a/s1", "d.mcap", "s1.mcap", "s1.mcap: /ee/pose: missing\nrequired topic"),
    ]
    path = pipeline.write_summary(rows, tmp_path / "summary.csv")
    back = pipeline.read_summary(path)
    assert [r["pair"] for r in back] == ["a/s0", "a/s1"]
    assert back[0]["keypoint_rmse"] == "1.5e-06" and back[0]["replay_success"] == "False"
    assert back[1]["status"] == "failed" and back[1]["error"] == "s1.mcap: /ee/pose: missing required topic"


def test_rerun_recording_of_a_pair(tmp_path):
    from ptcore.viz import rerun_log

    demo, scenes = write_dataset(tmp_path, 2)
    parts = []
    for k, s in enumerate(scenes):
        row = pipeline.run_pair(
            demo,
            s,
            tmp_path / f"o{k}.mcap",
            GIVEN,
            tmp_path / "cache",
            rerun_log.RerunSink.from_args(path=tmp_path / "run.rrd", recording_id="r1"),
            rerun_part=tmp_path / f"part{k}.rrd",
        )
        assert row["status"] == "ok" and "look" in row["rerun_has"]
        parts.append(tmp_path / f"part{k}.rrd")
    out = rerun_log.merge_recordings(parts, tmp_path / "run.rrd")
    assert out.stat().st_size > sum(p.stat().st_size for p in parts) * 0.5
    proc = subprocess.run([*rerun_log.rerun_executable(), "rrd", "stats", str(out)], capture_output=True, text=True)
    assert proc.returncode == 0, proc.stderr
    verify = subprocess.run([*rerun_log.rerun_executable(), "rrd", "verify", str(out)], capture_output=True, text=True)
    assert verify.returncode == 0, verify.stderr


def test_lattice_and_ellipsoids_helpers():
    from ptcore.viz.rerun_log import _ellipsoids, _lattice

    pts = np.array([[0, 0, 0], [1, 0.5, 0.0], [0.2, 0.1, 0.01]])
    lines = _lattice(pts, n=5, samples=10)
    counts = {tuple(np.ptp(l, axis=0) > 0) for l in lines}
    assert counts == {(True, False, False), (False, True, False), (False, False, True)}
    flat = np.concatenate(lines)
    assert flat[:, 0].min() < 0 and flat[:, 0].max() > 1  # padded box
    K = np.array([np.diag([100.0, 400.0, 200.0])])
    hs, q = _ellipsoids(K, 0.02)
    assert hs.max() == pytest.approx(0.02) and hs.min() == pytest.approx(0.005)
    from ptcore.rotations import quat_to_matrix

    Rq = quat_to_matrix(q)[0]
    np.testing.assert_allclose(Rq @ np.diag(hs[0] / 0.02 * 400.0) @ Rq.T, K[0], atol=1e-9)


def test_pt_generalize_without_prefect_and_pt_view_errors(tmp_path, capsys):
    from ptcore.cli import main

    demo, scenes = write_dataset(tmp_path, 1)
    out, rrd, js = tmp_path / "o.mcap", tmp_path / "g.rrd", tmp_path / "m.json"
    assert (
        main(
            [
                "generalize",
                str(demo),
                str(scenes[0]),
                "-o",
                str(out),
                "--keypoints",
                "given",
                "--no-prefect",
                "--cache",
                str(tmp_path / "c"),
                "--rerun",
                str(rrd),
                "--json",
                str(js),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert f"transported episode: {out}" in text and f"pt view {rrd}" in text
    assert read_episode(out).position_std is not None and rrd.stat().st_size > 10_000
    assert json.loads(js.read_text())["pair"] == "synthetic/scene_0"
    assert main(["view", str(out)]) == 1
    assert "not a Rerun recording" in capsys.readouterr().err
    assert main(["generalize", str(demo), str(tmp_path / "nope.mcap"), "-o", str(out)]) == 1
    assert "nope.mcap: no such episode file" in capsys.readouterr().err
    before = out.read_bytes()
    assert main(["generalize", str(demo), str(scenes[0]), "-o", str(out), "--keypoints", "given", "--no-prefect"]) == 1
    assert "already exists (pass --overwrite" in capsys.readouterr().err
    assert out.read_bytes() == before  # an earlier output is never replaced silently
    assert (
        main(
            [
                "generalize",
                str(demo),
                str(scenes[0]),
                "-o",
                str(out),
                "--keypoints",
                "given",
                "--no-prefect",
                "--cache",
                str(tmp_path / "c"),
                "--overwrite",
            ]
        )
        == 0
    )
