"""Recordings of the sample episodes written by other people's tools (for the reader tests and the bench).

- :func:`write_rosbag2`: rosbags' own rosbag2 writer (mcap storage, CDR, ``ros2msg`` schemas),
  with the project's topic names or a user's (franka_ros2 + realsense2_camera style), base frame
  ``base`` or another, the cloud in the camera's optical frame through a TF chain.
- :func:`write_foxglove`: the foxglove-sdk MCAP writer (protobuf ``foxglove.*`` messages: PoseInFrame,
  FrameTransforms, CompressedImage (PNG), RawImage (32FC1), CameraCalibration, PointCloud; the
  ``ptcore.*`` labels, which have no Foxglove type, as JSON channels).
- :func:`write_rosbag1`: rosbags' ROS 1 bag writer (v2.0, Noetic types, uncompressed, bz2 or lz4
  chunks, the camera pose on a latched ``/tf_static``); :func:`downgrade_rosbag2` turns a sqlite3
  rosbag2 written by rosbags (metadata version 8/9) into the layout of older rosbag2 releases.
- :func:`write_ros1`: mcap-ros1-support's writer (``ros1`` messages, ROS 1 message definitions
  from rosbags' noetic type store).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.episodes import Episode
from ptcore.episodes.metadata import _encode_metadata_value
from ptcore.episodes.schemas import schema_json
from ptcore.episodes.writer import _ns

FRANKA_TOPICS = {
    "pose": "/franka_robot_state_broadcaster/current_pose",
    "twist": "/franka_robot_state_broadcaster/desired_end_effector_twist",
    "stiffness": "/cartesian_impedance_controller/stiffness",
    "damping": "/cartesian_impedance_controller/damping",
    "gripper": "/franka_gripper/joint_states",
    "color": "/camera/camera/color/image_raw",
    "depth": "/camera/camera/aligned_depth_to_color/image_raw",
    "calibration": "/camera/camera/color/camera_info",
    "tf": ["/tf", "/tf_static"],
    "points": "/camera/camera/depth/color/points",
}
PROJECT_TOPICS = {
    "pose": "/ee/pose",
    "twist": "/ee/twist",
    "stiffness": "/ee/stiffness",
    "damping": "/ee/damping",
    "gripper": "/ee/gripper",
    "color": "/camera/color",
    "depth": "/camera/depth",
    "calibration": "/camera/calibration",
    "tf": ["/tf"],
    "points": "/scene/points",
}
OPTICAL = "camera_color_optical_frame"
# camera_link -> optical frame: the REP 103 rotation (z forward, x right, y down)
T_LINK_OPTICAL = np.eye(4)
T_LINK_OPTICAL[:3, :3] = Rotation.from_euler("xyz", [-np.pi / 2, 0, -np.pi / 2]).as_matrix()


def _sec_ns(ns: int) -> tuple[int, int]:
    return int(ns // 1_000_000_000), int(ns % 1_000_000_000)


def _inv(T):
    out = np.eye(4)
    out[:3, :3] = T[:3, :3].T
    out[:3, 3] = -T[:3, :3].T @ T[:3, 3]
    return out


def _tf_chain(cam, base: str, optical: bool):
    """[(parent, child, T)] putting the camera frame under ``base`` (via camera_link when ``optical``)."""
    T = np.asarray(cam.T_base_camera, dtype=float)
    if not optical:
        return [(base, cam.frame_id, T)]
    T_base_link = T @ _inv(T_LINK_OPTICAL)
    return [(base, "camera_link", T_base_link), ("camera_link", OPTICAL, T_LINK_OPTICAL)]


def _cloud_in(pc, T_base_frame):
    """(P, 3) float32 points of ``pc`` (in base) expressed in the frame whose pose is T_base_frame."""
    T = _inv(T_base_frame)
    return (np.asarray(pc.points) @ T[:3, :3].T + T[:3, 3]).astype("<f4")


# ----------------------------------------------------------------------------- rosbag2 (rosbags)


def write_rosbag2(
    path,
    ep: Episode,
    *,
    topics: dict | None = None,
    base: str = "base",
    optical: bool = False,
    depth_16uc1: bool = False,
    compressed_color: bool = False,
    metadata: bool = True,
    storage: str = "mcap",
    version: int = 9,
    compression: str | None = None,
) -> Path:
    """rosbags' rosbag2 writer; ``storage`` "mcap" or "sqlite3", ``version`` 8 or 9 (see :func:`downgrade_rosbag2`),
    ``compression`` None, "message" or "file" (zstd)."""
    from rosbags.rosbag2 import CompressionFormat, CompressionMode, StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    topics = topics or PROJECT_TOPICS
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Pt, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]

    def header(ns, frame):
        s, n = _sec_ns(ns)
        return Header(stamp=Time(sec=s, nanosec=n), frame_id=frame)

    def quat(q):
        return Q(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def v3(v, cls=V3):
        return cls(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def tstamped(ns, parent, child, M):
        q = Rotation.from_matrix(M[:3, :3]).as_quat()
        return T["geometry_msgs/msg/TransformStamped"](
            header=header(ns, parent),
            child_frame_id=child,
            transform=T["geometry_msgs/msg/Transform"](translation=v3(M[:3, 3]), rotation=quat(q)),
        )

    msgs = []  # (ns, topic, type, message)
    stamps = [_ns(s) for s in ep.stamps] if ep.stamps is not None else []
    for i, ns in enumerate(stamps):
        msgs.append(
            (
                ns,
                topics["pose"],
                "geometry_msgs/msg/PoseStamped",
                T["geometry_msgs/msg/PoseStamped"](
                    header=header(ns, base),
                    pose=T["geometry_msgs/msg/Pose"](
                        position=v3(ep.positions[i], Pt), orientation=quat(ep.orientations[i])
                    ),
                ),
            )
        )
        if ep.velocities is not None:
            msgs.append(
                (
                    ns,
                    topics["twist"],
                    "geometry_msgs/msg/TwistStamped",
                    T["geometry_msgs/msg/TwistStamped"](
                        header=header(ns, base),
                        twist=T["geometry_msgs/msg/Twist"](
                            linear=v3(ep.velocities[i]), angular=v3(ep.angular_velocities[i])
                        ),
                    ),
                )
            )
        for role, arr in (("stiffness", ep.stiffness), ("damping", ep.damping)):
            if arr is not None:
                layout = T["std_msgs/msg/MultiArrayLayout"](
                    dim=[
                        T["std_msgs/msg/MultiArrayDimension"](label=l, size=3, stride=s)
                        for l, s in (("rows", 9), ("cols", 3))
                    ],
                    data_offset=0,
                )
                msgs.append(
                    (
                        ns,
                        topics[role],
                        "std_msgs/msg/Float64MultiArray",
                        T["std_msgs/msg/Float64MultiArray"](
                            layout=layout, data=np.asarray(arr[i], dtype=np.float64).reshape(9)
                        ),
                    )
                )
        if ep.gripper is not None:
            w = float(ep.gripper[i])
            msgs.append(
                (
                    ns,
                    topics["gripper"],
                    "sensor_msgs/msg/JointState",
                    T["sensor_msgs/msg/JointState"](
                        header=header(ns, ""),
                        name=["fr3_finger_joint1", "fr3_finger_joint2"],
                        position=np.array([w / 2, w / 2]),
                        velocity=np.zeros(2),
                        effort=np.zeros(2),
                    ),
                )
            )
    for cam in ep.cameras:
        ns = _ns(cam.stamp)
        frame = OPTICAL if optical else cam.frame_id
        chain = _tf_chain(cam, base, optical)
        msgs.append(
            (
                ns,
                topics["tf"][-1],
                "tf2_msgs/msg/TFMessage",
                T["tf2_msgs/msg/TFMessage"](transforms=[tstamped(ns, p, c, M) for p, c, M in chain]),
            )
        )
        if cam.color is not None:
            if compressed_color:
                import cv2

                ok, buf = cv2.imencode(".png", np.ascontiguousarray(cam.color[:, :, ::-1]))
                msgs.append(
                    (
                        ns,
                        topics["color"],
                        "sensor_msgs/msg/CompressedImage",
                        T["sensor_msgs/msg/CompressedImage"](
                            header=header(ns, frame), format="png", data=np.frombuffer(buf.tobytes(), np.uint8)
                        ),
                    )
                )
            else:
                h, w_, _ = cam.color.shape
                msgs.append(
                    (
                        ns,
                        topics["color"],
                        "sensor_msgs/msg/Image",
                        T["sensor_msgs/msg/Image"](
                            header=header(ns, frame),
                            height=h,
                            width=w_,
                            encoding="rgb8",
                            is_bigendian=0,
                            step=3 * w_,
                            data=np.ascontiguousarray(cam.color).reshape(-1),
                        ),
                    )
                )
        if cam.depth is not None:
            h, w_ = cam.depth.shape
            if depth_16uc1:
                d = np.round(np.nan_to_num(cam.depth) * 1000).astype("<u2")
                enc, step = "16UC1", 2 * w_
            else:
                d, enc, step = np.ascontiguousarray(cam.depth, dtype="<f4"), "32FC1", 4 * w_
            msgs.append(
                (
                    ns,
                    topics["depth"],
                    "sensor_msgs/msg/Image",
                    T["sensor_msgs/msg/Image"](
                        header=header(ns, frame),
                        height=h,
                        width=w_,
                        encoding=enc,
                        is_bigendian=0,
                        step=step,
                        data=np.frombuffer(d.tobytes(), np.uint8),
                    ),
                )
            )
        if cam.K is not None:
            shape = (cam.color if cam.color is not None else cam.depth).shape
            K = np.asarray(cam.K, dtype=float)
            P = np.zeros((3, 4))
            P[:, :3] = K
            D = np.zeros(5) if cam.distortion is None else np.asarray(cam.distortion, dtype=float)
            msgs.append(
                (
                    ns,
                    topics["calibration"],
                    "sensor_msgs/msg/CameraInfo",
                    T["sensor_msgs/msg/CameraInfo"](
                        header=header(ns, frame),
                        height=shape[0],
                        width=shape[1],
                        distortion_model="plumb_bob",
                        d=D,
                        k=K.reshape(9),
                        r=np.eye(3).reshape(9),
                        p=P.reshape(12),
                        binning_x=0,
                        binning_y=0,
                        roi=T["sensor_msgs/msg/RegionOfInterest"](
                            x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                        ),
                    ),
                )
            )
    cam0 = ep.cameras[0] if ep.cameras else None
    for pc in ep.point_clouds:
        ns = _ns(pc.stamp)
        if optical and cam0 is not None:
            pts, frame = _cloud_in(pc, np.asarray(cam0.T_base_camera)), OPTICAL
        else:
            pts, frame = np.asarray(pc.points, dtype="<f4"), base
        # an organised-looking layout with padding and a NaN point: x y z at 0/4/8, rgb at 16, stride 20
        n = len(pts)
        rec = np.zeros(
            n + 1,
            dtype=np.dtype(
                {"names": ["x", "y", "z", "rgb"], "formats": ["<f4"] * 4, "offsets": [0, 4, 8, 16], "itemsize": 20}
            ),
        )
        rec["x"][:n], rec["y"][:n], rec["z"][:n] = pts[:, 0], pts[:, 1], pts[:, 2]
        rec["x"][n] = rec["y"][n] = rec["z"][n] = np.nan
        PF = T["sensor_msgs/msg/PointField"]
        fields = [PF(name=k, offset=o, datatype=7, count=1) for k, o in (("x", 0), ("y", 4), ("z", 8), ("rgb", 16))]
        msgs.append(
            (
                ns,
                topics["points"],
                "sensor_msgs/msg/PointCloud2",
                T["sensor_msgs/msg/PointCloud2"](
                    header=header(ns, frame),
                    height=1,
                    width=n + 1,
                    fields=fields,
                    is_bigendian=False,
                    point_step=20,
                    row_step=20 * (n + 1),
                    data=np.frombuffer(rec.tobytes(), np.uint8),
                    is_dense=False,
                ),
            )
        )
    msgs.sort(key=lambda m: m[0])
    plugin = {"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
    w = Writer(Path(path), version=version, storage_plugin=plugin)
    if compression is not None:
        w.set_compression(
            {"message": CompressionMode.MESSAGE, "file": CompressionMode.FILE}[compression], CompressionFormat.ZSTD
        )
    with w:
        if metadata:
            w.set_custom_data("role", ep.role)
            w.set_custom_data("task", ep.task)
            for k, v in ep.metadata.items():
                w.set_custom_data(str(k), _encode_metadata_value(v))
        conns = {}
        for ns, topic, typ, m in msgs:
            if topic not in conns:
                conns[topic] = w.add_connection(topic, typ, typestore=ts)
            w.write(conns[topic], ns, ts.serialize_cdr(m, typ))
    return Path(path)


# ----------------------------------------------------------------------------- Foxglove SDK (protobuf)


def write_foxglove(path, ep: Episode) -> Path:
    import foxglove
    from foxglove import Channel, Schema
    from foxglove import channels as fc
    from foxglove import messages as fm

    ctx = foxglove.Context()

    def ts(ns):
        s, n = _sec_ns(ns)
        return fm.Timestamp(s, n)

    def v3(v):
        return fm.Vector3(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(q):
        return fm.Quaternion(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    def json_channel(topic, name):
        return Channel(
            topic,
            message_encoding="json",
            context=ctx,
            schema=Schema(name=name, encoding="jsonschema", data=schema_json(name).encode()),
        )

    def t(ns):
        s, n = _sec_ns(ns)
        return {"sec": s, "nsec": n}

    events = []  # (ns, order, callable)
    with foxglove.open_mcap(str(path), context=ctx) as writer:
        if ep.stamps is not None:
            pose = fc.PoseInFrameChannel("/ee/pose", context=ctx)
            twist = json_channel("/ee/twist", "ptcore.Twist")
            stiff = json_channel("/ee/stiffness", "ptcore.Matrix3")
            damp = json_channel("/ee/damping", "ptcore.Matrix3")
            grip = json_channel("/ee/gripper", "ptcore.Scalar")
            for i, s in enumerate(ep.stamps):
                ns = _ns(s)
                events.append(
                    (
                        ns,
                        0,
                        lambda ns=ns, i=i: pose.log(
                            fm.PoseInFrame(
                                timestamp=ts(ns),
                                frame_id="base",
                                pose=fm.Pose(position=v3(ep.positions[i]), orientation=quat(ep.orientations[i])),
                            ),
                            log_time=ns,
                        ),
                    )
                )
                events.append(
                    (
                        ns,
                        1,
                        lambda ns=ns, i=i: twist.log(
                            {
                                "timestamp": t(ns),
                                "frame_id": "base",
                                "linear": dict(zip("xyz", map(float, ep.velocities[i]), strict=False)),
                                "angular": dict(zip("xyz", map(float, ep.angular_velocities[i]), strict=False)),
                            },
                            log_time=ns,
                        ),
                    )
                )
                if ep.stiffness is not None:
                    events.append(
                        (
                            ns,
                            2,
                            lambda ns=ns, i=i: stiff.log(
                                {
                                    "timestamp": t(ns),
                                    "frame_id": "base",
                                    "matrix": [float(v) for v in ep.stiffness[i].ravel()],
                                },
                                log_time=ns,
                            ),
                        )
                    )
                if ep.damping is not None:
                    events.append(
                        (
                            ns,
                            3,
                            lambda ns=ns, i=i: damp.log(
                                {
                                    "timestamp": t(ns),
                                    "frame_id": "base",
                                    "matrix": [float(v) for v in ep.damping[i].ravel()],
                                },
                                log_time=ns,
                            ),
                        )
                    )
                if ep.gripper is not None:
                    events.append(
                        (
                            ns,
                            4,
                            lambda ns=ns, i=i: grip.log(
                                {"timestamp": t(ns), "value": float(ep.gripper[i])}, log_time=ns
                            ),
                        )
                    )
        if ep.cameras:
            tf = fc.FrameTransformsChannel("/tf", context=ctx)
            color = fc.CompressedImageChannel("/camera/color", context=ctx)
            depth = fc.RawImageChannel("/camera/depth", context=ctx)
            calib = fc.CameraCalibrationChannel("/camera/calibration", context=ctx)
            for cam in ep.cameras:
                ns = _ns(cam.stamp)
                M = np.asarray(cam.T_base_camera)
                events.append(
                    (
                        ns,
                        5,
                        lambda ns=ns, M=M, cam=cam: tf.log(
                            fm.FrameTransforms(
                                transforms=[
                                    fm.FrameTransform(
                                        timestamp=ts(ns),
                                        parent_frame_id="base",
                                        child_frame_id=cam.frame_id,
                                        translation=v3(M[:3, 3]),
                                        rotation=quat(Rotation.from_matrix(M[:3, :3]).as_quat()),
                                    )
                                ]
                            ),
                            log_time=ns,
                        ),
                    )
                )
                h, w_ = cam.color.shape[:2]
                import cv2

                png = cv2.imencode(".png", np.ascontiguousarray(cam.color[:, :, ::-1]))[1].tobytes()
                events.append(
                    (
                        ns,
                        6,
                        lambda ns=ns, cam=cam, png=png: color.log(
                            fm.CompressedImage(timestamp=ts(ns), frame_id=cam.frame_id, data=png, format="png"),
                            log_time=ns,
                        ),
                    )
                )
                events.append(
                    (
                        ns,
                        7,
                        lambda ns=ns, cam=cam, h=h, w_=w_: depth.log(
                            fm.RawImage(
                                timestamp=ts(ns),
                                frame_id=cam.frame_id,
                                width=w_,
                                height=h,
                                encoding="32FC1",
                                step=4 * w_,
                                data=np.ascontiguousarray(cam.depth, dtype="<f4").tobytes(),
                            ),
                            log_time=ns,
                        ),
                    )
                )
                K = np.asarray(cam.K, dtype=float)
                P = np.zeros((3, 4))
                P[:, :3] = K
                events.append(
                    (
                        ns,
                        8,
                        lambda ns=ns, cam=cam, h=h, w_=w_, K=K, P=P: calib.log(
                            fm.CameraCalibration(
                                timestamp=ts(ns),
                                frame_id=cam.frame_id,
                                width=w_,
                                height=h,
                                distortion_model="plumb_bob",
                                D=[float(v) for v in (cam.distortion if cam.distortion is not None else np.zeros(5))],
                                K=[float(v) for v in K.ravel()],
                                R=[float(v) for v in np.eye(3).ravel()],
                                P=[float(v) for v in P.ravel()],
                            ),
                            log_time=ns,
                        ),
                    )
                )
        if ep.point_clouds:
            points = fc.PointCloudChannel("/scene/points", context=ctx)
            for pc in ep.point_clouds:
                ns = _ns(pc.stamp)
                p = np.ascontiguousarray(np.asarray(pc.points), dtype="<f4")
                events.append(
                    (
                        ns,
                        9,
                        lambda ns=ns, p=p: points.log(
                            fm.PointCloud(
                                timestamp=ts(ns),
                                frame_id="base",
                                pose=fm.Pose(position=v3([0, 0, 0]), orientation=quat([0, 0, 0, 1])),
                                point_stride=12,
                                fields=[
                                    fm.PackedElementField(
                                        name=k, offset=4 * j, type=fm.PackedElementFieldNumericType.Float32
                                    )
                                    for j, k in enumerate("xyz")
                                ],
                                data=p.tobytes(),
                            ),
                            log_time=ns,
                        ),
                    )
                )
        for _, _, log in sorted(events, key=lambda e: (e[0], e[1])):
            log()
        meta = {"role": ep.role, "task": ep.task}
        meta.update({str(k): _encode_metadata_value(v) for k, v in ep.metadata.items()})
        writer.write_metadata("episode", meta)
    return Path(path)


# ----------------------------------------------------------------------------- ROS 1 (mcap-ros1-support)


def write_ros1(path, ep: Episode) -> Path:
    from mcap_ros1._vendor.genpy.dynamic import generate_dynamic
    from mcap_ros1.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    classes = {}

    def cls(name):
        if name not in classes:
            if name == "tf2_msgs/TFMessage":  # not in rosbags' noetic store: its one-line definition + deps
                sub, _ = store.generate_msgdef("geometry_msgs/msg/TransformStamped", ros_version=1)
                text = (
                    "geometry_msgs/TransformStamped[] transforms\n" + "=" * 80 + "\n"
                    "MSG: geometry_msgs/TransformStamped\n" + sub
                )
            else:
                text, _ = store.generate_msgdef(name.replace("/", "/msg/", 1), ros_version=1)
            classes[name] = generate_dynamic(name, text)[name]
        return classes[name]

    def header(ns, frame):
        from mcap_ros1._vendor.genpy.rostime import Time

        s, n = _sec_ns(ns)
        return cls("std_msgs/Header")(seq=0, stamp=Time(s, n), frame_id=frame)

    def v3(v, name="geometry_msgs/Vector3"):
        return cls(name)(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(q):
        return cls("geometry_msgs/Quaternion")(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    msgs = []
    for i, s in enumerate(ep.stamps if ep.stamps is not None else []):
        ns = _ns(s)
        msgs.append(
            (
                ns,
                "/ee/pose",
                cls("geometry_msgs/PoseStamped")(
                    header=header(ns, "base"),
                    pose=cls("geometry_msgs/Pose")(
                        position=v3(ep.positions[i], "geometry_msgs/Point"), orientation=quat(ep.orientations[i])
                    ),
                ),
            )
        )
        msgs.append(
            (
                ns,
                "/ee/twist",
                cls("geometry_msgs/TwistStamped")(
                    header=header(ns, "base"),
                    twist=cls("geometry_msgs/Twist")(linear=v3(ep.velocities[i]), angular=v3(ep.angular_velocities[i])),
                ),
            )
        )
        for topic, arr in (("/ee/stiffness", ep.stiffness), ("/ee/damping", ep.damping)):
            if arr is not None:
                msgs.append(
                    (
                        ns,
                        topic,
                        cls("std_msgs/Float64MultiArray")(
                            layout=cls("std_msgs/MultiArrayLayout")(dim=[], data_offset=0),
                            data=[float(v) for v in arr[i].ravel()],
                        ),
                    )
                )
        if ep.gripper is not None:
            w = float(ep.gripper[i])
            msgs.append(
                (
                    ns,
                    "/ee/gripper",
                    cls("sensor_msgs/JointState")(
                        header=header(ns, ""),
                        name=["panda_finger_joint1", "panda_finger_joint2"],
                        position=[w / 2, w / 2],
                        velocity=[],
                        effort=[],
                    ),
                )
            )
    for cam in ep.cameras:
        ns = _ns(cam.stamp)
        M = np.asarray(cam.T_base_camera)
        tr = cls("geometry_msgs/TransformStamped")(
            header=header(ns, "base"),
            child_frame_id=cam.frame_id,
            transform=cls("geometry_msgs/Transform")(
                translation=v3(M[:3, 3]), rotation=quat(Rotation.from_matrix(M[:3, :3]).as_quat())
            ),
        )
        msgs.append((ns, "/tf_static", cls("tf2_msgs/TFMessage")(transforms=[tr])))
        h, w_ = cam.color.shape[:2]
        msgs.append(
            (
                ns,
                "/camera/color",
                cls("sensor_msgs/Image")(
                    header=header(ns, cam.frame_id),
                    height=h,
                    width=w_,
                    encoding="bgr8",
                    is_bigendian=0,
                    step=3 * w_,
                    data=np.ascontiguousarray(cam.color[:, :, ::-1]).tobytes(),
                ),
            )
        )
        msgs.append(
            (
                ns,
                "/camera/depth",
                cls("sensor_msgs/Image")(
                    header=header(ns, cam.frame_id),
                    height=h,
                    width=w_,
                    encoding="32FC1",
                    is_bigendian=0,
                    step=4 * w_,
                    data=np.ascontiguousarray(cam.depth, dtype="<f4").tobytes(),
                ),
            )
        )
        K = np.asarray(cam.K, dtype=float)
        P = np.zeros((3, 4))
        P[:, :3] = K
        msgs.append(
            (
                ns,
                "/camera/calibration",
                cls("sensor_msgs/CameraInfo")(
                    header=header(ns, cam.frame_id),
                    height=h,
                    width=w_,
                    distortion_model="plumb_bob",
                    D=[float(v) for v in (cam.distortion if cam.distortion is not None else np.zeros(5))],
                    K=[float(v) for v in K.ravel()],
                    R=[float(v) for v in np.eye(3).ravel()],
                    P=[float(v) for v in P.ravel()],
                    binning_x=0,
                    binning_y=0,
                    roi=cls("sensor_msgs/RegionOfInterest")(),
                ),
            )
        )
    for pc in ep.point_clouds:
        ns = _ns(pc.stamp)
        p = np.ascontiguousarray(np.asarray(pc.points), dtype="<f4")
        PF = cls("sensor_msgs/PointField")
        msgs.append(
            (
                ns,
                "/scene/points",
                cls("sensor_msgs/PointCloud2")(
                    header=header(ns, "base"),
                    height=1,
                    width=len(p),
                    is_bigendian=False,
                    point_step=12,
                    row_step=12 * len(p),
                    fields=[PF(name=k, offset=4 * j, datatype=7, count=1) for j, k in enumerate("xyz")],
                    data=p.tobytes(),
                    is_dense=True,
                ),
            )
        )
    msgs.sort(key=lambda m: m[0])
    with open(path, "wb") as f:
        w = Writer(f)
        for ns, topic, m in msgs:
            w.write_message(topic, m, log_time=ns, publish_time=ns)
        meta = {"role": ep.role, "task": ep.task}
        meta.update({str(k): _encode_metadata_value(v) for k, v in ep.metadata.items()})
        w.add_metadata("episode", meta)
        w.finish()
    return Path(path)


def franka_profile_text(task: str | None = None, base: str = "fr3_link0") -> str:
    lines = [f'base_frame = "{base}"', "", "[topics]"]
    for role, topic in FRANKA_TOPICS.items():
        lines.append(f"{role} = {json.dumps(topic)}")
    if task:
        lines += ["", "[episode]", f'task = "{task}"']
    return "\n".join(lines) + "\n"


# ----------------------------------------------------------------------------- ROS 1 bags (rosbags)


def noetic_store():
    """rosbags' Noetic store plus tf2_msgs/TFMessage (which it lacks), defined as Noetic defines it."""
    from rosbags.typesys import Stores, get_types_from_msg, get_typestore

    store = get_typestore(Stores.ROS1_NOETIC)
    if "tf2_msgs/msg/TFMessage" not in store.fielddefs:
        store.register(get_types_from_msg("geometry_msgs/TransformStamped[] transforms", "tf2_msgs/msg/TFMessage"))
    return store


