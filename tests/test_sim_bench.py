"""pt bench sim runs both controllers on a sample pair and writes its JSON (speed is not asserted)."""

import json
from pathlib import Path

import pytest

from ptcore.cli import main

DATA = Path(__file__).resolve().parents[1] / "data"


@pytest.mark.skipif(not (DATA / "reshelving" / "scene_1.mcap").is_file(), reason="sample dataset not built")
def test_bench_sim_writes_both_controllers(tmp_path, capsys):
    out = tmp_path / "sim.json"
    rc = main(
        [
            "bench",
            "sim",
            "--data",
            str(DATA),
            "--tasks",
            "reshelving",
            "--repeat",
            "1",
            "--seconds",
            "0.5",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    row = json.loads(out.read_text())["tasks"]["reshelving"]
    for c in ("native", "reference"):
        assert (
            row[c]["sim_seconds"] == pytest.approx(0.8)
            and row[c]["rtf_wall_median"] > 0
            and len(row[c]["rtf_cpu"]) == 1
        )
    # half a second of the same law: the paths agree to a fraction of a millimetre
    assert row["path_difference_max_m"] < 5e-4
    text = capsys.readouterr().out
    assert "load average before" in text and "native / reference" in text


@pytest.mark.skipif(not (DATA / "reshelving" / "scene_1.mcap").is_file(), reason="sample dataset not built")
def test_bench_sim_parts_add_up_to_the_tick_and_leave_nothing_patched(tmp_path, capsys):
    from ptcore.sim import replay as sim_replay
    from ptcore.sim.robot import NativeImpedanceController

    before = (
        sim_replay.mujoco.mj_step,
        NativeImpedanceController.set_target,
        sim_replay._Recorder.record,
        sim_replay.TRACKERS["reshelving"].update,
    )
    out = tmp_path / "sim.json"
    rc = main(
        [
            "bench",
            "sim",
            "--data",
            str(DATA),
            "--tasks",
            "reshelving",
            "--controllers",
            "native",
            "--repeat",
            "1",
            "--seconds",
            "0.5",
            "--parts",
            "--json",
            str(out),
        ]
    )
    assert rc == 0
    parts = json.loads(out.read_text())["tasks"]["reshelving"]["parts_us_per_tick"]
    assert set(parts) == {"mj_step", "policy", "set_target", "tracker", "recorder", "loop", "tick"}
    assert all(v > 0 for v in parts.values())
    assert sum(v for k, v in parts.items() if k != "tick") == pytest.approx(parts["tick"], rel=1e-9)
    assert parts["mj_step"] > parts["recorder"]  # 10 physics steps a tick against a few copies
    after = (
        sim_replay.mujoco.mj_step,
        NativeImpedanceController.set_target,
        sim_replay._Recorder.record,
        sim_replay.TRACKERS["reshelving"].update,
    )
    assert after == before
    assert "native tick, wall us: mj_step" in capsys.readouterr().out


def test_bench_replay_prints_the_share_of_each_part_per_task(tmp_path, capsys):
    """pt bench replay: per scripted task the replay's and bare mj_step's speeds, their ratio and the
    shares of a policy tick, which add up to 1 (speed itself is not asserted); 'speed' keeps the
    reshelving row where the JSON always had it."""
    out = tmp_path / "replay.json"
    rc = main(["bench", "replay", "--repeat", "1", "--seconds", "0.3", "--tasks", "reshelving", "--json", str(out)])
    assert rc == 0
    result = json.loads(out.read_text())
    row = result["speed_tasks"]["reshelving"]
    assert result["speed"] == row
    assert row["median_rtf"] > 0 and row["mj_step_rtf"] > 0
    assert row["share_of_bare"] == pytest.approx(row["median_rtf"] / row["mj_step_rtf"])
    shares = row["parts_share"]
    assert set(shares) == {"mj_step", "policy", "set_target", "tracker", "recorder", "loop"}
    assert sum(shares.values()) == pytest.approx(1.0, rel=1e-9)
    text = capsys.readouterr().out
    assert "replay reshelving" in text and "share of a" in text and "mj_step " in text
