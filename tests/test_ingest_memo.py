"""The in-process ingest memo (a long-running `pt serve` worker, a notebook calling run_pair) notices
a demonstration rewritten with the same size and its mtime restored (os.utime, rsync -t, a restore)."""

from __future__ import annotations

import os
import time
from pathlib import Path

from ptcore import pipeline
from ptcore.episodes import read_episode, write_episode
from ptcore.pipeline import runner

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "reshelving"


def _demo(path: Path, tag_size: float) -> None:
    ep = read_episode(DATA / "demonstration.mcap")
    ep.metadata["tag_size"] = tag_size  # the printed tag size: it scales every tag keypoint of the demo
    ep.path = None
    write_episode(path, ep, overwrite=True)


def _ingests(monkeypatch) -> list:
    calls = []
    real = runner.ingest
    monkeypatch.setattr(runner, "ingest", lambda *a, **k: calls.append(a[0]) or real(*a, **k))
    return calls


def test_memo_notices_same_size_rewrite_with_restored_mtime(tmp_path, monkeypatch):
    demo, scene = tmp_path / "demonstration.mcap", DATA / "scene_0.mcap"
    _demo(demo, 0.04)
    st0 = demo.stat()
    time.sleep(runner.SETTLE_NS / 1e9 + 0.1)  # a file that has settled is memoised
    cfg = pipeline.PipelineConfig().to_json()
    cache = tmp_path / "cache"
    runner._INGEST_MEMO.clear()
    calls = _ingests(monkeypatch)
    first = pipeline.run_pair(demo, scene, None, cfg, cache)
    assert pipeline.run_pair(demo, scene, None, cfg, cache)["cache_hit"] is True  # the memo and the cache serve it
    assert calls == [demo]  # read once: the second pair was served from the memo

    _demo(demo, 0.05)  # other content, the same number of bytes (metadata is stored uncompressed)
    os.utime(demo, ns=(st0.st_atime_ns, st0.st_mtime_ns))
    time.sleep(runner.SETTLE_NS / 1e9 + 0.1)  # settled again: only the fingerprint can tell
    st1 = demo.stat()
    assert (st1.st_size, st1.st_mtime_ns) == (st0.st_size, st0.st_mtime_ns)
    assert demo.read_bytes() != b""  # (the file is complete)

    again = pipeline.run_pair(demo, scene, None, cfg, cache)
    runner._INGEST_MEMO.clear()
    fresh = pipeline.run_pair(demo, scene, None, cfg, cache)  # what a fresh process computes
    assert calls == [demo, demo, demo]  # read again after the rewrite, and by the fresh memo
    assert again["cache_key"] == fresh["cache_key"] != first["cache_key"]
    assert again["cache_hit"] is False  # fitted for the new keypoints, not the old map served
    assert fresh["cache_hit"] is True
    assert {p.name for p in (cache / "maps").iterdir()} and len(list((cache / "maps").iterdir())) == 2


def test_fingerprint_of_a_bag_folder_sees_a_file_inside(tmp_path):
    bag = tmp_path / "bag"
    bag.mkdir()
    f = bag / "bag_0.mcap"
    f.write_bytes(b"a" * 100)
    before = runner.file_fingerprint(bag)
    st = f.stat()
    f.write_bytes(b"b" * 100)
    os.utime(f, ns=(st.st_atime_ns, st.st_mtime_ns))
    os.utime(bag, ns=(bag.stat().st_atime_ns, bag.stat().st_mtime_ns))
    assert runner.file_fingerprint(bag) != before


def test_a_file_changed_a_moment_ago_is_not_memoised(tmp_path, monkeypatch):
    """A rewrite within the file system's timestamp granularity would keep the ctime: a demonstration
    written less than SETTLE_NS ago is read again on each call."""
    demo = tmp_path / "demonstration.mcap"
    _demo(demo, 0.04)
    runner._INGEST_MEMO.clear()
    calls = _ingests(monkeypatch)
    runner.ingest_cached(demo)
    runner.ingest_cached(demo)
    assert calls == [demo, demo] and not [k for k in runner._INGEST_MEMO if k[0] != "lock"]
