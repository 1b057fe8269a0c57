"""``pt keypoints``: printed table, JSON contract, pairing with --target, errors as one line."""

import json
from pathlib import Path

import numpy as np
import pytest

from ptcore.cli import main

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
needs_data = pytest.mark.skipif(
    not (DATA / "reshelving" / "scene_0.mcap").is_file(), reason="sample dataset data/ not generated"
)


@needs_data
def test_apriltag_cube_json_contract(tmp_path, capsys):
    out = tmp_path / "kp.json"
    assert (
        main(
            [
                "keypoints",
                str(DATA / "reshelving" / "scene_0.mcap"),
                "--method",
                "apriltag",
                "--tag-size",
                "0.056",
                "--cube-side",
                "0.06",
                "--json",
                str(out),
            ]
        )
        == 0
    )
    text = capsys.readouterr().out
    assert "0/c7" in text and "18 keypoints" in text
    data = json.loads(out.read_text())
    assert data["source"] == "apriltag" and data["frame_id"] == "base"
    assert data["ids"] == ["0"] + [f"0/c{k}" for k in range(8)] + ["1"] + [f"1/c{k}" for k in range(8)]
    pts = np.array(data["points"])
    assert pts.shape == (18, 3)
    np.testing.assert_allclose(np.linalg.norm(pts[1:9] - pts[0], axis=1), 0.03 * np.sqrt(3), atol=1e-9)
    from ptcore.episodes import read_episode

    tags = read_episode(DATA / "reshelving" / "scene_0.mcap").metadata["ground_truth"]["tags"]
    assert (
        np.linalg.norm(pts[0] - tags["0"]["position"]) < 5e-3 and np.linalg.norm(pts[9] - tags["1"]["position"]) < 5e-3
    )
    assert not list(tmp_path.glob(".*tmp"))  # atomic write left nothing behind


@needs_data
def test_center_only_default_size_and_pairing(tmp_path, capsys):
    a, b = tmp_path / "a.json", tmp_path / "b.json"
    assert (
        main(
            [
                "keypoints",
                str(DATA / "dressing" / "demonstration.mcap"),
                "--target",
                str(DATA / "dressing" / "scene_2.mcap"),
                "--center-only",
                "--json",
                str(a),
                "--target-json",
                str(b),
                "--quiet",
            ]
        )
        == 0
    )
    da, db = json.loads(a.read_text()), json.loads(b.read_text())
    assert da["ids"] == db["ids"] == ["10", "11", "12", "13"]
    assert capsys.readouterr().out == ""


@needs_data
def test_grid_and_points_and_dino_errors(tmp_path, capsys):
    out = tmp_path / "g.json"
    assert (
        main(
            [
                "keypoints",
                str(DATA / "cleaning" / "scene_1.mcap"),
                "--method",
                "grid",
                "--grid-size",
                "12",
                "--json",
                str(out),
                "--quiet",
            ]
        )
        == 0
    )
    d = json.loads(out.read_text())
    assert d["ids"] == list(range(144)) and d["source"] == "grid"
    rc = main(
        [
            "keypoints",
            str(DATA / "cleaning" / "scene_1.mcap"),
            "--method",
            "points",
            "--target",
            str(DATA / "cleaning" / "scene_2.mcap"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "use --method grid" in err and err.count("\n") == 1
    rc = main(
        [
            "keypoints",
            str(DATA / "reshelving" / "scene_0.mcap"),
            "--method",
            "dino",
            "--target",
            str(DATA / "reshelving" / "scene_1.mcap"),
        ]
    )
    err = capsys.readouterr().err
    assert rc == 1 and "--dino-weights FILE" in err and err.count("\n") == 1
    rc = main(["keypoints", str(DATA / "reshelving" / "scene_0.mcap"), "--method", "dino"])
    assert rc == 1 and "needs --target" in capsys.readouterr().err


def test_black_image_episode_error(tmp_path, capsys):
    from ptcore.episodes import CameraFrame, Episode, write_episode

    K = np.array([[300.0, 0, 79.5], [0, 300, 59.5], [0, 0, 1]])
    cam = CameraFrame(
        stamp=0.0,
        color=np.zeros((120, 160, 3), np.uint8),
        depth=np.zeros((120, 160), np.float32),
        K=K,
        distortion=np.zeros(5),
        T_base_camera=np.eye(4),
    )
    path = write_episode(tmp_path / "black.mcap", Episode(role="scene", task="reshelving", cameras=[cam]))
    rc = main(["keypoints", str(path), "--tag-size", "0.05"])
    err = capsys.readouterr().err
    assert rc == 1 and "black.mcap: /camera/color[0]: image is blank" in err and err.count("\n") == 1
