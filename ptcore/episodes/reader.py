"""Read episodes from MCAP files, rosbag2 folders (mcap or sqlite3 storage) and ROS 1 bags, any encoding.

Reading streams: messages come one at a time from the container's reader (MCAP chunk by chunk
through the summary's chunk index, linearly when a file has no index; a ROS 1 bag chunk by chunk;
sqlite3 from an SQL cursor: :mod:`ptcore.episodes.sources`), so memory holds the decoded arrays, not
the file. Only the topics that get a role are decoded (see ``ptcore.episodes.profile``).
"""

from __future__ import annotations

import bisect
from collections import defaultdict
from collections.abc import Iterable, Iterator
from pathlib import Path

import numpy as np

from ptcore.episodes.adapters import FieldError, adapter_for
from ptcore.episodes.decoders import Decoders, DecoderUnavailable
from ptcore.episodes.metadata import METADATA_NAME, _decode_metadata_value
from ptcore.episodes.profile import ROLE_TOPICS, ROLE_TYPES, ROLES, RecordingProfile, as_profile, guess_roles
from ptcore.episodes.sources import (
    CorruptFile,
    DamagedListing,
    DamagedRecording,
    EpisodeSource,
    channels_of,
    iter_raw,
    open_source,
)
from ptcore.episodes.types import CameraFrame, Episode, PointCloud
from ptcore.types import Keypoints

__all__ = [
    "EpisodeError",
    "read_episode",
    "iter_messages",
    "read_metadata",
    "resolve_roles",
    "episode_role",
    "finite_difference_velocities",
    "finite_difference_angular_velocities",
    "LABEL_TOPICS",
    "OBSERVATION_TOPICS",
    "METADATA_NAME",
]

LABEL_TOPICS = ("/ee/pose", "/ee/twist", "/ee/stiffness", "/ee/damping", "/ee/gripper", "/ee/pose_std", "/ee/twist_var")
OBSERVATION_TOPICS = ("/camera/color", "/camera/depth", "/scene/points", "/scene/keypoints")
CAMERA_TOPICS = ("/camera/color", "/camera/depth", "/camera/calibration", "/tf")
_PAIR_TOL_NS = 1_000_000  # colour and depth within 1 ms are one frame
_MATCH_TOL_S = 1e-6  # a label stamp this close to a pose stamp is the same instant


class EpisodeError(ValueError):
    """A one-line error about an episode file, naming the file and (where known) the topic."""

    def __init__(self, path, topic: str | None, what: str):
        self.path, self.topic = path, topic
        what = " ".join(str(what).split())  # one line, whatever the cause said
        super().__init__(f"{path}: {topic}: {what}" if topic else f"{path}: {what}")


# ----------------------------------------------------------------------------- low level reading


def _describe(exc: Exception) -> str:
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _where(state: dict) -> str:
    if not state.get("n"):
        return "; no complete message before the damage"
    return f"; {state['n']} messages read, the last on {state['topic']} at log time {state['t'] / 1e9:.9f} s"


def _container(source: EpisodeSource):
    """The module reading a bag container (``channels``, ``iter_records``), or None for MCAP files."""
    if source.kind == "ros1":
        from ptcore.episodes import rosbag1

        return rosbag1
    if source.kind == "rosbag2-sqlite3":
        from ptcore.episodes import rosbag2_sqlite3

        return rosbag2_sqlite3
    return None


def _iter_source(source: EpisodeSource, topics: Iterable[str] | None) -> Iterator[tuple]:
    """(file, schema, channel, message) over the files of ``source``, damage as one-line EpisodeError."""
    container = _container(source)
    if container is not None:
        state: dict = {}
        try:
            yield from container.iter_records(source, topics, state)
        except DamagedRecording as exc:
            raise EpisodeError(
                exc.file, state.get("topic") or "(no topic read)", f"{exc.what}{_where(state)}"
            ) from None
        return
    for f in source.files:
        state = {}
        try:
            for schema, channel, message in iter_raw(f, topics, state):
                yield f, schema, channel, message
        except EpisodeError:
            raise
        except Exception as exc:  # mcap raises a zoo (McapError, CRC errors, EndOfFile, struct.error, zstd errors...)
            what = (
                "corrupt MCAP file"
                if isinstance(exc, CorruptFile) or "crc" in str(exc).lower()
                else "truncated or corrupt MCAP file"
            )
            raise EpisodeError(
                f, state.get("topic") or "(no topic read)", f"{what}: {_describe(exc)}{_where(state)}"
            ) from None
        if state.get("footer_error") is not None:
            raise EpisodeError(
                f,
                state.get("topic") or "(no topic read)",
                f"truncated MCAP file: no valid footer ({_describe(state['footer_error'])}){_where(state)}",
            )


