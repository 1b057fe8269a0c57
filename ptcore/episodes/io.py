"""Read and write episodes as MCAP files with JSON messages (see docs/episodes.md).

Reading streams: messages come one at a time from the MCAP reader (chunk by chunk through the
summary's chunk index; linearly when a file has no index), so memory holds the decoded arrays, not
the file. Writing is atomic: a temp file in the destination folder, then ``os.replace``.
"""

from __future__ import annotations

import base64
import bisect
import heapq
import json
import os
from collections import defaultdict
from pathlib import Path
from typing import Iterable, Iterator

import numpy as np

from ptcore.io import jsonable as _jsonable
from ptcore.episodes.schemas import TOPIC_SCHEMAS, schema_json
from ptcore.episodes.types import CameraFrame, Episode, PointCloud
from ptcore.types import Keypoints

__all__ = ["EpisodeError", "read_episode", "write_episode", "iter_messages", "read_metadata",
           "LABEL_TOPICS", "OBSERVATION_TOPICS", "METADATA_NAME"]

METADATA_NAME = "episode"
LABEL_TOPICS = ("/ee/pose", "/ee/twist", "/ee/stiffness", "/ee/damping", "/ee/gripper", "/ee/pose_std", "/ee/twist_var")
OBSERVATION_TOPICS = ("/camera/color", "/camera/depth", "/scene/points", "/scene/keypoints")
CAMERA_TOPICS = ("/camera/color", "/camera/depth", "/camera/calibration", "/tf")
_PAIR_TOL_NS = 1_000_000  # colour and depth within 1 ms are one frame
_MATCH_TOL_S = 1e-6       # a label stamp this close to a pose stamp is the same instant


class EpisodeError(ValueError):
    """A one-line error about an episode file, naming the file and (where known) the topic."""

    def __init__(self, path, topic: str | None, what: str):
        self.path, self.topic = path, topic
        what = " ".join(str(what).split())  # one line, whatever the cause said
        super().__init__(f"{path}: {topic}: {what}" if topic else f"{path}: {what}")


# ----------------------------------------------------------------------------- low level reading


def iter_messages(path: str | Path, topics: Iterable[str] | None = None) -> Iterator[tuple[str, str, int, dict, object]]:
    """Yield ``(topic, schema_name, log_time_ns, decoded, schema_record)`` one message at a time.

    ``decoded`` is the JSON-decoded message (dict). Indexed files are read chunk by chunk in log-time
    order; files without an index (or without a readable footer) linearly. Non-JSON channels,
    truncated or corrupt files raise :class:`EpisodeError` naming the file and the last topic read.
    """
    from mcap.reader import NonSeekingReader, SeekingReader

    path = Path(path)
    topics = list(topics) if topics is not None else None
    state = {"topic": None, "n": 0, "t": None}
    with open(path, "rb") as f:
        footer_error = None
        try:
            reader = SeekingReader(f)
            summary = reader.get_summary()
        except Exception as exc:  # no magic, no footer: truncated or not an MCAP file
            footer_error, summary = exc, None
        if summary is not None and summary.chunk_indexes:
            # heap-ordered by log time, one chunk at a time (log_time_order=False would queue every
            # chunk of the file before the first message: mcap's insert-order queue)
            it = reader.iter_messages(topics=topics, log_time_order=True)
        else:
            # no index: read linearly (log_time_order=True would sort the whole file in memory)
            f.seek(0)
            it = NonSeekingReader(f).iter_messages(topics=topics, log_time_order=False)
        try:
            for schema, channel, message in it:
                topic = state["topic"] = channel.topic
                state["n"] += 1
                state["t"] = message.log_time
                if channel.message_encoding != "json":
                    raise EpisodeError(path, topic, f"message encoding {channel.message_encoding!r} is not supported (need 'json')")
                name = schema.name if schema is not None else ""
                try:
                    decoded = json.loads(message.data)
                except (UnicodeDecodeError, json.JSONDecodeError) as exc:
                    raise EpisodeError(path, topic, f"message at log time {message.log_time} ns is not valid JSON ({exc})") from None
                yield topic, name, message.log_time, decoded, schema
        except EpisodeError:
            raise
        except Exception as exc:  # mcap raises a zoo (McapError, EndOfFile, struct.error, zstd errors...)
            raise EpisodeError(path, state["topic"] or "(no topic read)",
                               f"truncated or corrupt MCAP file: {_describe(exc)}{_where(state)}") from None
        if footer_error is not None:
            raise EpisodeError(path, state["topic"] or "(no topic read)",
                               f"truncated MCAP file: no valid footer ({_describe(footer_error)}){_where(state)}")