def write_rosbag1(
    path,
    ep: Episode,
    *,
    compression: str | None = None,
    chunk_threshold: int | None = None,
    skip_definition: tuple = (),
) -> Path:
    """rosbags' rosbag1 writer (v2.0) with Noetic types on the project's topics; ``compression`` None, "bz2" or "lz4".

    ``skip_definition``: topics whose connection gets an empty message definition and md5sum "0"*32
    (what a broken writer leaves).
    """
    from rosbags.rosbag1 import Writer

    store = noetic_store()
    T = store.types
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Pt, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]

    def header(ns, frame):
        s, n = _sec_ns(ns)
        return Header(seq=0, stamp=Time(sec=s, nanosec=n), frame_id=frame)

    def v3(v, cls=V3):
        return cls(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    def quat(q):
        return Q(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3]))

    msgs = []  # (ns, topic, type, message)
    for i, s in enumerate(ep.stamps if ep.stamps is not None else []):
        ns = _ns(s)
        msgs.append(
            (
                ns,
                "/ee/pose",
                "geometry_msgs/msg/PoseStamped",
                T["geometry_msgs/msg/PoseStamped"](
                    header=header(ns, "base"),
                    pose=T["geometry_msgs/msg/Pose"](
                        position=v3(ep.positions[i], Pt), orientation=quat(ep.orientations[i])
                    ),
                ),
            )
        )
        msgs.append(
            (
                ns,
                "/ee/twist",
                "geometry_msgs/msg/TwistStamped",
                T["geometry_msgs/msg/TwistStamped"](
                    header=header(ns, "base"),
                    twist=T["geometry_msgs/msg/Twist"](
                        linear=v3(ep.velocities[i]), angular=v3(ep.angular_velocities[i])
                    ),
                ),
            )
        )
        for topic, arr in (("/ee/stiffness", ep.stiffness), ("/ee/damping", ep.damping)):
            if arr is not None:
                msgs.append(
                    (
                        ns,
                        topic,
                        "std_msgs/msg/Float64MultiArray",
                        T["std_msgs/msg/Float64MultiArray"](
                            layout=T["std_msgs/msg/MultiArrayLayout"](dim=[], data_offset=0),
                            data=np.asarray(arr[i], dtype=np.float64).reshape(9),
                        ),
                    )
                )
        if ep.gripper is not None:
            w = float(ep.gripper[i])
            msgs.append(
                (
                    ns,
                    "/ee/gripper",
                    "sensor_msgs/msg/JointState",
                    T["sensor_msgs/msg/JointState"](
                        header=header(ns, ""),
                        name=["panda_finger_joint1", "panda_finger_joint2"],
                        position=np.array([w / 2, w / 2]),
                        velocity=np.zeros(0),
                        effort=np.zeros(0),
                    ),
                )
            )
    for cam in ep.cameras:
        ns = _ns(cam.stamp)
        M = np.asarray(cam.T_base_camera)
        tr = T["geometry_msgs/msg/TransformStamped"](
            header=header(ns, "base"),
            child_frame_id=cam.frame_id,
            transform=T["geometry_msgs/msg/Transform"](
                translation=v3(M[:3, 3]), rotation=quat(Rotation.from_matrix(M[:3, :3]).as_quat())
            ),
        )
        msgs.append((ns, "/tf_static", "tf2_msgs/msg/TFMessage", T["tf2_msgs/msg/TFMessage"](transforms=[tr])))
        h, w_ = cam.color.shape[:2]
        msgs.append(
            (
                ns,
                "/camera/color",
                "sensor_msgs/msg/Image",
                T["sensor_msgs/msg/Image"](
                    header=header(ns, cam.frame_id),
                    height=h,
                    width=w_,
                    encoding="bgr8",
                    is_bigendian=0,
                    step=3 * w_,
                    data=np.ascontiguousarray(cam.color[:, :, ::-1]).reshape(-1),
                ),
            )
        )
        if cam.depth is not None:
            msgs.append(
                (
                    ns,
                    "/camera/depth",
                    "sensor_msgs/msg/Image",
                    T["sensor_msgs/msg/Image"](
                        header=header(ns, cam.frame_id),
                        height=h,
                        width=w_,
                        encoding="32FC1",
                        is_bigendian=0,
                        step=4 * w_,
                        data=np.frombuffer(np.ascontiguousarray(cam.depth, dtype="<f4").tobytes(), np.uint8),
                    ),
                )
            )
        K = np.asarray(cam.K, dtype=float)
        P = np.zeros((3, 4))
        P[:, :3] = K
        msgs.append(
            (
                ns,
                "/camera/calibration",
                "sensor_msgs/msg/CameraInfo",
                T["sensor_msgs/msg/CameraInfo"](
                    header=header(ns, cam.frame_id),
                    height=h,
                    width=w_,
                    distortion_model="plumb_bob",
                    D=np.asarray(cam.distortion if cam.distortion is not None else np.zeros(5), dtype=float),
                    K=K.reshape(9),
                    R=np.eye(3).reshape(9),
                    P=P.reshape(12),
                    binning_x=0,
                    binning_y=0,
                    roi=T["sensor_msgs/msg/RegionOfInterest"](
                        x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                    ),
                ),
            )
        )
    for pc in ep.point_clouds:
        ns = _ns(pc.stamp)
        pts = np.ascontiguousarray(np.asarray(pc.points), dtype="<f4")
        PF = T["sensor_msgs/msg/PointField"]
        msgs.append(
            (
                ns,
                "/scene/points",
                "sensor_msgs/msg/PointCloud2",
                T["sensor_msgs/msg/PointCloud2"](
                    header=header(ns, "base"),
                    height=1,
                    width=len(pts),
                    is_bigendian=False,
                    point_step=12,
                    row_step=12 * len(pts),
                    fields=[PF(name=k, offset=4 * j, datatype=7, count=1) for j, k in enumerate("xyz")],
                    data=np.frombuffer(pts.tobytes(), np.uint8),
                    is_dense=True,
                ),
            )
        )
    msgs.sort(key=lambda m: m[0])
    w = Writer(Path(path))
    if compression is not None:
        w.set_compression({"bz2": Writer.CompressionFormat.BZ2, "lz4": Writer.CompressionFormat.LZ4}[compression])
    if chunk_threshold is not None:
        w.chunk_threshold = chunk_threshold
    with w:
        conns = {}
        for ns, topic, typ, m in msgs:
            if topic not in conns:
                if topic in skip_definition:
                    conns[topic] = w.add_connection(topic, typ, msgdef="", md5sum="0" * 32)
                else:
                    conns[topic] = w.add_connection(
                        topic, typ, typestore=store, latching=1 if topic.endswith("_static") else None
                    )
            w.write(conns[topic], ns, store.serialize_ros1(m, typ))
    return Path(path)


