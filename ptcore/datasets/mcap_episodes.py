"""One MCAP file per episode (``mcap/episode_<k>.mcap``), in the project's MCAP layout (docs/episodes.md).

JSON messages with ``jsonschema`` schemas; Foxglove's well-known schemas by name and field layout
(``ptcore.episodes.schemas``), so that Foxglove shows the images and poses as they are:

==========================  =========================  ================================================
topic                       schema                     content
==========================  =========================  ================================================
/camera/<camera>/color      foxglove.CompressedImage   PNG (lossless; or JPEG), frame_id <camera>; JSON, or
                                                       protobuf with ``image_encoding="protobuf"`` (Rerun shows those)
/camera/<camera>/depth      foxglove.RawImage          32FC1, metres
/robot/eef_pose             foxglove.PoseInFrame       measured end-effector pose (eef_pos, eef_quat x y z w)
/ee/pose                    foxglove.PoseInFrame       commanded equilibrium pose (eq_pos, eq_quat): the label
/ee/stiffness, /ee/damping  ptcore.Matrix3             the commanded translational gains (<key>_matrix, else diagonal)
/ee/gripper                 ptcore.Scalar              the commanded gripper opening
/robot/state                ptcore.RobotState          every low-dimensional observation key, and label_std
/robot/action               ptcore.RobotAction         every action key
==========================  =========================  ================================================

The ``episode`` metadata record holds role "demonstration", task, dataset_index, attempt_index, seed,
source, success, failure_reason, metrics, fps. With ``/ee/pose`` and the gains a generated episode reads
back through ``ptcore.episodes.read_episode`` as a demonstration of its own.
"""

from __future__ import annotations

import base64
import json
import re
from pathlib import Path

import numpy as np
from google.protobuf import descriptor_pb2, descriptor_pool, message_factory, timestamp_pb2
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter

from ptcore import __version__
from ptcore.datasets.episode import RecordedEpisode
from ptcore.datasets.format import FormatWriter
from ptcore.datasets.parts import PartFile, remove
from ptcore.episodes.metadata import METADATA_NAME, _decode_metadata_value, _encode_metadata_value
from ptcore.episodes.schemas import schema_json

_FILE = re.compile(r"^episode_(\d+)\.mcap$")


def present(folder: Path) -> bool:
    return Path(folder).is_dir() and any(_FILE.match(p.name) for p in Path(folder).iterdir())


def _files(folder: Path) -> dict[int, Path]:
    if not Path(folder).is_dir():
        return {}
    return {int(m[1]): p for p in Path(folder).iterdir() if (m := _FILE.match(p.name))}


def read_metadata(path: Path) -> dict:
    """The ``episode`` metadata record of one file, values JSON-decoded where they are JSON."""
    with open(path, "rb") as f:
        for record in make_reader(f).iter_metadata():
            if record.name == METADATA_NAME:
                return {k: _decode_metadata_value(v) for k, v in record.metadata.items()}
    raise ValueError(f"{path}: no '{METADATA_NAME}' metadata record")


def committed(folder: Path, plan: dict | None) -> list[tuple[int, int, int]]:
    first = plan["first"] if plan else None
    out = []
    for k, path in sorted(_files(folder).items()):
        if first is not None and k >= first:
            continue
        meta = read_metadata(path)
        out.append((k, int(meta["attempt_index"]), int(meta["seed"])))
    return out


def _protobuf_compressed_image():
    """Foxglove's protobuf ``foxglove.CompressedImage`` (foxglove/CompressedImage.proto: timestamp 1, data 2,
    format 3, frame_id 4) as a message class and the FileDescriptorSet that MCAP's protobuf schemas hold."""
    ts = descriptor_pb2.FileDescriptorProto()
    timestamp_pb2.DESCRIPTOR.CopyToProto(ts)
    fd = descriptor_pb2.FileDescriptorProto(
        name="foxglove/CompressedImage.proto", package="foxglove", syntax="proto3", dependency=[ts.name]
    )
    msg = fd.message_type.add(name="CompressedImage")
    F = descriptor_pb2.FieldDescriptorProto
    for name, number, kind, type_name in (
        ("timestamp", 1, F.TYPE_MESSAGE, ".google.protobuf.Timestamp"),
        ("frame_id", 4, F.TYPE_STRING, None),
        ("data", 2, F.TYPE_BYTES, None),
        ("format", 3, F.TYPE_STRING, None),
    ):
        field = msg.field.add(name=name, number=number, type=kind, label=F.LABEL_OPTIONAL)
        if type_name:
            field.type_name = type_name
    pool = descriptor_pool.DescriptorPool()
    pool.Add(ts)
    pool.Add(fd)
    cls = message_factory.GetMessageClass(pool.FindMessageTypeByName("foxglove.CompressedImage"))
    return cls, descriptor_pb2.FileDescriptorSet(file=[ts, fd]).SerializeToString()


