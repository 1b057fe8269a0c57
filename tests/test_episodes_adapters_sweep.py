"""Every entry of the episode adapters' table (``ptcore.episodes.adapters._ADAPTERS``, and the
gripper's JointState adapter) on a good message, decoded to the expected fields, and on a
malformed one: a one-line :class:`FieldError` naming the field. The messages are dicts, as a JSON
channel decodes them (the attribute form of CDR / ROS 1 / protobuf goes through the same getters,
``tests/test_episodes_adapters.py``)."""

from __future__ import annotations

import ast
import base64
import copy

import numpy as np
import pytest

from ptcore.episodes import adapters as A
from ptcore.episodes.adapters import FieldError, adapter_for

LOG = 7_000_000_000  # the log time, ns (the Foxglove types fall back on it without a timestamp)
STAMP = {"sec": 12, "nsec": 500}
NS = 12_000_000_500
HEADER = {"stamp": {"sec": 12, "nanosec": 500}, "frame_id": "base"}
POS, QUAT = {"x": 0.1, "y": -0.2, "z": 0.3}, {"x": 0.0, "y": 0.0, "z": 0.6, "w": 0.8}
P, Q = [0.1, -0.2, 0.3], [0.0, 0.0, 0.6, 0.8]
M9 = [float(i) for i in range(9)]
RGB = bytes(range(2 * 3 * 3))  # a 3 x 2 rgb8 image


