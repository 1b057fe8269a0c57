"""Write an episode's labels as a rosbag2 folder (mcap or sqlite3 storage, CDR) for ``ros2 bag play``.

The topics are the profile's (the project's own names without one); the types are the standard
ones the reader also takes: ``geometry_msgs/PoseStamped`` (pose, in the profile's base frame),
``TwistStamped``, ``std_msgs/Float64MultiArray`` (3x3 stiffness/damping, row-major),
``sensor_msgs/JointState`` (gripper: the opening split over the profile's gripper joints, the
Franka hand's two fingers by default), ``geometry_msgs/Vector3Stamped`` (pose_std, twist_var).
Message log times are the label stamps. The episode metadata goes into ``custom_data``.
Observations (cameras, clouds, keypoints) stay in the project's MCAP layout and are not written.
The folder appears whole or not at all: it is written beside the target and renamed.

Storage ``mcap`` (the default) writes metadata version 9; ``sqlite3`` (``<name>.db3``, the storage a
Humble install plays without the mcap plugin) writes version 8, whose QoS profiles are the string
form that Humble's rosbag2 parses (version 9 changed them).
"""

from __future__ import annotations

import os
import shutil
import tempfile
from pathlib import Path

import numpy as np

from ptcore.episodes.profile import ROLE_TOPICS, RecordingProfile
from ptcore.episodes.types import Episode
from ptcore.io import write_failure

__all__ = ["write_rosbag2", "ROS2_TYPES", "ROS2_STORAGES"]

ROS2_STORAGES = ("mcap", "sqlite3")

ROS2_TYPES = {
    "pose": "geometry_msgs/msg/PoseStamped",
    "twist": "geometry_msgs/msg/TwistStamped",
    "stiffness": "std_msgs/msg/Float64MultiArray",
    "damping": "std_msgs/msg/Float64MultiArray",
    "gripper": "sensor_msgs/msg/JointState",
    "pose_std": "geometry_msgs/msg/Vector3Stamped",
    "twist_var": "geometry_msgs/msg/Vector3Stamped",
}
_DEFAULT_FINGERS = ("fr3_finger_joint1", "fr3_finger_joint2")


def _topic(profile: RecordingProfile | None, role: str) -> str:
    return (profile.topic(role) if profile is not None else None) or ROLE_TOPICS[role]


