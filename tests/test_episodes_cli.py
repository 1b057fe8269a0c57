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


def _corpus(tmp_path):
    """(name, argv, expected exit code) for bad inputs to pt episode info/validate."""
    import shutil

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(DEMO.read_bytes()[:5000])
    text = tmp_path / "notes.mcap"
    text.write_text("not an mcap file\n")
    empty = tmp_path / "empty.mcap"
    empty.write_bytes(b"")
    folder = tmp_path / "plain_folder"
    folder.mkdir()
    sqlite_bag = tmp_path / "sqlite_bag"
    sqlite_bag.mkdir()
    (sqlite_bag / "metadata.yaml").write_text("rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n")
    broken_yaml = tmp_path / "broken_bag"
    broken_yaml.mkdir()
    (broken_yaml / "metadata.yaml").write_text("rosbag2_bagfile_information: [unclosed\n")
    lost_file = tmp_path / "lost_bag"
    lost_file.mkdir()
    (lost_file / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: mcap\n  relative_file_paths: [lost_bag_0.mcap]\n"
    )
    demo = tmp_path / "demo.mcap"
    shutil.copy(DEMO, demo)
    profiles = {
        "not_a_role": '[topics]\nposition = "/x"\n',
        "unknown_key": 'basefame = "x"\n',
        "bad_toml": "base_frame = \n",
        "wrong_type": '[topics]\ncolor = "/camera/calibration"\n',
        "absent_topics": '[topics]\npose = "/robot/pose"\n',
    }
    for name, body in profiles.items():
        (tmp_path / f"{name}.toml").write_text(body)
    existing = tmp_path / "existing.toml"
    existing.write_text("# mine\n")
    cases = []
    for cmd in ("info", "validate"):
        bad_file_rc = 1
        cases += [
            (f"{cmd} missing file", [cmd, str(tmp_path / "nope.mcap")], 1),
            (f"{cmd} truncated", [cmd, str(cut)], bad_file_rc),
            (f"{cmd} text file", [cmd, str(text)], bad_file_rc),
            (f"{cmd} empty file", [cmd, str(empty)], bad_file_rc),
            (f"{cmd} plain folder", [cmd, str(folder)], 1),
            (f"{cmd} sqlite3 rosbag2", [cmd, str(sqlite_bag)], 1),
            (f"{cmd} broken metadata.yaml", [cmd, str(broken_yaml)], 1),
            (f"{cmd} rosbag2 missing its file", [cmd, str(lost_file)], 1),
            (f"{cmd} missing profile", [cmd, str(demo), "--profile", str(tmp_path / "nope.toml")], 2),
        ]
        cases += [
            (f"{cmd} profile {n}", [cmd, str(demo), "--profile", str(tmp_path / f"{n}.toml")], 2)
            for n in ("not_a_role", "unknown_key", "bad_toml")
        ]
    cases += [
        ("validate profile wrong_type", ["validate", str(demo), "--profile", str(tmp_path / "wrong_type.toml")], 1),
        (
            "validate profile absent_topics",
            ["validate", str(demo), "--profile", str(tmp_path / "absent_topics.toml")],
            1,
        ),
        ("info --profile-out existing", ["info", str(demo), "--profile-out", str(existing)], 2),
        ("info --profile-out onto the input", ["info", str(demo), "--profile-out", str(demo)], 2),
        (
            "info --profile-out two files",
            ["info", str(demo), str(demo), "--profile-out", str(tmp_path / "new.toml")],
            2,
        ),
        ("info profile wrong_type", ["info", str(demo), "--profile", str(tmp_path / "wrong_type.toml")], 1),
        (
            "info --profile-out wrong_type",
            [
                "info",
                str(demo),
                "--profile",
                str(tmp_path / "wrong_type.toml"),
                "--profile-out",
                str(tmp_path / "new.toml"),
            ],
            1,
        ),
    ]
    return cases


def test_bad_input_corpus_one_line_no_traceback_nothing_written_inputs_untouched(tmp_path, capsys):
    import hashlib

    cases = _corpus(tmp_path)
    assert len(cases) == 31

    def snapshot():
        return {
            p: (hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else "dir")
            for p in sorted(tmp_path.rglob("*"))
        }

    before = snapshot()
    for name, argv, rc in cases:
        got = main(["episode", *argv])
        out, err = capsys.readouterr()
        assert got == rc, (name, got, out, err)
        assert "Traceback" not in out + err, name
        if argv[0] == "validate" and rc == 1 and not err:
            lines = out.strip().splitlines()
            assert lines[0].endswith(")") and "INVALID" in lines[0] and len(lines) == 2, (name, out)
        else:
            assert err.strip().startswith("pt episode: error: ") and "\n" not in err.strip(), (name, err)
    assert snapshot() == before  # nothing written, nothing changed
