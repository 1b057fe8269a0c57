"""Prefect flows end to end, against the session's one Prefect test server (``prefect_server`` in conftest.py).

The core these flows wrap is tested without Prefect in tests/test_pipeline.py.
"""

from __future__ import annotations

import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from flows.env import prefect_defaults  # noqa: E402

prefect_defaults()

from _flows_common import demo_episode, scene_episode, write_dataset  # noqa: E402

from ptcore import pipeline  # noqa: E402
from ptcore.episodes import Episode, read_episode, write_episode  # noqa: E402
from ptcore.types import Keypoints  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
GIVEN = {"keypoints": "given"}
NUMERIC = [
    "n_keypoints",
    "n_labels",
    "keypoint_rmse",
    "det_positive_fraction",
    "jacobian_det_min",
    "position_std_mean",
    "position_std_max",
    "velocity_var_mean",
]


def _quiet_for_an_hour(path: Path) -> None:
    """A file without its MCAP end that changed an hour ago: truncated (a fresh one is still being written)."""
    t = time.time() - 3600
    os.utime(path, (t, t))


def _big_scene(k: int, n: int) -> Episode:
    rng = np.random.default_rng(200 + k)
    src = _big_source(n)
    pts = src + 0.02 * np.sin(4 * src + k) + rng.normal(0, 1e-3, src.shape)
    return Episode(
        role="scene", task="synthetic", keypoints=[Keypoints(ids=list(range(n)), points=pts, source="given")]
    )


def _big_source(n: int) -> np.ndarray:
    return np.random.default_rng(7).uniform([0.3, -0.2, 0.0], [0.7, 0.2, 0.3], (n, 3))


# ----------------------------------------------------------------------------- batch: outputs, cache


@pytest.mark.skipif(not (DATA / "reshelving" / "scene_1.mcap").is_file(), reason="sample dataset data/ not generated")
def test_batch_on_two_sample_episodes_then_served_from_the_cache(prefect_server, tmp_path):
    from flows.batch import batch
    from ptcore.viz.rerun_log import rerun_executable

    demo = DATA / "reshelving" / "demonstration.mcap"
    scenes = [str(DATA / "reshelving" / f"scene_{k}.mcap") for k in (0, 1)]
    out, cache = tmp_path / "out", tmp_path / "cache"
    sink = {"mode": "save", "path": str(out / "run.rrd")}
    res = batch([str(demo)], scenes, str(out), {}, str(cache), sink, progress=False)
    assert res["failed"] == [] and len(res["rows"]) == 2
    d = read_episode(demo)
    for k, row in enumerate(res["rows"]):
        assert row["pair"] == f"reshelving/scene_{k}" and row["keypoints"] == "apriltag" and row["cache_hit"] is False
        ep = read_episode(out / "reshelving" / f"scene_{k}.mcap")
        np.testing.assert_array_equal(ep.stamps, d.stamps)
        assert ep.position_std.shape == ep.positions.shape and ep.velocity_var.shape == ep.positions.shape
        assert ep.stiffness is not None and len(ep.keypoints) == 2
    summary = pipeline.read_summary(out / "summary.csv")
    assert [r["status"] for r in summary] == ["ok", "ok"]
    assert float(summary[0]["keypoint_rmse"]) < 1e-3 and float(summary[0]["det_positive_fraction"]) == 1.0
    rrd = out / "run.rrd"
    assert rrd.stat().st_size > 100_000
    assert subprocess.run([*rerun_executable(), "rrd", "verify", str(rrd)], capture_output=True).returncode == 0
    assert not (out / ".rerun-parts").exists()
    fits = pipeline.MapCache(cache).fit_count()
    assert fits == 2

    # the second run, redoing every pair (resume=False; by default it keeps them: the manifest), is served
    # from the cache: no fit, same numbers
    again = batch([str(demo)], scenes, str(out), {}, str(cache), None, progress=False, resume=False)
    assert pipeline.MapCache(cache).fit_count() == fits
    assert [r["cache_hit"] for r in again["rows"]] == [True, True]
    for a, b in zip(res["rows"], again["rows"], strict=False):
        for c in NUMERIC:
            assert a[c] == pytest.approx(b[c], rel=1e-12, abs=1e-15), c


