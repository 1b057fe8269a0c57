"""Episodes as MCAP: write/read round trips, files written by plain mcap + json, errors, atomic writes."""

from __future__ import annotations

import base64
import json
import os
import tracemalloc
from pathlib import Path

import cv2
import numpy as np
import pytest
from _episodes_common import make_episode
from scipy.spatial.transform import Rotation

from ptcore.episodes import LABEL_TOPICS, Episode, EpisodeError, read_episode, write_episode

REPO = Path(__file__).resolve().parents[1]


def test_write_then_read_gives_back_the_same_arrays(tmp_path):
    ep = make_episode()
    path = write_episode(tmp_path / "ep.mcap", ep)
    r = read_episode(path)
    assert r.path == path and r.role == "demonstration" and r.task == "reshelving"
    for name in (
        "stamps",
        "positions",
        "orientations",
        "velocities",
        "angular_velocities",
        "stiffness",
        "damping",
        "gripper",
        "position_std",
        "velocity_var",
    ):
        np.testing.assert_allclose(getattr(r, name), getattr(ep, name), rtol=0, atol=1e-12, err_msg=name)
    # metadata values of every JSON type come back typed; JSON-looking strings stay strings
    assert r.metadata == ep.metadata
    assert r.metadata["note"] == "3" and r.metadata["quoted"] == "true" and r.metadata["n"] == 7
    assert "velocities_computed" not in r.metadata
    cam, ref = r.cameras[0], ep.cameras[0]
    assert np.array_equal(cam.color, ref.color) and cam.color.dtype == np.uint8
    assert np.array_equal(cam.depth, ref.depth) and cam.depth.dtype == np.float32
    np.testing.assert_array_equal(cam.K, ref.K)
    np.testing.assert_array_equal(cam.distortion, ref.distortion)
    np.testing.assert_allclose(cam.T_base_camera, ref.T_base_camera, atol=1e-12)
    assert cam.frame_id == "camera" and cam.stamp == 0.0
    # point clouds travel as float32 x y z
    np.testing.assert_allclose(r.point_clouds[0].points, ep.point_clouds[0].points, atol=1e-7)
    assert r.point_clouds[0].frame_id == "base"
    kp = r.keypoints[0]
    assert kp.ids == [0, 1, "c"] and kp.source == "apriltag"
    np.testing.assert_allclose(kp.points, ep.keypoints[0].points, atol=1e-15)
    # only the files we asked for are there: no temp files left
    assert sorted(os.listdir(tmp_path)) == ["ep.mcap"]


def test_writing_is_deterministic(tmp_path):
    ep = make_episode()
    a = write_episode(tmp_path / "a.mcap", ep).read_bytes()
    b = write_episode(tmp_path / "b.mcap", ep).read_bytes()
    assert a == b


