"""LeRobot dataset v3.0 writer (pyarrow + PyAV), the layout of huggingface/lerobot's ``lerobot.datasets``.

Followed from LeRobot's sources (src/lerobot/datasets/utils.py, feature_utils.py, dataset_writer.py,
dataset_metadata.py, compute_stats.py, video_utils.py; codebase_version "v3.0"):

- ``meta/info.json``: codebase_version, robot_type, fps (a whole number), features (dtype, shape, names,
  and for videos ``info`` with ``video.*`` keys as ``get_video_info`` probes them), total_episodes,
  total_frames, total_tasks, chunks_size 1000, data_files_size_in_mb 100, video_files_size_in_mb 200,
  ``data_path`` / ``video_path`` templates, splits {"train": "0:N"}.
- ``data/chunk-CCC/file-FFF.parquet``: one row a frame; ``observation.state`` and ``action`` as fixed-size
  float32 lists, ``timestamp`` float32 (frame_index / fps, as LeRobot records), ``frame_index``,
  ``episode_index``, ``index``, ``task_index`` int64.
- ``videos/observation.images.<camera>/chunk-CCC/file-FFF.mp4``: the episodes of a file one after the other;
  an episode's frames start at its ``videos/<key>/from_timestamp``.
- ``meta/episodes/chunk-CCC/file-FFF.parquet``: one row an episode: episode_index, tasks, length,
  data/chunk_index, data/file_index, dataset_from_index, dataset_to_index, videos/<key>/{chunk_index,
  file_index, from_timestamp, to_timestamp}, meta/episodes/{chunk_index, file_index}, stats/<feature>/<stat>;
  and ours: attempt_index, seed, source, success, failure_reason, metrics (JSON).
- ``meta/stats.json``: per feature min, max, mean, std, count, q01, q10, q50, q90, q99 (images per channel,
  shape (3, 1, 1), in [0, 1] from sampled frames as ``compute_episode_stats``; aggregated over episodes as
  ``aggregate_feature_stats``: count-weighted mean and pooled variance, min/max envelopes of quantiles).
- ``meta/tasks.parquet``: task (the pandas index) and task_index, as pandas ``DataFrame.to_parquet`` writes it.

Every commit writes new files (one data file, one video file per camera and one episodes file, all with
the same chunk/file numbers), so files of earlier commits are never rewritten; LeRobot itself fills files up
to the size limits, which its readers do not require.
"""

from __future__ import annotations

import json
import os
import re
from fractions import Fraction
from pathlib import Path

import numpy as np

from ptcore.datasets.episode import RecordedEpisode
from ptcore.datasets.format import FormatWriter
from ptcore.datasets.lerobot_stats import (
    aggregate_stats,
    image_stats,
    jsonable_stats,
    numeric_stats,
    stats_from_row,
)
from ptcore.datasets.parts import PartFile, remove, write_json

CODEBASE_VERSION = "v3.0"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_IN_MB = 100
VIDEO_FILES_SIZE_IN_MB = 200
CHUNK_FILE = "chunk-{chunk_index:03d}/file-{file_index:03d}"
DATA_PATH = "data/" + CHUNK_FILE + ".parquet"
VIDEO_PATH = "videos/{video_key}/" + CHUNK_FILE + ".mp4"
EPISODES_PATH = "meta/episodes/" + CHUNK_FILE + ".parquet"
TASKS_PATH = "meta/tasks.parquet"
# LeRobot's VideoEncoderConfig defaults
VIDEO_PIX_FMT, VIDEO_G, VIDEO_CRF, SVTAV1_PRESET = "yuv420p", 2, 30, 12
DEFAULT_FEATURES = ("timestamp", "frame_index", "episode_index", "index", "task_index")
_PART = re.compile(r"^chunk-(\d{3,})/file-(\d{3,})\.parquet$")


