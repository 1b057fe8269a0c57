"""How a batch's pairs are grouped into Prefect task runs: the sizes, the names, a failed pair's task run."""

from __future__ import annotations

import pytest

from flows.env import prefect_defaults  # noqa: E402

prefect_defaults()

from _flows_common import scene_episode, write_dataset  # noqa: E402

from ptcore.episodes import write_episode  # noqa: E402


def test_task_sizes_hold_about_two_seconds_of_work_by_the_median_pair():
    from flows.batch import MAX_PAIRS_PER_TASK, TaskSizes

    sizes = TaskSizes()
    assert sizes.next() == 1  # nothing known yet: one pair a task run
    sizes.finished([{"seconds": 0.15}, {"seconds": 0.16}, {"status": "failed"}, {"seconds": 9.0}])
    assert sizes.next() == 12  # median 0.16 s: 2 s // 0.16 s
    slow = TaskSizes()
    slow.finished([{"seconds": 3.0}, {"seconds": 2.5}])
    assert slow.next() == 1  # a replay a pair: one pair a task run, as before
    cheap = TaskSizes()
    cheap.finished([{"seconds": 0.001}] * 5)
    assert cheap.next() == MAX_PAIRS_PER_TASK == 16
    assert TaskSizes(3).next() == 3
    with pytest.raises(ValueError, match="^pairs_per_task: 0 is not a positive number of pairs$"):
        TaskSizes(0)


def test_task_run_names_say_their_pairs():
    from flows.core import pairs_task_run_name

    one = [{"name": "cleaning/scene_3"}]
    assert pairs_task_run_name(one) == "generalize cleaning/scene_3"  # the name a pair's task run always had
    three = [{"name": f"cleaning/scene_{k}"} for k in range(3)]
    assert pairs_task_run_name(three) == "generalize cleaning/scene_0 .. cleaning/scene_2 (3 pairs)"


def test_a_task_run_with_a_failed_pair_ends_failed_naming_it_and_the_other_pairs_are_rows(prefect_server, tmp_path):
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import FlowRunFilter, FlowRunFilterName

    from flows.batch import run_batch

    demo, _ = write_dataset(tmp_path / "data", 4)
    bad = scene_episode(9)
    bad.keypoints[0].ids = [f"other{i}" for i in range(5)]  # 5 keypoints, none in common with the demonstration's 8
    bad.keypoints[0].points = bad.keypoints[0].points[:5]
    write_episode(demo.parent / "scene_2b.mcap", bad)
    out = tmp_path / "out"
    res = run_batch(
        [str(demo.parent)],
        None,
        str(out),
        {"keypoints": "given"},
        str(tmp_path / "cache"),
        None,
        workers=1,
        progress=False,
        pairs_per_task=2,
    )
    names = [r["pair"] for r in res["rows"]]
    assert names == [f"synthetic/scene_{k}" for k in ("0", "1", "2", "2b", "3")]
    assert res["state"] == "Failed" and res["failed"] == ["synthetic/scene_2b"]
    failed = res["rows"][3]
    assert failed["status"] == "failed" and "scene_2b.mcap: 5 keypoints do not pair with the 8" in failed["error"]
    assert all((out / "synthetic" / f"scene_{k}.mcap").is_file() for k in (0, 1, 2, 3))
    assert not (out / "synthetic" / "scene_2b.mcap").exists()

    title = f"pairs of batch {demo.parent} 5 pairs"
    with get_client(sync_client=True) as client:
        runs = client.read_flow_runs(flow_run_filter=FlowRunFilter(name=FlowRunFilterName(any_=[title])))
        assert len(runs) == 1 and runs[0].state.name == "Completed"  # failed pairs are rows, not a crash
        tasks = {t.name: t for t in client.read_task_runs(flow_run_filter=FlowRunFilter(id={"any_": [runs[0].id]}))}
    assert sorted(tasks) == [
        "generalize synthetic/scene_0 .. synthetic/scene_1 (2 pairs)",
        "generalize synthetic/scene_2 .. synthetic/scene_2b (2 pairs)",
        "generalize synthetic/scene_3",
    ]
    state = tasks["generalize synthetic/scene_2 .. synthetic/scene_2b (2 pairs)"].state
    assert state.name == "Failed" and state.message == "1 of 2 pair(s) failed: synthetic/scene_2b"
    assert tasks["generalize synthetic/scene_3"].state.name == "Completed"