def iter_messages(
    path: str | Path, topics: Iterable[str] | None = None
) -> Iterator[tuple[str, str, int, object, object]]:
    """Yield ``(topic, schema_name, log_time_ns, decoded, schema_record)`` one message at a time.

    ``decoded`` is a dict for JSON messages and the decoding library's object for CDR, protobuf
    and ROS 1 messages. ``path`` is an MCAP file or a rosbag2 folder. Indexed files are read chunk
    by chunk in log-time order, others linearly; chunk and data CRCs are checked. Damaged files and
    channels without a decoder raise :class:`EpisodeError` naming the file and the topic.
    """
    source = open_source(path)
    decoders = Decoders()
    for f, schema, channel, message in _iter_source(source, topics):
        try:
            decode = decoders.decoder_for(schema, channel)
            decoded = decode(message.data)
        except DecoderUnavailable as exc:
            raise EpisodeError(f, channel.topic, str(exc)) from None
        except Exception as exc:
            raise EpisodeError(
                f,
                channel.topic,
                f"message at log time {message.log_time} ns cannot be decoded as "
                f"{channel.message_encoding} ({_describe(exc)[:200]})",
            ) from None
        yield channel.topic, schema.name if schema is not None else "", message.log_time, decoded, schema


def read_metadata(path: str | Path) -> dict:
    """The decoded ``episode`` metadata record of ``path`` (``{}`` when absent).

    For a rosbag2 folder: its ``metadata.yaml`` ``custom_data``, then the records of its files.
    """
    return source_metadata(open_source(path))[0]


def source_metadata(source: EpisodeSource) -> tuple[dict, dict]:
    """(episode metadata, header {profile, library}) of a source: rosbag2 ``custom_data``, then the
    ``episode`` records of its MCAP files (bags other than MCAP have no such records)."""
    from mcap.reader import SeekingReader

    out = {k: _decode_metadata_value(v) for k, v in source.custom_data.items()}
    if source.kind == "ros1":
        return out, {"profile": "ros1", "library": "ROS 1 bag v2.0"}
    if source.kind == "rosbag2-sqlite3":
        return out, {"profile": "ros2", "library": "rosbag2 sqlite3 storage"}
    header: dict = {}
    for f in source.files:
        with open(f, "rb") as fh:
            try:
                reader = SeekingReader(fh)
                h = reader.get_header()
                header = header or {"profile": h.profile, "library": h.library}
                for record in reader.iter_metadata():
                    if record.name == METADATA_NAME:
                        out.update({k: _decode_metadata_value(v) for k, v in record.metadata.items()})
            except Exception as exc:
                raise EpisodeError(f, None, f"truncated or corrupt MCAP file ({_describe(exc)})") from None
    return out, header


# ----------------------------------------------------------------------------- message decoding


def _quat_matrix(q) -> np.ndarray:
    from scipy.spatial.transform import Rotation

    return Rotation.from_quat(q).as_matrix()


def _transform(translation, rotation) -> np.ndarray:
    T = np.eye(4)
    q = np.asarray(rotation, dtype=float)
    n = np.linalg.norm(q)
    if not np.isfinite(n) or n < 1e-9:
        raise ValueError(f"invalid rotation quaternion {list(rotation)}")
    T[:3, :3] = _quat_matrix(q / n)
    T[:3, 3] = translation
    return T


_RAW_LAYOUTS = {
    "32FC1": ("f4", 1),
    "16UC1": ("u2", 1),
    "mono16": ("u2", 1),
    "mono8": ("u1", 1),
    "8UC1": ("u1", 1),
    "rgb8": ("u1", 3),
    "bgr8": ("u1", 3),
    "8UC3": ("u1", 3),
    "rgba8": ("u1", 4),
    "bgra8": ("u1", 4),
}