def video_codec_available(name: str | None = None) -> str:
    """The encoder LeRobot would use: libsvtav1 when this PyAV has it, else libx264 (or ``name``, checked)."""
    # heavy, imported on first use: PyAV
    import av

    if name is not None:
        if name not in av.codecs_available:
            raise ValueError(f"video_codec: PyAV {av.__version__} has no encoder {name!r}")
        return name
    for codec in ("libsvtav1", "libx264"):
        if codec in av.codecs_available:
            return codec
    raise ValueError(f"video_codec: PyAV {av.__version__} has neither libsvtav1 nor libx264")


def present(folder: Path) -> bool:
    return (Path(folder) / "meta" / "info.json").is_file()


def committed(folder: Path, plan: dict | None) -> list[tuple[int, int, int]]:
    """(episode_index, attempt_index, seed) of the committed episodes, without an unfinished commit's file."""
    # heavy, imported on first use: pyarrow
    import pyarrow.parquet as pq

    out = []
    for part, path in _episode_files(Path(folder)):
        if plan and part == (plan["chunk"], plan["file"]):
            continue
        t = pq.read_table(path, columns=["episode_index", "attempt_index", "seed"])
        out += list(zip(*(t.column(c).to_pylist() for c in t.column_names), strict=False))
    return out


def _episode_files(folder: Path) -> list[tuple[tuple[int, int], Path]]:
    root = folder / "meta" / "episodes"
    if not root.is_dir():
        return []
    out = []
    for p in root.glob("chunk-*/file-*.parquet"):
        m = _PART.match(f"{p.parent.name}/{p.name}")
        if m:
            out.append(((int(m[1]), int(m[2])), p))
    return sorted(out)


def _part_of(n: int) -> tuple[int, int]:
    return n // CHUNKS_SIZE, n % CHUNKS_SIZE


