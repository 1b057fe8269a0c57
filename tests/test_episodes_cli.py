"""``pt episode info`` and ``pt episode validate``."""

from __future__ import annotations

import json
from pathlib import Path


from ptcore.cli import main

REPO = Path(__file__).resolve().parents[1]
DEMO = REPO / "data" / "reshelving" / "demonstration.mcap"


def test_info_prints_topics_counts_time_span_and_metadata(capsys):
    assert main(["episode", "info", str(DEMO)]) == 0
    out = capsys.readouterr().out
    assert "role: demonstration   task: reshelving" in out
    assert "/ee/pose" in out and "foxglove.PoseInFrame" in out and "223 msgs" in out and "20.0 Hz" in out
    assert "time: 0.000 .. 11.200 s" in out
    assert "scene_params:" in out and "ground_truth:" in out


def test_info_json(capsys):
    assert main(["episode", "info", "--json", str(DEMO)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert s["topics"]["/ee/pose"]["count"] == 223 and s["metadata"]["task"] == "reshelving"
    assert s["metadata"]["scene_params"]["box"]["size"] == [0.07, 0.07, 0.08]


def test_validate_sample_data(capsys):
    files = sorted(str(p) for p in (REPO / "data").glob("*/*.mcap"))
    assert main(["episode", "validate", *files]) == 0
    out = capsys.readouterr().out
    assert out.count(": OK (") == len(files)


def test_broken_files_fail_with_one_line(tmp_path, capsys):
    bad = tmp_path / "cut.mcap"
    bad.write_bytes(DEMO.read_bytes()[:5000])
    assert main(["episode", "info", str(bad)]) == 1
    err = capsys.readouterr().err.strip()
    assert err.startswith("pt episode: error: ") and str(bad) in err and "\n" not in err
    assert main(["episode", "validate", str(bad)]) == 1
    out = capsys.readouterr().out
    assert "INVALID" in out and "truncated" in out


def test_missing_file(capsys):
    assert main(["episode", "info", "/nonexistent/x.mcap"]) == 1
    assert "x.mcap" in capsys.readouterr().err