def _decode_image(image: tuple) -> tuple[np.ndarray, str]:
    """(array, encoding) of an adapter's image tuple: compressed (PNG/JPEG) or raw (ROS/Foxglove encodings)."""
    import cv2

    if image[0] == "compressed":
        _, data, fmt = image
        if "compresseddepth" in str(fmt).lower():  # image_transport's compressedDepth: 12-byte header + PNG
            if "32fc1" in str(fmt).lower():
                raise ValueError(
                    f"compressedDepth format {fmt!r}: only 16UC1 (mm) compressedDepth is read; "
                    "record the raw depth topic or 16UC1"
                )
            data = data[12:]
        img = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
        if img is None:
            raise ValueError(f"cannot decode {fmt!r} image data")
        if img.ndim == 2:
            return img, "mono16" if img.dtype == np.uint16 else "mono8"
        if img.shape[2] == 4:
            img = img[:, :, :3]
        return np.ascontiguousarray(img[:, :, ::-1]), "rgb8"  # OpenCV decodes BGR
    _, data, w, h, step, enc, bigendian = image
    if enc not in _RAW_LAYOUTS:
        raise ValueError(f"raw image encoding {enc!r} is not supported (supported: {', '.join(_RAW_LAYOUTS)})")
    kind, ch = _RAW_LAYOUTS[enc]
    dt = np.dtype(kind).newbyteorder(">" if bigendian else "<")
    row = w * ch * dt.itemsize
    if w <= 0 or h <= 0 or step < row or len(data) < step * (h - 1) + row:
        raise ValueError(f"{len(data)} bytes do not hold a {w}x{h} {enc} image with step {step}")
    buf = np.frombuffer(data, np.uint8, count=min(len(data), step * h))
    if len(buf) < step * h:
        buf = np.concatenate([buf, np.zeros(step * h - len(buf), np.uint8)])
    rows = buf.reshape(h, step)[:, :row]
    img = np.ascontiguousarray(rows).view(dt).astype(np.dtype(kind), copy=False)  # native byte order
    img = img.reshape(h, w, ch) if ch > 1 else img.reshape(h, w)
    if enc in ("bgr8", "bgra8"):
        img = img[:, :, 2::-1]
    elif ch == 4:
        img = img[:, :, :3]
    return np.ascontiguousarray(img), enc


# ----------------------------------------------------------------------------- roles of a file's topics

_CANONICAL = ROLE_TOPICS  # role -> the project's topic: the reader's internal key for the role


def _check_types(source: EpisodeSource, topics: list[str]) -> None:
    """In a bag, resolve the types of the topics to be read before reading (one line naming file, topic, type)."""
    container = _container(source)
    if container is None or not topics:
        return
    from ptcore.episodes.bag_types import UnresolvedType

    try:
        container.check_types(source, topics)
    except UnresolvedType as exc:
        raise EpisodeError(exc.file, exc.topic, exc.what) from None
    except DamagedRecording as exc:
        raise EpisodeError(exc.file, "(no topic read)", exc.what) from None


def _channels(source: EpisodeSource) -> dict[str, tuple[str, str, str]]:
    container = _container(source)
    if container is not None:
        try:
            return container.channels(source)
        except DamagedRecording as exc:
            raise EpisodeError(exc.file, "(no topic read)", exc.what) from None
    out: dict[str, tuple[str, str, str]] = {}
    for f in source.files:
        try:
            listed = channels_of(f)
        except DamagedListing as exc:
            raise EpisodeError(
                f,
                exc.state.get("topic") or "(no topic read)",
                f"truncated or corrupt MCAP file: {_describe(exc.cause)}{_where(exc.state)}",
            ) from None
        for topic, info in listed.items():
            out.setdefault(topic, info)
    return out


