"""Adapters from the standard message types to the episode's arrays, the same whatever the encoding.

A decoded message is a dict (JSON) or an object with attributes (CDR, ROS 1, protobuf); the field
names are the types' own (``header.stamp``, ``timestamp``, ...). Every field an adapter uses is
required and type-checked, except those documented as optional (a missing ``timestamp`` on a
JSON message falls back on the log time, a missing ``frame_id`` means the base frame).
Failures raise :class:`FieldError` saying which field; the reader adds file, topic and index.
"""

from __future__ import annotations

import base64
import numbers

import numpy as np

from ptcore.episodes.profile import normalize_type

__all__ = ["FieldError", "adapter_for", "KINDS"]

_MISSING = object()


class FieldError(ValueError):
    """A required field is missing or has the wrong type (the message names the field path)."""


def _get(msg, name: str, default=_MISSING):
    if isinstance(msg, dict):
        value = msg.get(name, _MISSING)
    else:
        value = getattr(msg, name, _MISSING)
    if value is _MISSING:
        if default is _MISSING:
            raise FieldError(f"missing field {name}")
        return default
    return value


def _path(msg, dotted: str, default=_MISSING):
    cur = msg
    parts = dotted.split(".")
    for k, part in enumerate(parts):
        try:
            cur = _get(cur, part, default)
        except FieldError:
            raise FieldError(f"missing field {dotted}") from None
        if cur is default and default is not _MISSING and k < len(parts) - 1:
            return default
        if cur is None and k < len(parts) - 1:
            raise FieldError(f"field {'.'.join(parts[: k + 1])} is null")
    return cur


_PLAIN = (float, int)


def _num(value, where: str) -> float:
    if type(value) in _PLAIN:  # the common case, without the ABC checks below
        return float(value)
    if isinstance(value, bool) or not isinstance(value, (numbers.Real, np.number)):
        if value is None:
            raise FieldError(f"NaN or null in {where}")
        raise FieldError(f"{where} must be a number, got {type(value).__name__} {str(value)[:40]!r}")
    return float(value)


def _str(value, where: str) -> str:
    if not isinstance(value, str):
        raise FieldError(f"{where} must be a string, got {type(value).__name__}")
    return value


def _vec(msg, dotted: str, keys="xyz") -> list[float]:
    obj = _path(msg, dotted)
    if obj is None:
        raise FieldError(f"field {dotted} is null")
    return [_num(_get(obj, k), f"{dotted}.{k}") if _has(obj, k) else _missing(f"{dotted}.{k}") for k in keys]


def _has(obj, k) -> bool:
    return (k in obj) if isinstance(obj, dict) else hasattr(obj, k)


def _missing(where):
    raise FieldError(f"missing field {where}")


def _numbers(value, where: str, n: int | None = None) -> np.ndarray:
    if isinstance(value, np.ndarray):
        arr = value.astype(float).ravel()
    else:
        try:
            items = list(value)
        except TypeError:
            raise FieldError(f"{where} must be an array of numbers, got {type(value).__name__}") from None
        if all(type(v) in _PLAIN for v in items):
            arr = np.array(items, dtype=float)
        else:
            arr = np.array([_num(v, f"{where}[{i}]") for i, v in enumerate(items)], dtype=float)
    if n is not None and arr.size != n:
        raise FieldError(f"{where} has {arr.size} entries, not {n}")
    return arr


def _bytes(value, where: str) -> bytes:
    if isinstance(value, str):  # JSON: base64
        try:
            return base64.b64decode(value, validate=True)
        except (ValueError, TypeError):
            raise FieldError(f"{where} is not valid base64") from None
    if isinstance(value, (bytes, bytearray, memoryview)):
        return bytes(value)
    if isinstance(value, np.ndarray):
        return value.astype(np.uint8, copy=False).tobytes()
    if isinstance(value, (list, tuple)):
        return bytes(value)
    raise FieldError(f"{where} must be bytes, got {type(value).__name__}")


