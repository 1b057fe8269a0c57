"""The pt-generate flow against the test server: the attempts as task runs, the flow run named after its
work, the statistics as a markdown artifact (pt-generate-stats), the same numbers as stats.json."""

import json
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "data" / "reshelving" / "demonstration.mcap"


def test_generate_flow_runs_attempts_as_tasks_with_the_statistics_artifact(prefect_server, tmp_path):
    from prefect.client.orchestration import get_client
    from prefect.client.schemas.filters import ArtifactFilter, ArtifactFilterKey, FlowRunFilter, FlowRunFilterName

    from ptcore.cli import main

    out = tmp_path / "DATASET"
    code = main(
        [
            "generate",
            str(DEMO),
            "-o",
            str(out),
            "--n",
            "2",
            "--workers",
            "1",
            "--image-size",
            "16",
            "--rate",
            "5",
            "--cameras",
            "scene",
            "--format",
            "mcap",
            "--replay.duration",
            "3",
            "--rerun",
            "",
        ]
    )
    assert code == 0
    stats = json.loads((out / "stats.json").read_text())
    assert stats["attempts"] == 2
    with get_client(sync_client=True) as client:
        runs = [
            r
            for r in client.read_flow_runs(
                flow_run_filter=FlowRunFilter(name=FlowRunFilterName(like_=f"generate 2 demonstration.mcap -> {out}"))
            )
        ]
        assert len(runs) == 1 and runs[0].state.type.value == "COMPLETED"
        tasks = {t.name for t in client.read_task_runs(flow_run_filter=FlowRunFilter(id={"any_": [runs[0].id]}))}
        assert len(tasks) == 2 and all(t.startswith("attempt ") for t in tasks)
        arts = [
            a
            for a in client.read_artifacts(
                artifact_filter=ArtifactFilter(key=ArtifactFilterKey(any_=["pt-generate-stats"]))
            )
            if a.flow_run_id == runs[0].id
        ]
        assert len(arts) == 1 and arts[0].type == "markdown"
        assert (
            f"| attempts | {stats['attempts']} |" in arts[0].data
            and f"| successes | {stats['successes']} |" in arts[0].data
        )