def _describe(exc: Exception) -> str:
    text = str(exc).strip()
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _where(state: dict) -> str:
    if not state["n"]:
        return "; no complete message before the damage"
    return f"; {state['n']} messages read, the last on {state['topic']} at log time {state['t'] / 1e9:.9f} s"


def _decode_metadata_value(value: str):
    try:
        return json.loads(value)
    except (json.JSONDecodeError, ValueError):
        return value


def _encode_metadata_value(value) -> str:
    if isinstance(value, str):
        # a string that would parse as JSON (e.g. "3" or "true") is quoted so it reads back a string
        try:
            json.loads(value)
        except (json.JSONDecodeError, ValueError):
            return value
    return json.dumps(_jsonable(value), sort_keys=True, allow_nan=False)


def read_metadata(path: str | Path) -> dict:
    """The decoded ``episode`` metadata record of ``path`` (``{}`` when absent)."""
    path = Path(path)
    from mcap.reader import SeekingReader

    with open(path, "rb") as f:
        try:
            reader = SeekingReader(f)
            out = {}
            for record in reader.iter_metadata():
                if record.name == METADATA_NAME:
                    out.update({k: _decode_metadata_value(v) for k, v in record.metadata.items()})
            return out
        except Exception as exc:
            raise EpisodeError(path, None, f"truncated or corrupt MCAP file ({type(exc).__name__}: {exc})") from None


# ----------------------------------------------------------------------------- message decoding


def _num(v) -> float:
    return float("nan") if v is None else float(v)


def _stamp(msg: dict, log_time: int) -> int:
    """Nanoseconds of the message's own ``timestamp`` (falls back on the log time)."""
    t = msg.get("timestamp")
    if isinstance(t, dict):
        return int(t.get("sec", 0)) * 1_000_000_000 + int(t.get("nsec", 0))
    return int(log_time)


def _vec(d: dict | None, keys="xyz") -> list[float]:
    d = d or {}
    return [_num(d.get(k, 0.0)) for k in keys]


def _quat_matrix(q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


def _transform(translation, rotation) -> np.ndarray:
    T = np.eye(4)
    q = np.asarray(rotation, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"invalid rotation quaternion {rotation}")
    T[:3, :3] = _quat_matrix(q / n)
    T[:3, 3] = translation
    return T


_NUMPY_TYPES = {1: "u1", 2: "i1", 3: "<u2", 4: "<i2", 5: "<u4", 6: "<i4", 7: "<f4", 8: "<f8"}


def _decode_points(msg: dict) -> np.ndarray:
    data = base64.b64decode(msg.get("data", ""))
    stride = int(msg["point_stride"])
    fields = {f["name"]: f for f in msg.get("fields", [])}
    present = [k for k in "xyz" if k in fields]
    if len(present) < 2:
        raise ValueError(f"needs at least two of the fields x, y, z (has {sorted(fields)})")
    if stride <= 0 or len(data) % stride:
        raise ValueError(f"data length {len(data)} is not a multiple of point_stride {stride}")
    n = len(data) // stride
    dtype = np.dtype({
        "names": present,
        "formats": [_NUMPY_TYPES[int(fields[k]["type"])] for k in present],
        "offsets": [int(fields[k]["offset"]) for k in present],
        "itemsize": stride,
    })
    raw = np.frombuffer(data, dtype=dtype, count=n)
    pts = np.zeros((n, 3))
    for i, k in enumerate("xyz"):
        if k in present:
            pts[:, i] = raw[k]
    pts = pts[np.all(np.isfinite(pts), axis=1)]  # organised clouds mark missing points with NaN
    pose = msg.get("pose")
    if pose:
        T = _transform(_vec(pose.get("position")), _vec(pose.get("orientation") or {"w": 1.0}, "xyzw"))
        if not np.allclose(T, np.eye(4)):
            pts = pts @ T[:3, :3].T + T[:3, 3]
    return pts


def _decode_image(msg: dict, schema: str) -> np.ndarray:
    import cv2

    data = base64.b64decode(msg.get("data", ""))
    if schema == "foxglove.CompressedImage":
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"cannot decode {msg.get('format', '?')!r} image data")
        if img.ndim == 2:
            return img
        if img.shape[2] == 4:
            img = img[:, :, :3]
        return np.ascontiguousarray(img[:, :, ::-1])  # OpenCV decodes BGR
    w, h, step, enc = int(msg["width"]), int(msg["height"]), int(msg["step"]), msg["encoding"]
    layouts = {"32FC1": ("<f4", 1), "16UC1": ("<u2", 1), "mono16": ("<u2", 1), "mono8": ("u1", 1), "8UC1": ("u1", 1),
               "rgb8": ("u1", 3), "bgr8": ("u1", 3), "8UC3": ("u1", 3), "rgba8": ("u1", 4), "bgra8": ("u1", 4)}
    if enc not in layouts:
        raise ValueError(f"raw image encoding {enc!r} is not supported")
    dt, ch = layouts[enc]
    row = w * ch * np.dtype(dt).itemsize
    if step < row or len(data) < step * (h - 1) + row:
        raise ValueError(f"{len(data)} bytes do not hold a {w}x{h} {enc} image with step {step}")
    buf = np.frombuffer(data, np.uint8, count=step * h if len(data) >= step * h else len(data))
    rows = np.lib.stride_tricks.as_strided(buf, shape=(h, row), strides=(step, 1))
    img = np.ascontiguousarray(rows).view(dt).reshape(h, w, ch) if ch > 1 else np.ascontiguousarray(rows).view(dt).reshape(h, w)
    if enc in ("bgr8", "bgra8"):
        img = img[:, :, 2::-1]
    elif ch == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img)


