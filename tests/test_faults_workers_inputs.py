"""Faults around a batch's inputs and its server: recordings still being written (an MCAP without its footer,
a rosbag2 folder without its metadata.yaml), a file that changes while it is read, and a Prefect server that
stops mid-run. Each test checks the files on disk afterwards."""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from _faults_workers_common import check_disk, env, kill_group, manifest_pairs, pt, slow_dataset, start, wait_for
from _flows_common import demo_episode, write_dataset

from ptcore.episodes import write_episode
from ptcore.pipeline import read_summary
from ptcore.pipeline.batch import plan_batch, plan_pairs, recording_state


def _cut(path: Path, keep: float = 0.6) -> bytes:
    """Leave the first ``keep`` of a file (a recorder that has not written its footer yet); returns the whole."""
    whole = path.read_bytes()
    path.write_bytes(whole[: int(len(whole) * keep)])
    return whole


def _age(path: Path, seconds: float) -> None:
    t = time.time() - seconds
    for p in [path, *(path.rglob("*") if path.is_dir() else [])]:
        os.utime(p, (t, t))


def test_recordings_still_being_written_are_left_for_the_next_run_and_truncated_ones_are_named(tmp_path):
    demo, scenes = write_dataset(tmp_path, 4)
    folder = demo.parent
    writing = _cut(scenes[1])  # being written: no footer, changed just now
    _cut(scenes[2])  # truncated: no footer, quiet for an hour
    _age(scenes[2], 3600)
    bag = folder / "rec_0001"  # a rosbag2 recorder's folder before its metadata.yaml
    write_episode(bag, demo_episode(), format="ros2")
    metadata = (bag / "metadata.yaml").read_bytes()
    (bag / "metadata.yaml").unlink()
    (bag / "rec_0001.mcap").rename(bag / "rec_0001_0.mcap")  # as `ros2 bag record` names its split files

    plan = plan_batch([folder])
    assert [s.name for _, s in plan.pairs] == ["scene_0.mcap", "scene_3.mcap"]
    assert sorted(p.name for p in plan.incomplete) == ["rec_0001_0.mcap", "scene_1.mcap"]
    assert [(p.name, "truncated" in e or "corrupt" in e) for p, e in plan.unreadable] == [("scene_2.mcap", True)]
    assert recording_state(scenes[1]) == "incomplete" and recording_state(scenes[2]) == "truncated"
    pairs, skipped = plan_pairs([folder])  # the old view: every file not paired is named with its reason
    assert {p.name for p, _ in skipped} == {"rec_0001_0.mcap", "scene_1.mcap", "scene_2.mcap"}

    scenes[1].write_bytes(writing)  # the recorders finish
    (bag / "rec_0001_0.mcap").rename(bag / "rec_0001.mcap")
    (bag / "metadata.yaml").write_bytes(metadata)
    plan = plan_batch([folder])
    assert sorted({s.name for _, s in plan.pairs}) == ["scene_0.mcap", "scene_1.mcap", "scene_3.mcap"]
    assert len(plan.pairs) == 6 and plan.incomplete == [] and recording_state(bag) == "complete"
    assert {d.name for d, _ in plan.pairs} == {"demonstration.mcap", "rec_0001"}


def test_a_batch_skips_a_scene_being_written_and_takes_it_up_once_complete(prefect_server, tmp_path):
    from flows.batch import batch

    demo, scenes = write_dataset(tmp_path / "data", 3)
    whole = _cut(scenes[2])
    out, cache = tmp_path / "out", tmp_path / "cache"
    first = batch(
        [str(demo.parent)], None, str(out), {"keypoints": "given"}, str(cache), None, workers=1, progress=False
    )
    assert first["failed"] == [] and first["incomplete"] == [str(scenes[2].resolve())]
    assert [r["pair"] for r in read_summary(out / "summary.csv")] == ["synthetic/scene_0", "synthetic/scene_1"]
    assert not (out / "synthetic" / "scene_2.mcap").exists()

    scenes[2].write_bytes(whole)
    second = batch(
        [str(demo.parent)], None, str(out), {"keypoints": "given"}, str(cache), None, workers=1, progress=False
    )
    assert second["failed"] == [] and second["incomplete"] == [] and second["kept"] == 2
    rows = check_disk(out, cache, 3)
    assert [r["status"] for r in rows] == ["ok"] * 3


