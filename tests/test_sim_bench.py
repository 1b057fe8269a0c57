"""pt bench sim runs both controllers on a sample pair and writes its JSON (speed is not asserted)."""

import json
from pathlib import Path

import pytest

from ptcore.cli import main

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.skipif(not (DATA / "reshelving" / "scene_1.mcap").is_file(), reason="sample dataset not built")
def test_bench_sim_writes_both_controllers(tmp_path, capsys):
    out = tmp_path / "sim.json"
    rc = main(["bench", "sim", "--data", str(DATA), "--tasks", "reshelving", "--repeat", "1", "--seconds", "0.5",
               "--json", str(out)])
    assert rc == 0
    row = json.loads(out.read_text())["tasks"]["reshelving"]
    for c in ("native", "reference"):
        assert row[c]["sim_seconds"] == pytest.approx(0.8) and row[c]["rtf_wall_median"] > 0 and len(row[c]["rtf_cpu"]) == 1
    # half a second of the same law: the paths agree to a fraction of a millimetre
    assert row["path_difference_max_m"] < 5e-4
    text = capsys.readouterr().out
    assert "load average before" in text and "native / reference" in text