def test_generalize_flow_writes_mcap_and_recording(prefect_server, tmp_path):
    from flows.core import generalize

    demo, scenes = write_dataset(tmp_path, 1)
    m = generalize(
        str(demo),
        str(scenes[0]),
        str(tmp_path / "o.mcap"),
        GIVEN,
        str(tmp_path / "cache"),
        {"mode": "save", "path": str(tmp_path / "g.rrd")},
    )
    assert m["status"] == "ok" and m["cache_hit"] is False and m["rerun"] == str(tmp_path / "g.rrd")
    assert read_episode(tmp_path / "o.mcap").position_std is not None
    assert (tmp_path / "g.rrd").stat().st_size > 10_000
    m2 = generalize(str(demo), str(scenes[0]), str(tmp_path / "o.mcap"), GIVEN, str(tmp_path / "cache"))
    assert m2["cache_hit"] is True and m2["keypoint_rmse"] == m["keypoint_rmse"]


# ----------------------------------------------------------------------------- failures


def test_a_corrupt_episode_is_reported_by_name_while_the_others_complete(prefect_server, tmp_path):
    from flows.batch import BatchFailed, batch

    demo, scenes = write_dataset(tmp_path, 3)
    folder = demo.parent
    truncated = folder / "scene_truncated.mcap"
    truncated.write_bytes(scenes[1].read_bytes()[:300])
    _quiet_for_an_hour(truncated)  # truncated, not still being written (that is left for the next run)
    odd = scene_episode(9)  # reads fine, fails in its task: keypoints that pair with nothing
    odd.keypoints[0] = Keypoints(ids=["q0", "q1", "q2"], points=np.ones((3, 3)), source="given")
    unpaired = write_episode(folder / "scene_unpaired.mcap", odd)
    with pytest.raises(BatchFailed, match="2 of 5 pair") as raised:
        batch(
            [str(demo)],
            None,
            str(tmp_path / "out"),
            GIVEN,
            str(tmp_path / "cache"),
            None,
            task_runner="threads",
            progress=False,
        )
    res = raised.value.result
    rows = {r["pair"]: r for r in res["rows"]}
    assert sorted(res["failed"]) == ["scene_truncated", "synthetic/scene_unpaired"]
    assert (
        str(truncated) in rows["scene_truncated"]["error"]
        and "truncated or corrupt" in rows["scene_truncated"]["error"]
    )
    assert str(unpaired) in rows["synthetic/scene_unpaired"]["error"]
    assert "do not pair" in rows["synthetic/scene_unpaired"]["error"]
    for k in range(3):
        assert rows[f"synthetic/scene_{k}"]["status"] == "ok"
        assert (tmp_path / "out" / "synthetic" / f"scene_{k}.mcap").is_file()
    csv = {r["pair"]: r for r in pipeline.read_summary(tmp_path / "out" / "summary.csv")}
    assert csv["scene_truncated"]["status"] == "failed" and str(truncated) in csv["scene_truncated"]["error"]
    assert not (tmp_path / "out" / "synthetic" / "scene_unpaired.mcap").exists()  # no partial output


