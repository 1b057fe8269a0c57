"""The message schemas: one source of truth (ptcore.episodes.schemas), Foxglove's layouts, validation."""

from __future__ import annotations

import json
from pathlib import Path

import jsonschema
import pytest

from ptcore.episodes import SCHEMAS, TOPIC_SCHEMAS, write_episode
from ptcore.episodes.inspect import validate_file
from ptcore.episodes.schemas import schema_json

REPO = Path(__file__).resolve().parents[1]

# Foxglove's JSON field layout (https://docs.foxglove.dev/docs/visualization/message-schemas)
FOXGLOVE_FIELDS = {
    "foxglove.PoseInFrame": ["timestamp", "frame_id", "pose"],
    "foxglove.FrameTransform": ["timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"],
    "foxglove.CompressedImage": ["timestamp", "frame_id", "data", "format"],
    "foxglove.RawImage": ["timestamp", "frame_id", "width", "height", "encoding", "step", "data"],
    "foxglove.CameraCalibration": ["timestamp", "frame_id", "width", "height", "distortion_model", "D", "K", "R", "P"],
    "foxglove.PointCloud": ["timestamp", "frame_id", "pose", "point_stride", "fields", "data"],
}


def test_schema_files_are_generated_from_the_python_definitions():
    files = {p.name for p in (REPO / "schemas").glob("*.json")}
    assert files == {f"{name}.json" for name in SCHEMAS}, "run scripts/make_sample_data.py --schemas-only"
    for name in SCHEMAS:
        assert (REPO / "schemas" / f"{name}.json").read_text() == schema_json(name), name


@pytest.mark.parametrize("name", sorted(SCHEMAS))
def test_every_schema_is_valid_json_schema_titled_by_its_name(name):
    jsonschema.Draft202012Validator.check_schema(SCHEMAS[name])
    assert SCHEMAS[name]["title"] == name and SCHEMAS[name]["type"] == "object"


@pytest.mark.parametrize("name", sorted(FOXGLOVE_FIELDS))
def test_foxglove_schemas_have_foxglove_field_layout(name):
    props = SCHEMAS[name]["properties"]
    assert list(props) == FOXGLOVE_FIELDS[name]
    assert props["timestamp"]["properties"].keys() == {"sec", "nsec"}
    for field, spec in props.items():
        if field == "data":
            assert spec == {**spec, "type": "string", "contentEncoding": "base64"}
    if "pose" in props:
        pose = props["pose"]["properties"]
        assert list(pose["position"]["properties"]) == ["x", "y", "z"]
        assert list(pose["orientation"]["properties"]) == ["x", "y", "z", "w"]
    if name == "foxglove.PointCloud":
        types = props["fields"]["items"]["properties"]["type"]["oneOf"]
        assert [(t["title"], t["const"]) for t in types][7] == ("FLOAT32", 7)
        assert len(types) == 9


def test_every_known_topic_has_a_defined_schema():
    for topic, names in TOPIC_SCHEMAS.items():
        assert all(n in SCHEMAS for n in names), topic


def test_everything_write_episode_writes_validates(tmp_path):
    from _episodes_common import make_episode

    path = write_episode(tmp_path / "ep.mcap", make_episode())
    n, problems = validate_file(path)
    assert problems == [] and n > 100


def test_validate_reports_a_schema_violation_with_file_and_topic(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "bad.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        sid = w.register_schema(
            name="foxglove.CameraCalibration",
            encoding="jsonschema",
            data=schema_json("foxglove.CameraCalibration").encode(),
        )
        ch = w.register_channel(topic="/camera/calibration", message_encoding="json", schema_id=sid)
        msg = {
            "timestamp": {"sec": 0, "nsec": 0},
            "frame_id": "camera",
            "width": 4,
            "height": 3,
            "distortion_model": "plumb_bob",
            "D": [],
            "K": [1.0] * 8,
            "R": [1.0] * 9,
            "P": [1.0] * 12,
        }
        w.add_message(channel_id=ch, log_time=0, publish_time=0, data=json.dumps(msg).encode())
        w.add_metadata("episode", {"role": "scene", "task": "x"})
        w.finish()
    n, problems = validate_file(path)
    assert n == 1 and len(problems) == 1
    assert problems[0].startswith(f"{path}: /camera/calibration: ") and "K" in problems[0] and "\n" not in problems[0]