def resolve_roles(path, channels: dict, profile: RecordingProfile | None):
    """(role -> topic or [topics], notes) for a file: profile first, then the project's topics, then by type.

    Raises EpisodeError for a profile topic the file lacks, a topic whose type does not fit its
    role, and a project topic with a schema we do not know.
    """
    types = {t: info[0] for t, info in channels.items()}
    roles, notes = guess_roles(types, profile)
    named = set()
    if profile is not None:
        named = {r for r in ROLES if (profile.tf_topics if r == "tf" else profile.topic(r)) is not None}
    have = ", ".join(sorted(channels)) or "none"
    # one profile serves a setup's demonstrations and scenes: a named topic the file lacks is left
    # out (the required-topic checks name it); a profile none of whose topics is there is an error
    missing = {}
    for role in list(roles):
        value = roles[role]
        if isinstance(value, str):
            if value not in channels:
                missing[role] = value
                del roles[role]
        else:
            present = [t for t in value if t in channels]
            if not present:
                missing[role] = ", ".join(value)
                del roles[role]
            else:
                roles[role] = present
    if named and missing and not any(r in named for r in roles):
        role, topic = next(iter(missing.items()))
        raise EpisodeError(
            path,
            topic,
            f"none of the profile's topics is in the file (topics in the file: {have}); "
            f"is it the profile for this recording?",
        )
    for role, topic in missing.items():
        notes[role] = f"{topic}: named in the profile, not in the file"
    for role, value in roles.items():
        for topic in [value] if isinstance(value, str) else value:
            type_name, _, encoding = channels[topic]
            if adapter_for(role, type_name) is None:
                accepted = " or ".join(ROLE_TYPES[role])
                if role in named:
                    raise EpisodeError(
                        path,
                        topic,
                        f"type {type_name or '(no schema)'!r} ({encoding}) cannot be the "
                        f"{role} role (needs {accepted}); name another topic in the profile",
                    )
                if topic == _CANONICAL.get(role):
                    raise EpisodeError(path, topic, f"unknown schema {type_name!r} (expected {accepted})")
                raise EpisodeError(path, topic, f"type {type_name!r} does not fit the {role} role (needs {accepted})")
    return roles, notes


def episode_role(path: str | Path, profile=None) -> tuple[str, str]:
    """(role, task) of an episode file or rosbag2 folder without decoding its messages.

    The file's metadata first, then the profile's ``[episode]``; a file that says nothing is a
    demonstration when one of its topics takes the pose role (the reader's rule), else a scene.
    """
    profile = as_profile(profile)
    meta = read_metadata(path)
    extra = profile.episode if profile is not None else {}
    role, task = meta.get("role", extra.get("role")), meta.get("task", extra.get("task", "unknown"))
    if role is None:
        source = open_source(path)
        roles, _ = resolve_roles(Path(path), _channels(source), profile)
        role = "demonstration" if "pose" in roles else "scene"
    return str(role), str(task)


# ----------------------------------------------------------------------------- reading

# roles whose frames are resolved through TF when read (labels only: TF is read afterwards, and only
# when a label is not in the base frame, so that a labels-only read never touches the camera chunks)
_FRAME_ROLES = ("color", "depth", "calibration", "points", "keypoints")
_LABEL_ROLES = ("pose", "twist", "stiffness", "damping", "gripper", "pose_std", "twist_var")
_STATIC_SUFFIX = "_static"


def _wanted_roles(topics, roles: dict) -> set[str] | None:
    if topics is None:
        return None
    by_topic = {v: r for r, v in _CANONICAL.items()}
    for r, v in roles.items():
        for t in [v] if isinstance(v, str) else v:
            by_topic.setdefault(t, r)
    want = set()
    for t in topics:
        role = t if t in ROLES else by_topic.get(t)
        if role is not None:
            want.add(role)
    if want & set(_LABEL_ROLES):
        want.add("pose")  # the stamps
    if want & set(_FRAME_ROLES):
        want.add("tf")
    return want