def _time(value, where: str) -> int:
    """ns of a time: {sec, nsec} (JSON), Timestamp{seconds, nanos} (protobuf), sec/nanosec (ROS 2),
    secs/nsecs (ROS 1)."""
    for s, n in (("sec", "nsec"), ("sec", "nanosec"), ("seconds", "nanos"), ("secs", "nsecs")):
        if _has(value, s) and _has(value, n):
            sec, nsec = _get(value, s), _get(value, n)
            if type(sec) is int and type(nsec) is int:
                return sec * 1_000_000_000 + nsec
            if (
                isinstance(sec, bool)
                or not isinstance(sec, (numbers.Integral, np.integer))
                or isinstance(nsec, bool)
                or not isinstance(nsec, (numbers.Integral, np.integer))
            ):
                raise FieldError(f"{where} must be integer sec and nsec, got {sec!r}, {nsec!r}")
            return int(sec) * 1_000_000_000 + int(nsec)
    if isinstance(value, dict) and ("sec" in value or "nsec" in value):
        return int(_num(value.get("sec", 0), f"{where}.sec")) * 1_000_000_000 + int(
            _num(value.get("nsec", 0), f"{where}.nsec")
        )
    raise FieldError(f"{where} is not a time (sec + nsec)")


def _stamp_fox(msg, log_time: int) -> int:
    t = _get(msg, "timestamp", None)
    if t is None:
        return int(log_time)
    return _time(t, "timestamp")


def _stamp_ros(msg, log_time: int) -> int:
    return _time(_path(msg, "header.stamp"), "header.stamp")


def _frame(msg, name: str = "frame_id") -> str:
    value = _path(msg, name, "")
    return "" if value is None else _str(value, name)


def _header_frame(msg) -> str:
    return _str(_path(msg, "header.frame_id"), "header.frame_id")


# ----------------------------------------------------------------------------- kinds
# Each adapter: (msg, log_time) -> a tuple whose first element is the stamp in ns.


def _pose_fox(msg, lt):
    return _stamp_fox(msg, lt), _frame(msg), _vec(msg, "pose.position"), _vec(msg, "pose.orientation", "xyzw")


def _pose_ros(msg, lt):
    return _stamp_ros(msg, lt), _header_frame(msg), _vec(msg, "pose.position"), _vec(msg, "pose.orientation", "xyzw")


def _pose_transform_ros(msg, lt):
    return (
        _stamp_ros(msg, lt),
        _header_frame(msg),
        _vec(msg, "transform.translation"),
        _vec(msg, "transform.rotation", "xyzw"),
    )


def _pose_transform_fox(msg, lt):
    return _stamp_fox(msg, lt), _frame(msg, "parent_frame_id"), _vec(msg, "translation"), _vec(msg, "rotation", "xyzw")


def _pose_poses_fox(msg, lt):
    poses = list(_get(msg, "poses"))
    if len(poses) != 1:
        raise FieldError(f"poses holds {len(poses)} poses; the pose role needs exactly one")
    return _stamp_fox(msg, lt), _frame(msg), _vec(poses[0], "position"), _vec(poses[0], "orientation", "xyzw")


def _twist_pt(msg, lt):
    ang = _get(msg, "angular", None)
    return (_stamp_fox(msg, lt), _frame(msg), _vec(msg, "linear"), None if ang is None else _vec(msg, "angular"))


def _twist_ros(msg, lt):
    return _stamp_ros(msg, lt), _header_frame(msg), _vec(msg, "twist.linear"), _vec(msg, "twist.angular")


def _matrix_pt(msg, lt):
    return _stamp_fox(msg, lt), _numbers(_get(msg, "matrix"), "matrix", 9)


def _matrix_multiarray(msg, lt):
    data = _numbers(_get(msg, "data"), "data")
    if data.size == 9:
        return int(lt), data
    if data.size == 36:  # 6x6 Cartesian: the translational block
        return int(lt), data.reshape(6, 6)[:3, :3].ravel()
    raise FieldError(f"data has {data.size} entries; a stiffness/damping array holds 9 (3x3) or 36 (6x6)")


def _scalar_pt(msg, lt):
    return _stamp_fox(msg, lt), _num(_get(msg, "value"), "value")


def _vector_pt(msg, lt):
    return _stamp_fox(msg, lt), _vec(msg, "vector")