def test_read_selected_topics_only(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", make_episode())
    labels = read_episode(path, topics=LABEL_TOPICS)
    assert labels.cameras == [] and labels.point_clouds == [] and labels.keypoints == []
    assert labels.stiffness.shape == (41, 3, 3)
    # asking for any /ee/* label brings /ee/pose (the stamps) along
    grip = read_episode(path, topics=["/ee/gripper"])
    assert grip.positions.shape == (41, 3) and grip.stiffness is None and grip.gripper.shape == (41,)
    cam = read_episode(path, topics=["/camera/color"])
    assert cam.positions is None and cam.cameras[0].color.shape == (24, 32, 3) and cam.cameras[0].depth is None


def test_velocities_absent_from_the_log_are_computed_and_marked(tmp_path):
    ep = make_episode(m=201, with_camera=False)
    t = ep.stamps
    ep.velocities = ep.angular_velocities = None
    path = write_episode(tmp_path / "ep.mcap", ep)
    r = read_episode(path)
    assert r.metadata["velocities_computed"] is True and r.metadata["angular_velocities_computed"] is True
    true_v = np.column_stack([0.1 * np.cos(t), np.full_like(t, 0.2), 0.02 * t])
    np.testing.assert_allclose(r.velocities[1:-1], true_v[1:-1], atol=1e-4)  # central differences, dt = 50 ms
    # orientation = Rz(0.3 t) Rx(pi): angular velocity 0.3 rad/s about base z
    np.testing.assert_allclose(r.angular_velocities, np.tile([0.0, 0.0, 0.3], (len(t), 1)), atol=1e-9)


def test_labels_at_another_rate_are_interpolated_to_the_pose_stamps(tmp_path):
    path = tmp_path / "plain.mcap"
    t = np.arange(0, 2.0001, 0.01)
    with open(path, "wb") as f:
        w = _plain_writer(f)
        pose, grip = _channel(w, "/ee/pose", "foxglove.PoseInFrame"), _channel(w, "/ee/gripper", "ptcore.Scalar")
        msgs = [(ns, pose, _pose_msg(ns, [ti, 0, 0.2])) for ti, ns in zip(t, _ns(t), strict=False)]
        msgs += [
            (ns, grip, {"timestamp": _stamp(ns), "value": 0.04 * ti})
            for ti, ns in zip(t[::10], _ns(t[::10]), strict=False)
        ]
        for ns, ch, m in sorted(msgs, key=lambda x: x[0]):
            w.add_message(channel_id=ch, log_time=ns, publish_time=ns, data=json.dumps(m).encode())
        w.add_metadata("episode", {"role": "demonstration", "task": "x"})
        w.finish()
    r = read_episode(path)
    np.testing.assert_allclose(r.gripper, 0.04 * t, atol=1e-12)
    assert r.metadata["resampled_topics"] == ["/ee/gripper"]


# ----------------------------------------------------------------------------- plain mcap + json files


def _plain_writer(f, **kw):
    from mcap.writer import Writer

    w = Writer(f, **kw)
    w.start(profile="", library="plain test writer")
    w._pt_schemas = {}
    return w


def _channel(w, topic, schema_name):
    # the Foxglove schemas exactly as shipped in schemas/
    if schema_name not in w._pt_schemas:
        data = (REPO / "schemas" / f"{schema_name}.json").read_bytes()
        w._pt_schemas[schema_name] = w.register_schema(name=schema_name, encoding="jsonschema", data=data)
    return w.register_channel(topic=topic, message_encoding="json", schema_id=w._pt_schemas[schema_name])


def _ns(t):
    return [int(round(x * 1e9)) for x in np.atleast_1d(t)]


def _stamp(ns):
    return {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}


def _pose_msg(ns, p, q=(1.0, 0.0, 0.0, 0.0)):
    return {
        "timestamp": _stamp(ns),
        "frame_id": "base",
        "pose": {
            "position": dict(zip("xyz", map(float, p), strict=False)),
            "orientation": dict(zip("xyzw", map(float, q), strict=False)),
        },
    }


def test_a_file_written_by_plain_mcap_and_json_with_foxglove_schemas_reads(tmp_path):
    import cv2

    rng = np.random.default_rng(1)
    path = tmp_path / "recorded.mcap"
    t = np.linspace(10.0, 12.0, 101)  # absolute stamps, 50 Hz
    color = rng.integers(0, 256, (48, 64, 3), dtype=np.uint8)
    depth_mm = rng.integers(400, 2000, (48, 64)).astype(np.uint16)
    pts = rng.uniform(-0.2, 0.2, (50, 3))
    T_link = np.eye(4)
    T_link[:3, 3] = [1.0, 0.0, 0.5]
    # ROS link -> optical: optical x = -link y, y = -link z, z = link x
    R_opt = Rotation.from_matrix(np.array([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]]))
    with open(path, "wb") as f:
        w = _plain_writer(f)
        ch = {
            topic: _channel(w, topic, name)
            for topic, name in [
                ("/ee/pose", "foxglove.PoseInFrame"),
                ("/camera/color", "foxglove.CompressedImage"),
                ("/camera/depth", "foxglove.RawImage"),
                ("/camera/calibration", "foxglove.CameraCalibration"),
                ("/tf", "foxglove.FrameTransform"),
                ("/scene/points", "foxglove.PointCloud"),
            ]
        }
        ch["/other"] = w.register_channel(topic="/other", message_encoding="json", schema_id=0)
        n0 = _ns(9.9)[0]
        ok, jpg = cv2.imencode(".png", color[:, :, ::-1])
        b64 = lambda b: base64.b64encode(b).decode()
        # padded rows (step > width * 2) as drivers do
        padded = np.zeros((48, 80), np.uint16)
        padded[:, :64] = depth_mm
        pc_data = np.zeros(len(pts), dtype=[("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("i", "<f4")])
        pc_data["x"], pc_data["y"], pc_data["z"] = pts.T
        pc_data["x"][3] = np.nan  # an invalid point is dropped
        messages = [
            (
                n0,
                "/tf",
                {
                    "timestamp": _stamp(n0),
                    "parent_frame_id": "base",
                    "child_frame_id": "camera_link",
                    "translation": {"x": 1.0, "y": 0.0, "z": 0.5},
                    "rotation": {"x": 0, "y": 0, "z": 0, "w": 1},
                },
            ),
            (
                n0,
                "/tf",
                {
                    "timestamp": _stamp(n0),
                    "parent_frame_id": "camera_link",
                    "child_frame_id": "camera_optical",
                    "translation": {"x": 0, "y": 0, "z": 0},
                    "rotation": dict(zip("xyzw", R_opt.as_quat().tolist(), strict=False)),
                },
            ),
            (
                n0,
                "/camera/calibration",
                {
                    "timestamp": _stamp(n0),
                    "frame_id": "camera_optical",
                    "width": 64,
                    "height": 48,
                    "distortion_model": "plumb_bob",
                    "D": [0.1, 0, 0, 0, 0],
                    "K": [50.0, 0, 31.5, 0, 50.0, 23.5, 0, 0, 1],
                    "R": [1, 0, 0, 0, 1, 0, 0, 0, 1],
                    "P": [50.0, 0, 31.5, 0, 0, 50.0, 23.5, 0, 0, 0, 1, 0],
                },
            ),
            (
                n0,
                "/camera/color",
                {"timestamp": _stamp(n0), "frame_id": "camera_optical", "format": "png", "data": b64(jpg.tobytes())},
            ),
            (
                n0 + 200_000,
                "/camera/depth",
                {
                    "timestamp": _stamp(n0 + 200_000),
                    "frame_id": "camera_optical",
                    "width": 64,
                    "height": 48,
                    "encoding": "16UC1",
                    "step": 160,
                    "data": b64(padded.tobytes()),
                },
            ),
            (
                n0,
                "/scene/points",
                {
                    "timestamp": _stamp(n0),
                    "frame_id": "camera_link",
                    "pose": {
                        "position": {"x": 0.0, "y": 0.0, "z": 0.1},
                        "orientation": {"x": 0, "y": 0, "z": 0, "w": 1},
                    },
                    "point_stride": 28,
                    "data": b64(pc_data.tobytes()),
                    "fields": [
                        {"name": "x", "offset": 0, "type": 8},
                        {"name": "y", "offset": 8, "type": 8},
                        {"name": "z", "offset": 16, "type": 8},
                        {"name": "i", "offset": 24, "type": 7},
                    ],
                },
            ),
            (n0, "/other", {"anything": 1}),
        ]
        messages += [
            (ns, "/ee/pose", _pose_msg(ns, [0.4 + 0.1 * ti, 0.0, 0.3])) for ti, ns in zip(t, _ns(t), strict=False)
        ]
        for ns, topic, m in sorted(messages, key=lambda x: x[0]):
            w.add_message(channel_id=ch[topic], log_time=ns, publish_time=ns, data=json.dumps(m).encode())
        w.add_metadata("episode", {"role": "demonstration", "task": "cleaning", "operator": "alice", "trial": "3"})
        w.finish()

    ep = read_episode(path)
    assert ep.role == "demonstration" and ep.task == "cleaning"
    assert ep.metadata["operator"] == "alice" and ep.metadata["trial"] == 3  # a plain "3" reads as JSON
    np.testing.assert_allclose(ep.stamps, t, atol=1e-9)
    np.testing.assert_allclose(ep.positions[:, 0], 0.4 + 0.1 * t, atol=1e-12)
    np.testing.assert_allclose(ep.velocities, np.tile([0.1, 0, 0], (101, 1)), atol=1e-9)
    assert ep.metadata["velocities_computed"] is True
    assert len(ep.cameras) == 1  # colour and depth 0.2 ms apart are one frame
    cam = ep.cameras[0]
    assert cam.frame_id == "camera_optical"
    assert np.array_equal(cam.color, color)
    np.testing.assert_allclose(cam.depth, depth_mm / 1000.0, rtol=1e-6)  # 16UC1 millimetres -> metres
    np.testing.assert_allclose(cam.K, [[50, 0, 31.5], [0, 50, 23.5], [0, 0, 1]])
    np.testing.assert_allclose(cam.distortion, [0.1, 0, 0, 0, 0])
    T_expected = T_link.copy()
    T_expected[:3, :3] = R_opt.as_matrix()
    np.testing.assert_allclose(cam.T_base_camera, T_expected, atol=1e-12)  # chained base -> link -> optical
    # optical z of the camera must be the link's x (ROS convention)
    np.testing.assert_allclose(cam.T_base_camera[:3, 2], [1, 0, 0], atol=1e-12)
    pc = ep.point_clouds[0]
    assert pc.frame_id == "base" and pc.points.shape == (49, 3)  # the NaN point dropped, moved to base via /tf
    np.testing.assert_allclose(pc.points, np.delete(pts, 3, axis=0) + [1.0, 0.0, 0.6], atol=1e-12)


def test_a_file_without_index_or_summary_reads(tmp_path):
    from mcap.writer import IndexType

    path = tmp_path / "noindex.mcap"
    t = np.arange(5) * 0.1
    with open(path, "wb") as f:
        w = _plain_writer(
            f,
            use_chunking=False,
            index_types=IndexType.NONE,
            use_summary_offsets=False,
            use_statistics=False,
            repeat_channels=False,
            repeat_schemas=False,
        )
        ch = _channel(w, "/ee/pose", "foxglove.PoseInFrame")
        for ti, ns in zip(t, _ns(t), strict=False):
            w.add_message(
                channel_id=ch, log_time=ns, publish_time=ns, data=json.dumps(_pose_msg(ns, [ti, 0, 0])).encode()
            )
        w.add_metadata("episode", {"role": "demonstration", "task": "x"})
        w.finish()
    ep = read_episode(path)
    np.testing.assert_allclose(ep.positions[:, 0], t)


# ----------------------------------------------------------------------------- errors


def _write_plain(path, messages, metadata=None, schema_name="foxglove.PoseInFrame", topic="/ee/pose"):
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        data = (
            (REPO / "schemas" / f"{schema_name}.json").read_bytes()
            if (REPO / "schemas" / f"{schema_name}.json").exists()
            else b'{"type": "object"}'
        )
        sid = w.register_schema(name=schema_name, encoding="jsonschema", data=data)
        ch = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for ns, m in messages:
            w.add_message(
                channel_id=ch, log_time=ns, publish_time=ns, data=m if isinstance(m, bytes) else json.dumps(m).encode()
            )
        w.add_metadata("episode", metadata or {"role": "demonstration", "task": "x"})
        w.finish()
    return path


def _poses(t, nan_at=None):
    out = []
    for i, (ti, ns) in enumerate(zip(t, _ns(t), strict=False)):
        p = [ti, 0.0, 0.0]
        if i == nan_at:
            out.append((ns, json.dumps(_pose_msg(ns, p)).replace(f'"x": {float(ti)!r}', '"x": NaN', 1).encode()))
        else:
            out.append((ns, _pose_msg(ns, p)))
    return out


def _bad_files(tmp_path):
    good = write_episode(tmp_path / "good.mcap", make_episode())
    data = good.read_bytes()
    truncated = tmp_path / "truncated.mcap"
    truncated.write_bytes(data[: int(len(data) * 0.9)])
    t = np.arange(10) * 0.1
    missing = _write_plain(
        tmp_path / "missing.mcap",
        [(0, {"timestamp": _stamp(0), "value": 1.0})],
        schema_name="ptcore.Scalar",
        topic="/ee/gripper",
    )
    unknown = _write_plain(tmp_path / "unknown.mcap", _poses(t), schema_name="my.Pose")
    msgs = _poses(t)
    ns5 = msgs[5][0]
    msgs[5] = (ns5, _pose_msg(ns5 - 300_000_000, [0.5, 0, 0]))  # the message's own stamp goes back in time
    nonmono = _write_plain(tmp_path / "nonmonotonic.mcap", msgs)
    nan = _write_plain(tmp_path / "nan.mcap", _poses(t, nan_at=4))
    null = _write_plain(
        tmp_path / "null.mcap",
        [
            (
                ns,
                _pose_msg(ns, [0, 0, 0])
                if i != 2
                else {
                    **_pose_msg(ns, [0, 0, 0]),
                    "pose": {"position": {"x": None, "y": 0, "z": 0}, "orientation": {"w": 1}},
                },
            )
            for i, (ti, ns) in enumerate(zip(t, _ns(t), strict=False))
        ],
    )
    return {
        "truncated": (truncated, "/camera/depth|/ee/|/scene/|/tf|/camera/"),
        "missing": (missing, "/ee/pose"),
        "unknown": (unknown, "/ee/pose"),
        "nonmonotonic": (nonmono, "/ee/pose"),
        "nan": (nan, "/ee/pose"),
        "null": (null, "/ee/pose"),
    }


@pytest.mark.parametrize("case", ["truncated", "missing", "unknown", "nonmonotonic", "nan", "null"])
def test_bad_files_give_one_line_errors_naming_file_and_topic_and_leave_no_output(tmp_path, case):
    import re

    path, topic = _bad_files(tmp_path)[case]
    out = tmp_path / "out" / "converted.mcap"
    before = sorted(os.listdir(tmp_path))
    with pytest.raises(EpisodeError) as info:
        write_episode(out, read_episode(path))  # a read -> write pipeline
    msg = str(info.value)
    assert "\n" not in msg
    assert msg.startswith(f"{path}: ")
    assert re.search(topic, msg), msg
    assert isinstance(info.value, ValueError)
    assert not out.parent.exists() or os.listdir(out.parent) == []
    assert sorted(os.listdir(tmp_path)) == before
    expected = {
        "truncated": "truncated",
        "missing": "missing required topic",
        "unknown": "unknown schema 'my.Pose'",
        "nonmonotonic": "non-monotonic time",
        "nan": "NaN",
        "null": "NaN",
    }[case]
    assert expected in msg


def test_not_an_mcap_file_and_a_missing_file(tmp_path):
    junk = tmp_path / "junk.mcap"
    junk.write_bytes(b"this is not an mcap file at all" * 10)
    with pytest.raises(EpisodeError, match="junk.mcap: .*corrupt"):
        read_episode(junk)
    with pytest.raises(FileNotFoundError, match="nope.mcap"):
        read_episode(tmp_path / "nope.mcap")


def test_non_unit_quaternion_and_duplicate_stamps_are_errors(tmp_path):
    t = np.arange(4) * 0.1
    bad_q = _write_plain(tmp_path / "q.mcap", [(ns, _pose_msg(ns, [0, 0, 0], q=(0, 0, 0, 2.0))) for ns in _ns(t)])
    with pytest.raises(EpisodeError, match=r"q.mcap: /ee/pose: quaternion .* norm 2"):
        read_episode(bad_q)
    dup = _write_plain(tmp_path / "dup.mcap", [(ns, _pose_msg(ns, [0, 0, 0])) for ns in _ns([0.0, 0.1, 0.1, 0.2])])
    with pytest.raises(EpisodeError, match=r"dup.mcap: /ee/pose: non-monotonic time"):
        read_episode(dup)


def test_a_scene_needs_an_observation(tmp_path):
    path = _write_plain(
        tmp_path / "scene.mcap",
        [(0, {"timestamp": _stamp(0), "value": 1.0})],
        metadata={"role": "scene", "task": "x"},
        schema_name="ptcore.Scalar",
        topic="/other",
    )
    with pytest.raises(EpisodeError, match=r"scene.mcap: /camera/color\|camera/depth.*missing required topic"):
        read_episode(path)


# ----------------------------------------------------------------------------- writing safety


def test_write_refuses_to_overwrite_by_default_and_never_overwrites_an_input(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", make_episode())
    original = path.read_bytes()
    with pytest.raises(FileExistsError, match="ep.mcap"):
        write_episode(path, make_episode())
    ep = read_episode(path)
    with pytest.raises(ValueError, match="refusing to overwrite an input"):
        write_episode(path, ep, overwrite=True)  # its own input
    other = write_episode(tmp_path / "other.mcap", make_episode())
    with pytest.raises(ValueError, match="refusing to overwrite an input"):
        write_episode(other, make_episode(), overwrite=True, protect=[path, other])
    link = tmp_path / "link.mcap"
    link.symlink_to(path)
    with pytest.raises(ValueError, match="refusing to overwrite an input"):
        write_episode(link, ep, overwrite=True)  # the same file under another name
    assert path.read_bytes() == original
    write_episode(other, make_episode(m=5), overwrite=True)  # an explicit overwrite of a non-input is fine
    assert len(read_episode(other)) == 5


def test_a_failed_write_leaves_no_partial_file_and_keeps_the_old_one(tmp_path):
    path = write_episode(tmp_path / "ep.mcap", make_episode())
    original = path.read_bytes()
    bad = make_episode()
    bad.positions[7, 1] = np.nan
    with pytest.raises(ValueError, match=r"ep.mcap: positions: NaN or inf at index 7"):
        write_episode(path, bad, overwrite=True)
    bad = make_episode()
    bad.stamps[3] = bad.stamps[2]
    with pytest.raises(ValueError, match="non-monotonic time at index 3"):
        write_episode(tmp_path / "new.mcap", bad)
    bad = make_episode()
    bad.cameras[0].color = np.zeros((0, 0, 3), np.uint8)  # fails while encoding, after the file was opened
    with pytest.raises(cv2.error):  # OpenCV refuses to encode an empty image
        write_episode(path, bad, overwrite=True)
    assert sorted(os.listdir(tmp_path)) == ["ep.mcap"]
    assert path.read_bytes() == original


def test_episode_validate_names_the_field():
    ep = make_episode(with_camera=False)
    ep.stiffness = ep.stiffness[:, :2]
    with pytest.raises(ValueError, match=r"stiffness must have shape \(41, 3, 3\)"):
        ep.validate()
    with pytest.raises(ValueError, match="role"):
        Episode(role="demo").validate()
    with pytest.raises(ValueError, match="needs an observation"):
        Episode(role="scene").validate()


# ----------------------------------------------------------------------------- streaming


def _peak(fn):
    tracemalloc.start()
    try:
        out = fn()
        return out, tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()


def test_reading_a_large_log_streams(tmp_path):
    """Iterating all messages or reading the labels of a 30 MB log holds about a chunk, not the file.

    (mcap's own ``log_time_order=False`` queues every chunk first: ~50 MB peak on this file.)"""
    from ptcore.bench.episodes import write_large_log
    from ptcore.episodes import iter_messages

    path = tmp_path / "large.mcap"
    counts = write_large_log(path, size_mb=30)
    size = path.stat().st_size
    n, peak = _peak(lambda: sum(1 for _ in iter_messages(path)))
    assert n == counts["messages"]
    assert peak < 0.5 * size, f"iteration peak {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"
    ep, peak = _peak(lambda: read_episode(path, topics=LABEL_TOPICS))
    assert len(ep) == counts["labels"] and ep.cameras == []
    assert peak < 0.5 * size, f"labels peak {peak / 1e6:.1f} MB for a {size / 1e6:.1f} MB file"