# ----------------------------------------------------------------------------- reading


def read_episode(path: str | Path, topics: Iterable[str] | None = None) -> Episode:
    """Read an episode file into typed arrays.

    topics: read only these topics (``/ee/pose`` is added when any ``/ee/*`` label is asked for).
    Raises :class:`EpisodeError` (a ValueError) with one line naming the file and topic for a
    truncated/corrupt file, a missing required topic, an unknown schema, non-monotonic time or a
    NaN in a pose; FileNotFoundError if there is no file.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such episode file")
    want = None
    if topics is not None:
        want = list(dict.fromkeys(topics))
        if any(t in LABEL_TOPICS for t in want) and "/ee/pose" not in want:
            want.append("/ee/pose")
    stamps = defaultdict(list)                 # topic -> [ns]
    values = defaultdict(list)                 # topic -> [value]
    colors, depths, calibs, tfs = [], [], [], defaultdict(list)
    clouds, keypoints = [], []
    seen = set()

    for topic, schema, log_time, msg, _ in iter_messages(path, want):
        if topic not in TOPIC_SCHEMAS:
            continue  # other people's extra topics are theirs
        if schema not in TOPIC_SCHEMAS[topic]:
            raise EpisodeError(path, topic, f"unknown schema {schema!r} (expected {' or '.join(TOPIC_SCHEMAS[topic])})")
        seen.add(topic)
        try:
            ns = _stamp(msg, log_time)
            if topic == "/tf":
                T = _transform(_vec(msg.get("translation")), _vec(msg.get("rotation") or {"w": 1.0}, "xyzw"))
                tfs[msg.get("child_frame_id", "")].append((ns, msg.get("parent_frame_id", ""), T))
                continue
            prev = stamps[topic][-1] if stamps[topic] else None
            strict = topic in LABEL_TOPICS
            if prev is not None and (ns < prev or (strict and ns == prev)):
                raise EpisodeError(path, topic, f"non-monotonic time: {ns / 1e9:.9f} s after {prev / 1e9:.9f} s")
            stamps[topic].append(ns)
            if topic == "/ee/pose":
                frame = msg.get("frame_id", "base") or "base"
                if frame != "base":
                    raise EpisodeError(path, topic, f"frame_id {frame!r} is not 'base'")
                pose = msg.get("pose") or {}
                p = _vec(pose.get("position"))
                q = _vec(pose.get("orientation") or {"w": 1.0}, "xyzw")
                if not np.all(np.isfinite(p + q)):
                    raise EpisodeError(path, topic, f"NaN or inf in pose at t={ns / 1e9:.9f} s")
                values[topic].append(p + q)
            elif topic == "/ee/twist":
                ang = msg.get("angular")
                values[topic].append(_vec(msg.get("linear")) + (_vec(ang) if ang is not None else [np.nan] * 3))
            elif topic in ("/ee/stiffness", "/ee/damping"):
                m = [_num(v) for v in msg["matrix"]]
                if len(m) != 9:
                    raise ValueError(f"matrix has {len(m)} entries, not 9")
                values[topic].append(m)
            elif topic == "/ee/gripper":
                values[topic].append(_num(msg["value"]))
            elif topic in ("/ee/pose_std", "/ee/twist_var"):
                values[topic].append(_vec(msg.get("vector")))
            elif topic == "/camera/color":
                img = _decode_image(msg, schema)
                if img.dtype != np.uint8:
                    raise ValueError(f"colour images must be 8-bit, got {img.dtype}")
                if img.ndim == 2:  # mono: the contract is (H, W, 3) RGB
                    img = np.repeat(img[:, :, None], 3, axis=2)
                colors.append((ns, msg.get("frame_id", "camera") or "camera", img))
            elif topic == "/camera/depth":
                depth = _decode_image(msg, schema)
                if depth.ndim != 2:
                    raise ValueError(f"depth must be single-channel, got encoding {msg.get('encoding')!r}")
                if msg.get("encoding") in ("16UC1", "mono16"):
                    depth = depth.astype(np.float32) / 1000.0  # the ROS convention: millimetres
                depths.append((ns, msg.get("frame_id", "camera") or "camera", depth.astype(np.float32, copy=False)))
            elif topic == "/camera/calibration":
                K = np.asarray([_num(v) for v in msg["K"]], dtype=float).reshape(3, 3)
                D = np.asarray([_num(v) for v in msg.get("D") or []], dtype=float)
                calibs.append((ns, msg.get("frame_id", "camera") or "camera", K, D if D.size else None))
            elif topic == "/scene/points":
                clouds.append((ns, msg.get("frame_id", "base") or "base", _decode_points(msg)))
            elif topic == "/scene/keypoints":
                kp = Keypoints(ids=list(msg.get("ids", [])), points=np.asarray(msg.get("points", []), dtype=float),
                               frame_id=msg.get("frame_id", "base") or "base", source=msg.get("source", "given"),
                               stamp=ns / 1e9)
                if not np.all(np.isfinite(kp.points)):
                    raise ValueError("NaN or inf in points")
                keypoints.append(kp)
        except EpisodeError:
            raise
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise EpisodeError(path, topic, f"malformed message at log time {log_time} ns ({type(exc).__name__}: {exc})") from None

    meta = read_metadata(path)
    role = meta.pop("role", None)
    task = meta.pop("task", None)
    if role is None:
        role = "demonstration" if "/ee/pose" in seen else "scene"
    if task is None:
        task = "unknown"
    role, task = str(role), str(task)

    # required topics
    if role == "demonstration" and (want is None or "/ee/pose" in want) and "/ee/pose" not in seen:
        raise EpisodeError(path, "/ee/pose", "missing required topic (a demonstration needs /ee/pose)")
    if role == "scene":
        asked = OBSERVATION_TOPICS if want is None else [t for t in want if t in OBSERVATION_TOPICS]
        if asked and not any(t in seen for t in asked):
            raise EpisodeError(path, "/" + "|".join(t.strip("/") for t in asked),
                               "missing required topic (a scene needs one observation topic)")
    labels_seen = [t for t in LABEL_TOPICS if t in seen]
    if labels_seen and "/ee/pose" not in seen:
        raise EpisodeError(path, "/ee/pose", f"missing: labels {labels_seen} need /ee/pose time stamps")

    ep = Episode(path=path, role=role, task=task, metadata=meta)
    if "/ee/pose" in seen:
        _fill_labels(ep, path, stamps, values)
    ep.cameras = _assemble_cameras(colors, depths, calibs, tfs)
    for ns, frame, pts in clouds:
        if frame != "base":
            T = _resolve_tf(tfs, frame, ns)
            if T is not None:
                pts, frame = pts @ T[:3, :3].T + T[:3, 3], "base"
        ep.point_clouds.append(PointCloud(stamp=ns / 1e9, points=pts, frame_id=frame))
    ep.keypoints = keypoints
    return ep


def _fill_labels(ep: Episode, path: Path, stamps: dict, values: dict) -> None:
    t_ns = np.asarray(stamps["/ee/pose"], dtype=np.int64)
    t = t_ns / 1e9
    pose = np.asarray(values["/ee/pose"], dtype=float).reshape(-1, 7)
    q = pose[:, 3:]
    norms = np.linalg.norm(q, axis=1)
    bad = np.abs(norms - 1.0) > 1e-3
    if np.any(bad):
        i = int(np.argmax(bad))
        raise EpisodeError(path, "/ee/pose", f"quaternion at t={t[i]:.9f} s has norm {norms[i]:.6g}, not 1")
    ep.stamps, ep.positions, ep.orientations = t, pose[:, :3], q / norms[:, None]
    resampled = []

    def aligned(topic, trailing):
        v = np.asarray(values[topic], dtype=float).reshape(-1, *trailing)
        s = np.asarray(stamps[topic], dtype=np.int64) / 1e9
        if len(s) == len(t) and np.all(np.abs(s - t) <= _MATCH_TOL_S):
            return v
        if len(s) == 0:
            return None
        resampled.append(topic)  # other rates: linear interpolation onto the pose stamps
        flat = v.reshape(len(s), -1)
        out = np.stack([np.interp(t, s, flat[:, j]) for j in range(flat.shape[1])], axis=1)
        return out.reshape(len(t), *trailing)

    checks = {}
    if "/ee/twist" in stamps:
        tw = aligned("/ee/twist", (6,))
        ep.velocities = tw[:, :3]
        ang = tw[:, 3:]
        ep.angular_velocities = None if np.all(np.isnan(ang)) else ang
        checks["/ee/twist"] = ep.velocities
    for topic, attr, shape in (("/ee/stiffness", "stiffness", (3, 3)), ("/ee/damping", "damping", (3, 3)),
                               ("/ee/gripper", "gripper", ()), ("/ee/pose_std", "position_std", (3,)),
                               ("/ee/twist_var", "velocity_var", (3,))):
        if topic in stamps:
            v = aligned(topic, shape)
            setattr(ep, attr, v)
            checks[topic] = v
    for topic, v in checks.items():
        if v is not None and not np.all(np.isfinite(v)):
            raise EpisodeError(path, topic, "NaN or inf in values")
    if ep.velocities is None:
        ep.velocities = finite_difference_velocities(t, ep.positions)
        ep.metadata["velocities_computed"] = True
    if ep.angular_velocities is None:
        ep.angular_velocities = finite_difference_angular_velocities(t, ep.orientations)
        ep.metadata["angular_velocities_computed"] = True
    if resampled:
        ep.metadata["resampled_topics"] = resampled


def finite_difference_velocities(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(M, d) velocities by second-order central differences on uneven stamps (zeros if M < 2)."""
    if len(t) < 2:
        return np.zeros_like(x)
    return np.gradient(x, t, axis=0, edge_order=1)