def _vector_ros(msg, lt):
    return _stamp_ros(msg, lt), _vec(msg, "vector")


def _joint_state(joints):
    def adapt(msg, lt):
        names = [_str(n, "name[]") for n in _get(msg, "name")]
        pos = _numbers(_get(msg, "position"), "position")
        if len(pos) != len(names):
            raise FieldError(f"position has {len(pos)} entries for {len(names)} names")
        use = [i for i, n in enumerate(names) if (n in joints if joints else "finger" in n)]
        if not use:
            want = f"joints {list(joints)}" if joints else "finger joints"
            raise FieldError(f"no {want} among {names}: name the gripper's joints with gripper_joints in the profile")
        return _stamp_ros(msg, lt), float(np.sum(pos[use]))

    return adapt


def _image_fox_compressed(msg, lt):
    return _stamp_fox(msg, lt), _frame(msg), ("compressed", _bytes(_get(msg, "data"), "data"), _get(msg, "format", ""))


def _image_fox_raw(msg, lt):
    return (
        _stamp_fox(msg, lt),
        _frame(msg),
        (
            "raw",
            _bytes(_get(msg, "data"), "data"),
            int(_num(_get(msg, "width"), "width")),
            int(_num(_get(msg, "height"), "height")),
            int(_num(_get(msg, "step"), "step")),
            _str(_get(msg, "encoding"), "encoding"),
            False,
        ),
    )


def _image_ros(msg, lt):
    return (
        _stamp_ros(msg, lt),
        _header_frame(msg),
        (
            "raw",
            _bytes(_get(msg, "data"), "data"),
            int(_num(_get(msg, "width"), "width")),
            int(_num(_get(msg, "height"), "height")),
            int(_num(_get(msg, "step"), "step")),
            _str(_get(msg, "encoding"), "encoding"),
            bool(_get(msg, "is_bigendian", 0)),
        ),
    )


def _image_ros_compressed(msg, lt):
    return (
        _stamp_ros(msg, lt),
        _header_frame(msg),
        ("compressed", _bytes(_get(msg, "data"), "data"), _str(_get(msg, "format"), "format")),
    )


def _calibration_fox(msg, lt):
    K = _numbers(_get(msg, "K"), "K", 9).reshape(3, 3)
    D = _numbers(_get(msg, "D", []), "D")
    return _stamp_fox(msg, lt), _frame(msg), K, D if D.size else None


def _calibration_ros(msg, lt):
    upper = _has(msg, "K")  # ROS 1 spells them D K R P, ROS 2 d k r p
    K = _numbers(_get(msg, "K" if upper else "k"), "K" if upper else "k", 9).reshape(3, 3)
    D = _numbers(_get(msg, "D" if upper else "d", []), "D" if upper else "d")
    return _stamp_ros(msg, lt), _header_frame(msg), K, D if D.size else None


def _tf_fox(msg, lt):
    return [
        (
            _stamp_fox(msg, lt),
            _frame(msg, "parent_frame_id"),
            _str(_get(msg, "child_frame_id"), "child_frame_id"),
            _vec(msg, "translation"),
            _vec(msg, "rotation", "xyzw"),
        )
    ]


def _each_transform(one):
    """An adapter of a list message (``transforms: [...]``) from the adapter ``one`` of its items."""

    def many(msg, lt):
        out = []
        for i, t in enumerate(_get(msg, "transforms")):
            try:
                out += one(t, lt)
            except FieldError as exc:
                raise FieldError(f"transforms[{i}]: {exc}") from None
        return out

    return many


def _tf_ros_one(msg, lt):
    return [
        (
            _stamp_ros(msg, lt),
            _header_frame(msg),
            _str(_get(msg, "child_frame_id"), "child_frame_id"),
            _vec(msg, "transform.translation"),
            _vec(msg, "transform.rotation", "xyzw"),
        )
    ]


_tf_fox_many = _each_transform(_tf_fox)
_tf_ros = _each_transform(_tf_ros_one)


_FOX_NUMERIC = {1: "u1", 2: "i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<f4", 8: "<f8"}
_FOX_NAMES = {"UINT8": 1, "INT8": 2, "UINT16": 3, "INT16": 4, "UINT32": 5, "INT32": 6, "FLOAT32": 7, "FLOAT64": 8}
_ROS_NUMERIC = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}