class _TfTree:
    """Transforms parent <- child over time; static ones (``/tf_static``) hold for the whole episode."""

    def __init__(self):
        self.edges: dict[str, list] = defaultdict(list)  # child -> [(ns, parent, T_parent_child)], sorted
        self.static: dict[str, tuple] = {}
        self.frames: set[str] = set()

    def add(self, ns, parent, child, T, static):
        self.frames.update((parent, child))
        if static:
            self.static[child] = (parent, T)
        else:
            self.edges[child].append((ns, parent, T))

    def finish(self):
        for v in self.edges.values():
            v.sort(key=lambda e: e[0])

    def __bool__(self):
        return bool(self.frames)

    def _parent(self, child, ns):
        if child in self.static:
            return self.static[child]
        chain = self.edges.get(child)
        if not chain:
            return None
        _, parent, T = _latest(chain, ns)
        return parent, T

    def lookup(self, frame: str, root: str, ns: int) -> np.ndarray | None:
        """T_root_frame at ``ns``: up from each frame to the tree's top, joined where the paths meet."""
        if frame == root:
            return np.eye(4)

        def up(f):
            out = {f: np.eye(4)}
            T, cur = np.eye(4), f
            for _ in range(64):
                nxt = self._parent(cur, ns)
                if nxt is None:
                    break
                cur, T = nxt[0], nxt[1] @ T
                out.setdefault(cur, T)
            return out

        a, b = up(frame), up(root)  # T_x_frame, T_x_root
        common = [x for x in a if x in b]
        if not common:
            return None
        x = common[0]
        return np.linalg.solve(b[x], a[x])


def _decode(decoders: Decoders, f, schema, channel, message, k: int):
    """Message ``k`` of ``channel`` decoded; a missing decoder or undecodable bytes as an EpisodeError."""
    try:
        return decoders.decoder_for(schema, channel)(message.data)
    except DecoderUnavailable as exc:
        raise EpisodeError(f, channel.topic, str(exc)) from None
    except Exception as exc:
        raise EpisodeError(
            f,
            channel.topic,
            f"message {k} (log time {message.log_time} ns) cannot be decoded as "
            f"{channel.message_encoding} ({_describe(exc)[:200]})",
        ) from None


def _read_tf(source: EpisodeSource, tf_topics, tree: _TfTree, base: str, decoders: Decoders) -> None:
    adapters, index = {}, defaultdict(int)
    for f, schema, channel, message in _iter_source(source, list(tf_topics)):
        topic = channel.topic
        k = index[topic]
        index[topic] += 1
        decoded = _decode(decoders, f, schema, channel, message, k)
        adapt = adapters.get((f, channel.id)) or adapters.setdefault(
            (f, channel.id), adapter_for("tf", schema.name if schema else "")
        )
        try:
            for ns, parent, child, tr, rot in adapt(decoded, message.log_time):
                tree.add(ns, parent or base, child, _transform(tr, rot), topic.endswith(_STATIC_SUFFIX))
        except FieldError as exc:
            raise EpisodeError(f, topic, f"message {k} (t={message.log_time / 1e9:.9f} s): {exc}") from None
        except ValueError as exc:
            raise EpisodeError(f, topic, f"malformed message {k} ({exc})") from None


