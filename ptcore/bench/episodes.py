"""``pt bench episodes``: reading speed of episode MCAP files (messages/s, MB/s) and the memory peak.

Cases: the same recording (poses at 200 Hz, 320x240 colour and depth at 5 Hz) in each encoding
(``json`` as the project writes it, ``cdr`` by rosbags' rosbag2 writer, ``protobuf`` by
foxglove-sdk's writer) and in each container a ROS user has (rosbag2 with mcap or sqlite3
storage, ROS 1 bag with uncompressed, bz2 or lz4 chunks, all by rosbags' writers), every file of
the sample dataset (``data/``), and a generated log of ``--size-mb`` MB
(default 100) written to a temp folder by plain ``mcap`` code the way a recorder would: labels at
200 Hz plus 640x480 colour (PNG) and depth (32FC1) frames at 5 Hz with sensor noise, so that
compression cannot shrink it. The log is read whole, labels only (``topics=/ee/*``: streaming
means the peak stays far below the file size) and as raw JSON messages (the floor set by mcap +
json). Times are medians of ``--repeat`` runs; the memory peak is tracemalloc's (Python and
NumPy allocations) in a separate, untimed run (per file for the sample data). No BLAS is involved.
"""

from __future__ import annotations

import base64
import json
import tempfile
import time
import tracemalloc
from pathlib import Path

import numpy as np
from mcap.writer import CompressionType, Writer

from ptcore.bench._common import machine_info, median_time, print_machine

NAME = "episodes"
HELP = (
    "episode reading speed (messages/s, MB/s) and memory peak: per encoding (json, cdr, protobuf), "
    "per container (rosbag2 mcap/sqlite3, ROS 1 bag), sample data, a generated 100 MB log"
)

REPO = Path(__file__).resolve().parents[2]


def add_arguments(p):
    p.add_argument("--data", type=Path, default=REPO / "data", help="sample dataset folder (default data/)")
    p.add_argument("--size-mb", type=float, default=100.0, help="size of the generated log (default 100 MB)")
    p.add_argument("--repeat", type=int, default=3, help="timed runs per case (median reported)")
    p.add_argument("--json", type=Path, default=None, help="write the results as JSON")
    p.add_argument(
        "--encoding-seconds",
        type=float,
        default=10.0,
        help="length of the per-encoding logs (json, cdr, protobuf; default 10 s)",
    )
    p.add_argument("--encodings-only", action="store_true", help="only the per-encoding comparison")
    p.add_argument(
        "--busy-seconds",
        type=float,
        default=120.0,
        help="length of the ROS 1 bag with a 1 kHz topic nobody reads (default 120 s)",
    )
    p.add_argument(
        "--containers-only",
        action="store_true",
        help="the per-encoding comparison and the same CDR/ROS 1 recording in each container (rosbag2 "
        "mcap and sqlite3, ROS 1 bag uncompressed, bz2, lz4)",
    )


def _peak_mb(fn) -> float:
    tracemalloc.start()
    try:
        fn()
        return tracemalloc.get_traced_memory()[1] / 1e6
    finally:
        tracemalloc.stop()