def _cloud(
    data: bytes, fields: dict, stride: int, n: int, row_step: int | None = None, rows: int = 1, bigendian: bool = False
) -> np.ndarray:
    present = [k for k in "xyz" if k in fields]
    if len(present) < 2:
        raise FieldError(f"needs at least two of the fields x, y, z (has {sorted(fields)})")
    if stride <= 0:
        raise FieldError(f"point stride {stride} is not positive")
    for k in present:
        if fields[k][0] + np.dtype(fields[k][1]).itemsize > stride:
            raise FieldError(f"field {k} at offset {fields[k][0]} does not fit the point stride {stride}")
    end = ">" if bigendian else "<"
    dtype = np.dtype(
        {
            "names": present,
            "offsets": [fields[k][0] for k in present],
            "formats": [
                np.dtype(fields[k][1]).newbyteorder(end) if np.dtype(fields[k][1]).itemsize > 1 else fields[k][1]
                for k in present
            ],
            "itemsize": stride,
        }
    )
    if row_step is not None and rows > 1 and row_step != n * stride:
        if row_step < n * stride or len(data) < row_step * (rows - 1) + n * stride:
            raise FieldError(f"{len(data)} bytes do not hold {rows} rows of {n} points (row_step {row_step})")
        data = b"".join(data[r * row_step : r * row_step + n * stride] for r in range(rows))
    total = n * rows
    if len(data) < total * stride:
        raise FieldError(f"data holds {len(data)} bytes, not {total} points of {stride} bytes")
    raw = np.frombuffer(data, dtype=dtype, count=total)
    pts = np.zeros((total, 3))
    for i, k in enumerate("xyz"):
        if k in present:
            pts[:, i] = raw[k]
    return pts[np.all(np.isfinite(pts), axis=1)]  # organised clouds mark missing points with NaN


