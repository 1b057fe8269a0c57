"""A failing run leaves nothing behind (OutputGuard.all_or_nothing), and a recording without a
simulated scene under --replay succeeds as "transported only" (as a task without a simulator)."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from ptcore.episodes import read_episode, write_episode
from ptcore.io import OutputGuard

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
DEMO = DATA / "reshelving" / "demonstration.mcap"


def pt(*args, timeout=400) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "ptcore.cli", *map(str, args)],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def test_all_or_nothing_restores_and_removes(tmp_path):
    old = tmp_path / "old.txt"
    old.write_text("earlier")
    folder = tmp_path / "bag"
    folder.mkdir()
    (folder / "metadata.yaml").write_text("earlier bag")
    g = OutputGuard(overwrite=True)
    for p, kind in ((old, "file"), (folder, "folder"), (tmp_path / "new.json", "file")):
        g.check(p, kind)
    with pytest.raises(RuntimeError, match="late failure"):
        with g.all_or_nothing():
            with g.file(old) as tmp:
                tmp.write_text("replaced")
            with g.file(tmp_path / "new.json") as tmp:
                tmp.write_text("{}")
            with g.folder(folder) as tmp:
                (tmp / "metadata.yaml").write_text("new bag")
            assert old.read_text() == "replaced"
            raise RuntimeError("late failure")
    assert old.read_text() == "earlier" and (folder / "metadata.yaml").read_text() == "earlier bag"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["bag", "old.txt"]  # no new file, no backup left
    with g.all_or_nothing():  # success: the new outputs stand, no backup left
        with g.file(old) as tmp:
            tmp.write_text("replaced")
    assert old.read_text() == "replaced" and sorted(p.name for p in tmp_path.iterdir()) == ["bag", "old.txt"]


def test_failing_generalize_leaves_no_output(tmp_path):
    """A scene of another task: the run fails; none of -o, --rerun, --json is left, and earlier outputs
    given with --overwrite are kept as they were."""
    out, rrd, js = tmp_path / "out.mcap", tmp_path / "run.rrd", tmp_path / "m.json"
    args = ["-o", out, "--rerun", rrd, "--json", js, "--no-prefect", "--cache", tmp_path / "cache"]
    res = pt("generalize", DEMO, DATA / "dressing" / "scene_0.mcap", *args)
    assert res.returncode == 1, res.stderr[-2000:]
    assert res.stderr.strip().splitlines()[-1].startswith("pt generalize: error: ") and "Traceback" not in res.stderr
    assert not out.exists() and not rrd.exists() and not js.exists()
    assert {p.name for p in tmp_path.iterdir()} <= {"cache"}
    # earlier outputs of a good run, then the failing run with --overwrite: all three unchanged
    ok = pt("generalize", DEMO, DATA / "reshelving" / "scene_0.mcap", *args)
    assert ok.returncode == 0, ok.stderr[-2000:]
    before = {p: p.read_bytes() for p in (out, rrd, js)}
    res = pt("generalize", DEMO, DATA / "dressing" / "scene_0.mcap", *args, "--overwrite")
    assert res.returncode == 1
    assert {p: p.read_bytes() for p in (out, rrd, js)} == before
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cache", "m.json", "out.mcap", "run.rrd"]


@pytest.fixture
def real_recording(tmp_path) -> Path:
    """A reshelving scene as a real robot would record it: no simulated scene in its metadata."""
    ep = read_episode(DATA / "reshelving" / "scene_0.mcap")
    ep.metadata.pop("scene_params")
    path = tmp_path / "real_scene.mcap"
    ep.path = None
    write_episode(path, ep)
    assert "scene_params" not in read_episode(path).metadata
    return path


def test_replay_of_a_recording_without_simulated_scene_is_transported_only(tmp_path, real_recording):
    from mcap.reader import make_reader

    out, js = tmp_path / "out.mcap", tmp_path / "m.json"
    res = pt(
        "generalize",
        DEMO,
        real_recording,
        "-o",
        out,
        "--replay",
        "--json",
        js,
        "--no-prefect",
        "--cache",
        tmp_path / "cache",
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert "transported only" in res.stdout
    metrics = json.loads(js.read_text())
    assert metrics["replay"] == "no simulated scene" and "replay_success" not in metrics
    assert "transported only" in metrics["notes"]
    with open(out, "rb") as f:
        assert "/ee/pose" in {ch.topic for ch in make_reader(f).get_summary().channels.values()}
    # pt replay exists to replay: there the same recording is an error, and leaves no --json
    rj = tmp_path / "replay.json"
    res = pt("replay", DEMO, real_recording, "--json", rj, "--cache", "none")
    assert res.returncode == 1 and "transported only" not in res.stdout
    assert res.stderr.strip().splitlines()[-1].startswith(f"pt replay: error: {real_recording}: ")
    assert not rj.exists()


def test_pair_failing_after_its_output_was_written_leaves_none(tmp_path, monkeypatch):
    """pipeline.run (each pair of a batch, the API): a replay failing after the transported episode was
    written removes it, and puts back the episode it replaced."""
    from ptcore import pipeline
    from ptcore.pipeline import stages

    def failing_replay(*args, **kwargs):
        raise ValueError("replay failed on purpose")

    out = tmp_path / "out.mcap"
    cfg = pipeline.PipelineConfig(replay=True)
    monkeypatch.setattr(stages, "replay", failing_replay)
    with pytest.raises(ValueError, match="on purpose"):
        pipeline.generalize(DEMO, DATA / "reshelving" / "scene_0.mcap", out, cfg)
    assert not out.exists() and list(tmp_path.iterdir()) == []
    pipeline.generalize(DEMO, DATA / "reshelving" / "scene_1.mcap", out, pipeline.PipelineConfig())
    earlier = out.read_bytes()
    with pytest.raises(ValueError, match="on purpose"):
        pipeline.generalize(DEMO, DATA / "reshelving" / "scene_0.mcap", out, cfg, overwrite=True)
    assert out.read_bytes() == earlier and sorted(p.name for p in tmp_path.iterdir()) == ["out.mcap"]