class Writer(FormatWriter):
    """A LeRobot v3.0 root, appended to commit by commit (see ``ptcore.datasets``)."""

    name = "lerobot"
    present = staticmethod(present)
    committed = staticmethod(committed)

    def _open(self) -> None:
        self._part = None
        self._load()

    # ------------------------------------------------------------------ state
    def _load(self) -> None:
        # heavy, imported on first use: pyarrow
        import pyarrow.parquet as pq

        info_path = self.folder / "meta" / "info.json"
        self.info = None
        if info_path.is_file():
            try:
                self.info = json.loads(info_path.read_text())
            except ValueError as exc:
                raise ValueError(f"{info_path}: not JSON ({exc})") from None
            if self.info.get("codebase_version") != CODEBASE_VERSION:
                raise ValueError(
                    f"{info_path}: codebase_version {self.info.get('codebase_version')!r}, "
                    f"this writer appends to {CODEBASE_VERSION!r} only"
                )
        self.task_index: dict[str, int] = {}
        if (self.folder / TASKS_PATH).is_file():
            t = pq.read_table(self.folder / TASKS_PATH)
            self.task_index = dict(zip(t.column("task").to_pylist(), t.column("task_index").to_pylist(), strict=False))
        self.held: dict[int, int] = {}
        self.stats: dict | None = None  # the running aggregate over every episode (aggregation is associative)
        self.n_episodes = self.n_frames = 0
        files = _episode_files(self.folder)
        for _, path in files:
            t = pq.read_table(path)
            cols = t.column_names
            for row in t.to_pylist():
                self.held[int(row["attempt_index"])] = int(row["episode_index"])
                self.n_frames = max(self.n_frames, int(row["dataset_to_index"]))
                self._aggregate(stats_from_row(row, cols))
            self.n_episodes += t.num_rows
        if sorted(self.held.values()) != list(range(self.n_episodes)):
            raise ValueError(f"{self.folder / 'meta' / 'episodes'}: episode_index is not 0..{self.n_episodes - 1}")
        self.next_part = files[-1][0][0] * CHUNKS_SIZE + files[-1][0][1] + 1 if files else 0
        self.features = self.info["features"] if self.info else None
        self.dataset_fps = int(self.info["fps"]) if self.info else None

    def _aggregate(self, stats: dict) -> None:
        self.stats = stats if self.stats is None else aggregate_stats([self.stats, stats])

    def plan(self) -> dict:
        chunk, file = _part_of(self.next_part)
        return {"chunk": chunk, "file": file}

    def rollback(self, plan: dict | None) -> None:
        """Remove the files of an unfinished commit and rebuild the index files from what remains."""
        if plan:
            names = dict(chunk_index=plan["chunk"], file_index=plan["file"])
            remove(self.folder / DATA_PATH.format(**names))
            remove(self.folder / EPISODES_PATH.format(**names))
            for d in (self.folder / "videos").glob("*") if (self.folder / "videos").is_dir() else ():
                remove(self.folder / VIDEO_PATH.format(video_key=d.name, **names))
        self._load()
        if self.info is not None:
            self.write_index()

    # ------------------------------------------------------------------ episodes
    def add(self, ep: RecordedEpisode) -> int | None:
        if ep.index in self.held:
            return None
        fps = self._check_fps(ep)
        state, state_names = ep.state_vector()
        action, action_names = ep.action_vector()
        features = self._episode_features(ep, fps, state_names, action_names)
        if self.features is None:
            self.features, self.dataset_fps = features, fps
        else:
            self._check_features(ep, features)
        if self._part is None:
            self._open_part()
        k, start, n = self.n_episodes, self.n_frames, ep.length
        task = (self.tasks or {}).get(ep.task, ep.task)
        task_index = self.task_index.setdefault(task, len(self.task_index))
        columns = {
            "observation.state": state,
            "action": action,
            "timestamp": (np.arange(n) / fps).astype(np.float32),
            "frame_index": np.arange(n, dtype=np.int64),
            "episode_index": np.full(n, k, np.int64),
            "index": np.arange(start, start + n, dtype=np.int64),
            "task_index": np.full(n, task_index, np.int64),
        }
        part = self._part
        part["data_writer"].write_table(_frames_table(columns, part["schema"]))
        row = {
            "episode_index": k,
            "tasks": [task],
            "length": n,
            "data/chunk_index": part["chunk"],
            "data/file_index": part["file"],
            "dataset_from_index": start,
            "dataset_to_index": start + n,
        }
        stats = {key: numeric_stats(columns[key]) for key in columns}
        for cam, frames in ep.images.items():
            key = f"observation.images.{cam}"
            video = part["videos"][key]
            first = video.frames
            video.add(frames)
            row.update(
                {
                    f"videos/{key}/chunk_index": part["chunk"],
                    f"videos/{key}/file_index": part["file"],
                    f"videos/{key}/from_timestamp": first / fps,
                    f"videos/{key}/to_timestamp": video.frames / fps,
                }
            )
            stats[key] = image_stats(frames)
        row.update({"meta/episodes/chunk_index": part["chunk"], "meta/episodes/file_index": part["file"]})
        for key, s in stats.items():
            for name, value in s.items():
                row[f"stats/{key}/{name}"] = value.tolist()
        row.update(
            {
                "attempt_index": int(ep.index),
                "seed": int(ep.seed),
                "source": str(ep.source),
                "success": bool(ep.success),
                "failure_reason": ep.failure_reason,
                "metrics": json.dumps({k_: float(v) for k_, v in ep.metrics.items()}, sort_keys=True),
            }
        )
        part["rows"].append(row)
        self._aggregate(stats)
        self.held[int(ep.index)] = k
        self.n_episodes += 1
        self.n_frames += n
        return k

    def _check_fps(self, ep: RecordedEpisode) -> int:
        fps = self.dataset_fps if self.dataset_fps is not None else (self.fps if self.fps is not None else ep.fps)
        if abs(fps - round(fps)) > 1e-9 or round(fps) <= 0:
            raise ValueError(f"fps: LeRobot needs a whole number of frames per second, got {fps}")
        fps = int(round(fps))
        if abs(ep.fps - fps) > 1e-9:
            raise ValueError(
                f"episode {ep.index}: fps {ep.fps} differs from the dataset's {fps} "
                f"({self.folder / 'meta' / 'info.json'})"
            )
        # LeRobot's timestamps are frame_index / fps (its readers check the steps within tolerance_s =
        # 1e-4 s); they are written so, and the recorded times must be those frames: from the first
        # frame's time, each within half a frame of k / fps (the recorded times stay in robomimic and MCAP)
        t = np.asarray(ep.timestamps, np.float64)
        drift = np.abs(t - t[0] - np.arange(ep.length) / fps) if t.size else t
        if drift.size and drift.max() > 0.5 / fps:
            raise ValueError(
                f"episode {ep.index}: timestamps are not one frame every 1/fps (off by up to "
                f"{drift.max():.3g} s at {fps} Hz)"
            )
        return fps

    def _episode_features(self, ep, fps, state_names, action_names) -> dict:
        feats = {
            "observation.state": {"dtype": "float32", "shape": [len(state_names)], "names": state_names},
            "action": {"dtype": "float32", "shape": [len(action_names)], "names": action_names},
        }
        for cam, frames in ep.images.items():
            h, w = frames.shape[1:3]
            if h % 2 or w % 2:
                raise ValueError(
                    f"episode {ep.index}: images[{cam!r}] is {w}x{h}; {VIDEO_PIX_FMT} video needs "
                    "an even width and height"
                )
            feats[f"observation.images.{cam}"] = {
                "dtype": "video",
                "shape": [int(h), int(w), 3],
                "names": ["height", "width", "channels"],
            }
        for key in DEFAULT_FEATURES:
            feats[key] = {"dtype": "float32" if key == "timestamp" else "int64", "shape": [1], "names": None}
        return feats

    def _check_features(self, ep, features) -> None:
        for key in set(features) | set(self.features):
            a, b = features.get(key), self.features.get(key)
            if a is None or b is None or a["shape"] != list(b["shape"]) or a["names"] != b["names"]:
                raise ValueError(
                    f"episode {ep.index}: feature {key!r} differs from the dataset's "
                    f"({self.folder / 'meta' / 'info.json'}): {a and a['shape']} vs {b and b['shape']}"
                )

    # ------------------------------------------------------------------ parts
    def _open_part(self) -> None:
        # heavy, imported on first use: pyarrow
        import pyarrow.parquet as pq

        chunk, file = _part_of(self.next_part)
        names = dict(chunk_index=chunk, file_index=file)
        schema = _frames_schema(self.features)
        data = PartFile(self.guard, self.folder / DATA_PATH.format(**names), suffix=".parquet")
        part = {"chunk": chunk, "file": file, "schema": schema, "data": data, "rows": [], "videos": {}}
        self._part = part
        part["data_writer"] = pq.ParquetWriter(data.tmp, schema, compression="snappy", use_dictionary=True)
        codec = video_codec_available(self.video_codec)
        for key, ft in self.features.items():
            if ft["dtype"] == "video":
                path = self.folder / VIDEO_PATH.format(video_key=key, **names)
                part["videos"][key] = _VideoPart(
                    PartFile(self.guard, path, suffix=".mp4"), codec, self.dataset_fps, ft["shape"][1], ft["shape"][0]
                )

    def finish_parts(self) -> None:
        """Close the open commit's files and rename them: videos, data, then the episodes file."""
        # heavy, imported on first use: pyarrow
        import pyarrow.parquet as pq

        part = self._part
        if part is None:
            return
        part["data_writer"].close()
        for video in part["videos"].values():
            video.close()
        episodes = PartFile(
            self.guard,
            self.folder / EPISODES_PATH.format(chunk_index=part["chunk"], file_index=part["file"]),
            suffix=".parquet",
        )
        try:
            pq.write_table(_episodes_table(part["rows"]), episodes.tmp, compression="snappy")
        except BaseException:
            episodes.abort()
            raise
        for key, video in part["videos"].items():
            video.file.finish()
            if "info" not in self.features[key]:
                self.features[key]["info"] = _probe_video(video.file.path, video.codec)
        part["data"].finish()
        episodes.finish()
        self._part = None
        self.next_part += 1

    def write_index(self) -> None:
        """Replace meta/tasks.parquet, meta/stats.json and meta/info.json (each atomically; info.json last)."""
        # heavy, imported on first use: pyarrow
        import pyarrow as pa
        import pyarrow.parquet as pq

        if self.features is None:
            return
        for key, ft in self.features.items():
            if ft["dtype"] == "video" and "info" not in ft:
                path = self.folder / VIDEO_PATH.format(video_key=key, chunk_index=0, file_index=0)
                ft["info"] = _probe_video(path, video_codec_available(self.video_codec))
        tasks = sorted(self.task_index.items(), key=lambda kv: kv[1])
        table = pa.table(
            {
                "task_index": pa.array([i for _, i in tasks], pa.int64()),
                "task": pa.array([t for t, _ in tasks], pa.string()),
            }
        )
        table = table.replace_schema_metadata({b"pandas": json.dumps(_PANDAS_TASKS_METADATA).encode()})
        path = self.folder / TASKS_PATH
        path.parent.mkdir(parents=True, exist_ok=True)
        with self.guard.file(path, suffix=".parquet") as tmp:
            pq.write_table(table, tmp)
        write_json(self.guard, self.folder / "meta" / "stats.json", jsonable_stats(self.stats or {}))
        info = {
            "codebase_version": CODEBASE_VERSION,
            "robot_type": self.robot_type,
            "total_episodes": self.n_episodes,
            "total_frames": self.n_frames,
            "total_tasks": len(self.task_index),
            "chunks_size": CHUNKS_SIZE,
            "data_files_size_in_mb": DATA_FILES_SIZE_IN_MB,
            "video_files_size_in_mb": VIDEO_FILES_SIZE_IN_MB,
            "fps": self.dataset_fps,
            "splits": {"train": f"0:{self.n_episodes}"},
            "data_path": DATA_PATH,
            "video_path": VIDEO_PATH if any(f["dtype"] == "video" for f in self.features.values()) else None,
            "features": self.features,
        }
        write_json(self.guard, self.folder / "meta" / "info.json", info)
        self.info = info

    def abort(self) -> None:
        part, self._part = self._part, None
        if part is None:
            return
        try:
            part["data_writer"].close()
        except Exception:
            pass
        part["data"].abort()
        for video in part["videos"].values():
            video.abort()