def _points_fox(msg, lt):
    data = _bytes(_get(msg, "data"), "data")
    stride = int(_num(_get(msg, "point_stride"), "point_stride"))
    fields = {}
    for i, fd in enumerate(_get(msg, "fields")):
        t = _get(fd, "type")
        t = _FOX_NAMES.get(t, t) if isinstance(t, str) else t
        if int(t) not in _FOX_NUMERIC:
            raise FieldError(f"fields[{i}].type {t!r} is not a numeric type")
        fields[_str(_get(fd, "name"), f"fields[{i}].name")] = (
            int(_num(_get(fd, "offset"), f"fields[{i}].offset")),
            _FOX_NUMERIC[int(t)],
        )
    if stride <= 0 or len(data) % stride:
        raise FieldError(f"data length {len(data)} is not a multiple of point_stride {stride}")
    pts = _cloud(data, fields, stride, len(data) // stride)
    pose = _get(msg, "pose", None)
    T = None
    if pose is not None and (not isinstance(pose, dict) or pose):
        p = _vec(msg, "pose.position") if _has(pose, "position") and _get(pose, "position") is not None else [0.0] * 3
        q = (
            _vec(msg, "pose.orientation", "xyzw")
            if _has(pose, "orientation") and _get(pose, "orientation") is not None
            else [0.0, 0.0, 0.0, 1.0]
        )
        if q == [0.0, 0.0, 0.0, 0.0]:  # protobuf default for an unset orientation
            q = [0.0, 0.0, 0.0, 1.0]
        T = (p, q)
    return _stamp_fox(msg, lt), _frame(msg), pts, T


def _points_ros(msg, lt):
    data = _bytes(_get(msg, "data"), "data")
    fields = {}
    for i, fd in enumerate(_get(msg, "fields")):
        t = int(_num(_get(fd, "datatype"), f"fields[{i}].datatype"))
        if t not in _ROS_NUMERIC:
            raise FieldError(f"fields[{i}].datatype {t} is not a PointField type")
        fields[_str(_get(fd, "name"), f"fields[{i}].name")] = (
            int(_num(_get(fd, "offset"), f"fields[{i}].offset")),
            _ROS_NUMERIC[t],
        )
    width, height = int(_num(_get(msg, "width"), "width")), int(_num(_get(msg, "height"), "height"))
    stride = int(_num(_get(msg, "point_step"), "point_step"))
    row_step = int(_num(_get(msg, "row_step"), "row_step"))
    pts = _cloud(data, fields, stride, width, row_step, max(height, 1), bool(_get(msg, "is_bigendian", False)))
    return _stamp_ros(msg, lt), _header_frame(msg), pts, None


def _keypoints_pt(msg, lt):
    ids = list(_get(msg, "ids"))
    pts = np.array([_numbers(p, f"points[{i}]", 3) for i, p in enumerate(_get(msg, "points"))], dtype=float).reshape(
        -1, 3
    )
    if len(ids) != len(pts):
        raise FieldError(f"{len(ids)} ids for {len(pts)} points")
    return _stamp_fox(msg, lt), _frame(msg) or "base", ids, pts, _get(msg, "source", "given")


def _keypoints_poses(msg, lt):
    poses = list(_get(msg, "poses"))
    pts = np.array([_vec(p, "position") for p in poses], dtype=float).reshape(-1, 3)
    return _stamp_fox(msg, lt), _frame(msg) or "base", list(range(len(pts))), pts, "given"


# (role family, type) -> adapter
_ADAPTERS = {
    ("pose", "foxglove.PoseInFrame"): _pose_fox,
    ("pose", "geometry_msgs/PoseStamped"): _pose_ros,
    ("pose", "geometry_msgs/TransformStamped"): _pose_transform_ros,
    ("pose", "foxglove.FrameTransform"): _pose_transform_fox,
    ("pose", "foxglove.PosesInFrame"): _pose_poses_fox,
    ("twist", "ptcore.Twist"): _twist_pt,
    ("twist", "geometry_msgs/TwistStamped"): _twist_ros,
    ("matrix", "ptcore.Matrix3"): _matrix_pt,
    ("matrix", "std_msgs/Float64MultiArray"): _matrix_multiarray,
    ("scalar", "ptcore.Scalar"): _scalar_pt,
    ("vector", "ptcore.Vector3Stamped"): _vector_pt,
    ("vector", "geometry_msgs/Vector3Stamped"): _vector_ros,
    ("image", "foxglove.CompressedImage"): _image_fox_compressed,
    ("image", "foxglove.RawImage"): _image_fox_raw,
    ("image", "sensor_msgs/Image"): _image_ros,
    ("image", "sensor_msgs/CompressedImage"): _image_ros_compressed,
    ("calibration", "foxglove.CameraCalibration"): _calibration_fox,
    ("calibration", "sensor_msgs/CameraInfo"): _calibration_ros,
    ("tf", "foxglove.FrameTransform"): _tf_fox,
    ("tf", "foxglove.FrameTransforms"): _tf_fox_many,
    ("tf", "tf2_msgs/TFMessage"): _tf_ros,
    ("tf", "tf/tfMessage"): _tf_ros,
    ("tf", "geometry_msgs/TransformStamped"): _tf_ros_one,
    ("points", "foxglove.PointCloud"): _points_fox,
    ("points", "sensor_msgs/PointCloud2"): _points_ros,
    ("keypoints", "ptcore.Keypoints"): _keypoints_pt,
    ("keypoints", "foxglove.PosesInFrame"): _keypoints_poses,
}
KINDS = {
    "pose": "pose",
    "twist": "twist",
    "stiffness": "matrix",
    "damping": "matrix",
    "gripper": "scalar",
    "pose_std": "vector",
    "twist_var": "vector",
    "color": "image",
    "depth": "image",
    "calibration": "calibration",
    "tf": "tf",
    "points": "points",
    "keypoints": "keypoints",
}


def adapter_for(role: str, type_name: str, gripper_joints=()):
    """The adapter of ``role`` for messages of ``type_name``, or None when that type does not fit the role."""
    t = normalize_type(type_name)
    if role == "gripper" and t == "sensor_msgs/JointState":
        return _joint_state(tuple(gripper_joints))
    return _ADAPTERS.get((KINDS[role], t))