def read_episode(path: str | Path, topics: Iterable[str] | None = None, *, profile=None) -> Episode:
    """Read an episode (an MCAP file or a rosbag2 folder) into typed arrays.

    topics: read only these (the project's topic names, e.g. ``LABEL_TOPICS``, or role names;
    ``/ee/pose`` is added when any label is asked for). profile: None, a TOML path or a
    :class:`RecordingProfile` saying which topic holds which role and the base frame; without
    one, the project's topics and then topics unambiguous by type are used. Topics that get no
    role are never decoded. Raises :class:`EpisodeError` (a ValueError) with one line naming the
    file and topic for a damaged file (CRCs are checked), a missing or malformed field (with the
    message's index), a missing required topic, a topic whose type does not fit its role, an
    encoding without a decoder, a missing TF link, non-monotonic time or a NaN in a pose;
    FileNotFoundError if there is no file.
    """
    path = Path(path)
    profile = as_profile(profile)
    source = open_source(path)
    channels = _channels(source)
    roles, notes = resolve_roles(path, channels, profile)
    want = _wanted_roles(topics, roles)
    _check_types(
        source, [t for r, v in roles.items() if want is None or r in want for t in ([v] if isinstance(v, str) else v)]
    )
    base = profile.base_frame if profile is not None else "base"
    joints = profile.gripper_joints if profile is not None else ()
    topic_role: dict[str, str] = {}
    for role, value in roles.items():
        if want is not None and role not in want:
            continue
        for t in [value] if isinstance(value, str) else value:
            topic_role[t] = role
    name_of = {r: (v if isinstance(v, str) else ", ".join(v)) for r, v in roles.items()}

    stamps = defaultdict(list)  # canonical topic -> [ns]
    values = defaultdict(list)  # canonical topic -> [value]
    frames = defaultdict(list)  # canonical topic -> [frame per message]
    colors, depths, calibs = [], [], []
    tree = _TfTree()
    clouds, keypoints = [], []
    seen = set()
    adapters: dict = {}
    decoders = Decoders()
    index = defaultdict(int)

    for f, schema, channel, message in _iter_source(source, list(topic_role)) if topic_role else ():
        topic = channel.topic
        role = topic_role.get(topic)
        if role is None:
            continue
        k = index[topic]
        index[topic] += 1
        key = _CANONICAL[role]
        seen.add(role)
        decoded = _decode(decoders, f, schema, channel, message, k)
        adapt = adapters.get((f, channel.id))
        if adapt is None:
            adapt = adapters[(f, channel.id)] = adapter_for(role, schema.name if schema else "", joints)
        try:
            out = adapt(decoded, message.log_time)
            if role == "tf":
                static = topic.endswith(_STATIC_SUFFIX)
                for ns, parent, child, tr, rot in out:
                    tree.add(ns, parent or base, child, _transform(tr, rot), static)
                continue
            ns = out[0]
            prev = stamps[key][-1] if stamps[key] else None
            strict = role in _LABEL_ROLES
            if prev is not None and (ns < prev or (strict and ns == prev)):
                raise EpisodeError(
                    f, topic, f"non-monotonic time: {ns / 1e9:.9f} s after {prev / 1e9:.9f} s (message {k})"
                )
            stamps[key].append(ns)
            if role == "pose":
                _, frame, p, q = out
                if not np.all(np.isfinite(p + q)):
                    raise EpisodeError(f, topic, f"NaN or inf in pose at t={ns / 1e9:.9f} s (message {k})")
                values[key].append(p + q)
                frames[key].append(frame)
            elif role == "twist":
                _, frame, lin, ang = out
                values[key].append(lin + (ang if ang is not None else [np.nan] * 3))
                frames[key].append(frame)
            elif role in ("stiffness", "damping"):
                values[key].append(list(out[1]))
            elif role == "gripper":
                values[key].append(out[1])
            elif role in ("pose_std", "twist_var"):
                values[key].append(out[1])
            elif role == "color":
                img, enc = _decode_image(out[2])
                if img.dtype != np.uint8:
                    raise ValueError(f"colour images must be 8-bit, got {enc!r}")
                if img.ndim == 2:  # mono: the contract is (H, W, 3) RGB
                    img = np.repeat(img[:, :, None], 3, axis=2)
                colors.append((ns, out[1] or "camera", img))
            elif role == "depth":
                depth, enc = _decode_image(out[2])
                if depth.ndim != 2:
                    raise ValueError(f"depth must be single-channel, got encoding {enc!r}")
                if depth.dtype == np.uint16:
                    depth = depth.astype(np.float32) / 1000.0  # the ROS convention: millimetres
                elif depth.dtype != np.float32:
                    raise ValueError(f"depth encoding {enc!r} is not 16UC1 (mm) or 32FC1 (m)")
                depths.append((ns, out[1] or "camera", depth.astype(np.float32, copy=False)))
            elif role == "calibration":
                calibs.append((ns, out[1] or "camera", out[2], out[3]))
            elif role == "points":
                _, frame, pts, pose = out
                if pose is not None:
                    T = _transform(*pose)
                    if not np.allclose(T, np.eye(4)):
                        pts = pts @ T[:3, :3].T + T[:3, 3]
                clouds.append((ns, frame or base, pts, topic))
            elif role == "keypoints":
                _, frame, ids, pts, src = out
                if not np.all(np.isfinite(pts)):
                    raise ValueError("NaN or inf in points")
                keypoints.append((ns, frame, ids, pts, src, topic))
        except EpisodeError:
            raise
        except FieldError as exc:
            raise EpisodeError(
                f, topic, f"message {k} (t={message.log_time / 1e9:.9f} s, {schema.name if schema else ''}): {exc}"
            ) from None
        except (KeyError, TypeError, ValueError, AttributeError, IndexError) as exc:
            raise EpisodeError(
                f, topic, f"malformed message {k} at log time {message.log_time} ns ({type(exc).__name__}: {exc})"
            ) from None
    tf_read = "tf" in topic_role.values()
    if (
        not tf_read
        and "tf" in roles
        and any(fr not in ("", base) for key in ("/ee/pose", "/ee/twist") for fr in frames[key])
    ):
        _read_tf(source, roles["tf"], tree, base, decoders)  # a labels-only read that needs TF after all
    tree.finish()

    meta = read_metadata(path)
    role = meta.pop("role", None)
    task = meta.pop("task", None)
    if profile is not None:
        role = role if role is not None else profile.episode.get("role")
        task = task if task is not None else profile.episode.get("task")
        if base != "base":
            meta["base_frame"] = base
    if role is None:
        role = "demonstration" if "pose" in seen else "scene"
    if task is None:
        task = "unknown"
    role, task = str(role), str(task)

    pose_topic = name_of.get("pose") or (profile.topic("pose") if profile is not None else None) or "/ee/pose"
    listing = f" (topics in the file: {', '.join(sorted(channels)) or 'none'})" if profile is not None else ""
    if role == "demonstration" and (want is None or "pose" in want) and "pose" not in seen:
        raise EpisodeError(
            path,
            pose_topic,
            f"missing required topic (a demonstration needs /ee/pose, or the pose role named in a profile){listing}",
        )
    if role == "scene":
        obs = ("color", "depth", "points", "keypoints")
        asked = obs if want is None else [r for r in want if r in obs]
        if asked and not any(r in seen for r in asked):
            names = [_CANONICAL[r] for r in obs if r in asked]
            raise EpisodeError(
                path,
                "/" + "|".join(t.strip("/") for t in names),
                f"missing required topic (a scene needs one observation topic){listing}",
            )
    labels_seen = [_CANONICAL[r] for r in _LABEL_ROLES if r in seen]
    if labels_seen and "pose" not in seen:
        raise EpisodeError(path, pose_topic, f"missing: labels {labels_seen} need /ee/pose time stamps")

    tf_names = name_of.get("tf", "/tf")

    def to_base(frame: str, ns: int, what: str, topic: str) -> np.ndarray:
        if frame in ("", base) or (frame == "base" and not tree):
            return np.eye(4)
        T = tree.lookup(frame, base, ns)
        if T is None:
            have = ", ".join(sorted(tree.frames)) or "none"
            raise EpisodeError(
                path,
                topic,
                f"{what}: no transform from frame {frame!r} to the base frame {base!r} "
                f"in {tf_names} (frames in the file: {have})",
            )
        return T

    ep = Episode(path=path, role=role, task=task, metadata=meta)
    if "pose" in seen:
        key = "/ee/pose"
        pose = np.asarray(values[key], dtype=float).reshape(-1, 7)
        norms = np.linalg.norm(pose[:, 3:], axis=1)
        if np.any(np.abs(norms - 1.0) > 1e-3):
            i = int(np.argmax(np.abs(norms - 1.0) > 1e-3))
            raise EpisodeError(
                path,
                pose_topic,
                f"quaternion at t={stamps[key][i] / 1e9:.9f} s (message {i}) has norm {norms[i]:.6g}, not 1",
            )
        for i, frame in enumerate(frames[key]):
            if frame not in ("", base):
                if frame != "base" and not tree and base == "base":
                    raise EpisodeError(path, pose_topic, f"frame_id {frame!r} is not 'base' and the file has no TF")
                T = to_base(frame, stamps[key][i], "pose", pose_topic)
                if not np.allclose(T, np.eye(4)):
                    from scipy.spatial.transform import Rotation

                    pose[i, :3] = T[:3, :3] @ pose[i, :3] + T[:3, 3]
                    pose[i, 3:] = (Rotation.from_matrix(T[:3, :3]) * Rotation.from_quat(pose[i, 3:])).as_quat()
        values[key] = pose
        if "/ee/twist" in values:
            tw = np.asarray(values["/ee/twist"], dtype=float).reshape(-1, 6)
            for i, frame in enumerate(frames["/ee/twist"]):
                if frame not in ("", base):
                    R = to_base(frame, stamps["/ee/twist"][i], "twist", name_of.get("twist", "/ee/twist"))[:3, :3]
                    tw[i, :3], tw[i, 3:] = R @ tw[i, :3], R @ tw[i, 3:]
            values["/ee/twist"] = tw
        _fill_labels(ep, path, stamps, values, name_of)
    ep.cameras = _assemble_cameras(colors, depths, calibs)
    for fr in ep.cameras:
        ns = int(round(fr.stamp * 1e9))
        if fr.frame_id in ("", base):
            fr.T_base_camera = np.eye(4)
        elif tree:
            fr.T_base_camera = to_base(
                fr.frame_id, ns, "camera", name_of.get("color") or name_of.get("depth", "/camera")
            )
    for ns, frame, pts, topic in clouds:
        if frame not in ("", base, "base"):
            T = to_base(frame, ns, "point cloud", topic)
            pts = pts @ T[:3, :3].T + T[:3, 3]
        ep.point_clouds.append(PointCloud(stamp=ns / 1e9, points=pts, frame_id="base"))
    for ns, frame, ids, pts, src, topic in keypoints:
        if frame not in ("", base, "base") and len(pts):
            T = to_base(frame, ns, "keypoints", topic)
            pts = pts @ T[:3, :3].T + T[:3, 3]
        ep.keypoints.append(
            Keypoints(
                ids=list(ids),
                points=np.asarray(pts, dtype=float).reshape(-1, 3),
                frame_id="base",
                source=src or "given",
                stamp=ns / 1e9,
            )
        )
    return ep


