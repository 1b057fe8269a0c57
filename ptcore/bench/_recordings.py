"""The synthetic recordings ``pt bench episodes`` reads: the same poses and camera frames in each encoding
(json, cdr, protobuf) and container (rosbag2 mcap / sqlite3, ROS 1 bag), a large noisy log written the way a
recorder would, and a ROS 1 bag with a busy topic nobody reads. Each is written by the format's own writer
(plain ``mcap``, rosbags, foxglove-sdk), not by ptcore's."""

from __future__ import annotations

import base64
import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from ptcore.episodes.schemas import TOPIC_SCHEMAS, schema_json

__all__ = ["ENCODINGS", "write_encoded_log", "write_large_log", "write_ros1_busy_bag"]

ENCODINGS = ("json", "cdr", "protobuf")

# the topics of the large log, in the order their channels are registered
_LARGE_LOG_TOPICS = (
    "/ee/pose",
    "/ee/twist",
    "/ee/stiffness",
    "/ee/damping",
    "/ee/gripper",
    "/camera/color",
    "/camera/depth",
    "/camera/calibration",
    "/tf",
)


def _noisy_frames(rng, h: int, w: int) -> tuple[list[str], list[str]]:
    """A few noisy colour (PNG) and depth (32FC1) variants, base64, that compression cannot shrink."""
    # OpenCV is heavy: loaded only where an image is encoded
    import cv2

    yy, xx = np.mgrid[0:h, 0:w]
    colors, depths = [], []
    for k in range(4):  # a few noisy variants, cycled
        base = np.stack([(xx * 255 // w), (yy * 255 // h), np.full_like(xx, 60 * k)], axis=-1).astype(np.int16)
        img = np.clip(base + rng.integers(-12, 13, size=base.shape), 0, 255).astype(np.uint8)
        ok, png = cv2.imencode(".png", img)
        colors.append(base64.b64encode(png.tobytes()).decode())
        depth = (0.8 + 0.4 * yy / h + rng.normal(0, 0.002, size=(h, w))).astype("<f4")
        depths.append(base64.b64encode(depth.tobytes()).decode())
    return colors, depths


def _label_messages(ns: int) -> list[tuple[str, dict]]:
    """The labels of one 200 Hz instant of the large log: pose, twist, stiffness, damping, gripper."""
    t = ns / 1e9
    stamp = {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
    p = {"x": 0.5 + 0.1 * np.sin(t), "y": 0.1 * np.cos(t), "z": 0.2}
    K = [600.0, 0, 0, 0, 600.0, 0, 0, 0, 300.0]
    D = [49.0, 0, 0, 0, 49.0, 0, 0, 0, 34.6]
    return [
        (
            "/ee/pose",
            {
                "timestamp": stamp,
                "frame_id": "base",
                "pose": {"position": p, "orientation": {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}},
            },
        ),
        (
            "/ee/twist",
            {
                "timestamp": stamp,
                "frame_id": "base",
                "linear": {"x": 0.1 * np.cos(t), "y": -0.1 * np.sin(t), "z": 0.0},
            },
        ),
        ("/ee/stiffness", {"timestamp": stamp, "frame_id": "base", "matrix": K}),
        ("/ee/damping", {"timestamp": stamp, "frame_id": "base", "matrix": D}),
        ("/ee/gripper", {"timestamp": stamp, "value": 0.08}),
    ]


def _camera_messages(ns: int, w: int, h: int, color: str, depth: str) -> list[tuple[str, dict]]:
    """One 5 Hz camera instant of the large log: calibration, the camera's pose, colour and depth."""
    stamp = {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
    return [
        (
            "/camera/calibration",
            {
                "timestamp": stamp,
                "frame_id": "camera",
                "width": w,
                "height": h,
                "distortion_model": "plumb_bob",
                "D": [0.0] * 5,
                "K": [500.0, 0, 319.5, 0, 500.0, 239.5, 0, 0, 1],
                "R": [1.0, 0, 0, 0, 1.0, 0, 0, 0, 1.0],
                "P": [500.0, 0, 319.5, 0, 0, 500.0, 239.5, 0, 0, 0, 1, 0],
            },
        ),
        (
            "/tf",
            {
                "timestamp": stamp,
                "parent_frame_id": "base",
                "child_frame_id": "camera",
                "translation": {"x": 1.2, "y": 0.0, "z": 0.7},
                "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
            },
        ),
        ("/camera/color", {"timestamp": stamp, "frame_id": "camera", "data": color, "format": "png"}),
        (
            "/camera/depth",
            {
                "timestamp": stamp,
                "frame_id": "camera",
                "width": w,
                "height": h,
                "encoding": "32FC1",
                "step": 4 * w,
                "data": depth,
            },
        ),
    ]


def write_large_log(path: Path, size_mb: float, seed: int = 0) -> dict:
    """Write a ~``size_mb`` MB episode with plain mcap + json (streaming); returns counts."""
    rng = np.random.default_rng(seed)
    h, w = 480, 640
    colors, depths = _noisy_frames(rng, h, w)
    target = size_mb * 1e6
    counts = {"messages": 0, "frames": 0, "labels": 0}
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="pt bench episodes")
        ch = {}
        for topic in _LARGE_LOG_TOPICS:
            name = TOPIC_SCHEMAS[topic][0]
            sid = writer.register_schema(name=name, encoding="jsonschema", data=schema_json(name).encode())
            ch[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        writer.add_metadata("episode", {"role": "demonstration", "task": "bench", "note": json.dumps("generated")})

        def add(messages, ns):
            for topic, msg in messages:
                writer.add_message(channel_id=ch[topic], log_time=ns, publish_time=ns, data=json.dumps(msg).encode())
                counts["messages"] += 1

        i = 0
        while f.tell() < target:
            ns = 5_000_000 * i  # 200 Hz
            add(_label_messages(ns), ns)
            counts["labels"] += 1
            if i % 40 == 0:  # 5 Hz camera
                k = counts["frames"] % len(colors)
                add(_camera_messages(ns, w, h, colors[k], depths[k]), ns)
                counts["frames"] += 1
            i += 1
        writer.finish()
    return counts


@dataclass
class _Recording:
    """What every encoding of :func:`write_encoded_log` writes: poses at 200 Hz, 320x240 rgb8 colour + 32FC1
    depth + calibration at 5 Hz, as time-sorted events (ns, "pose" | "frame", index)."""

    seconds: float
    seed: int
    h: int = 240
    w: int = 320
    K: list = field(default_factory=lambda: [300.0, 0, 159.5, 0, 300.0, 119.5, 0, 0, 1])

    def __post_init__(self):
        rng = np.random.default_rng(self.seed)
        self.n_pose, self.n_frame = int(self.seconds * 200), int(self.seconds * 5)
        self.color = rng.integers(0, 256, (self.h, self.w, 3), dtype=np.uint8)
        self.depth = rng.uniform(0.4, 2.0, (self.h, self.w)).astype("<f4")
        events = [(int(i * 5_000_000) + 1_000_000, "pose", i) for i in range(self.n_pose)]
        events += [(int(k * 200_000_000), "frame", k) for k in range(self.n_frame)]
        self.events = sorted(events)

    @property
    def P(self) -> list:
        K = self.K
        return K[:3] + [0] + K[3:6] + [0] + K[6:] + [0]

    def counts(self) -> dict:
        return {"messages": self.n_pose + 3 * self.n_frame, "poses": self.n_pose, "frames": self.n_frame}

    @staticmethod
    def pose(i: int):
        t = i / 200
        return [0.5 + 0.1 * np.sin(t), 0.1 * np.cos(t), 0.3 + 0.01 * t], [0.0, 0.0, np.sin(t / 4), np.cos(t / 4)]


def write_encoded_log(
    path: Path,
    encoding: str,
    seconds: float = 10.0,
    seed: int = 0,
    storage: str = "mcap",
    compression: str | None = None,
) -> dict:
    """The same recording in one encoding: poses at 200 Hz, 320x240 rgb8 colour + 32FC1 depth + calibration at 5 Hz.

    json: the project's layout (``foxglove.PoseInFrame``, ``foxglove.RawImage``, base64 bytes), plain mcap;
    cdr: ``geometry_msgs/PoseStamped``, ``sensor_msgs/Image``, ``CameraInfo`` in a rosbag2 folder (rosbags' writer);
    protobuf: the same ``foxglove.*`` messages written by foxglove-sdk (ImportError when it is not installed);
    ros1: the same ROS messages (Noetic) in a ROS 1 bag written by rosbags' rosbag1 writer.
    ``storage``: the rosbag2 storage of ``cdr`` (``mcap`` or ``sqlite3``); ``compression``: the ROS 1
    bag's chunks (None, ``bz2``, ``lz4``). Returns counts; ``path`` is a file (json, protobuf, ros1)
    or a rosbag2 folder (cdr).
    """
    rec = _Recording(seconds, seed)
    if encoding == "json":
        _write_json_log(path, rec)
    elif encoding in ("cdr", "ros1"):
        _write_ros_log(path, rec, encoding == "ros1", storage, compression)
    elif encoding == "protobuf":
        _write_protobuf_log(path, rec)
    else:
        raise ValueError(f"encoding: {encoding!r} is not one of {', '.join(ENCODINGS)}")
    return rec.counts()


def _json_messages(rec: _Recording, kind: str, i: int, stamp: dict, cb64: str, db64: str) -> list[tuple[str, dict]]:
    if kind == "pose":
        p, q = rec.pose(i)
        pose = {"position": dict(zip("xyz", p, strict=False)), "orientation": dict(zip("xyzw", q, strict=False))}
        return [("/ee/pose", {"timestamp": stamp, "frame_id": "base", "pose": pose})]
    w, h = rec.w, rec.h
    image = {"timestamp": stamp, "frame_id": "camera", "width": w, "height": h}
    return [
        ("/camera/color", {**image, "encoding": "rgb8", "step": 3 * w, "data": cb64}),
        ("/camera/depth", {**image, "encoding": "32FC1", "step": 4 * w, "data": db64}),
        (
            "/camera/calibration",
            {
                **image,
                "distortion_model": "plumb_bob",
                "D": [0.0] * 5,
                "K": rec.K,
                "R": [1.0, 0, 0, 0, 1, 0, 0, 0, 1],
                "P": rec.P,
            },
        ),
    ]


def _write_json_log(path: Path, rec: _Recording) -> None:
    """The project's json layout in plain mcap."""
    cb64, db64 = base64.b64encode(rec.color.tobytes()).decode(), base64.b64encode(rec.depth.tobytes()).decode()
    with open(path, "wb") as f:
        wr = Writer(f)
        wr.start(profile="", library="bench")
        ch = {}
        for topic, name in (
            ("/ee/pose", "foxglove.PoseInFrame"),
            ("/camera/color", "foxglove.RawImage"),
            ("/camera/depth", "foxglove.RawImage"),
            ("/camera/calibration", "foxglove.CameraCalibration"),
        ):
            sid = wr.register_schema(name=name, encoding="jsonschema", data=schema_json(name).encode())
            ch[topic] = wr.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        for ns, kind, i in rec.events:
            stamp = {"sec": ns // 10**9, "nsec": ns % 10**9}
            for topic, msg in _json_messages(rec, kind, i, stamp, cb64, db64):
                wr.add_message(channel_id=ch[topic], log_time=ns, publish_time=ns, data=json.dumps(msg).encode())
        wr.add_metadata("episode", {"role": "demonstration", "task": "bench"})
        wr.finish()


def _open_bag(path: Path, ros1: bool, storage: str, compression: str | None):
    """rosbags' writer of a ROS 1 bag (chunks ``compression``) or a rosbag2 folder (``storage``)."""
    if ros1:
        # rosbags is heavy: only the bag containers need it
        from rosbags.rosbag1 import Writer as Bag1Writer

        wr = Bag1Writer(path)
        if compression is not None:
            wr.set_compression(
                {"bz2": Bag1Writer.CompressionFormat.BZ2, "lz4": Bag1Writer.CompressionFormat.LZ4}[compression]
            )
        return wr
    # rosbags is heavy: only the bag containers need it
    from rosbags.rosbag2 import StoragePlugin
    from rosbags.rosbag2 import Writer as Bag2Writer

    return Bag2Writer(
        path, version=9, storage_plugin={"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    )


def _ros_messages(rec: _Recording, T, ros1: bool, ns: int, kind: str, i: int) -> list[tuple[str, str, object]]:
    """(topic, ROS type, message) of one event, with the Noetic or Humble types ``T``."""
    stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)

    def header(frame):
        if ros1:
            return T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
        return T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)

    if kind == "pose":
        p, q = rec.pose(i)
        pose = T["geometry_msgs/msg/Pose"](
            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
            orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
        )
        typ = "geometry_msgs/msg/PoseStamped"
        return [("/ee/pose", typ, T[typ](header=header("base"), pose=pose))]
    h, w = rec.h, rec.w
    cdata, ddata = rec.color.reshape(-1), np.frombuffer(rec.depth.tobytes(), np.uint8)
    Image = T["sensor_msgs/msg/Image"]
    image = {"height": h, "width": w, "is_bigendian": 0}
    cal = {"d": np.zeros(5), "k": np.array(rec.K, float), "r": np.eye(3).ravel(), "p": np.array(rec.P, float)}
    if ros1:  # Noetic's CameraInfo spells them D, K, R, P
        cal = {k.upper(): v for k, v in cal.items()}
    roi = T["sensor_msgs/msg/RegionOfInterest"](x_offset=0, y_offset=0, height=0, width=0, do_rectify=False)
    info = T["sensor_msgs/msg/CameraInfo"](
        header=header("camera"),
        height=h,
        width=w,
        distortion_model="plumb_bob",
        **cal,
        binning_x=0,
        binning_y=0,
        roi=roi,
    )
    return [
        (
            "/camera/color",
            "sensor_msgs/msg/Image",
            Image(header=header("camera"), encoding="rgb8", step=3 * w, data=cdata, **image),
        ),
        (
            "/camera/depth",
            "sensor_msgs/msg/Image",
            Image(header=header("camera"), encoding="32FC1", step=4 * w, data=ddata, **image),
        ),
        ("/camera/calibration", "sensor_msgs/msg/CameraInfo", info),
    ]


def _write_ros_log(path: Path, rec: _Recording, ros1: bool, storage: str, compression: str | None) -> None:
    """ROS messages (CDR in a rosbag2 folder, or a ROS 1 bag) by rosbags' writers."""
    # rosbags is heavy: only the bag containers need it
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
    wr = _open_bag(path, ros1, storage, compression)
    with wr:
        if not ros1:
            wr.set_custom_data("role", "demonstration")
            wr.set_custom_data("task", "bench")
        conns = {}
        for ns, kind, i in rec.events:
            for topic, typ, msg in _ros_messages(rec, ts.types, ros1, ns, kind, i):
                if topic not in conns:
                    conns[topic] = wr.add_connection(topic, typ, typestore=ts)
                wr.write(conns[topic], ns, ts.serialize_ros1(msg, typ) if ros1 else ts.serialize_cdr(msg, typ))


def _write_protobuf_log(path: Path, rec: _Recording) -> None:
    """The ``foxglove.*`` messages by foxglove-sdk's own mcap writer."""
    # the Foxglove SDK is optional: only its own container needs it
    import foxglove
    from foxglove import channels as fc
    from foxglove import messages as fm

    w, h, K = rec.w, rec.h, rec.K
    ctx = foxglove.Context()
    with foxglove.open_mcap(str(path), context=ctx) as wr:
        pose_ch = fc.PoseInFrameChannel("/ee/pose", context=ctx)
        color_ch = fc.RawImageChannel("/camera/color", context=ctx)
        depth_ch = fc.RawImageChannel("/camera/depth", context=ctx)
        cal_ch = fc.CameraCalibrationChannel("/camera/calibration", context=ctx)
        cbytes, dbytes = rec.color.tobytes(), rec.depth.tobytes()
        for ns, kind, i in rec.events:
            stamp = fm.Timestamp(ns // 10**9, ns % 10**9)
            if kind == "pose":
                p, q = rec.pose(i)
                pose = fm.Pose(
                    position=fm.Vector3(x=p[0], y=p[1], z=p[2]),
                    orientation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
                )
                pose_ch.log(fm.PoseInFrame(timestamp=stamp, frame_id="base", pose=pose), log_time=ns)
                continue
            image = {"timestamp": stamp, "frame_id": "camera", "width": w, "height": h}
            color_ch.log(fm.RawImage(**image, encoding="rgb8", step=3 * w, data=cbytes), log_time=ns)
            depth_ch.log(fm.RawImage(**image, encoding="32FC1", step=4 * w, data=dbytes), log_time=ns)
            cal_ch.log(
                fm.CameraCalibration(
                    **image,
                    distortion_model="plumb_bob",
                    D=[0.0] * 5,
                    K=K,
                    R=[1.0, 0, 0, 0, 1, 0, 0, 0, 1],
                    P=K[:3] + [0.0] + K[3:6] + [0.0] + K[6:] + [0.0],
                ),
                log_time=ns,
            )
        wr.write_metadata("episode", {"role": "demonstration", "task": "bench"})


def write_ros1_busy_bag(path: Path, seconds: float = 120.0) -> dict:
    """A ROS 1 bag (rosbags' writer, Noetic types) of poses at 200 Hz and sensor_msgs/Imu at 1 kHz; returns counts."""
    # rosbags is heavy: only the bag containers need it
    from rosbags.rosbag1 import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS1_NOETIC)
    T = ts.types

    def header(ns):
        return T["std_msgs/msg/Header"](
            seq=0, stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base"
        )

    n_imu, n_pose = int(seconds * 1000), int(seconds * 200)
    V3, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    with Writer(path) as wr:
        ci = wr.add_connection("/imu", "sensor_msgs/msg/Imu", typestore=ts)
        cp = wr.add_connection("/ee/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        for i in range(n_imu):
            ns = 10**9 + i * 1_000_000
            wr.write(
                ci,
                ns,
                ts.serialize_ros1(
                    T["sensor_msgs/msg/Imu"](
                        header=header(ns),
                        orientation=Q(x=0.0, y=0.0, z=0.0, w=1.0),
                        orientation_covariance=np.zeros(9),
                        angular_velocity=V3(x=0.0, y=0.0, z=0.1),
                        angular_velocity_covariance=np.zeros(9),
                        linear_acceleration=V3(x=0.0, y=0.0, z=9.81),
                        linear_acceleration_covariance=np.zeros(9),
                    ),
                    "sensor_msgs/msg/Imu",
                ),
            )
            if i % 5 == 0:
                t = i / 1000
                wr.write(
                    cp,
                    ns,
                    ts.serialize_ros1(
                        T["geometry_msgs/msg/PoseStamped"](
                            header=header(ns),
                            pose=T["geometry_msgs/msg/Pose"](
                                position=T["geometry_msgs/msg/Point"](x=0.5 + 0.1 * np.sin(t), y=0.0, z=0.3),
                                orientation=T["geometry_msgs/msg/Quaternion"](x=0.0, y=0.0, z=0.0, w=1.0),
                            ),
                        ),
                        "geometry_msgs/msg/PoseStamped",
                    ),
                )
    return {"messages": n_imu + n_pose, "poses": n_pose, "imu": n_imu}
