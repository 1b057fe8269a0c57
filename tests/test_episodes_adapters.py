"""The message adapters on the layouts the sample data does not exercise: image encodings, cloud
layouts, 6x6 matrices, Foxglove list types in JSON, a decoder package that is not installed."""

from __future__ import annotations

import json

import numpy as np
import pytest

from ptcore.episodes import EpisodeError, read_episode
from ptcore.episodes.adapters import FieldError, adapter_for
from ptcore.episodes.reader import _decode_image


@pytest.mark.parametrize(
    "enc, channels, dtype",
    [
        ("rgb8", 3, "u1"),
        ("bgr8", 3, "u1"),
        ("rgba8", 4, "u1"),
        ("bgra8", 4, "u1"),
        ("mono8", 1, "u1"),
        ("16UC1", 1, "<u2"),
        ("32FC1", 1, "<f4"),
    ],
)
def test_raw_image_encodings_with_row_padding(enc, channels, dtype):
    rng = np.random.default_rng(1)
    h, w = 5, 7
    img = (rng.uniform(0, 200, (h, w, channels))).astype(dtype)
    row = w * channels * np.dtype(dtype).itemsize
    step = row + 3  # padded rows
    data = b"".join(img[r].tobytes() + b"\0\0\0" for r in range(h))
    out, got_enc = _decode_image(("raw", data, w, h, step, enc, False))
    assert got_enc == enc
    expect = img if channels > 1 else img[:, :, 0]
    if enc.startswith("bgr"):
        expect = img[:, :, 2::-1]
    elif channels == 4:
        expect = img[:, :, :3]
    np.testing.assert_array_equal(out, expect)


def test_big_endian_16uc1():
    img = (np.arange(12).reshape(3, 4) * 300).astype(">u2")
    out, _ = _decode_image(("raw", img.tobytes(), 4, 3, 8, "16UC1", True))
    np.testing.assert_array_equal(out, img.astype(np.uint16))


def test_an_image_too_short_for_its_size_is_an_error():
    with pytest.raises(ValueError, match=r"40 bytes do not hold a 7x5 rgb8 image with step 21"):
        _decode_image(("raw", b"\0" * 40, 7, 5, 21, "rgb8", False))


class _Obj:
    def __init__(self, **kw):
        self.__dict__.update(kw)