def test_a_scene_that_changes_while_it_is_read_is_reported_and_its_output_not_left(tmp_path, monkeypatch):
    import flows.core as core

    demo, scenes = write_dataset(tmp_path / "data", 1)
    output = tmp_path / "out" / "synthetic" / "scene_0.mcap"
    real = core.pipeline.run_pair

    def run_pair_while_a_recorder_appends(*args, **kwargs):
        row = real(*args, **kwargs)
        with open(scenes[0], "ab") as f:  # the recorder wrote more while the pair read it
            f.write(b"\0" * 16)
        return row

    monkeypatch.setattr(core.pipeline, "run_pair", run_pair_while_a_recorder_appends)
    with pytest.raises(core.InputChangedError, match=rf"^{scenes[0]}: changed while it was read"):
        core.generalize_pair.fn(str(demo), str(scenes[0]), str(output), {"keypoints": "given"}, None)
    assert not output.exists() and list(output.parent.iterdir()) == []


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_a_prefect_server_stopped_mid_batch_leaves_a_summary_of_what_was_written_and_a_rerun_finishes(
    prefect_server, tmp_path
):
    port = _free_port()
    url = f"http://127.0.0.1:{port}/api"
    server = subprocess.Popen(
        [sys.executable, "-m", "prefect", "server", "start", "--host", "127.0.0.1", "--port", str(port)],
        env=env(PREFECT_HOME=str(tmp_path / "home"), PREFECT_API_URL=None),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    data, out, cache, log = tmp_path / "data" / "synthetic", tmp_path / "out", tmp_path / "cache", tmp_path / "log"
    n = 10
    slow_dataset(data, n, n_kp=500)  # pairs slow enough that some are not made when the loss is noticed
    cmd = pt("batch", data.parent, "-o", out, "--cache", cache, "--keypoints", "given", "--no-rerun", "--workers", "1")
    try:
        import urllib.request

        def up() -> bool:
            try:
                with urllib.request.urlopen(f"{url}/health", timeout=2):
                    return True
            except OSError:
                return False

        wait_for(up, server, 180, "the Prefect server")
        proc = start(cmd, env(PREFECT_API_URL=url), log)
        try:
            wait_for(lambda: len(manifest_pairs(out)) >= 2, proc, 300, "two completed pairs", log)
            kill_group(server)
            t0 = time.monotonic()
            rc = proc.wait(timeout=180)  # seconds, not Prefect's minutes of retries
            stopped_after = time.monotonic() - t0
        finally:
            if proc.poll() is None:
                kill_group(proc)
    finally:
        kill_group(server)
    text = log.read_text()
    assert rc == 1, text[-3000:]
    lines = [line for line in text.splitlines() if line.startswith("pt batch: error: ")]
    assert len(lines) == 1 and f"the Prefect server at {url} stopped answering: " in lines[0], text[-3000:]
    rows = check_disk(out, cache, n, allow_temps=True)  # the workers were ended mid-pair
    ok = [r for r in rows if r["status"] == "ok"]
    assert len(ok) >= 2 and f"{len(ok)} of {n} pair(s) written ({out / 'summary.csv'})" in lines[0]
    assert all(Path(r["output"]).is_file() for r in ok)
    assert all("not run: the Prefect server stopped answering" in r["error"] for r in rows if r["status"] != "ok")
    assert stopped_after < 120

    again = subprocess.run(cmd, env=env(PREFECT_API_URL=prefect_server), capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    rows = check_disk(out, cache, n)
    assert all(r["status"] == "ok" for r in rows)
    assert sum("kept" in r.get("notes", "") for r in rows) == len(ok)


def test_serve_passes_the_lock_and_settle_options_to_each_scheduled_run(tmp_path):
    from flows.serve import build_deployment

    dep = build_deployment(tmp_path, "* * * * *", out_dir=tmp_path / "out", cache_dir=str(tmp_path / "c"), settle=30.0)
    assert dep.parameters["settle"] == 30.0 and dep.parameters["lock_timeout"] == 0.0