def _time(ns: int) -> dict:
    return {"sec": int(ns // 1_000_000_000), "nsec": int(ns % 1_000_000_000)}


def _pose(ns, pos, quat) -> dict:
    return {
        "timestamp": _time(ns),
        "frame_id": "base",
        "pose": {
            "position": {"x": float(pos[0]), "y": float(pos[1]), "z": float(pos[2])},
            "orientation": {"x": float(quat[0]), "y": float(quat[1]), "z": float(quat[2]), "w": float(quat[3])},
        },
    }


class Writer(FormatWriter):
    """``episode_<k>.mcap`` files; each written under a temporary name, renamed at the commit."""

    name = "mcap"
    present = staticmethod(present)
    committed = staticmethod(committed)

    def _open(self) -> None:
        self._pending: list[PartFile] = []
        self._load()

    def _load(self) -> None:
        files = _files(self.folder)
        if sorted(files) != list(range(len(files))):
            raise ValueError(f"{self.folder}: episode files are not episode_0..episode_{len(files) - 1}.mcap")
        self.held = {}
        for k, path in files.items():
            meta = read_metadata(path)
            self.held[int(meta["attempt_index"])] = k
        self.n = len(files)

    def plan(self) -> dict:
        return {"first": self.n}

    def rollback(self, plan: dict | None) -> None:
        if plan:
            for k in _files(self.folder):
                if k >= plan["first"]:
                    remove(self.folder / f"episode_{k}.mcap")
        self._load()

    def add(self, ep: RecordedEpisode) -> int | None:
        if ep.index in self.held:
            return None
        k = self.n
        part = PartFile(self.guard, self.folder / f"episode_{k}.mcap", suffix=".mcap")
        try:
            with open(part.tmp, "wb") as f:
                self._write(f, ep, k)
        except BaseException:
            part.abort()
            raise
        self._pending.append(part)
        self.held[int(ep.index)] = k
        self.n += 1
        return k

    def _write(self, f, ep: RecordedEpisode, k: int) -> None:
        w = McapWriter(f, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        w.start(profile="", library=f"ptcore {__version__}")
        channel = _json_channels(w)
        ns = [int(round(float(t) * 1e9)) for t in ep.timestamps]
        streams = self._image_streams(w, channel, ep, ns) + _label_streams(channel, ep, ns)
        for i in range(ep.length):
            for cid, build in streams:
                m = build(i)
                data = m if isinstance(m, bytes) else json.dumps(m, separators=(",", ":"), allow_nan=False).encode()
                w.add_message(channel_id=cid, log_time=ns[i], publish_time=ns[i], sequence=i, data=data)
        meta = _episode_metadata(ep, k)
        w.add_metadata(METADATA_NAME, {key: _encode_metadata_value(v) for key, v in meta.items()})
        w.finish()

    def _image_streams(self, w, channel, ep: RecordedEpisode, ns: list[int]) -> list:
        """(channel id, message of frame i) of each camera's colour (JSON or protobuf) and depth."""
        import cv2  # heavy (OpenCV): loaded when images are written

        streams = []  # (channel id, message builder(i))
        proto = None
        if self.image_encoding == "protobuf":
            proto, descriptor_set = _protobuf_compressed_image()
            image_schema = w.register_schema(name="foxglove.CompressedImage", encoding="protobuf", data=descriptor_set)
        for cam, frames in ep.images.items():
            fmt = self.image_format
            params = [cv2.IMWRITE_PNG_COMPRESSION, 3] if fmt == "png" else [cv2.IMWRITE_JPEG_QUALITY, 95]

            def encoded(i, frames=frames, cam=cam, fmt=fmt, params=params) -> bytes:
                ok, buf = cv2.imencode("." + fmt, np.ascontiguousarray(frames[i][:, :, ::-1]), params)
                if not ok:
                    raise ValueError(f"episode {ep.index}: cannot encode images[{cam!r}] as {fmt}")
                return buf.tobytes()

            if proto is None:
                cid = channel(f"/camera/{cam}/color", "foxglove.CompressedImage")

                def color(i, cam=cam, fmt=fmt, encoded=encoded):
                    return {
                        "timestamp": _time(ns[i]),
                        "frame_id": cam,
                        "data": base64.b64encode(encoded(i)).decode("ascii"),
                        "format": fmt,
                    }
            else:
                cid = w.register_channel(
                    topic=f"/camera/{cam}/color", message_encoding="protobuf", schema_id=image_schema
                )

                def color(i, cam=cam, fmt=fmt, encoded=encoded):
                    m = proto(frame_id=cam, data=encoded(i), format=fmt)
                    m.timestamp.seconds, m.timestamp.nanos = divmod(ns[i], 1_000_000_000)
                    return m.SerializeToString()

            streams.append((cid, color))
        for cam, depth in ep.depth.items():
            cid = channel(f"/camera/{cam}/depth", "foxglove.RawImage")

            def raw(i, depth=depth, cam=cam):
                d = np.ascontiguousarray(depth[i], dtype="<f4")
                return {
                    "timestamp": _time(ns[i]),
                    "frame_id": cam,
                    "width": int(d.shape[1]),
                    "height": int(d.shape[0]),
                    "encoding": "32FC1",
                    "step": int(d.shape[1] * 4),
                    "data": base64.b64encode(d.tobytes()).decode("ascii"),
                }

            streams.append((cid, raw))
        return streams

    def finish_parts(self) -> None:
        pending, self._pending = self._pending, []
        for part in pending:
            part.finish()

    def write_index(self) -> None:
        """MCAP has no index file: the folder's episode_<k>.mcap files are the dataset."""

    def abort(self) -> None:
        pending, self._pending = self._pending, []
        for part in pending:
            part.abort()


def _json_channels(w):
    """``channel(topic, schema) -> channel id`` on writer ``w``, each JSON schema registered once."""
    schema_ids: dict[str, int] = {}

    def channel(topic: str, schema: str) -> int:
        if schema not in schema_ids:
            data = schema_json(schema)
            schema_ids[schema] = w.register_schema(name=schema, encoding="jsonschema", data=data.encode())
        return w.register_channel(topic=topic, message_encoding="json", schema_id=schema_ids[schema])

    return channel


def _label_streams(channel, ep: RecordedEpisode, ns: list[int]) -> list:
    """(channel id, message of frame i) of the poses, gains, gripper, robot state and action."""
    streams = []
    lo, act = ep.low_dim, ep.actions
    if "eef_pos" in lo and "eef_quat" in lo:
        cid = channel("/robot/eef_pose", "foxglove.PoseInFrame")
        streams.append((cid, lambda i: _pose(ns[i], lo["eef_pos"][i], lo["eef_quat"][i])))
    if "eq_pos" in act and "eq_quat" in act:
        cid = channel("/ee/pose", "foxglove.PoseInFrame")
        streams.append((cid, lambda i: _pose(ns[i], act["eq_pos"][i], act["eq_quat"][i])))
    for key in ("stiffness", "damping"):
        full = act.get(f"{key}_matrix")  # the translational 3x3, row-major, when the recorder has it
        if (full is not None and np.shape(full)[1] == 9) or (key in act and np.shape(act[key])[1] >= 3):
            cid = channel(f"/ee/{key}", "ptcore.Matrix3")

            def gains(i, key=key, full=full):
                m = (
                    np.asarray(full[i], float)
                    if full is not None and np.shape(full)[1] == 9
                    else np.diag(np.asarray(act[key][i][:3], float)).ravel()
                )
                return {"timestamp": _time(ns[i]), "matrix": m.tolist()}

            streams.append((cid, gains))
    if "gripper_cmd" in act:
        cid = channel("/ee/gripper", "ptcore.Scalar")
        streams.append((cid, lambda i: {"timestamp": _time(ns[i]), "value": float(act["gripper_cmd"][i][0])}))
    cid = channel("/robot/state", "ptcore.RobotState")

    def state(i):
        m = {
            "timestamp": _time(ns[i]),
            "frame_index": i,
            "values": {key: np.asarray(v[i], float).tolist() for key, v in lo.items()},
        }
        if ep.label_std is not None:
            m["label_std"] = float(ep.label_std[i])
        return m

    streams.append((cid, state))
    cid = channel("/robot/action", "ptcore.RobotAction")
    streams.append(
        (
            cid,
            lambda i: {
                "timestamp": _time(ns[i]),
                "frame_index": i,
                "values": {key: np.asarray(v[i], float).tolist() for key, v in act.items()},
            },
        )
    )
    return streams


def _episode_metadata(ep: RecordedEpisode, k: int) -> dict:
    return {
        "role": "demonstration",
        "task": ep.task,
        "dataset_index": k,
        "attempt_index": int(ep.index),
        "seed": int(ep.seed),
        "source": ep.source,
        "success": bool(ep.success),
        "failure_reason": ep.failure_reason,
        "metrics": {a: float(b) for a, b in ep.metrics.items()},
        "fps": float(ep.fps),
    }