def finite_difference_angular_velocities(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(M, 3) angular velocities in base (rad/s) from xyzw quaternions, central differences."""
    from scipy.spatial.transform import Rotation

    m = len(t)
    if m < 2:
        return np.zeros((m, 3))
    R = Rotation.from_quat(q)
    i0 = np.r_[0, np.arange(m - 2), m - 2]
    i1 = np.r_[1, np.arange(2, m), m - 1]
    d = R[i1] * R[i0].inv()  # rotation in base from i0 to i1
    return d.as_rotvec() / (t[i1] - t[i0])[:, None]


def _latest(items, ns):
    """The item with the largest stamp <= ns (+ tolerance), else the first; items sorted by stamp."""
    keys = [it[0] for it in items]
    i = bisect.bisect_right(keys, ns + _PAIR_TOL_NS) - 1
    return items[max(i, 0)]


def _resolve_tf(tfs: dict, frame: str, ns: int, root: str = "base") -> np.ndarray | None:
    T = np.eye(4)
    cur, hops = frame, 0
    while cur != root:
        chain = tfs.get(cur)
        if not chain or hops > 32:
            return None
        _, parent, T_pc = _latest(chain, ns)
        T = T_pc @ T
        cur, hops = parent, hops + 1
    return T


def _assemble_cameras(colors, depths, calibs, tfs) -> list[CameraFrame]:
    frames = [CameraFrame(stamp=ns / 1e9, color=img, frame_id=fid) for ns, fid, img in colors]
    keys = [ns for ns, _, _ in colors]
    for ns, fid, depth in depths:
        i = bisect.bisect_left(keys, ns)
        best = None
        for j in (i - 1, i):
            if 0 <= j < len(keys) and abs(keys[j] - ns) <= _PAIR_TOL_NS and frames[j].depth is None \
                    and frames[j].frame_id == fid and (best is None or abs(keys[j] - ns) < abs(keys[best] - ns)):
                best = j
        if best is None:
            frames.append(CameraFrame(stamp=ns / 1e9, depth=depth, frame_id=fid))
        else:
            frames[best].depth = depth
    frames.sort(key=lambda fr: fr.stamp)
    for fr in frames:
        ns = int(round(fr.stamp * 1e9))
        mine = [c for c in calibs if c[1] == fr.frame_id] or calibs
        if mine:
            _, _, K, D = _latest(mine, ns)
            fr.K, fr.distortion = K.copy(), None if D is None else D.copy()
        fr.T_base_camera = _resolve_tf(tfs, fr.frame_id, ns)
    return frames


# ----------------------------------------------------------------------------- writing


def _time(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _ns(stamp: float) -> int:
    return int(round(float(stamp) * 1e9))


def _xyz(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _xyzw(q) -> dict:
    return {"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "w": float(q[3])}


def _messages(ep: Episode, image_format: str) -> dict[str, Iterator[tuple[int, dict]]]:
    """topic -> generator of (log_time_ns, message dict) in time order (generated lazily)."""
    from scipy.spatial.transform import Rotation

    streams: dict[str, Iterator] = {}
    if ep.stamps is not None:
        ns = [_ns(s) for s in ep.stamps]

        def pose():
            for i, n in enumerate(ns):
                yield n, {"timestamp": _time(n), "frame_id": "base",
                          "pose": {"position": _xyz(ep.positions[i]), "orientation": _xyzw(ep.orientations[i])}}
        streams["/ee/pose"] = pose()
        if ep.velocities is not None:
            def twist():
                for i, n in enumerate(ns):
                    m = {"timestamp": _time(n), "frame_id": "base", "linear": _xyz(ep.velocities[i])}
                    if ep.angular_velocities is not None:
                        m["angular"] = _xyz(ep.angular_velocities[i])
                    yield n, m
            streams["/ee/twist"] = twist()
        def matrix(arr):
            for i, n in enumerate(ns):
                yield n, {"timestamp": _time(n), "frame_id": "base", "matrix": [float(v) for v in arr[i].reshape(9)]}

        def vector(arr):
            for i, n in enumerate(ns):
                yield n, {"timestamp": _time(n), "frame_id": "base", "vector": _xyz(arr[i])}

        def scalar(arr):
            for i, n in enumerate(ns):
                yield n, {"timestamp": _time(n), "value": float(arr[i])}

        for topic, arr, gen in (("/ee/stiffness", ep.stiffness, matrix), ("/ee/damping", ep.damping, matrix),
                                ("/ee/gripper", ep.gripper, scalar), ("/ee/pose_std", ep.position_std, vector),
                                ("/ee/twist_var", ep.velocity_var, vector)):
            if arr is not None:
                streams[topic] = gen(arr)

    cams = sorted(ep.cameras, key=lambda c: c.stamp)
    if cams:
        def calibration():
            for c in cams:
                if c.K is None:
                    continue
                n = _ns(c.stamp)
                shape = (c.color if c.color is not None else c.depth).shape
                K = np.asarray(c.K, dtype=float)
                D = [] if c.distortion is None else [float(v) for v in np.ravel(c.distortion)]
                P = np.zeros((3, 4))
                P[:, :3] = K
                yield n, {"timestamp": _time(n), "frame_id": c.frame_id, "width": int(shape[1]), "height": int(shape[0]),
                          "distortion_model": "plumb_bob" if len(D) <= 5 else "rational_polynomial", "D": D,
                          "K": [float(v) for v in K.reshape(9)], "R": [1.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0],
                          "P": [float(v) for v in P.reshape(12)]}

        def tf():
            for c in cams:
                if c.T_base_camera is None:
                    continue
                n = _ns(c.stamp)
                T = np.asarray(c.T_base_camera, dtype=float)
                q = Rotation.from_matrix(T[:3, :3]).as_quat()
                yield n, {"timestamp": _time(n), "parent_frame_id": "base", "child_frame_id": c.frame_id,
                          "translation": _xyz(T[:3, 3]), "rotation": _xyzw(q)}

        def color():
            import cv2

            for c in cams:
                if c.color is None:
                    continue
                n = _ns(c.stamp)
                params = [cv2.IMWRITE_PNG_COMPRESSION, 9] if image_format == "png" else [cv2.IMWRITE_JPEG_QUALITY, 95]
                ok, buf = cv2.imencode("." + image_format, np.ascontiguousarray(c.color[:, :, ::-1]), params)
                if not ok:
                    raise ValueError(f"cannot encode a {c.color.shape} image as {image_format}")
                yield n, {"timestamp": _time(n), "frame_id": c.frame_id,
                          "data": base64.b64encode(buf.tobytes()).decode("ascii"), "format": image_format}

        def depth():
            for c in cams:
                if c.depth is None:
                    continue
                n = _ns(c.stamp)
                d = np.ascontiguousarray(c.depth, dtype="<f4")
                yield n, {"timestamp": _time(n), "frame_id": c.frame_id, "width": int(d.shape[1]),
                          "height": int(d.shape[0]), "encoding": "32FC1", "step": int(d.shape[1] * 4),
                          "data": base64.b64encode(d.tobytes()).decode("ascii")}
        streams["/camera/calibration"] = calibration()
        streams["/tf"] = tf()
        streams["/camera/color"] = color()
        streams["/camera/depth"] = depth()

    if ep.point_clouds:
        def points():
            for pc in sorted(ep.point_clouds, key=lambda p: p.stamp):
                n = _ns(pc.stamp)
                p = np.ascontiguousarray(np.asarray(pc.points, dtype=float), dtype="<f4")
                yield n, {"timestamp": _time(n), "frame_id": pc.frame_id,
                          "pose": {"position": _xyz([0, 0, 0]), "orientation": _xyzw([0, 0, 0, 1])},
                          "point_stride": 12,
                          "fields": [{"name": k, "offset": 4 * i, "type": 7} for i, k in enumerate("xyz")],
                          "data": base64.b64encode(p.tobytes()).decode("ascii")}
        streams["/scene/points"] = points()
    if ep.keypoints:
        def kps():
            for kp in sorted(ep.keypoints, key=lambda k: k.stamp):
                n = _ns(kp.stamp)
                yield n, {"timestamp": _time(n), **kp.to_json()}
        streams["/scene/keypoints"] = kps()
    return streams


def write_episode(path: str | Path, episode: Episode, overwrite: bool = False, *, protect: Iterable[str | Path] = (),
                  compression: str = "zstd", chunk_size: int = 1 << 20, image_format: str = "png") -> Path:
    """Write ``episode`` to ``path`` as an MCAP file; returns the path.

    Atomic: the file appears complete or not at all (temp file in the same folder, then
    ``os.replace``). Refuses (ValueError) to write onto ``episode.path`` or any path in ``protect``
    (the inputs of the run), and (FileExistsError) onto an existing file unless ``overwrite``.
    Metadata values that are not strings are JSON-encoded.
    """
    from mcap.writer import CompressionType, Writer

    from ptcore import __version__
    from ptcore.io import atomic_output

    path = Path(path)
    sources = [Path(p) for p in protect] + ([episode.path] if episode.path is not None else [])
    for src in sources:
        if _same_file(path, src):
            raise ValueError(f"{path}: refusing to overwrite an input of this run ({src})")
    if path.exists() and not overwrite:
        raise FileExistsError(f"{path}: exists (pass overwrite=True to replace it)")
    if image_format not in ("png", "jpeg"):
        raise ValueError(f"image_format must be 'png' or 'jpeg', got {image_format!r}")
    episode.validate(str(path))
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
                schema_ids[name] = writer.register_schema(name=name, encoding="jsonschema",
                                                          data=schema_json(name).encode())
            channels[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[name])
        merged = heapq.merge(*[_tagged(topic, gen) for topic, gen in streams.items()], key=lambda x: (x[0], x[1]))
        counts = defaultdict(int)
        for n, _, topic, m in merged:
            writer.add_message(channel_id=channels[topic], log_time=n, publish_time=n, sequence=counts[topic],
                               data=json.dumps(m, separators=(",", ":"), allow_nan=False).encode())
            counts[topic] += 1
        writer.add_metadata(METADATA_NAME, meta)
        writer.finish()
        f.flush()
        os.fsync(f.fileno())
    return path


def _tagged(topic: str, gen):
    for k, (n, m) in enumerate(gen):
        yield n, k, topic, m


def _same_file(a: Path, b: Path) -> bool:
    try:
        if a.exists() and b.exists():
            return os.path.samefile(a, b)
    except OSError:
        pass
    return a.resolve() == b.resolve()
