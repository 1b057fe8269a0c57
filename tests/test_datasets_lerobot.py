"""LeRobot v3.0 writer: a 3-episode dataset read back with pyarrow and PyAV, as LeRobot's readers see it."""

from __future__ import annotations

import json

import numpy as np
import pytest

pa = pytest.importorskip("pyarrow")
pq = pytest.importorskip("pyarrow.parquet")
av = pytest.importorskip("av")

from ptcore.datasets import existing_episodes, open_writers  # noqa: E402
from ptcore.datasets.synthetic import synthetic_episode  # noqa: E402

LENGTHS = (12, 7, 9)


def _write(root, episodes, **kw):
    with open_writers(root, formats=("lerobot",), **kw) as w:
        return [w.add_episode(ep) for ep in episodes]


def _decode(path):
    with av.open(str(path)) as f:
        s = f.streams.video[0]
        return [(float(fr.pts * s.time_base), fr.to_ndarray(format="rgb24")) for fr in f.decode(s)]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    eps = [synthetic_episode(i, seed=100 + i, length=n) for i, n in enumerate(LENGTHS)]
    ks = _write(root, eps, tasks={"synthetic": "put the box on the shelf"})
    return root / "lerobot", eps, ks


def test_info_json(dataset):
    lr, eps, ks = dataset
    assert ks == [0, 1, 2]
    info = json.loads((lr / "meta/info.json").read_text())
    assert info["codebase_version"] == "v3.0"
    assert info["fps"] == 20 and isinstance(info["fps"], int)
    assert info["total_episodes"] == 3 and info["total_frames"] == sum(LENGTHS) and info["total_tasks"] == 1
    assert info["chunks_size"] == 1000 and info["splits"] == {"train": "0:3"}
    assert info["data_path"] == "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
    assert info["video_path"] == "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
    f = info["features"]
    state, names = eps[0].state_vector()
    assert f["observation.state"] == {"dtype": "float32", "shape": [state.shape[1]], "names": names}
    assert f["action"]["shape"] == [eps[0].action_vector()[0].shape[1]]
    for key in ("timestamp", "frame_index", "episode_index", "index", "task_index"):
        assert f[key] == {"dtype": "float32" if key == "timestamp" else "int64", "shape": [1], "names": None}
    cam = f["observation.images.scene"]
    assert cam["dtype"] == "video" and cam["shape"] == [32, 48, 3] and cam["names"] == ["height", "width", "channels"]
    assert cam["info"]["video.codec"] in ("av1", "h264") and cam["info"]["video.pix_fmt"] == "yuv420p"
    assert cam["info"]["video.fps"] == 20 and (cam["info"]["video.height"], cam["info"]["video.width"]) == (32, 48)


def test_frames_parquet(dataset):
    lr, eps, _ = dataset
    t = pq.read_table(lr / "data/chunk-000/file-000.parquet")
    d = eps[0].state_vector()[0].shape[1]
    st = t.schema.field("observation.state").type
    assert pa.types.is_fixed_size_list(st) and st.value_type == pa.float32() and st.list_size == d
    assert t.schema.field("timestamp").type == pa.float32()
    for key in ("frame_index", "episode_index", "index", "task_index"):
        assert t.schema.field(key).type == pa.int64()
    assert t.num_rows == sum(LENGTHS)
    assert t.column("index").to_pylist() == list(range(sum(LENGTHS)))
    ep_index = np.asarray(t.column("episode_index"))
    assert ep_index.tolist() == sum(([k] * n for k, n in enumerate(LENGTHS)), [])
    state = np.asarray(t.column("observation.state").combine_chunks().flatten()).reshape(-1, d)
    action = np.asarray(t.column("action").combine_chunks().flatten()).reshape(t.num_rows, -1)
    for k, ep in enumerate(eps):
        rows = ep_index == k
        np.testing.assert_array_equal(state[rows], ep.state_vector()[0])
        np.testing.assert_array_equal(action[rows], ep.action_vector()[0])
        np.testing.assert_allclose(np.asarray(t.column("timestamp"))[rows], np.arange(ep.length) / 20, atol=1e-6)
        assert np.asarray(t.column("frame_index"))[rows].tolist() == list(range(ep.length))
    assert set(t.column("task_index").to_pylist()) == {0}
    tasks = pq.read_table(lr / "meta/tasks.parquet")
    assert tasks.column("task").to_pylist() == ["put the box on the shelf"]
    assert tasks.column("task_index").to_pylist() == [0]
    assert json.loads(tasks.schema.metadata[b"pandas"])["index_columns"] == ["task"]