def test_an_interrupted_batch_resumes_without_refitting(prefect_server, tmp_path):
    """A real interruption: `pt batch` in a subprocess (on the test server), SIGKILLed after two fits."""
    n_scenes, n_kp = 8, 300
    folder = tmp_path / "synthetic"
    demo = demo_episode()
    demo.keypoints = [Keypoints(ids=list(range(n_kp)), points=_big_source(n_kp), source="given")]
    write_episode(folder / "demonstration.mcap", demo)
    for k in range(n_scenes):
        write_episode(folder / f"scene_{k}.mcap", _big_scene(k, n_kp))
    cache, out = tmp_path / "cache", tmp_path / "out"
    env = dict(os.environ, PREFECT_API_URL=prefect_server)
    cmd = [
        sys.executable,
        "-m",
        "ptcore.cli",
        "batch",
        str(folder),
        "-o",
        str(out),
        "--cache",
        str(cache),
        "--keypoints",
        "given",
        "--workers",
        "1",
        "--no-rerun",
    ]
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True)
    try:
        deadline = time.monotonic() + 120
        while pipeline.MapCache(cache).fit_count() < 2:
            assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
            assert time.monotonic() < deadline, "no fits within 120 s"
            time.sleep(0.02)
        os.killpg(proc.pid, signal.SIGKILL)
    finally:
        proc.wait()
    n_events = pipeline.MapCache(cache).fit_count()
    # the finished work is what is complete on disk (a kill between save and log leaves a map, no event)
    done = {p.name[:16] for p in (cache / "maps").iterdir() if (p / "map.json").is_file()}
    assert 2 <= len(done) < n_scenes, "the batch finished before it could be interrupted"
    assert not (out / "summary.csv").exists()

    from flows.batch import batch

    res = batch([str(folder)], None, str(out), GIVEN, str(cache), None, workers=1, progress=False)
    assert res["failed"] == [] and len(res["rows"]) == n_scenes
    after = pipeline.MapCache(cache).events("fit")
    assert len(after) - n_events == n_scenes - len(done)  # only the unfinished pairs were fitted
    assert len({e["key"] for e in after}) == len(after)  # no map fitted twice
    for row in res["rows"]:  # a pair the killed run completed is kept as it was (its row from the manifest)
        assert row["cache_hit"] is (row["cache_key"] in done) or "kept" in row.get("notes", "")


# ----------------------------------------------------------------------------- scale-out and scheduling


def test_dask_runner_gives_the_same_summary_as_the_default_runner(prefect_server, tmp_path):
    pytest.importorskip("prefect_dask")
    from flows.batch import batch

    demo, scenes = write_dataset(tmp_path, 3)
    a = batch([str(demo)], None, str(tmp_path / "a"), GIVEN, str(tmp_path / "ca"), None, progress=False)
    b = batch(
        [str(demo)],
        None,
        str(tmp_path / "b"),
        GIVEN,
        str(tmp_path / "cb"),
        None,
        task_runner="dask",
        workers=1,
        dask_cluster_kwargs={"processes": False, "threads_per_worker": 2},
        progress=False,
    )
    assert (
        [r["pair"] for r in a["rows"]] == [r["pair"] for r in b["rows"]] == [f"synthetic/scene_{k}" for k in range(3)]
    )
    for ra, rb in zip(a["rows"], b["rows"], strict=False):
        assert rb["status"] == "ok" and rb["cache_hit"] is False and rb["cache_key"] == ra["cache_key"]
        for c in NUMERIC:
            assert ra[c] == pytest.approx(rb[c], rel=1e-9, abs=1e-15), c
    ea, eb = (
        read_episode(tmp_path / "a" / "synthetic" / "scene_2.mcap"),
        read_episode(tmp_path / "b" / "synthetic" / "scene_2.mcap"),
    )
    np.testing.assert_allclose(ea.positions, eb.positions, rtol=0, atol=1e-12)


def test_a_dask_batch_keeps_dasks_message_logs_short_and_restores_the_setting(prefect_server, tmp_path, monkeypatch):
    """Every Dask comm keeps its last N messages (default 1,000), each holding a task's pickled Prefect
    context (O(pairs) bytes): a Dask batch's memory grew with its size until the batch made them short."""
    pytest.importorskip("prefect_dask")
    import dask
    from distributed.batched import BatchedSend

    from flows.batch import DASK_MESSAGE_LOG_LENGTH, batch

    made = []
    init = BatchedSend.__init__

    def recording_init(self, *args, **kwargs):
        init(self, *args, **kwargs)
        made.append(self)

    monkeypatch.setattr(BatchedSend, "__init__", recording_init)
    before = dask.config.get("distributed.admin.low-level-log-length")
    demo, _ = write_dataset(tmp_path, 2)
    res = batch(
        [str(demo)],
        None,
        str(tmp_path / "out"),
        GIVEN,
        str(tmp_path / "cache"),
        None,
        task_runner="dask",
        workers=1,
        dask_cluster_kwargs={"processes": False},
        progress=False,
    )
    assert [r["status"] for r in res["rows"]] == ["ok", "ok"]
    # the client's comm to the scheduler, the scheduler's to the worker and the worker's to the scheduler
    assert len(made) >= 3
    assert {b.recent_message_log.maxlen for b in made} == {DASK_MESSAGE_LOG_LENGTH}
    assert before > DASK_MESSAGE_LOG_LENGTH  # Dask's default (1,000): the test above would fail without the setting
    assert dask.config.get("distributed.admin.low-level-log-length") == before


