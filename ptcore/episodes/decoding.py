"""Decoding an episode's messages: bytes to the adapters' tuples, images to arrays, transforms to
the TF tree the reader resolves frames with."""

from __future__ import annotations

import bisect
from collections import defaultdict

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.episodes.adapters import FieldError, adapter_for
from ptcore.episodes.decoders import Decoders, DecoderUnavailable
from ptcore.episodes.sources import EpisodeSource
from ptcore.episodes.streaming import EpisodeError, _describe, _iter_source
from ptcore.episodes.topics import _CANONICAL, _LABEL_ROLES, _STATIC_SUFFIX

_PAIR_TOL_NS = 1_000_000  # colour and depth within 1 ms are one frame


def _quat_matrix(q) -> np.ndarray:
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
    # heavy, imported on first use: OpenCV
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


def _latest(items, ns):
    """The item with the largest stamp <= ns (+ tolerance), else the first; items sorted by stamp."""
    keys = [it[0] for it in items]
    i = bisect.bisect_right(keys, ns + _PAIR_TOL_NS) - 1
    return items[max(i, 0)]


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


class MessageCollector:
    """The decoded messages of the topics that have a role, by role, in file order: ``stamps``,
    ``values`` and ``frames`` per canonical label topic, the camera images and calibrations, the
    TF tree, the point clouds and keypoints, and the roles ``seen``. Checks every message as it
    comes (stamps non-decreasing, strictly for labels; finite poses; image encodings)."""

    def __init__(self, base: str, joints=()):
        self.base, self.joints = base, tuple(joints)
        self.stamps = defaultdict(list)  # canonical topic -> [ns]
        self.values = defaultdict(list)  # canonical topic -> [value]
        self.frames = defaultdict(list)  # canonical topic -> [frame per message]
        self.colors, self.depths, self.calibs = [], [], []
        self.tree = _TfTree()
        self.clouds, self.keypoints = [], []
        self.seen: set[str] = set()

    def read(self, source: EpisodeSource, topic_role: dict[str, str], decoders: Decoders) -> None:
        """Decode and collect every message of ``topic_role``'s topics (topic -> role)."""
        adapters: dict = {}
        index = defaultdict(int)
        for f, schema, channel, message in _iter_source(source, list(topic_role)) if topic_role else ():
            topic = channel.topic
            role = topic_role.get(topic)
            if role is None:
                continue
            k = index[topic]
            index[topic] += 1
            self.seen.add(role)
            decoded = _decode(decoders, f, schema, channel, message, k)
            adapt = adapters.get((f, channel.id))
            if adapt is None:
                adapt = adapters[(f, channel.id)] = adapter_for(role, schema.name if schema else "", self.joints)
            try:
                self.add(role, topic, adapt(decoded, message.log_time), f, k)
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

    def add(self, role: str, topic: str, out, f, k: int) -> None:
        """One adapted message ``out`` (the adapter's tuple) of ``role``, message ``k`` of ``topic`` in ``f``."""
        if role == "tf":
            static = topic.endswith(_STATIC_SUFFIX)
            for ns, parent, child, tr, rot in out:
                self.tree.add(ns, parent or self.base, child, _transform(tr, rot), static)
            return
        key = _CANONICAL[role]
        ns = out[0]
        stamps = self.stamps[key]
        prev = stamps[-1] if stamps else None
        if prev is not None and (ns < prev or (role in _LABEL_ROLES and ns == prev)):
            raise EpisodeError(f, topic, f"non-monotonic time: {ns / 1e9:.9f} s after {prev / 1e9:.9f} s (message {k})")
        stamps.append(ns)
        if role == "pose":
            _, frame, p, q = out
            if not np.all(np.isfinite(p + q)):
                raise EpisodeError(f, topic, f"NaN or inf in pose at t={ns / 1e9:.9f} s (message {k})")
            self.values[key].append(p + q)
            self.frames[key].append(frame)
        elif role == "twist":
            _, frame, lin, ang = out
            self.values[key].append(lin + (ang if ang is not None else [np.nan] * 3))
            self.frames[key].append(frame)
        elif role in ("stiffness", "damping"):
            self.values[key].append(list(out[1]))
        elif role in ("gripper", "pose_std", "twist_var"):
            self.values[key].append(out[1])
        elif role in ("color", "depth"):
            self._add_image(role, ns, out)
        elif role == "calibration":
            self.calibs.append((ns, out[1] or "camera", out[2], out[3]))
        elif role == "points":
            _, frame, pts, pose = out
            if pose is not None:
                T = _transform(*pose)
                if not np.allclose(T, np.eye(4)):
                    pts = pts @ T[:3, :3].T + T[:3, 3]
            self.clouds.append((ns, frame or self.base, pts, topic))
        elif role == "keypoints":
            _, frame, ids, pts, src = out
            if not np.all(np.isfinite(pts)):
                raise ValueError("NaN or inf in points")
            self.keypoints.append((ns, frame, ids, pts, src, topic))

    def _add_image(self, role: str, ns: int, out) -> None:
        img, enc = _decode_image(out[2])
        if role == "color":
            if img.dtype != np.uint8:
                raise ValueError(f"colour images must be 8-bit, got {enc!r}")
            if img.ndim == 2:  # mono: the contract is (H, W, 3) RGB
                img = np.repeat(img[:, :, None], 3, axis=2)
            self.colors.append((ns, out[1] or "camera", img))
            return
        if img.ndim != 2:
            raise ValueError(f"depth must be single-channel, got encoding {enc!r}")
        if img.dtype == np.uint16:
            img = img.astype(np.float32) / 1000.0  # the ROS convention: millimetres
        elif img.dtype != np.float32:
            raise ValueError(f"depth encoding {enc!r} is not 16UC1 (mm) or 32FC1 (m)")
        self.depths.append((ns, out[1] or "camera", img.astype(np.float32, copy=False)))