# pandas' own metadata for a DataFrame indexed by "task" with one column "task_index", so that
# pd.read_parquet(meta/tasks.parquet) gives LeRobot's tasks table (index "task")
_PANDAS_TASKS_METADATA = {
    "index_columns": ["task"],
    "column_indexes": [
        {
            "name": None,
            "field_name": None,
            "pandas_type": "unicode",
            "numpy_type": "object",
            "metadata": {"encoding": "UTF-8"},
        }
    ],
    "columns": [
        {
            "name": "task_index",
            "field_name": "task_index",
            "pandas_type": "int64",
            "numpy_type": "int64",
            "metadata": None,
        },
        {"name": "task", "field_name": "task", "pandas_type": "unicode", "numpy_type": "object", "metadata": None},
    ],
    "creator": {"library": "pyarrow", "version": "15.0.0"},
    "pandas_version": "2.2.0",
}


class _VideoPart:
    """One mp4 file of a commit: the episodes' frames one after the other at 1/fps (PyAV)."""

    def __init__(self, file: PartFile, codec: str, fps: int, width: int, height: int):
        # heavy, imported on first use: PyAV
        import av

        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its configuration to stderr unless told not to
        self.file, self.codec, self.frames = file, codec, 0
        options = {"g": str(VIDEO_G), "crf": str(VIDEO_CRF)}
        if codec == "libsvtav1":
            options["preset"] = str(SVTAV1_PRESET)
        self.container = av.open(str(file.tmp), mode="w", format="mp4")
        self.stream = self.container.add_stream(codec, rate=fps, options=options)
        self.stream.width, self.stream.height, self.stream.pix_fmt = width, height, VIDEO_PIX_FMT
        self.stream.codec_context.time_base = Fraction(1, fps)

    def add(self, frames: np.ndarray) -> None:
        # heavy, imported on first use: PyAV
        import av

        for img in frames:
            frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
            frame.pts = self.frames
            self.frames += 1
            for packet in self.stream.encode(frame):
                self.container.mux(packet)

    def close(self) -> None:
        for packet in self.stream.encode(None):
            self.container.mux(packet)
        self.container.close()

    def abort(self) -> None:
        try:
            self.container.close()
        except Exception:
            pass
        self.file.abort()