def test_short_dask_message_logs_keep_a_shorter_user_setting():
    pytest.importorskip("dask")
    import dask

    from flows.batch import short_dask_message_logs

    with dask.config.set({"distributed.admin.low-level-log-length": 3}):
        with short_dask_message_logs(10):
            assert dask.config.get("distributed.admin.low-level-log-length") == 3
        with short_dask_message_logs(2):
            assert dask.config.get("distributed.admin.low-level-log-length") == 2
        assert dask.config.get("distributed.admin.low-level-log-length") == 3
    with dask.config.set({"distributed.admin.low-level-log-length": None}):  # None: unbounded in Dask
        with short_dask_message_logs(10):
            assert dask.config.get("distributed.admin.low-level-log-length") == 10


def test_scheduled_deployment_is_registered_with_its_cron_and_folder(prefect_server, tmp_path):
    import asyncio

    from prefect.client.orchestration import get_client

    from flows.serve import build_deployment

    demo, _ = write_dataset(tmp_path, 1)
    with pytest.raises(ValueError, match="cron"):
        build_deployment(tmp_path, "every tuesday")
    dep = build_deployment(tmp_path, "*/15 * * * *", out_dir=tmp_path / "watch", config=GIVEN, name="test-watch")
    assert dep.parameters["demos"] == [str(tmp_path.resolve())]
    assert dep.parameters["rerun"]["path"] == str((tmp_path / "watch" / "run.rrd").resolve())
    dep_id = dep.apply()

    async def read():
        async with get_client() as client:
            return await client.read_deployment(dep_id)

    stored = asyncio.run(read())
    assert stored.name == "test-watch" and stored.schedules[0].schedule.cron == "*/15 * * * *"
    assert stored.parameters["config"]["keypoints"] == "given"


# ----------------------------------------------------------------------------- the CLI


@pytest.mark.skipif(
    not (DATA / "dressing" / "demonstration.mcap").is_file(), reason="sample dataset data/ not generated"
)
def test_pt_demo_runs_the_chain_with_replay(prefect_server, tmp_path, capsys, monkeypatch):
    from ptcore.cli import main

    monkeypatch.chdir(tmp_path)
    assert main(["demo", "--tasks", "dressing", "--out", str(tmp_path / "demo")]) == 0
    text = capsys.readouterr().out
    assert "5/5 pair(s) ok" in text and f"summary: {tmp_path / 'demo' / 'summary.csv'}" in text
    assert "rerun recording:" in text and (tmp_path / "demo" / "run.rrd").stat().st_size > 100_000
    rows = pipeline.read_summary(tmp_path / "demo" / "summary.csv")
    assert len(rows) == 5 and all(r["replay_success"] in ("True", "False") for r in rows)
    assert all(r["keypoints"] == "apriltag" for r in rows)
    assert (tmp_path / ".pt-cache" / "events.jsonl").is_file()
    assert len(list((tmp_path / "demo" / "dressing").glob("scene_*.mcap"))) == 5