def downgrade_rosbag2(bag, version: int) -> Path:
    """A sqlite3 rosbag2 written by rosbags (version 8/9) rewritten as rosbag2 ``version`` (4-7) leaves it.

    Before version 8 (Iron) there is no ``message_definitions`` table and no type hashes; the
    database's schema version is 3 (Humble); ``custom_data`` arrived in version 6, ``ros_distro`` in 8.
    """
    import sqlite3

    import yaml

    bag = Path(bag)
    meta_path = bag / "metadata.yaml"
    doc = yaml.safe_load(meta_path.read_text())
    info = doc["rosbag2_bagfile_information"]
    info["version"] = version
    con = sqlite3.connect(bag / info["relative_file_paths"][0])
    qos = dict(con.execute("SELECT name, offered_qos_profiles FROM topics"))
    con.close()
    for t in info["topics_with_message_count"]:
        t["topic_metadata"].pop("type_description_hash", None)
        t["topic_metadata"]["offered_qos_profiles"] = qos.get(t["topic_metadata"]["name"], "")  # a YAML string before 9
    info.pop("ros_distro", None)
    if version < 6:
        info.pop("custom_data", None)
    if version < 5:
        info.pop("files", None)
    meta_path.write_text(yaml.safe_dump(doc))
    for name in info["relative_file_paths"]:
        con = sqlite3.connect(bag / name)
        with con:
            con.execute("DROP TABLE IF EXISTS message_definitions")
            con.execute("ALTER TABLE topics DROP COLUMN type_description_hash")
            con.execute("UPDATE schema SET schema_version = 3")
            con.execute("DROP TABLE IF EXISTS metadata")
        con.execute("VACUUM")
        con.close()
    return bag
