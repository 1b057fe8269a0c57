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

import json
import tempfile
import time
import tracemalloc
from pathlib import Path

from ptcore.bench._common import machine_info, median_time, print_machine
from ptcore.bench._recordings import (
    ENCODINGS,
    write_encoded_log,
    write_large_log,
    write_ros1_busy_bag,
)  # also public here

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


def _size(path: Path) -> int:
    return sum(f.stat().st_size for f in path.iterdir()) if path.is_dir() else path.stat().st_size


class _Cases:
    """The rows of the report (``results["cases"]``), each timed, its memory peak taken and printed."""

    def __init__(self, repeat: int):
        self.repeat = repeat
        self.results: dict = {"machine": machine_info(), "cases": {}}

    def __call__(self, name, path_list, n_msgs, n_bytes, fn, extra=None, peak_fn=None):
        t, _ = median_time(fn, repeat=self.repeat, warmup=1)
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
        self.results["cases"][name] = row
        print(
            f"{name:<34} {n_msgs:>8} msgs {n_bytes / 1e6:8.1f} MB  {t * 1e3:9.1f} ms  "
            f"{row['messages_per_s']:>10.0f} msg/s {row['mb_per_s']:7.1f} MB/s  peak {peak:7.1f} MB"
        )


def run(args) -> int:
    print_machine()
    report = _Cases(args.repeat)
    _encodings(args, report)
    if args.encodings_only:
        _write_json(args, report.results)
        return 0
    _containers(args, report)
    if args.containers_only:
        _write_json(args, report.results)
        return 0
    _sample_data(args, report)
    _large_log(args, report)
    _write_json(args, report.results)
    return 0


def _encodings(args, report: _Cases) -> None:
    """The same recording in each encoding (json, cdr, protobuf), read whole; one not installed is skipped."""
    from ptcore.episodes import read_episode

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


def _sample_data(args, report: _Cases) -> None:
    """Every file of the sample dataset read whole, and its demonstrations' labels only."""
    from ptcore.episodes import LABEL_TOPICS, read_episode
    from ptcore.episodes.inspect import summarize

    files = sorted(Path(args.data).glob("*/*.mcap"))
    if not files:
        print(f"no sample data under {args.data}: skipped")
        return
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


def _large_log(args, report: _Cases) -> None:
    """A generated ``--size-mb`` log: read whole (and the arrays the Episode holds), labels only, raw messages."""
    from ptcore.episodes import LABEL_TOPICS, iter_messages, read_episode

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
        report.results["generated"] = {"size_mb": size / 1e6, **counts, "write_s": write_s}
        n_lab = counts["labels"] * 5
        holder = {}

        def full():
            holder["ep"] = read_episode(path)

        report(f"{size / 1e6:.0f} MB log: read_episode (all)", [path], counts["messages"], size, full)
        arrays = _decoded_bytes(holder.pop("ep"))
        report.results["cases"][f"{size / 1e6:.0f} MB log: read_episode (all)"]["decoded_arrays_mb"] = arrays / 1e6
        print(f"{'':<34} decoded arrays held by the Episode: {arrays / 1e6:.1f} MB")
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


def _decoded_bytes(ep) -> int:
    """The bytes of the arrays an Episode holds (labels and camera frames)."""
    arrays = sum(
        a.nbytes
        for a in (ep.stamps, ep.positions, ep.orientations, ep.velocities, ep.stiffness, ep.damping, ep.gripper)
        if a is not None
    )
    return arrays + sum(c.color.nbytes + c.depth.nbytes for c in ep.cameras)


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


def _write_json(args, results):
    if args.json:
        from ptcore.io import atomic_write_text, jsonable

        atomic_write_text(args.json, json.dumps(jsonable(results), indent=2, sort_keys=True))