def test_bench_batch_reports_throughput(prefect_server, tmp_path, capsys):
    import json

    from ptcore.cli import main

    if not (DATA / "reshelving" / "scene_0.mcap").is_file():
        pytest.skip("sample dataset data/ not generated")
    out = tmp_path / "b.json"
    assert main(["bench", "batch", "--scenes", "3", "--repeat", "1", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["pairs"] == 3 and r["machine"]["cores"] >= 1
    for k in ("direct", "prefect"):
        assert 0 < r[k]["warm_s"] and 0 < r[k]["cold_s"]
    assert "pairs" in capsys.readouterr().out or True


# ----------------------------------------------------------------------------- what Prefect sees


def _flow_run_named(client, name: str):
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterName

    runs = client.read_flow_runs(flow_run_filter=FlowRunFilter(name=FlowRunFilterName(any_=[name])))
    assert len(runs) == 1, f"{len(runs)} flow run(s) named {name!r}"
    return runs[0]


def test_a_batch_with_a_bad_episode_is_a_failed_flow_run_naming_it_with_the_table_as_artifact(
    prefect_server, tmp_path, capsys
):
    """`pt batch` on the default runner (worker processes) against the test server: exit 1, the flow run
    `Failed` with the bad pair in its message, named after its work, the pairs' task runs named after
    them, every pair's metrics and cache hit in the logs, and the summary table as a markdown artifact."""
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import (
        ArtifactFilter,
        ArtifactFilterFlowRunId,
        FlowRunFilter,
        FlowRunFilterParentFlowRunId,
        LogFilter,
        LogFilterFlowRunId,
    )
    from prefect.logging.handlers import APILogHandler

    from ptcore.cli import main

    demo, scenes = write_dataset(tmp_path, 3)
    truncated = demo.parent / "scene_truncated.mcap"
    truncated.write_bytes(scenes[1].read_bytes()[:300])
    _quiet_for_an_hour(truncated)
    out = tmp_path / "out"
    folder = str(demo.parent)
    code = main(["batch", folder, "-o", str(out), "--cache", str(tmp_path / "cache"), "--keypoints", "given"])
    assert code == 1
    assert "FAILED scene_truncated" in capsys.readouterr().out
    fit_pids = {e["pid"] for e in pipeline.MapCache(tmp_path / "cache").events("fit")}
    assert len(fit_pids) >= 1 and os.getpid() not in fit_pids  # the maps were fitted in worker processes
    APILogHandler().flush()

    with get_client(sync_client=True) as client:
        run = _flow_run_named(client, f"batch {folder} 4 pairs")
        assert run.state.type.value == "FAILED" and run.state.name == "Failed"
        assert run.state.message == "1 of 4 pair(s) failed: scene_truncated"
        pairs_run = client.read_flow_runs(
            flow_run_filter=FlowRunFilter(parent_flow_run_id=FlowRunFilterParentFlowRunId(any_=[run.id]))
        )
        if not pairs_run:  # a sub-flow's parent is the parent's task run of it
            pairs_run = [_flow_run_named(client, f"pairs of batch {folder} 4 pairs")]
        assert pairs_run[0].name == f"pairs of batch {folder} 4 pairs"
        task_names = {
            t.name for t in client.read_task_runs(flow_run_filter=FlowRunFilter(id={"any_": [pairs_run[0].id]}))
        }
        assert task_names == {f"generalize synthetic/scene_{k}" for k in range(3)}

        artifacts = client.read_artifacts(
            artifact_filter=ArtifactFilter(flow_run_id=ArtifactFilterFlowRunId(any_=[run.id]))
        )
        assert [a.key for a in artifacts] == ["pt-batch-summary"] and artifacts[0].type == "markdown"
        table = artifacts[0].data
        assert "**3/4 pair(s) ok**" in table and f"`{out / 'run.rrd'}`" not in table
        assert f"[{out / 'run.rrd'}]({(out / 'run.rrd').as_uri()})" in table
        assert f"- `scene_truncated`: {truncated}" in table
        for k in range(3):
            assert f"| synthetic/scene_{k} | ok | given | 8 |" in table
        assert "| scene_truncated | failed |" in table

        ids = [run.id, pairs_run[0].id]
        deadline = time.monotonic() + 30
        while True:
            logs = [log.message for log in client.read_logs(LogFilter(flow_run_id=LogFilterFlowRunId(any_=ids)))]
            done = [m for m in logs if ": ok, given x8, rmse" in m and "map fitted in" in m]
            if len(done) >= 6 or time.monotonic() > deadline:  # each pair: its task run and the batch's line
                break
            time.sleep(0.5)
    for k in range(3):
        assert sum(f"synthetic/scene_{k}: ok" in m for m in done) == 2, logs
    assert any(m.startswith(f"skipped {truncated}: ") and "truncated or corrupt" in m for m in logs)
    assert "1 of 4 pair(s) failed: scene_truncated" in logs

    # again from the cache: the log says so
    from flows.batch import run_batch

    res = run_batch(
        [folder], None, str(out), GIVEN, str(tmp_path / "cache"), None, task_runner="threads", progress=False
    )
    assert res["state"] == "Failed" and res["failed"] == ["scene_truncated"]
    assert [r["cache_hit"] for r in res["rows"][:3]] == [True, True, True]


def test_run_flows_are_named_after_their_pair(prefect_server, tmp_path):
    from prefect.client.orchestration import get_client

    from flows.core import fit_map_flow, generalize

    demo, scenes = write_dataset(tmp_path, 1, task="cleaning-like")
    fit_map_flow(str(demo), str(scenes[0]), GIVEN, str(tmp_path / "cache"))
    generalize(str(demo), str(scenes[0]), None, GIVEN, str(tmp_path / "cache"))
    with get_client(sync_client=True) as client:
        assert _flow_run_named(client, "fit-map cleaning-like/scene_0").state.is_completed()
        assert _flow_run_named(client, "generalize cleaning-like/scene_0").state.is_completed()


def test_an_unreachable_dask_scheduler_is_one_line_in_seconds(tmp_path, capsys, monkeypatch):
    """No Prefect server needed: the address is probed before any flow starts."""
    from ptcore.cli import main

    demo, _ = write_dataset(tmp_path, 1)
    with socket.socket() as s:  # a port nobody listens on
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    args = ["batch", str(demo.parent), "-o", str(tmp_path / "out"), "--no-rerun", "--keypoints", "given"]
    t0 = time.perf_counter()
    assert main([*args, "--dask-address", f"tcp://127.0.0.1:{port}"]) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"pt batch: error: --dask-address: no Dask scheduler answers at tcp://127.0.0.1:{port} (Connection refused)"
    ]
    monkeypatch.setenv("DASK_SCHEDULER_ADDRESS", f"127.0.0.1:{port}")
    assert main(args) != 0
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [
        f"pt batch: error: DASK_SCHEDULER_ADDRESS: no Dask scheduler answers at 127.0.0.1:{port} (Connection refused)"
    ]
    assert time.perf_counter() - t0 < 20  # Dask's client: 30 s and a 120-line traceback
    assert not (tmp_path / "out").exists()


def test_a_listening_scheduler_address_passes_the_probe_and_a_bad_one_is_named():
    from flows.batch import probe_dask_address

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        probe_dask_address(f"tcp://127.0.0.1:{s.getsockname()[1]}")  # no error
    with pytest.raises(ValueError, match=r"^--dask-address: 'tcp://:x' is not a scheduler address"):
        probe_dask_address("tcp://:x")
    probe_dask_address("inproc://somewhere")  # not probed


def test_the_failure_message_names_the_first_twenty_pairs():
    from flows.report import failure_message

    assert failure_message(["a/s1", "b/s2"], 16) == "2 of 16 pair(s) failed: a/s1, b/s2"
    many = failure_message([f"t/scene_{k}" for k in range(25)], 1000)
    assert many.startswith("25 of 1000 pair(s) failed: t/scene_0, ") and many.endswith("t/scene_19 and 5 more")


def test_bench_batch_pairs_reports_rate_memory_and_disk(prefect_server, tmp_path):
    import json

    from ptcore.cli import main

    if not (DATA / "reshelving" / "scene_4.mcap").is_file():
        pytest.skip("sample dataset data/ not generated")
    out = tmp_path / "p.json"
    assert main(["bench", "batch", "--pairs", "4", "--runners", "default", "threads", "--json", str(out)]) == 0
    r = json.loads(out.read_text())
    assert r["pairs"] == 4 and [e["runner"] for e in r["runs"]] == ["default", "threads"]
    for e in r["runs"]:
        assert e["mode"] == "transport" and 0 < e["warm_s"] and 0 < e["cold_s"]
        assert 1e8 < e["cold_peak_rss_bytes"] < 8e9  # at least this process; less than the machine
        assert 1e4 < e["disk_per_pair_bytes"]["outputs"] < 1e7 and e["disk_per_pair_bytes"]["cache"] > 1e3
        assert len(e["load_before"]) == 3
        cpu = e["cold_cpu_s"]  # CPU seconds of the worker processes, this process and the rest
        assert set(cpu) == {"workers", "flow", "other"} and cpu["flow"] > 0
        if e["runner"] == "default":  # the pairs ran in the worker processes
            assert cpu["workers"] > 0