def _probe_video(path: Path, codec: str) -> dict:
    """The ``video.*`` info of a written file, as LeRobot's ``get_video_info`` probes it, plus the encoder's."""
    # heavy, imported on first use: PyAV
    import av

    with av.open(str(path), "r") as f:
        s = f.streams.video[0]
        info = {
            "video.height": s.height,
            "video.width": s.width,
            "video.codec": s.codec_context.codec.canonical_name,
            "video.pix_fmt": s.codec_context.pix_fmt,
            "video.fps": int(s.base_rate),
            "video.channels": 3,
            "has_audio": False,
        }
    info.update(
        {
            "video.g": VIDEO_G,
            "video.crf": VIDEO_CRF,
            "video.preset": SVTAV1_PRESET if codec == "libsvtav1" else None,
            "video.fast_decode": 0,
            "video.extra_options": {},
            "video.video_backend": "pyav",
            "video.encoder": codec,
            "is_depth_map": False,
        }
    )
    return info


# ---------------------------------------------------------------------- tables
def _frames_schema(features: dict):
    # heavy, imported on first use: pyarrow
    import pyarrow as pa

    fields = []
    for key, ft in features.items():
        if ft["dtype"] == "video":
            continue
        t = pa.float32() if ft["dtype"] == "float32" else pa.int64()
        fields.append(pa.field(key, pa.list_(t, ft["shape"][0]) if key in ("observation.state", "action") else t))
    hf = {
        key: (
            {"feature": {"dtype": ft["dtype"], "_type": "Value"}, "length": ft["shape"][0], "_type": "Sequence"}
            if key in ("observation.state", "action")
            else {"dtype": ft["dtype"], "_type": "Value"}
        )
        for key, ft in features.items()
        if ft["dtype"] != "video"
    }
    # the Hugging Face datasets features, which datasets.load_dataset("parquet") reads back
    return pa.schema(fields, metadata={b"huggingface": json.dumps({"info": {"features": hf}}).encode()})