def _header(ns=1_500_000_000, frame="cam"):
    return _Obj(stamp=_Obj(sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame)


def test_an_organised_pointcloud2_with_padded_rows_and_nans():
    h, w, step = 3, 4, 16  # x y z float32 + 4 bytes of intensity
    pts = np.arange(h * w * 3, dtype="<f4").reshape(h, w, 3)
    pts[1, 2] = np.nan
    rows = []
    for r in range(h):
        rec = np.zeros(
            w,
            dtype=np.dtype(
                {"names": ["x", "y", "z", "i"], "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 12], "itemsize": step}
            ),
        )
        rec["x"], rec["y"], rec["z"] = pts[r, :, 0], pts[r, :, 1], pts[r, :, 2]
        rows.append(rec.tobytes() + b"\xee" * 8)  # row_step = w * step + 8
    fields = [_Obj(name=k, offset=o, datatype=7, count=1) for k, o in (("x", 0), ("y", 4), ("z", 8), ("intensity", 12))]
    msg = _Obj(
        header=_header(),
        height=h,
        width=w,
        fields=fields,
        is_bigendian=False,
        point_step=step,
        row_step=w * step + 8,
        data=b"".join(rows),
        is_dense=False,
    )
    ns, frame, out, pose = adapter_for("points", "sensor_msgs/msg/PointCloud2")(msg, 0)
    assert ns == 1_500_000_000 and frame == "cam" and pose is None
    expect = pts.reshape(-1, 3)
    expect = expect[np.all(np.isfinite(expect), axis=1)]
    np.testing.assert_array_equal(out, expect.astype(float))


def test_pointcloud2_float64_fields_in_another_order():
    pts = np.random.default_rng(2).normal(size=(6, 3))
    rec = np.zeros(
        6, dtype=np.dtype({"names": ["z", "x", "y"], "formats": ["<f8"] * 3, "offsets": [0, 8, 16], "itemsize": 24})
    )
    rec["x"], rec["y"], rec["z"] = pts[:, 0], pts[:, 1], pts[:, 2]
    fields = [_Obj(name=k, offset=o, datatype=8, count=1) for k, o in (("z", 0), ("x", 8), ("y", 16))]
    msg = _Obj(
        header=_header(),
        height=1,
        width=6,
        fields=fields,
        is_bigendian=False,
        point_step=24,
        row_step=144,
        data=rec.tobytes(),
        is_dense=True,
    )
    np.testing.assert_array_equal(adapter_for("points", "sensor_msgs/PointCloud2")(msg, 0)[2], pts)


def test_a_6x6_cartesian_stiffness_gives_its_translational_block_and_other_sizes_are_errors():
    K = np.arange(36, dtype=float).reshape(6, 6)
    adapt = adapter_for("stiffness", "std_msgs/msg/Float64MultiArray")
    ns, vals = adapt(_Obj(layout=None, data=K.ravel()), 7)
    assert ns == 7
    np.testing.assert_array_equal(np.reshape(vals, (3, 3)), K[:3, :3])
    with pytest.raises(FieldError, match="holds 9 \\(3x3\\) or 36 \\(6x6\\)"):
        adapt(_Obj(layout=None, data=np.zeros(4)), 0)


def test_joint_state_gripper_needs_finger_joints_or_named_ones():
    msg = _Obj(
        header=_header(),
        name=["fr3_joint1", "fr3_finger_joint1", "fr3_finger_joint2"],
        position=[0.3, 0.01, 0.015],
        velocity=[],
        effort=[],
    )
    assert adapter_for("gripper", "sensor_msgs/msg/JointState")(msg, 0)[1] == pytest.approx(0.025)
    assert adapter_for("gripper", "sensor_msgs/msg/JointState", ["fr3_joint1"])(msg, 0)[1] == pytest.approx(0.3)
    with pytest.raises(
        FieldError, match=r"no finger joints among \['a', 'b'\]: name the gripper's joints with gripper_joints"
    ):
        adapter_for("gripper", "sensor_msgs/JointState")(_Obj(header=_header(), name=["a", "b"], position=[0, 0]), 0)


def _json_file(path, topic, schema, messages):
    from mcap.writer import Writer

    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema(name=schema, encoding="jsonschema", data=b'{"type": "object"}')
        ch = w.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for ns, m in messages:
            w.add_message(channel_id=ch, log_time=ns, publish_time=ns, data=json.dumps(m).encode())
        w.finish()
    return path


def _stamp(ns):
    return {"sec": ns // 10**9, "nsec": ns % 10**9}


def test_foxglove_json_poses_in_frame_as_keypoints_and_frame_transforms_on_tf(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "kp.mcap"
    poses = [
        {"position": {"x": 0.1 * i, "y": 0.2, "z": 0.0}, "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}
        for i in range(4)
    ]
    tfs = {
        "transforms": [
            {
                "timestamp": _stamp(0),
                "parent_frame_id": "base",
                "child_frame_id": "table",
                "translation": {"x": 1.0, "y": 0.0, "z": 0.5},
                "rotation": {"x": 0, "y": 0, "z": 0, "w": 1},
            }
        ]
    }
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        s1 = w.register_schema(name="foxglove.PosesInFrame", encoding="jsonschema", data=b'{"type": "object"}')
        s2 = w.register_schema(name="foxglove.FrameTransforms", encoding="jsonschema", data=b'{"type": "object"}')
        c1 = w.register_channel(topic="/markers", message_encoding="json", schema_id=s1)
        c2 = w.register_channel(topic="/tf", message_encoding="json", schema_id=s2)
        w.add_message(channel_id=c2, log_time=0, publish_time=0, data=json.dumps(tfs).encode())
        w.add_message(
            channel_id=c1,
            log_time=0,
            publish_time=0,
            data=json.dumps({"timestamp": _stamp(0), "frame_id": "table", "poses": poses}).encode(),
        )
        w.finish()
    p = tmp_path / "p.toml"
    p.write_text('[topics]\nkeypoints = "/markers"\n[episode]\nrole = "scene"\ntask = "t"\n')
    ep = read_episode(path, profile=p)
    assert ep.role == "scene" and ep.task == "t"
    kp = ep.keypoints[0]
    assert kp.ids == [0, 1, 2, 3] and kp.frame_id == "base"
    np.testing.assert_allclose(kp.points, [[1.0 + 0.1 * i, 0.2, 0.5] for i in range(4)])


def test_a_decoder_package_that_is_not_installed_says_which_to_install(tmp_path, monkeypatch):
    from _recordings import write_rosbag2

    from ptcore.episodes import decoders

    bag = write_rosbag2(tmp_path / "bag", read_episode("data/reshelving/demonstration.mcap", topics=["/ee/pose"]))
    monkeypatch.setitem(decoders.SUPPORTED_ENCODINGS, "cdr", ("not_an_installed_module", "mcap-ros2-support"))
    with pytest.raises(EpisodeError) as info:
        read_episode(bag)
    msg = str(info.value)
    assert "/ee/pose: message encoding 'cdr' needs the mcap-ros2-support package (pip install mcap-ros2-support)" in msg
    assert "\n" not in msg


def test_compressed_depth_16uc1_from_image_transport():
    import struct

    import cv2

    depth_mm = np.arange(20, dtype=np.uint16).reshape(4, 5) * 37 + 400
    png = cv2.imencode(".png", depth_mm)[1].tobytes()
    data = struct.pack("<iff", 0, 0.0, 0.0) + png  # compressedDepth's ConfigHeader (format, depthQuantA, depthQuantB)
    out, _ = _decode_image(("compressed", data, "16UC1; compressedDepth png"))
    np.testing.assert_array_equal(out, depth_mm)
    with pytest.raises(ValueError, match="only 16UC1"):
        _decode_image(("compressed", data, "32FC1; compressedDepth png"))


def test_frame_transforms_on_the_projects_tf_topic_read_and_validate(tmp_path):
    """foxglove.FrameTransforms (what Foxglove SDK users publish on /tf) was an 'unknown schema'."""
    from mcap.writer import Writer

    from ptcore.episodes.inspect import validate_file
    from ptcore.episodes.schemas import schema_json
    from ptcore.episodes.writer import _time

    src = read_episode("data/reshelving/scene_1.mcap")
    T = src.cameras[0].T_base_camera
    from scipy.spatial.transform import Rotation

    q = Rotation.from_matrix(T[:3, :3]).as_quat()
    path = tmp_path / "fox.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        s_tf = w.register_schema(name="foxglove.FrameTransforms", encoding="jsonschema", data=b'{"type": "object"}')
        s_kp = w.register_schema(
            name="ptcore.Keypoints", encoding="jsonschema", data=schema_json("ptcore.Keypoints").encode()
        )
        c_tf = w.register_channel(topic="/tf", message_encoding="json", schema_id=s_tf)
        c_kp = w.register_channel(topic="/scene/keypoints", message_encoding="json", schema_id=s_kp)
        tf = {
            "transforms": [
                {
                    "timestamp": _time(0),
                    "parent_frame_id": "base",
                    "child_frame_id": "camera",
                    "translation": dict(zip("xyz", T[:3, 3], strict=False)),
                    "rotation": dict(zip("xyzw", q, strict=False)),
                }
            ]
        }
        w.add_message(channel_id=c_tf, log_time=0, publish_time=0, data=json.dumps(tf).encode())
        kp = {
            "timestamp": _time(0),
            "frame_id": "camera",
            "source": "given",
            "ids": [0, 1],
            "points": [[0, 0, 1], [0.1, 0, 1]],
        }
        w.add_message(channel_id=c_kp, log_time=0, publish_time=0, data=json.dumps(kp).encode())
        w.add_metadata("episode", {"role": "scene", "task": "x"})
        w.finish()
    ep = read_episode(path)
    np.testing.assert_allclose(
        ep.keypoints[0].points, (T[:3, :3] @ np.array([[0, 0, 1], [0.1, 0, 1]]).T).T + T[:3, 3], atol=1e-12
    )
    assert validate_file(path) == (2, [])


def test_roles_are_guessed_from_a_full_franka_and_realsense_topic_list():
    from ptcore.episodes.profile import guess_roles

    channels = {
        "/franka_robot_state_broadcaster/current_pose": "geometry_msgs/msg/PoseStamped",
        "/franka_robot_state_broadcaster/last_desired_pose": "geometry_msgs/msg/PoseStamped",
        "/franka_robot_state_broadcaster/desired_end_effector_twist": "geometry_msgs/msg/TwistStamped",
        "/franka_robot_state_broadcaster/measured_joint_states": "sensor_msgs/msg/JointState",
        "/joint_states": "sensor_msgs/msg/JointState",
        "/franka_gripper/joint_states": "sensor_msgs/msg/JointState",
        "/cartesian_impedance_controller/stiffness": "std_msgs/msg/Float64MultiArray",
        "/cartesian_impedance_controller/damping": "std_msgs/msg/Float64MultiArray",
        "/camera/camera/color/image_raw": "sensor_msgs/msg/Image",
        "/camera/camera/color/image_raw/compressed": "sensor_msgs/msg/CompressedImage",
        "/camera/camera/depth/image_rect_raw": "sensor_msgs/msg/Image",
        "/camera/camera/aligned_depth_to_color/image_raw": "sensor_msgs/msg/Image",
        "/camera/camera/aligned_depth_to_color/image_raw/compressedDepth": "sensor_msgs/msg/CompressedImage",
        "/camera/camera/color/camera_info": "sensor_msgs/msg/CameraInfo",
        "/camera/camera/depth/camera_info": "sensor_msgs/msg/CameraInfo",
        "/camera/camera/aligned_depth_to_color/camera_info": "sensor_msgs/msg/CameraInfo",
        "/camera/camera/depth/color/points": "sensor_msgs/msg/PointCloud2",
        "/tf": "tf2_msgs/msg/TFMessage",
        "/tf_static": "tf2_msgs/msg/TFMessage",
        "/rosout": "rcl_interfaces/msg/Log",
    }
    roles, notes = guess_roles(channels)
    assert roles == {
        "pose": "/franka_robot_state_broadcaster/current_pose",
        "twist": "/franka_robot_state_broadcaster/desired_end_effector_twist",
        "stiffness": "/cartesian_impedance_controller/stiffness",
        "damping": "/cartesian_impedance_controller/damping",
        "gripper": "/franka_gripper/joint_states",
        "color": "/camera/camera/color/image_raw",
        "depth": "/camera/camera/aligned_depth_to_color/image_raw",
        "calibration": "/camera/camera/color/camera_info",
        "points": "/camera/camera/depth/color/points",
        "tf": ["/tf", "/tf_static"],
    }, roles
    assert notes == {}
    # two topics nothing separates: left open, with the candidates named
    roles, notes = guess_roles({"/a/pose": "geometry_msgs/msg/PoseStamped", "/b/pose": "geometry_msgs/msg/PoseStamped"})
    assert "pose" not in roles and notes["pose"].startswith("ambiguous: /a/pose, /b/pose")