def test_episodes_parquet_and_videos(dataset):
    lr, eps, _ = dataset
    m = pq.read_table(lr / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [r["episode_index"] for r in m] == [0, 1, 2]
    assert [r["length"] for r in m] == list(LENGTHS)
    assert [r["tasks"] for r in m] == [["put the box on the shelf"]] * 3
    assert [r["attempt_index"] for r in m] == [0, 1, 2] and [r["seed"] for r in m] == [100, 101, 102]
    ends = np.cumsum(LENGTHS).tolist()
    assert [r["dataset_from_index"] for r in m] == [0] + ends[:2] and [r["dataset_to_index"] for r in m] == ends
    for cam in ("scene", "hand"):
        key = f"observation.images.{cam}"
        frames = _decode(lr / f"videos/{key}/chunk-000/file-000.mp4")
        assert len(frames) == sum(LENGTHS)
        for r, ep in zip(m, eps, strict=False):
            assert (r[f"videos/{key}/chunk_index"], r[f"videos/{key}/file_index"]) == (0, 0)
            assert r[f"videos/{key}/to_timestamp"] - r[f"videos/{key}/from_timestamp"] == pytest.approx(ep.length / 20)
            # the frame LeRobot decodes for an episode's frame 0: at from_timestamp (tolerance_s 1e-4)
            ts, img = next((ts, img) for ts, img in frames if abs(ts - r[f"videos/{key}/from_timestamp"]) < 1e-4)
            # within the codec's loss (yuv420p, crf 30: about 5 levels on these images), and far from
            # the other episodes' first frames (about 50 levels)
            err = np.abs(img.astype(float) - ep.images[cam][0])
            assert err.mean() < 8, err.mean()
            for other in eps:
                if other is not ep:
                    assert np.abs(img.astype(float) - other.images[cam][0]).mean() > 25


def test_stats_json(dataset):
    lr, eps, _ = dataset
    stats = json.loads((lr / "meta/stats.json").read_text())
    state = np.concatenate([ep.state_vector()[0] for ep in eps]).astype(np.float64)
    s = stats["observation.state"]
    np.testing.assert_allclose(s["mean"], state.mean(0), rtol=1e-6)
    np.testing.assert_allclose(s["std"], state.std(0), rtol=1e-5, atol=1e-7)
    np.testing.assert_allclose(s["min"], state.min(0), rtol=1e-6)
    np.testing.assert_allclose(s["max"], state.max(0), rtol=1e-6)
    assert s["count"] == [sum(LENGTHS)]
    assert set(s) >= {"min", "max", "mean", "std", "count", "q01", "q10", "q50", "q90", "q99"}
    img = stats["observation.images.scene"]
    assert np.asarray(img["mean"]).shape == (3, 1, 1)
    assert img["count"] == [sum(LENGTHS)]  # all frames are sampled below 100 a episode
    pixels = np.concatenate([ep.images["scene"] for ep in eps]).reshape(-1, 3) / 255.0
    # from the frames given to the writer (LeRobot computes them from the frames before encoding)
    np.testing.assert_allclose(np.asarray(img["mean"]).ravel(), pixels.mean(0), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(img["std"]).ravel(), pixels.std(0), rtol=1e-9)
    np.testing.assert_allclose(np.asarray(img["max"]).ravel(), pixels.max(0))
    assert stats["index"]["max"] == [sum(LENGTHS) - 1]


def test_existing_and_append(tmp_path):
    _write(tmp_path, [synthetic_episode(i, length=5) for i in range(2)])
    assert [(e.index, e.dataset_index) for e in existing_episodes(tmp_path, formats=("lerobot",))] == [(0, 0), (1, 1)]
    # a second run appends; an episode the dataset holds already is not added again
    ks = _write(tmp_path, [synthetic_episode(1, length=5), synthetic_episode(7, seed=70, length=6)])
    assert ks == [-1, 2]
    lr = tmp_path / "lerobot"
    info = json.loads((lr / "meta/info.json").read_text())
    assert info["total_episodes"] == 3 and info["total_frames"] == 16
    assert sorted(p.name for p in (lr / "data/chunk-000").iterdir()) == ["file-000.parquet", "file-001.parquet"]
    t = pa.concat_tables([pq.read_table(p) for p in sorted((lr / "data").rglob("*.parquet"))])
    assert t.column("index").to_pylist() == list(range(16))
    m = pa.concat_tables([pq.read_table(p) for p in sorted((lr / "meta/episodes").rglob("*.parquet"))])
    assert m.column("episode_index").to_pylist() == [0, 1, 2] and m.column("attempt_index").to_pylist() == [0, 1, 7]
    assert m.column("dataset_from_index").to_pylist() == [0, 5, 10]
    assert m.column("videos/observation.images.scene/file_index").to_pylist() == [0, 0, 1]
    assert m.column("videos/observation.images.scene/from_timestamp").to_pylist() == [0.0, 0.25, 0.0]


def test_failures_in_their_own_dataset(tmp_path):
    ks = _write(
        tmp_path,
        [synthetic_episode(0, length=5), synthetic_episode(1, length=6, success=False), synthetic_episode(2, length=4)],
    )
    assert ks == [0, 0, 1]
    ok = json.loads((tmp_path / "lerobot/meta/info.json").read_text())
    bad = json.loads((tmp_path / "failed/lerobot/meta/info.json").read_text())
    assert (ok["total_episodes"], ok["total_frames"], bad["total_episodes"], bad["total_frames"]) == (2, 9, 1, 6)
    m = pq.read_table(tmp_path / "failed/lerobot/meta/episodes/chunk-000/file-000.parquet").to_pylist()
    assert [(r["attempt_index"], r["success"], r["failure_reason"]) for r in m] == [(1, False, "object_dropped")]
    assert json.loads(m[0]["metrics"]) == {"position_error": 0.001, "success": 0.0}
    done = existing_episodes(tmp_path, formats=("lerobot",))
    assert [(e.index, e.success, e.dataset_index) for e in done] == [(0, True, 0), (2, True, 1), (1, False, 0)]


def test_bad_episode_is_refused(tmp_path):
    ep = synthetic_episode(0, size=(31, 48))
    with pytest.raises(ValueError, match="even width and height"):
        _write(tmp_path, [ep])
    ep = synthetic_episode(0)
    ep.timestamps = ep.timestamps * 1.1  # 10 % slower than 20 Hz: 2.75 frames behind at the end
    with pytest.raises(ValueError, match="timestamps"):
        _write(tmp_path / "b", [ep])
    # before any episode: the options LeRobot cannot take
    with pytest.raises(ValueError, match="fps"):
        open_writers(tmp_path / "c", fps=12.5)
    with pytest.raises(ValueError, match="image_size"):
        open_writers(tmp_path / "c", image_size=85)
    with pytest.raises(ValueError, match="video_codec"):
        open_writers(tmp_path / "c", video_codec="no-such-codec")
    open_writers(tmp_path / "c", formats=("robomimic",), fps=12.5, image_size=85).close()


def test_recorded_times_may_start_late(tmp_path):
    ep = synthetic_episode(0, length=6)
    ep.timestamps = ep.timestamps + 0.01 + 1e-3 * np.sin(np.arange(6))  # a replay that records from t = 10 ms
    _write(tmp_path, [ep])
    t = pq.read_table(tmp_path / "lerobot/data/chunk-000/file-000.parquet").column("timestamp").to_pylist()
    np.testing.assert_allclose(t, np.arange(6) / 20, atol=1e-7)


@pytest.mark.parametrize("shape", [(240, 20, 24, 3), (3, 4, 5, 3), (12, 320, 160, 3)])
def test_image_stats_from_histograms_equal_the_pixels(shape):
    from ptcore.datasets.lerobot_stats import _image_stats_sorted, image_stats, sample_indices

    rng = np.random.default_rng(shape[0])
    frames = rng.integers(0, 256, shape, dtype=np.uint8)
    frames[..., 1] = frames[..., 1] // 5 + 100  # a narrow channel
    frames[..., 2] = 7  # a constant one
    got = image_stats(frames)
    sampled = frames[sample_indices(len(frames))]
    if max(shape[1:3]) >= 300:  # LeRobot's downsampling of large frames
        sampled = sampled[:, ::2, ::2]
    want = _image_stats_sorted(sampled)  # np.quantile / mean / std over every sampled pixel
    assert got.keys() == want.keys()
    for key in want:
        # the values are k/255: only the summation order of the mean and std and the lerp rounding differ (the
        # constant channel: std exactly 0 from the histogram, ~2e-14 from the rounded mean of the pixels)
        np.testing.assert_allclose(got[key], want[key], rtol=1e-12, atol=1e-12, err_msg=key)
    assert got["min"][2, 0, 0] == got["max"][2, 0, 0] == 7 / 255