def _frames_table(columns: dict, schema):
    # heavy, imported on first use: pyarrow
    import pyarrow as pa

    arrays = []
    for f in schema:
        a = np.asarray(columns[f.name])
        if pa.types.is_fixed_size_list(f.type):
            arrays.append(
                pa.FixedSizeListArray.from_arrays(pa.array(a.reshape(-1), f.type.value_type), f.type.list_size)
            )
        else:
            arrays.append(pa.array(a, f.type))
    return pa.Table.from_arrays(arrays, schema=schema)


def _episodes_table(rows: list[dict]):
    # heavy, imported on first use: pyarrow
    import pyarrow as pa

    types = {}
    for key, value in rows[0].items():
        if key == "tasks":
            types[key] = pa.list_(pa.string())
        elif key in ("source", "failure_reason", "metrics"):
            types[key] = pa.string()
        elif key == "success":
            types[key] = pa.bool_()
        elif key.endswith("timestamp"):
            types[key] = pa.float64()
        elif key.startswith("stats/"):
            t = pa.int64() if key.endswith("/count") else pa.float64()
            for _ in range(np.ndim(value)):
                t = pa.list_(t)
            types[key] = t
        else:
            types[key] = pa.int64()
    return pa.table({key: pa.array([r[key] for r in rows], t) for key, t in types.items()})
