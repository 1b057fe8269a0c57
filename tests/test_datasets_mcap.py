"""MCAP writer: one file per episode, read back with the mcap package's reader (schemas, channels, counts,
decoded PNG images equal to the recorded ones) and with ptcore's own episode reader."""

from __future__ import annotations

import base64
import json
import os
import shutil
import subprocess
import sys
from collections import Counter

import cv2
import numpy as np
import pytest
from mcap.reader import make_reader

from ptcore.datasets import existing_episodes, open_writers
from ptcore.datasets.synthetic import synthetic_episode
from ptcore.episodes import read_episode

LENGTHS = (12, 7, 9)


def _write(root, episodes, **kw):
    with open_writers(root, formats=("mcap",), **kw) as w:
        return [w.add_episode(ep) for ep in episodes]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    eps = [synthetic_episode(i, seed=100 + i, length=n) for i, n in enumerate(LENGTHS)]
    eps.append(synthetic_episode(5, seed=105, length=4, success=False))
    ks = _write(root, eps)
    return root, eps, ks


def _messages(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        msgs = [
            (ch.topic, sc.name, sc.encoding, ch.message_encoding, m.log_time, json.loads(m.data))
            for sc, ch, m in reader.iter_messages()
        ]
        meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
    return summary, msgs, meta


def test_files_schemas_and_counts(dataset):
    root, eps, ks = dataset
    assert ks == [0, 1, 2, 0]
    assert sorted(p.name for p in (root / "mcap").iterdir()) == ["episode_0.mcap", "episode_1.mcap", "episode_2.mcap"]
    assert [p.name for p in (root / "failed" / "mcap").iterdir()] == ["episode_0.mcap"]
    summary, msgs, meta = _messages(root / "mcap" / "episode_1.mcap")
    schemas = {ch.topic: summary.schemas[ch.schema_id].name for ch in summary.channels.values()}
    assert schemas == {
        "/camera/scene/color": "foxglove.CompressedImage",
        "/camera/hand/color": "foxglove.CompressedImage",
        "/camera/scene/depth": "foxglove.RawImage",
        "/camera/hand/depth": "foxglove.RawImage",
        "/robot/eef_pose": "foxglove.PoseInFrame",
        "/ee/pose": "foxglove.PoseInFrame",
        "/ee/stiffness": "ptcore.Matrix3",
        "/ee/damping": "ptcore.Matrix3",
        "/ee/gripper": "ptcore.Scalar",
        "/robot/state": "ptcore.RobotState",
        "/robot/action": "ptcore.RobotAction",
    }
    assert {(s, e) for _, _, s, e, _, _ in msgs} == {("jsonschema", "json")}
    counts = Counter(topic for topic, *_ in msgs)
    assert set(counts.values()) == {LENGTHS[1]} and len(counts) == 11
    assert summary.statistics.message_count == 11 * LENGTHS[1]
    m = meta["episode"]
    assert m["role"] == "demonstration" and m["task"] == "synthetic"
    assert json.loads(m["attempt_index"]) == 1 and json.loads(m["seed"]) == 101 and json.loads(m["success"]) is True


def test_decoded_messages_equal_the_episode(dataset):
    root, eps, _ = dataset
    ep = eps[2]
    _, msgs, _ = _messages(root / "mcap" / "episode_2.mcap")
    by_topic = {}
    for topic, _, _, _, t, m in msgs:
        by_topic.setdefault(topic, []).append((t, m))
    for cam in ("scene", "hand"):
        frames = by_topic[f"/camera/{cam}/color"]
        assert [t for t, _ in frames] == [round(s * 1e9) for s in ep.timestamps]
        for i, (_, m) in enumerate(frames):
            assert m["format"] == "png" and m["frame_id"] == cam
            img = cv2.imdecode(np.frombuffer(base64.b64decode(m["data"]), np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
            np.testing.assert_array_equal(img, ep.images[cam][i])
        _, d = by_topic[f"/camera/{cam}/depth"][3]
        depth = np.frombuffer(base64.b64decode(d["data"]), "<f4").reshape(d["height"], d["width"])
        np.testing.assert_array_equal(depth, ep.depth[cam][3])
    _, s = by_topic["/robot/state"][4]
    for key, v in ep.low_dim.items():
        np.testing.assert_allclose(s["values"][key], v[4], rtol=1e-7)
    assert s["label_std"] == pytest.approx(0.002)
    _, a = by_topic["/robot/action"][4]
    np.testing.assert_allclose(a["values"]["stiffness"], ep.actions["stiffness"][4], rtol=1e-7)
    _, p = by_topic["/ee/pose"][4]
    assert p["pose"]["position"]["x"] == pytest.approx(float(ep.actions["eq_pos"][4][0]))


def test_reads_back_as_a_demonstration(dataset):
    root, eps, _ = dataset
    ep = eps[0]
    demo = read_episode(root / "mcap" / "episode_0.mcap", topics=["/ee/pose", "/ee/stiffness", "/ee/gripper"])
    assert demo.role == "demonstration" and demo.task == "synthetic"
    np.testing.assert_allclose(demo.positions, ep.actions["eq_pos"], rtol=1e-6)
    np.testing.assert_allclose(np.diagonal(demo.stiffness, axis1=1, axis2=2), ep.actions["stiffness"][:, :3], rtol=1e-6)


def test_full_gain_matrices(tmp_path):
    ep = synthetic_episode(0, length=3, cameras=())
    K = np.array([[500.0, 20, 0], [20, 600, 0], [0, 0, 700]])
    ep.actions["stiffness_matrix"] = np.tile(K.ravel(), (3, 1)).astype(np.float32)
    _write(tmp_path, [ep])
    demo = read_episode(tmp_path / "mcap" / "episode_0.mcap", topics=["/ee/stiffness"])
    np.testing.assert_allclose(demo.stiffness[1], K)


def test_protobuf_images_for_rerun(tmp_path):
    from mcap_protobuf.decoder import DecoderFactory

    ep = synthetic_episode(0, length=3, cameras=("scene",), depth=False)
    _write(tmp_path, [ep], image_encoding="protobuf")
    path = tmp_path / "mcap" / "episode_0.mcap"
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        images = [
            (sc.name, sc.encoding, ch.message_encoding, m)
            for sc, ch, _, m in reader.iter_decoded_messages(topics=["/camera/scene/color"])
        ]
    assert len(images) == 3 and {i[:3] for i in images} == {("foxglove.CompressedImage", "protobuf", "protobuf")}
    for i, (*_, m) in enumerate(images):
        assert m.format == "png" and m.frame_id == "scene"
        assert m.timestamp.seconds * 10**9 + m.timestamp.nanos == round(ep.timestamps[i] * 1e9)
        img = cv2.imdecode(np.frombuffer(m.data, np.uint8), cv2.IMREAD_COLOR)[:, :, ::-1]
        np.testing.assert_array_equal(img, ep.images["scene"][i])
    # Rerun's MCAP loader makes images of them (JSON ones it keeps as raw messages)
    rerun = shutil.which("rerun", path=os.path.dirname(sys.executable))
    if rerun is None:
        pytest.skip("no rerun executable beside the interpreter")
    rrd = tmp_path / "ep.rrd"
    subprocess.run([rerun, "mcap", "convert", str(path), "-o", str(rrd)], check=True, capture_output=True, timeout=120)
    out = subprocess.run([rerun, "rrd", "print", str(rrd)], check=True, capture_output=True, text=True, timeout=120)
    assert any("/camera/scene/color" in line and "EncodedImage:blob" in line for line in out.stdout.splitlines())


def test_existing_and_append(tmp_path):
    _write(tmp_path, [synthetic_episode(i, length=4, cameras=("scene",)) for i in range(2)])
    ks = _write(
        tmp_path,
        [
            synthetic_episode(1, length=4, cameras=("scene",)),
            synthetic_episode(4, seed=44, length=4, cameras=("scene",)),
        ],
    )
    assert ks == [-1, 2]
    done = existing_episodes(tmp_path, formats=("mcap",))
    assert [(e.index, e.seed, e.dataset_index, e.success) for e in done] == [
        (0, 0, 0, True),
        (1, 1, 1, True),
        (4, 44, 2, True),
    ]