def _messages(ep: Episode, profile: RecordingProfile | None, T) -> list[tuple[int, str, str, object]]:
    base = profile.base_frame if profile is not None else "base"
    joints = (profile.gripper_joints if profile is not None else ()) or _DEFAULT_FINGERS
    Time, Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]
    V3, Pt, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Point"], T["geometry_msgs/msg/Quaternion"]

    def header(ns):
        return Header(stamp=Time(sec=int(ns // 1_000_000_000), nanosec=int(ns % 1_000_000_000)), frame_id=base)

    def v3(v, cls=V3):
        return cls(x=float(v[0]), y=float(v[1]), z=float(v[2]))

    layout = T["std_msgs/msg/MultiArrayLayout"](
        dim=[
            T["std_msgs/msg/MultiArrayDimension"](label=label, size=3, stride=stride)
            for label, stride in (("rows", 9), ("cols", 3))
        ],
        data_offset=0,
    )
    out = []
    for i, s in enumerate(ep.stamps):
        ns = int(round(float(s) * 1e9))
        q = ep.orientations[i]
        out.append(
            (
                ns,
                "pose",
                ROS2_TYPES["pose"],
                T[ROS2_TYPES["pose"]](
                    header=header(ns),
                    pose=T["geometry_msgs/msg/Pose"](
                        position=v3(ep.positions[i], Pt),
                        orientation=Q(x=float(q[0]), y=float(q[1]), z=float(q[2]), w=float(q[3])),
                    ),
                ),
            )
        )
        if ep.velocities is not None:
            ang = ep.angular_velocities[i] if ep.angular_velocities is not None else np.zeros(3)
            out.append(
                (
                    ns,
                    "twist",
                    ROS2_TYPES["twist"],
                    T[ROS2_TYPES["twist"]](
                        header=header(ns),
                        twist=T["geometry_msgs/msg/Twist"](linear=v3(ep.velocities[i]), angular=v3(ang)),
                    ),
                )
            )
        for role, arr in (("stiffness", ep.stiffness), ("damping", ep.damping)):
            if arr is not None:
                out.append(
                    (
                        ns,
                        role,
                        ROS2_TYPES[role],
                        T[ROS2_TYPES[role]](layout=layout, data=np.asarray(arr[i], dtype=np.float64).reshape(9)),
                    )
                )
        if ep.gripper is not None:
            share = float(ep.gripper[i]) / len(joints)
            n = len(joints)
            out.append(
                (
                    ns,
                    "gripper",
                    ROS2_TYPES["gripper"],
                    T[ROS2_TYPES["gripper"]](
                        header=header(ns),
                        name=list(joints),
                        position=np.full(n, share),
                        velocity=np.zeros(0),
                        effort=np.zeros(0),
                    ),
                )
            )
        for role, arr in (("pose_std", ep.position_std), ("twist_var", ep.velocity_var)):
            if arr is not None:
                out.append((ns, role, ROS2_TYPES[role], T[ROS2_TYPES[role]](header=header(ns), vector=v3(arr[i]))))
    return out


def write_rosbag2(
    path: str | Path,
    episode: Episode,
    profile: RecordingProfile | None = None,
    overwrite: bool = False,
    metadata: dict | None = None,
    storage: str = "mcap",
) -> Path:
    """Write ``episode``'s labels as a rosbag2 folder at ``path``; returns the path.

    ``metadata``: the custom_data strings (already encoded). ``storage``: ``"mcap"`` or ``"sqlite3"``.
    An existing ``path`` is replaced only with ``overwrite`` and only when it is a rosbag2 folder
    (never a file or another folder).
    """
    # heavy, imported on first use: rosbags
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    path = Path(path)
    if storage not in ROS2_STORAGES:
        raise ValueError(f"--storage: {storage!r} is not one of {', '.join(ROS2_STORAGES)}")
    if episode.stamps is None or not len(episode.stamps):
        raise ValueError(f"{path}: --output-format ros2 writes labels; the episode has none (/ee/pose)")
    if path.exists() or path.is_symlink():
        if not overwrite:
            raise FileExistsError(f"{path}: exists (pass overwrite=True to replace it)")
        if not (path.is_dir() and (path / "metadata.yaml").is_file()):
            raise ValueError(f"{path}: exists and is not a rosbag2 folder; refusing to replace it")
    store = get_typestore(Stores.ROS2_HUMBLE)
    msgs = _messages(episode, profile, store.types)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent))
    trash = None
    try:
        bag = tmp / path.name
        plugin, version = (StoragePlugin.MCAP, 9) if storage == "mcap" else (StoragePlugin.SQLITE3, 8)
        with Writer(bag, version=version, storage_plugin=plugin) as w:
            for k, v in (metadata or {}).items():
                w.set_custom_data(str(k), str(v))
            conns = {}
            for ns, role, typ, m in sorted(msgs, key=lambda x: x[0]):
                if role not in conns:
                    conns[role] = w.add_connection(_topic(profile, role), typ, typestore=store)
                w.write(conns[role], ns, store.serialize_cdr(m, typ))
        for f in bag.iterdir():
            with open(f, "rb") as fh:
                os.fsync(fh.fileno())
        if path.exists():
            trash = tmp / ".replaced"
            os.replace(path, trash)
        os.replace(bag, path)
    except BaseException as exc:
        if trash is not None and trash.exists() and not path.exists():
            os.replace(trash, path)  # put the old folder back
        err = write_failure(path, exc) if isinstance(exc, Exception) else exc
        if err is exc:
            raise
        raise err from None  # the output guard's one line: "<folder>: no space left on device"
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return path