def _fill_labels(ep: Episode, path: Path, stamps: dict, values: dict, names: dict | None = None) -> None:
    names = {ROLE_TOPICS[r]: v for r, v in (names or {}).items()}
    t_ns = np.asarray(stamps["/ee/pose"], dtype=np.int64)
    t = t_ns / 1e9
    pose = np.asarray(values["/ee/pose"], dtype=float).reshape(-1, 7)
    q = pose[:, 3:]
    norms = np.linalg.norm(q, axis=1)
    bad = np.abs(norms - 1.0) > 1e-3
    if np.any(bad):
        i = int(np.argmax(bad))
        raise EpisodeError(
            path, names.get("/ee/pose", "/ee/pose"), f"quaternion at t={t[i]:.9f} s has norm {norms[i]:.6g}, not 1"
        )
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
    for topic, attr, shape in (
        ("/ee/stiffness", "stiffness", (3, 3)),
        ("/ee/damping", "damping", (3, 3)),
        ("/ee/gripper", "gripper", ()),
        ("/ee/pose_std", "position_std", (3,)),
        ("/ee/twist_var", "velocity_var", (3,)),
    ):
        if topic in stamps:
            v = aligned(topic, shape)
            setattr(ep, attr, v)
            checks[topic] = v
    for topic, v in checks.items():
        if v is not None and not np.all(np.isfinite(v)):
            raise EpisodeError(path, names.get(topic, topic), "NaN or inf in values")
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


def _assemble_cameras(colors, depths, calibs) -> list[CameraFrame]:
    frames = [CameraFrame(stamp=ns / 1e9, color=img, frame_id=fid) for ns, fid, img in colors]
    keys = [ns for ns, _, _ in colors]
    for ns, fid, depth in depths:
        i = bisect.bisect_left(keys, ns)
        best = None
        for j in (i - 1, i):
            if (
                0 <= j < len(keys)
                and abs(keys[j] - ns) <= _PAIR_TOL_NS
                and frames[j].depth is None
                and frames[j].frame_id == fid
                and (best is None or abs(keys[j] - ns) < abs(keys[best] - ns))
            ):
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
    return frames


# ----------------------------------------------------------------------------- writing