def _cloud_bytes():
    return np.array([[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], "<f4").tobytes()


FOX_FIELDS = [{"name": k, "offset": 4 * i, "type": 7} for i, k in enumerate("xyz")]
ROS_FIELDS = [{"name": k, "offset": 4 * i, "datatype": 7, "count": 1} for i, k in enumerate("xyz")]

# (kind, type) -> (good message, expected output, (dotted field to break, how, the error's words))
CASES = {
    ("pose", "foxglove.PoseInFrame"): (
        {"timestamp": STAMP, "frame_id": "base", "pose": {"position": POS, "orientation": QUAT}},
        (NS, "base", P, Q),
        ("pose.orientation.w", "drop", "pose.orientation.w"),
    ),
    ("pose", "geometry_msgs/PoseStamped"): (
        {"header": HEADER, "pose": {"position": POS, "orientation": QUAT}},
        (NS, "base", P, Q),
        ("header.stamp", "drop", "header.stamp"),
    ),
    ("pose", "geometry_msgs/TransformStamped"): (
        {"header": HEADER, "child_frame_id": "tcp", "transform": {"translation": POS, "rotation": QUAT}},
        (NS, "base", P, Q),
        ("transform.translation.x", "text", "transform.translation.x must be a number"),
    ),
    ("pose", "foxglove.FrameTransform"): (
        {"timestamp": STAMP, "parent_frame_id": "base", "child_frame_id": "tcp", "translation": POS, "rotation": QUAT},
        (NS, "base", P, Q),
        ("rotation", "drop", "rotation"),
    ),
    ("pose", "foxglove.PosesInFrame"): (
        {"timestamp": STAMP, "frame_id": "base", "poses": [{"position": POS, "orientation": QUAT}]},
        (NS, "base", P, Q),
        ("poses", "twice", "poses holds 2 poses"),
    ),
    ("twist", "ptcore.Twist"): (
        {"timestamp": STAMP, "frame_id": "base", "linear": POS, "angular": POS},
        (NS, "base", P, P),
        ("linear.z", "null", "linear.z"),
    ),
    ("twist", "geometry_msgs/TwistStamped"): (
        {"header": HEADER, "twist": {"linear": POS, "angular": POS}},
        (NS, "base", P, P),
        ("twist.angular", "drop", "twist.angular"),
    ),
    ("matrix", "ptcore.Matrix3"): (
        {"timestamp": STAMP, "matrix": M9},
        (NS, M9),
        ("matrix", "short", "matrix has 8 entries, not 9"),
    ),
    ("matrix", "std_msgs/Float64MultiArray"): (
        {"layout": {"dim": [], "data_offset": 0}, "data": M9},
        (LOG, M9),
        ("data", "short", "data has 8 entries"),
    ),
    ("scalar", "ptcore.Scalar"): (
        {"timestamp": STAMP, "value": 0.04},
        (NS, 0.04),
        ("value", "text", "value must be a number"),
    ),
    ("vector", "ptcore.Vector3Stamped"): (
        {"timestamp": STAMP, "vector": POS},
        (NS, P),
        ("vector.y", "drop", "vector.y"),
    ),
    ("vector", "geometry_msgs/Vector3Stamped"): (
        {"header": HEADER, "vector": POS},
        (NS, P),
        ("header.stamp", "text", "header.stamp is not a time"),
    ),
    ("image", "foxglove.CompressedImage"): (
        {"timestamp": STAMP, "frame_id": "cam", "data": base64.b64encode(b"\xff\xd8jpeg").decode(), "format": "jpeg"},
        (NS, "cam", ("compressed", b"\xff\xd8jpeg", "jpeg")),
        ("data", "text", "data is not valid base64"),
    ),
    ("image", "foxglove.RawImage"): (
        {
            "timestamp": STAMP,
            "frame_id": "cam",
            "width": 3,
            "height": 2,
            "step": 9,
            "encoding": "rgb8",
            "data": base64.b64encode(RGB).decode(),
        },
        (NS, "cam", ("raw", RGB, 3, 2, 9, "rgb8", False)),
        ("encoding", "number", "encoding must be a string"),
    ),
    ("image", "sensor_msgs/Image"): (
        {"header": HEADER, "width": 3, "height": 2, "step": 9, "encoding": "rgb8", "is_bigendian": 0, "data": RGB},
        (NS, "base", ("raw", RGB, 3, 2, 9, "rgb8", False)),
        ("width", "drop", "width"),
    ),
    ("image", "sensor_msgs/CompressedImage"): (
        {"header": HEADER, "format": "png", "data": b"\x89PNG"},
        (NS, "base", ("compressed", b"\x89PNG", "png")),
        ("format", "drop", "format"),
    ),
    ("calibration", "foxglove.CameraCalibration"): (
        {"timestamp": STAMP, "frame_id": "cam", "width": 640, "height": 480, "K": M9, "D": [0.1, 0.0, 0.0, 0.0, 0.0]},
        (NS, "cam", np.reshape(M9, (3, 3)), [0.1, 0.0, 0.0, 0.0, 0.0]),
        ("K", "short", "K has 8 entries, not 9"),
    ),
    ("calibration", "sensor_msgs/CameraInfo"): (
        {"header": HEADER, "width": 640, "height": 480, "k": M9, "d": []},
        (NS, "base", np.reshape(M9, (3, 3)), None),
        ("header.frame_id", "number", "header.frame_id must be a string"),
    ),
    ("tf", "foxglove.FrameTransform"): (
        {"timestamp": STAMP, "parent_frame_id": "base", "child_frame_id": "tag", "translation": POS, "rotation": QUAT},
        [(NS, "base", "tag", P, Q)],
        ("child_frame_id", "drop", "child_frame_id"),
    ),
    ("tf", "foxglove.FrameTransforms"): (
        {
            "transforms": [
                {
                    "timestamp": STAMP,
                    "parent_frame_id": "base",
                    "child_frame_id": "tag",
                    "translation": POS,
                    "rotation": QUAT,
                }
            ]
        },
        [(NS, "base", "tag", P, Q)],
        ("transforms.0.translation.x", "drop", "transforms[0]: missing field translation.x"),
    ),
    ("tf", "tf2_msgs/TFMessage"): (
        {
            "transforms": [
                {"header": HEADER, "child_frame_id": "tag", "transform": {"translation": POS, "rotation": QUAT}}
            ]
        },
        [(NS, "base", "tag", P, Q)],
        ("transforms.0.header", "drop", "transforms[0]: missing field header.stamp"),
    ),
    ("tf", "tf/tfMessage"): (
        {
            "transforms": [
                {"header": HEADER, "child_frame_id": "tag", "transform": {"translation": POS, "rotation": QUAT}}
            ]
        },
        [(NS, "base", "tag", P, Q)],
        ("transforms.0.child_frame_id", "number", "transforms[0]: child_frame_id must be a string"),
    ),
    ("tf", "geometry_msgs/TransformStamped"): (
        {"header": HEADER, "child_frame_id": "tag", "transform": {"translation": POS, "rotation": QUAT}},
        [(NS, "base", "tag", P, Q)],
        ("transform.rotation.x", "null", "transform.rotation.x"),
    ),
    ("points", "foxglove.PointCloud"): (
        {
            "timestamp": STAMP,
            "frame_id": "cam",
            "pose": {},
            "point_stride": 12,
            "fields": FOX_FIELDS,
            "data": base64.b64encode(_cloud_bytes()).decode(),
        },
        (NS, "cam", [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], None),
        ("point_stride", "value:10", "data length 24 is not a multiple of point_stride 10"),
    ),
    ("points", "sensor_msgs/PointCloud2"): (
        {
            "header": HEADER,
            "height": 1,
            "width": 2,
            "fields": ROS_FIELDS,
            "is_bigendian": False,
            "point_step": 12,
            "row_step": 24,
            "data": _cloud_bytes(),
            "is_dense": True,
        },
        (NS, "base", [[0.1, 0.2, 0.3], [0.4, 0.5, 0.6]], None),
        ("fields.0.datatype", "value:42", "fields[0].datatype 42 is not a PointField type"),
    ),
    ("keypoints", "ptcore.Keypoints"): (
        {"timestamp": STAMP, "frame_id": "base", "ids": ["a", "b"], "points": [P, [0.0, 0.0, 0.0]], "source": "tags"},
        (NS, "base", ["a", "b"], [P, [0.0, 0.0, 0.0]], "tags"),
        ("ids", "value:['a']", "1 ids for 2 points"),
    ),
    ("keypoints", "foxglove.PosesInFrame"): (
        {"timestamp": STAMP, "frame_id": "", "poses": [{"position": POS, "orientation": QUAT}]},
        (NS, "base", [0], [P], "given"),
        ("poses.0.position.x", "drop", "position.x"),
    ),
}
JOINT_STATE = (
    {"header": HEADER, "name": ["joint1", "finger_left", "finger_right"], "position": [0.5, 0.02, 0.02]},
    (NS, 0.04),
    ("position", "short", "position has 2 entries for 3 names"),
)


def _node(msg, parts):
    for p in parts:
        msg = msg[int(p)] if isinstance(msg, list) else msg[p]
    return msg


def _break(msg, dotted: str, how: str):
    """A copy of ``msg`` with the field ``dotted`` (list items by index) dropped or corrupted."""
    out = copy.deepcopy(msg)
    *parents, leaf = dotted.split(".")
    node = _node(out, parents)
    if how == "drop":
        del node[leaf]
    elif how == "null":
        node[leaf] = None
    elif how == "text":
        node[leaf] = "not-a-number!"
    elif how == "number":
        node[leaf] = 3
    elif how == "short":
        node[leaf] = node[leaf][:-1]
    elif how == "twice":
        node[leaf] = node[leaf] * 2
    elif how.startswith("value:"):
        node[leaf] = ast.literal_eval(how[len("value:") :])
    else:
        raise AssertionError(how)
    return out


def _assert_same(got, want, where=""):
    """Tuples (and lists of tuples) item by item; strings, bytes, ints, None and lists of strings
    equal; numbers and arrays of numbers to 1e-6 (the clouds' float32)."""
    if isinstance(want, tuple) or (isinstance(want, list) and want and isinstance(want[0], tuple)):
        assert isinstance(got, (list, tuple)) and len(got) == len(want), (where, got)
        for k, (g, w) in enumerate(zip(got, want, strict=True)):
            _assert_same(g, w, f"{where}[{k}]")
    elif isinstance(want, (bytes, str, bool, type(None))) or type(want) is int:
        assert got == want and type(got) is type(want), (where, got, want)
    elif isinstance(want, list) and want and isinstance(want[0], str):
        assert list(got) == want, (where, got, want)
    else:
        np.testing.assert_allclose(np.asarray(got, float), np.asarray(want, float), rtol=0, atol=1e-6, err_msg=where)


def test_every_table_entry_has_a_case():
    assert set(CASES) == set(A._ADAPTERS)
    kinds = {kind for kind, _ in A._ADAPTERS}
    assert kinds == set(A.KINDS.values())  # every role's kind has at least one type


@pytest.mark.parametrize("key", sorted(CASES), ids=lambda k: f"{k[0]}-{k[1]}")
def test_a_good_message_decodes_to_its_fields(key):
    msg, want, _ = CASES[key]
    role = next(r for r, kind in A.KINDS.items() if kind == key[0])
    adapt = adapter_for(role, key[1])
    assert adapt is A._ADAPTERS[key]
    _assert_same(adapt(msg, LOG), want, f"{key}")


@pytest.mark.parametrize("key", sorted(CASES), ids=lambda k: f"{k[0]}-{k[1]}")
def test_a_malformed_message_is_a_one_line_error_naming_the_field(key):
    msg, _, (field, how, words) = CASES[key]
    with pytest.raises(FieldError) as info:
        A._ADAPTERS[key](_break(msg, field, how), LOG)
    text = str(info.value)
    assert words in text and "\n" not in text, text


def test_the_gripper_joint_state():
    msg, want, (field, how, words) = JOINT_STATE
    adapt = adapter_for("gripper", "sensor_msgs/msg/JointState")
    _assert_same(adapt(msg, LOG), want)
    with pytest.raises(FieldError, match=words):
        adapt(_break(msg, field, how), LOG)
    with pytest.raises(FieldError, match="no joints \\['gripper'\\] among"):
        adapter_for("gripper", "sensor_msgs/JointState", gripper_joints=("gripper",))(msg, LOG)
