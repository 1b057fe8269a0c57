"""Write episodes as MCAP (the project's JSON layout) or rosbag2 folders, atomically.

A temp file (or folder) in the destination folder, then ``os.replace``: the output appears complete
or not at all.
"""

from __future__ import annotations

import base64
import json
import os
from collections.abc import Iterable
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer
from scipy.spatial.transform import Rotation

from ptcore import __version__
from ptcore.episodes.metadata import METADATA_NAME, _encode_metadata_value
from ptcore.episodes.profile import as_profile
from ptcore.episodes.ros2 import write_rosbag2
from ptcore.episodes.schemas import TOPIC_SCHEMAS, schema_json
from ptcore.episodes.types import Episode
from ptcore.io import atomic_output

__all__ = ["write_episode", "OUTPUT_FORMATS"]


def _time(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _ns(stamp: float) -> int:
    return int(round(float(stamp) * 1e9))


def _xyz(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _xyzw(q) -> dict:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def _messages(ep: Episode, image_format: str) -> dict[str, Iterable[tuple[int, bytes]]]:
    """topic -> (log_time_ns, serialised message) in time order, in the order the channels are registered.

    The label topics (one message per stamp) are serialised at once from their arrays
    (:func:`_label_messages`); the rest (cameras, clouds, keypoints: a few messages each) through
    ``json.dumps`` of the message dict, lazily."""
    streams: dict[str, Iterable] = {}
    if ep.stamps is not None:
        ns = [_ns(s) for s in ep.stamps]
        labels = [("/ee/pose", _POSE, (ep.positions, ep.orientations))]
        if ep.velocities is not None:
            twist = _TWIST if ep.angular_velocities is None else _TWIST_ANGULAR
            labels.append(("/ee/twist", twist, (ep.velocities, ep.angular_velocities)))
        for topic, arr, template in (
            ("/ee/stiffness", ep.stiffness, _MATRIX),
            ("/ee/damping", ep.damping, _MATRIX),
            ("/ee/gripper", ep.gripper, _SCALAR),
            ("/ee/pose_std", ep.position_std, _VECTOR),
            ("/ee/twist_var", ep.velocity_var, _VECTOR),
        ):
            if arr is not None:
                labels.append((topic, template, (arr,)))
        for topic, template, arrays in labels:
            streams[topic] = _label_messages(ns, template, arrays)
    cams = sorted(ep.cameras, key=lambda c: c.stamp)
    if cams:
        streams["/camera/calibration"] = _json(_calibration_messages(cams))
        streams["/tf"] = _json(_tf_messages(cams))
        streams["/camera/color"] = _json(_color_messages(cams, image_format))
        streams["/camera/depth"] = _json(_depth_messages(cams))
    if ep.point_clouds:
        streams["/scene/points"] = _json(_point_messages(sorted(ep.point_clouds, key=lambda p: p.stamp)))
    if ep.keypoints:
        streams["/scene/keypoints"] = _json(_keypoint_messages(sorted(ep.keypoints, key=lambda k: k.stamp)))
    return streams


def _json(gen):
    for n, m in gen:
        yield n, json.dumps(m, separators=(",", ":"), allow_nan=False).encode()


# The label topics' messages in their schemas (schemas/), as ``json.dumps(m, separators=(",", ":"))``
# writes them: the same keys in the same order, floats as ``repr`` (what json writes for a float), so
# the bytes are those of the message dicts (tests/test_episodes_writer.py checks it). The arrays
# are finite (Episode.validate), which json.dumps(allow_nan=False) would otherwise check.
_STAMP = '{"timestamp":{"sec":%d,"nsec":%d},'
_XYZ = '{"x":%r,"y":%r,"z":%r}'
_POSE = _STAMP + '"frame_id":"base","pose":{"position":' + _XYZ + ',"orientation":{"x":%r,"y":%r,"z":%r,"w":%r}}}'
_TWIST = _STAMP + '"frame_id":"base","linear":' + _XYZ + "}"
_TWIST_ANGULAR = _STAMP + '"frame_id":"base","linear":' + _XYZ + ',"angular":' + _XYZ + "}"
_MATRIX = _STAMP + '"frame_id":"base","matrix":[' + ",".join(["%r"] * 9) + "]}"
_VECTOR = _STAMP + '"frame_id":"base","vector":' + _XYZ + "}"
_SCALAR = _STAMP + '"value":%r}'


def _label_messages(ns: list[int], template: str, arrays) -> list[tuple[int, bytes]]:
    """One message a stamp: ``template`` filled with the stamp and the row of every array in ``arrays``
    (None ones skipped), as Python floats."""
    rows = [np.asarray(a, dtype=np.float64).reshape(len(ns), -1) for a in arrays if a is not None]
    values = (np.hstack(rows) if len(rows) > 1 else rows[0]).tolist()
    return [
        (n, (template % (n // 1_000_000_000, n % 1_000_000_000, *v)).encode()) for n, v in zip(ns, values, strict=True)
    ]


def _calibration_messages(cams: list):
    for c in cams:
        if c.K is None:
            continue
        n = _ns(c.stamp)
        shape = (c.color if c.color is not None else c.depth).shape
        K = np.asarray(c.K, dtype=float)
        D = [] if c.distortion is None else [float(v) for v in np.ravel(c.distortion)]
        P = np.zeros((3, 4))
        P[:, :3] = K
        yield (
            n,
            {
                "timestamp": _time(n),
                "frame_id": c.frame_id,
                "width": int(shape[1]),
                "height": int(shape[0]),
                "distortion_model": "plumb_bob" if len(D) <= 5 else "rational_polynomial",
                "D": D,
                "K": [float(v) for v in K.reshape(9)],
                "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                "P": [float(v) for v in P.reshape(12)],
            },
        )


def _tf_messages(cams: list):
    for c in cams:
        if c.T_base_camera is None:
            continue
        n = _ns(c.stamp)
        T = np.asarray(c.T_base_camera, dtype=float)
        q = Rotation.from_matrix(T[:3, :3]).as_quat()
        yield (
            n,
            {
                "timestamp": _time(n),
                "parent_frame_id": "base",
                "child_frame_id": c.frame_id,
                "translation": _xyz(T[:3, 3]),
                "rotation": _xyzw(q),
            },
        )


def _color_messages(cams: list, image_format: str):
    # heavy, imported on first use: OpenCV
    import cv2

    for c in cams:
        if c.color is None:
            continue
        n = _ns(c.stamp)
        params = [cv2.IMWRITE_PNG_COMPRESSION, 9] if image_format == "png" else [cv2.IMWRITE_JPEG_QUALITY, 95]
        ok, buf = cv2.imencode("." + image_format, np.ascontiguousarray(c.color[:, :, ::-1]), params)
        if not ok:
            raise ValueError(f"cannot encode a {c.color.shape} image as {image_format}")
        yield (
            n,
            {
                "timestamp": _time(n),
                "frame_id": c.frame_id,
                "data": base64.b64encode(buf.tobytes()).decode("ascii"),
                "format": image_format,
            },
        )


def _depth_messages(cams: list):
    for c in cams:
        if c.depth is None:
            continue
        n = _ns(c.stamp)
        d = np.ascontiguousarray(c.depth, dtype="<f4")
        yield (
            n,
            {
                "timestamp": _time(n),
                "frame_id": c.frame_id,
                "width": int(d.shape[1]),
                "height": int(d.shape[0]),
                "encoding": "32FC1",
                "step": int(d.shape[1] * 4),
                "data": base64.b64encode(d.tobytes()).decode("ascii"),
            },
        )


def _point_messages(clouds: list):
    for pc in clouds:
        n = _ns(pc.stamp)
        p = np.ascontiguousarray(np.asarray(pc.points, dtype=float), dtype="<f4")
        yield (
            n,
            {
                "timestamp": _time(n),
                "frame_id": pc.frame_id,
                "pose": {"position": _xyz([0, 0, 0]), "orientation": _xyzw([0, 0, 0, 1])},
                "point_stride": 12,
                "fields": [{"name": k, "offset": 4 * i, "type": 7} for i, k in enumerate("xyz")],
                "data": base64.b64encode(p.tobytes()).decode("ascii"),
            },
        )


def _keypoint_messages(keypoints: list):
    for kp in keypoints:
        n = _ns(kp.stamp)
        yield n, {"timestamp": _time(n), **kp.to_json()}


OUTPUT_FORMATS = ("mcap", "ros2")


def write_episode(
    path: str | Path,
    episode: Episode,
    overwrite: bool = False,
    *,
    protect: Iterable[str | Path] = (),
    compression: str = "zstd",
    chunk_size: int = 1 << 20,
    image_format: str = "png",
    format: str = "mcap",
    profile=None,
    storage: str = "mcap",
) -> Path:
    """Write ``episode`` to ``path``; returns the path.

    format: ``"mcap"`` (the project's JSON layout, one file) or ``"ros2"`` (the labels as a
    rosbag2 folder of standard ROS 2 messages on the ``profile``'s topics, in its base frame; see
    :mod:`ptcore.episodes.ros2`; ``storage`` ``"mcap"`` or ``"sqlite3"``). Atomic: the file or folder
    appears complete or not at all (written beside the target, then renamed). Refuses (ValueError) to write onto
    ``episode.path`` or any path in ``protect`` (the inputs of the run), and (FileExistsError)
    onto an existing file unless ``overwrite``. Metadata values that are not strings are JSON-encoded.
    """
    path = Path(path)
    sources = [Path(p) for p in protect] + ([episode.path] if episode.path is not None else [])
    for src in sources:
        if _same_file(path, src):
            raise ValueError(f"{path}: refusing to overwrite an input of this run ({src})")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists (pass overwrite=True to replace it)")
    if format not in OUTPUT_FORMATS:
        raise ValueError(f"format: {format!r} is not one of {', '.join(OUTPUT_FORMATS)}")
    if format == "ros2":
        episode.validate(str(path))
        meta = {"role": episode.role, "task": episode.task}
        meta.update(
            {str(k): _encode_metadata_value(v) for k, v in episode.metadata.items() if k not in ("role", "task")}
        )
        return write_rosbag2(path, episode, as_profile(profile), overwrite=overwrite, metadata=meta, storage=storage)
    if image_format not in ("png", "jpeg"):
        raise ValueError(f"image_format must be 'png' or 'jpeg', got {image_format!r}")
    episode.validate(str(path))
    if episode.stamps is not None and episode.orientations is None:
        raise ValueError(f"{path}: /ee/pose: orientations are needed for the pose messages (none given)")
    if compression not in ("zstd", "lz4", "none"):
        raise ValueError(f"compression must be 'zstd', 'lz4' or 'none', got {compression!r}")
    ctype = {"zstd": CompressionType.ZSTD, "lz4": CompressionType.LZ4, "none": CompressionType.NONE}[compression]

    meta = {"role": episode.role, "task": episode.task}
    for k, v in episode.metadata.items():
        if k in ("role", "task"):
            continue
        meta[str(k)] = _encode_metadata_value(v)

    with atomic_output(path, overwrite=overwrite) as tmp, open(tmp, "wb") as f:
        writer = Writer(f, chunk_size=chunk_size, compression=ctype)
        writer.start(profile="", library=f"ptcore {__version__}")
        streams = _messages(episode, image_format)
        channels = {}
        schema_ids = {}
        for topic in streams:
            name = TOPIC_SCHEMAS[topic][0]
            if name not in schema_ids:
                schema_ids[name] = writer.register_schema(
                    name=name, encoding="jsonschema", data=schema_json(name).encode()
                )
            channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[name])
        # every topic's messages in time order; at equal times the topics' order: what a merge of the
        # topics by (time, index in the topic) gives, sorted at once
        messages = sorted(
            (n, k, c, data) for c, stream in enumerate(streams.values()) for k, (n, data) in enumerate(stream)
        )
        add = writer.add_message
        ids = list(channels.values())
        for n, k, c, data in messages:
            add(channel_id=ids[c], log_time=n, publish_time=n, sequence=k, data=data)
        writer.add_metadata(METADATA_NAME, meta)
        writer.finish()  # closed here; the output guard flushes the file to disk before renaming it into place
    return path


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()