def write_large_log(path: Path, size_mb: float, seed: int = 0) -> dict:
    """Write a ~``size_mb`` MB episode with plain mcap + json (streaming); returns counts."""
    # OpenCV is heavy: loaded only where an image is encoded
    import cv2

    from ptcore.episodes.schemas import TOPIC_SCHEMAS, schema_json

    rng = np.random.default_rng(seed)
    h, w = 480, 640
    yy, xx = np.mgrid[0:h, 0:w]
    colors, depths = [], []
    for k in range(4):  # a few noisy variants, cycled
        base = np.stack([(xx * 255 // w), (yy * 255 // h), np.full_like(xx, 60 * k)], axis=-1).astype(np.int16)
        img = np.clip(base + rng.integers(-12, 13, size=base.shape), 0, 255).astype(np.uint8)
        ok, png = cv2.imencode(".png", img)
        colors.append(base64.b64encode(png.tobytes()).decode())
        depth = (0.8 + 0.4 * yy / h + rng.normal(0, 0.002, size=(h, w))).astype("<f4")
        depths.append(base64.b64encode(depth.tobytes()).decode())
    target = size_mb * 1e6
    counts = {"messages": 0, "frames": 0, "labels": 0}
    with open(path, "wb") as f:
        writer = Writer(f, compression=CompressionType.ZSTD)
        writer.start(profile="", library="pt bench episodes")
        ch = {}
        for topic in (
            "/ee/pose",
            "/ee/twist",
            "/ee/stiffness",
            "/ee/damping",
            "/ee/gripper",
            "/camera/color",
            "/camera/depth",
            "/camera/calibration",
            "/tf",
        ):
            name = TOPIC_SCHEMAS[topic][0]
            sid = writer.register_schema(name=name, encoding="jsonschema", data=schema_json(name).encode())
            ch[topic] = writer.register_channel(topic=topic, message_encoding="json", schema_id=sid)
        writer.add_metadata("episode", {"role": "demonstration", "task": "bench", "note": json.dumps("generated")})

        def add(topic, ns, msg):
            writer.add_message(channel_id=ch[topic], log_time=ns, publish_time=ns, data=json.dumps(msg).encode())
            counts["messages"] += 1

        K = [600.0, 0, 0, 0, 600.0, 0, 0, 0, 300.0]
        D = [49.0, 0, 0, 0, 49.0, 0, 0, 0, 34.6]
        i = 0
        while f.tell() < target:
            ns = 5_000_000 * i  # 200 Hz
            t = ns / 1e9
            stamp = {"sec": ns // 1_000_000_000, "nsec": ns % 1_000_000_000}
            p = {"x": 0.5 + 0.1 * np.sin(t), "y": 0.1 * np.cos(t), "z": 0.2}
            add(
                "/ee/pose",
                ns,
                {
                    "timestamp": stamp,
                    "frame_id": "base",
                    "pose": {"position": p, "orientation": {"x": 1.0, "y": 0.0, "z": 0.0, "w": 0.0}},
                },
            )
            add(
                "/ee/twist",
                ns,
                {
                    "timestamp": stamp,
                    "frame_id": "base",
                    "linear": {"x": 0.1 * np.cos(t), "y": -0.1 * np.sin(t), "z": 0.0},
                },
            )
            add("/ee/stiffness", ns, {"timestamp": stamp, "frame_id": "base", "matrix": K})
            add("/ee/damping", ns, {"timestamp": stamp, "frame_id": "base", "matrix": D})
            add("/ee/gripper", ns, {"timestamp": stamp, "value": 0.08})
            counts["labels"] += 1
            if i % 40 == 0:  # 5 Hz camera
                k = counts["frames"] % len(colors)
                add(
                    "/camera/calibration",
                    ns,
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
                )
                add(
                    "/tf",
                    ns,
                    {
                        "timestamp": stamp,
                        "parent_frame_id": "base",
                        "child_frame_id": "camera",
                        "translation": {"x": 1.2, "y": 0.0, "z": 0.7},
                        "rotation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
                    },
                )
                add("/camera/color", ns, {"timestamp": stamp, "frame_id": "camera", "data": colors[k], "format": "png"})
                add(
                    "/camera/depth",
                    ns,
                    {
                        "timestamp": stamp,
                        "frame_id": "camera",
                        "width": w,
                        "height": h,
                        "encoding": "32FC1",
                        "step": 4 * w,
                        "data": depths[k],
                    },
                )
                counts["frames"] += 1
            i += 1
        writer.finish()
    return counts


ENCODINGS = ("json", "cdr", "protobuf")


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
    rng = np.random.default_rng(seed)
    h, w = 240, 320
    n_pose, n_frame = int(seconds * 200), int(seconds * 5)
    color = rng.integers(0, 256, (h, w, 3), dtype=np.uint8)
    depth = rng.uniform(0.4, 2.0, (h, w)).astype("<f4")
    K = [300.0, 0, 159.5, 0, 300.0, 119.5, 0, 0, 1]
    events = []  # (ns, kind, index)
    events += [(int(i * 5_000_000) + 1_000_000, "pose", i) for i in range(n_pose)]
    events += [(int(k * 200_000_000), "frame", k) for k in range(n_frame)]
    events.sort()
    counts = {"messages": n_pose + 3 * n_frame, "poses": n_pose, "frames": n_frame}

    def pose_of(i):
        t = i / 200
        return [0.5 + 0.1 * np.sin(t), 0.1 * np.cos(t), 0.3 + 0.01 * t], [0.0, 0.0, np.sin(t / 4), np.cos(t / 4)]

    if encoding == "json":
        from ptcore.episodes.schemas import schema_json

        cb64, db64 = base64.b64encode(color.tobytes()).decode(), base64.b64encode(depth.tobytes()).decode()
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

            def add(topic, ns, msg):
                wr.add_message(channel_id=ch[topic], log_time=ns, publish_time=ns, data=json.dumps(msg).encode())

            for ns, kind, i in events:
                stamp = {"sec": ns // 10**9, "nsec": ns % 10**9}
                if kind == "pose":
                    p, q = pose_of(i)
                    add(
                        "/ee/pose",
                        ns,
                        {
                            "timestamp": stamp,
                            "frame_id": "base",
                            "pose": {
                                "position": dict(zip("xyz", p, strict=False)),
                                "orientation": dict(zip("xyzw", q, strict=False)),
                            },
                        },
                    )
                else:
                    add(
                        "/camera/color",
                        ns,
                        {
                            "timestamp": stamp,
                            "frame_id": "camera",
                            "width": w,
                            "height": h,
                            "encoding": "rgb8",
                            "step": 3 * w,
                            "data": cb64,
                        },
                    )
                    add(
                        "/camera/depth",
                        ns,
                        {
                            "timestamp": stamp,
                            "frame_id": "camera",
                            "width": w,
                            "height": h,
                            "encoding": "32FC1",
                            "step": 4 * w,
                            "data": db64,
                        },
                    )
                    add(
                        "/camera/calibration",
                        ns,
                        {
                            "timestamp": stamp,
                            "frame_id": "camera",
                            "width": w,
                            "height": h,
                            "distortion_model": "plumb_bob",
                            "D": [0.0] * 5,
                            "K": K,
                            "R": [1.0, 0, 0, 0, 1, 0, 0, 0, 1],
                            "P": K[:3] + [0] + K[3:6] + [0] + K[6:] + [0],
                        },
                    )
            wr.add_metadata("episode", {"role": "demonstration", "task": "bench"})
            wr.finish()
    elif encoding in ("cdr", "ros1"):
        # rosbags is heavy: only the bag containers need it
        from rosbags.typesys import Stores, get_typestore

        ros1 = encoding == "ros1"
        ts = get_typestore(Stores.ROS1_NOETIC if ros1 else Stores.ROS2_HUMBLE)
        T = ts.types

        def header(ns, frame):
            stamp = T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9)
            return (
                T["std_msgs/msg/Header"](seq=0, stamp=stamp, frame_id=frame)
                if ros1
                else T["std_msgs/msg/Header"](stamp=stamp, frame_id=frame)
            )

        if ros1:
            # rosbags is heavy: only the bag containers need it
            from rosbags.rosbag1 import Writer as Bag1Writer

            wr = Bag1Writer(path)
            if compression is not None:
                wr.set_compression(
                    {"bz2": Bag1Writer.CompressionFormat.BZ2, "lz4": Bag1Writer.CompressionFormat.LZ4}[compression]
                )
        else:
            # rosbags is heavy: only the bag containers need it
            from rosbags.rosbag2 import StoragePlugin
            from rosbags.rosbag2 import Writer as Bag2Writer

            wr = Bag2Writer(
                path, version=9, storage_plugin={"mcap": StoragePlugin.MCAP, "sqlite3": StoragePlugin.SQLITE3}[storage]
            )
        with wr:
            if not ros1:
                wr.set_custom_data("role", "demonstration")
                wr.set_custom_data("task", "bench")
            conns = {}

            def add(topic, typ, ns, msg):
                if topic not in conns:
                    conns[topic] = wr.add_connection(topic, typ, typestore=ts)
                wr.write(conns[topic], ns, ts.serialize_ros1(msg, typ) if ros1 else ts.serialize_cdr(msg, typ))

            cdata, ddata = color.reshape(-1), np.frombuffer(depth.tobytes(), np.uint8)
            for ns, kind, i in events:
                if kind == "pose":
                    p, q = pose_of(i)
                    add(
                        "/ee/pose",
                        "geometry_msgs/msg/PoseStamped",
                        ns,
                        T["geometry_msgs/msg/PoseStamped"](
                            header=header(ns, "base"),
                            pose=T["geometry_msgs/msg/Pose"](
                                position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                                orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                            ),
                        ),
                    )
                else:
                    add(
                        "/camera/color",
                        "sensor_msgs/msg/Image",
                        ns,
                        T["sensor_msgs/msg/Image"](
                            header=header(ns, "camera"),
                            height=h,
                            width=w,
                            encoding="rgb8",
                            is_bigendian=0,
                            step=3 * w,
                            data=cdata,
                        ),
                    )
                    add(
                        "/camera/depth",
                        "sensor_msgs/msg/Image",
                        ns,
                        T["sensor_msgs/msg/Image"](
                            header=header(ns, "camera"),
                            height=h,
                            width=w,
                            encoding="32FC1",
                            is_bigendian=0,
                            step=4 * w,
                            data=ddata,
                        ),
                    )
                    cal = {
                        "d": np.zeros(5),
                        "k": np.array(K, float),
                        "r": np.eye(3).ravel(),
                        "p": np.array(K[:3] + [0] + K[3:6] + [0] + K[6:] + [0], float),
                    }
                    if ros1:  # Noetic's CameraInfo spells them D, K, R, P
                        cal = {k.upper(): v for k, v in cal.items()}
                    add(
                        "/camera/calibration",
                        "sensor_msgs/msg/CameraInfo",
                        ns,
                        T["sensor_msgs/msg/CameraInfo"](
                            header=header(ns, "camera"),
                            height=h,
                            width=w,
                            distortion_model="plumb_bob",
                            **cal,
                            binning_x=0,
                            binning_y=0,
                            roi=T["sensor_msgs/msg/RegionOfInterest"](
                                x_offset=0, y_offset=0, height=0, width=0, do_rectify=False
                            ),
                        ),
                    )
    elif encoding == "protobuf":
        # the Foxglove SDK is optional: only its own container needs it
        import foxglove
        from foxglove import channels as fc
        from foxglove import messages as fm

        ctx = foxglove.Context()
        with foxglove.open_mcap(str(path), context=ctx) as wr:
            pose_ch = fc.PoseInFrameChannel("/ee/pose", context=ctx)
            color_ch = fc.RawImageChannel("/camera/color", context=ctx)
            depth_ch = fc.RawImageChannel("/camera/depth", context=ctx)
            cal_ch = fc.CameraCalibrationChannel("/camera/calibration", context=ctx)
            cbytes, dbytes = color.tobytes(), depth.tobytes()
            for ns, kind, i in events:
                stamp = fm.Timestamp(ns // 10**9, ns % 10**9)
                if kind == "pose":
                    p, q = pose_of(i)
                    pose_ch.log(
                        fm.PoseInFrame(
                            timestamp=stamp,
                            frame_id="base",
                            pose=fm.Pose(
                                position=fm.Vector3(x=p[0], y=p[1], z=p[2]),
                                orientation=fm.Quaternion(x=q[0], y=q[1], z=q[2], w=q[3]),
                            ),
                        ),
                        log_time=ns,
                    )
                else:
                    color_ch.log(
                        fm.RawImage(
                            timestamp=stamp,
                            frame_id="camera",
                            width=w,
                            height=h,
                            encoding="rgb8",
                            step=3 * w,
                            data=cbytes,
                        ),
                        log_time=ns,
                    )
                    depth_ch.log(
                        fm.RawImage(
                            timestamp=stamp,
                            frame_id="camera",
                            width=w,
                            height=h,
                            encoding="32FC1",
                            step=4 * w,
                            data=dbytes,
                        ),
                        log_time=ns,
                    )
                    cal_ch.log(
                        fm.CameraCalibration(
                            timestamp=stamp,
                            frame_id="camera",
                            width=w,
                            height=h,
                            distortion_model="plumb_bob",
                            D=[0.0] * 5,
                            K=K,
                            R=[1.0, 0, 0, 0, 1, 0, 0, 0, 1],
                            P=K[:3] + [0.0] + K[3:6] + [0.0] + K[6:] + [0.0],
                        ),
                        log_time=ns,
                    )
            wr.write_metadata("episode", {"role": "demonstration", "task": "bench"})
    else:
        raise ValueError(f"encoding: {encoding!r} is not one of {', '.join(ENCODINGS)}")
    return counts


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.iterdir()) if path.is_dir() else path.stat().st_size


def run(args) -> int:
    from ptcore.episodes import LABEL_TOPICS, iter_messages, read_episode
    from ptcore.episodes.inspect import summarize

    print_machine()
    results: dict = {"machine": machine_info(), "cases": {}}

    def report(name, path_list, n_msgs, n_bytes, fn, extra=None, peak_fn=None):
        t, _ = median_time(fn, repeat=args.repeat, warmup=1)
        peak = peak_fn() if peak_fn else _peak_mb(fn)
        row = {
            "files": len(path_list),
            "messages": n_msgs,
            "file_mb": n_bytes / 1e6,
            "median_s": t,
            "messages_per_s": n_msgs / t,
            "mb_per_s": n_bytes / 1e6 / t,
            "peak_mb": peak,
            **(extra or {}),
        }
        results["cases"][name] = row
        print(
            f"{name:<34} {n_msgs:>8} msgs {n_bytes / 1e6:8.1f} MB  {t * 1e3:9.1f} ms  "
            f"{row['messages_per_s']:>10.0f} msg/s {row['mb_per_s']:7.1f} MB/s  peak {peak:7.1f} MB"
        )

    with tempfile.TemporaryDirectory() as tmp:
        for enc in ENCODINGS:
            path = Path(tmp) / (f"log_{enc}" + ("" if enc == "cdr" else ".mcap"))
            try:
                counts = write_encoded_log(path, enc, seconds=args.encoding_seconds)
            except ImportError as exc:
                print(f"encoding {enc}: skipped ({exc.name} is not installed)")
                continue
            report(
                f"{enc}: read_episode ({args.encoding_seconds:g} s log)",
                [path],
                counts["messages"],
                _size(path),
                lambda path=path: read_episode(path),
                extra={"encoding": enc},
            )
    if args.encodings_only:
        _write_json(args, results)
        return 0
    _containers(args, report)
    if args.containers_only:
        _write_json(args, results)
        return 0

    files = sorted(Path(args.data).glob("*/*.mcap"))
    if files:
        n_msgs = sum(summarize(p)["messages"] for p in files)
        n_bytes = sum(p.stat().st_size for p in files)
        # peak = the largest single-file read (the list of all 19 episodes would add up their arrays)
        report(
            "sample data: read_episode (all)",
            files,
            n_msgs,
            n_bytes,
            lambda: [read_episode(p) for p in files],
            peak_fn=lambda: max(_peak_mb(lambda p=p: read_episode(p)) for p in files),
        )
        demos = [p for p in files if p.name == "demonstration.mcap"]
        n_d = sum(summarize(p)["messages"] for p in demos)
        report(
            "sample demos: labels only",
            demos,
            n_d,
            sum(p.stat().st_size for p in demos),
            lambda: [read_episode(p, topics=LABEL_TOPICS) for p in demos],
            peak_fn=lambda: max(_peak_mb(lambda p=p: read_episode(p, topics=LABEL_TOPICS)) for p in demos),
        )
    else:
        print(f"no sample data under {args.data}: skipped")

    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "large.mcap"
        t0 = time.perf_counter()
        counts = write_large_log(path, args.size_mb)
        write_s = time.perf_counter() - t0
        size = path.stat().st_size
        print(
            f"generated {path.name}: {size / 1e6:.1f} MB, {counts['messages']} messages "
            f"({counts['labels']} label instants at 200 Hz, {counts['frames']} camera frames at 5 Hz) in {write_s:.1f} "
            f"s"
        )
        results["generated"] = {"size_mb": size / 1e6, **counts, "write_s": write_s}
        n_lab = counts["labels"] * 5
        holder = {}

        def full():
            holder["ep"] = read_episode(path)

        report(f"{size / 1e6:.0f} MB log: read_episode (all)", [path], counts["messages"], size, full)
        ep = holder.pop("ep")
        arrays = sum(
            a.nbytes
            for a in (ep.stamps, ep.positions, ep.orientations, ep.velocities, ep.stiffness, ep.damping, ep.gripper)
            if a is not None
        )
        arrays += sum(c.color.nbytes + c.depth.nbytes for c in ep.cameras)
        results["cases"][f"{size / 1e6:.0f} MB log: read_episode (all)"]["decoded_arrays_mb"] = arrays / 1e6
        print(f"{'':<34} decoded arrays held by the Episode: {arrays / 1e6:.1f} MB")
        del ep
        report(
            f"{size / 1e6:.0f} MB log: labels only (/ee/*)",
            [path],
            n_lab,
            size,
            lambda: read_episode(path, topics=LABEL_TOPICS),
        )
        report(
            f"{size / 1e6:.0f} MB log: raw mcap+json iteration",
            [path],
            counts["messages"],
            size,
            lambda: sum(1 for _ in iter_messages(path)),
        )
    _write_json(args, results)
    return 0


# container -> (encoding, rosbag2 storage, ROS 1 chunk compression, path suffix)
CONTAINERS = {
    "rosbag2 mcap": ("cdr", "mcap", None, ""),
    "rosbag2 sqlite3": ("cdr", "sqlite3", None, ""),
    "ros1 bag": ("ros1", None, None, ".bag"),
    "ros1 bag bz2": ("ros1", None, "bz2", ".bag"),
    "ros1 bag lz4": ("ros1", None, "lz4", ".bag"),
}


def _containers(args, report) -> None:
    """The per-encoding recording (CDR / ROS 1 messages) in each container a ROS user has: read whole, labels only."""
    from ptcore.episodes import LABEL_TOPICS, read_episode

    with tempfile.TemporaryDirectory() as tmp:
        for name, (enc, storage, compression, suffix) in CONTAINERS.items():
            path = Path(tmp) / (name.replace(" ", "_") + suffix)
            counts = write_encoded_log(
                path, enc, seconds=args.encoding_seconds, storage=storage or "mcap", compression=compression
            )
            report(
                f"{name}: read_episode",
                [path],
                counts["messages"],
                _size(path),
                lambda path=path: read_episode(path),
                extra={"container": name},
            )
            report(
                f"{name}: labels only",
                [path],
                counts["poses"],
                _size(path),
                lambda path=path: read_episode(path, topics=LABEL_TOPICS),
                extra={"container": name},
            )
        # a ROS 1 bag with a 1 kHz topic that has no role (an IMU): what its index costs
        path = Path(tmp) / "imu.bag"
        n = write_ros1_busy_bag(path, seconds=args.busy_seconds)
        report(
            "ros1 bag + 1 kHz unread topic: labels",
            [path],
            n["poses"],
            _size(path),
            lambda: read_episode(path, topics=LABEL_TOPICS),
            extra={"container": "ros1 bag", **n},
        )

        def rosbags_open():
            # rosbags is heavy: only the bag containers need it
            from rosbags.rosbag1 import Reader

            with Reader(path):
                pass

        report(
            "  the same bag: rosbags Reader.open",
            [path],
            n["messages"],
            _size(path),
            rosbags_open,
            extra={"container": "ros1 bag", **n},
        )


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


def _write_json(args, results):
    if args.json:
        from ptcore.io import atomic_write_text, jsonable

        atomic_write_text(args.json, json.dumps(jsonable(results), indent=2, sort_keys=True))
