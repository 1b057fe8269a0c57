"""Strict reading: damaged bytes are caught by the CRCs, and every field a message needs must be there."""

from __future__ import annotations

import json
import re

import numpy as np
import pytest
from _episodes_common import make_episode, rewrite_mcap

from ptcore.episodes import EpisodeError, read_episode, write_episode
from ptcore.episodes.inspect import validate_file


def _pose(ns, x=0.1):
    return {
        "timestamp": {"sec": ns // 10**9, "nsec": ns % 10**9},
        "frame_id": "base",
        "pose": {"position": {"x": x, "y": 0.0, "z": 0.3}, "orientation": {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}},
    }


def _write_poses(path, messages, *, chunked=True, data_crc=False, compression="zstd"):
    from mcap.writer import CompressionType, Writer

    from ptcore.episodes.schemas import schema_json

    with open(path, "wb") as f:
        w = Writer(
            f,
            use_chunking=chunked,
            enable_data_crcs=data_crc,
            compression={"zstd": CompressionType.ZSTD, "none": CompressionType.NONE}[compression],
        )
        w.start(profile="", library="test")
        sid = w.register_schema(
            name="foxglove.PoseInFrame", encoding="jsonschema", data=schema_json("foxglove.PoseInFrame").encode()
        )
        ch = w.register_channel(topic="/ee/pose", message_encoding="json", schema_id=sid)
        for i, m in enumerate(messages):
            ns = (i + 1) * 100_000_000
            w.add_message(
                channel_id=ch, log_time=ns, publish_time=ns, data=json.dumps(m(ns) if callable(m) else m).encode()
            )
        w.add_metadata("episode", {"role": "demonstration", "task": "x"})
        w.finish()
    return path


def _flip_digit(path, needle=b'"x":0.123456'):
    data = bytearray(path.read_bytes())
    i = data.find(needle)
    assert i >= 0, "the digit to change must be in the file uncompressed"
    data[i + len(needle) - 1] = ord("7")
    path.write_bytes(bytes(data))


def test_a_digit_changed_inside_an_uncompressed_chunk_fails_the_chunk_crc(tmp_path):
    ep = make_episode(with_camera=False)
    ep.positions[3, 0] = 0.123456
    path = write_episode(tmp_path / "ep.mcap", ep, compression="none")
    assert read_episode(path).positions[3, 0] == 0.123456
    raw = path.read_bytes()
    needle = b'"x":0.123456'
    assert raw.count(needle) == 1
    _flip_digit(path, needle)
    with pytest.raises(EpisodeError) as info:
        read_episode(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: ") and "crc" in msg.lower() and "\n" not in msg
    n, problems = validate_file(path)
    assert problems and "crc" in problems[0].lower()


def test_a_changed_byte_in_an_unchunked_file_fails_the_data_section_crc(tmp_path):
    msgs = [lambda ns: _pose(ns)] * 3 + [lambda ns: _pose(ns, x=0.123456)] + [lambda ns: _pose(ns)] * 3
    path = _write_poses(tmp_path / "p.mcap", msgs, chunked=False, data_crc=True)
    assert read_episode(path).positions[3, 0] == 0.123456
    _flip_digit(path, b'"x": 0.123456')
    with pytest.raises(EpisodeError, match="crc validation failed in DataEnd"):
        read_episode(path)
    assert "crc validation failed in DataEnd" in validate_file(path)[1][0]


def test_a_changed_metadata_byte_outside_the_chunks_fails_the_data_section_crc(tmp_path):
    path = _write_poses(tmp_path / "p.mcap", [lambda ns: _pose(ns)] * 5, chunked=True, data_crc=True)
    assert read_episode(path).task == "x"
    data = bytearray(path.read_bytes())
    i = data.find(b"task\x01\x00\x00\x00x")
    assert i >= 0 and data.count(b"task\x01\x00\x00\x00x") == 1
    data[i + 8] = ord("y")
    path.write_bytes(bytes(data))
    with pytest.raises(EpisodeError, match="data section CRC mismatch"):
        read_episode(path)
    assert "data section CRC mismatch" in validate_file(path)[1][0]


@pytest.mark.parametrize(
    "drop, field",
    [
        (("pose",), "pose"),
        (("pose", "position"), "pose.position"),
        (("pose", "position", "z"), "pose.position.z"),
        (("pose", "orientation"), "pose.orientation"),
        (("pose", "orientation", "w"), "pose.orientation.w"),
    ],
)
def test_a_pose_message_without_a_required_field_is_an_error_with_its_index(tmp_path, drop, field):
    def broken(ns):
        m = _pose(ns)
        d = m
        for k in drop[:-1]:
            d = d[k]
        del d[drop[-1]]
        return m

    msgs = [lambda ns: _pose(ns)] * 4 + [broken] + [lambda ns: _pose(ns)] * 2
    path = _write_poses(tmp_path / "p.mcap", msgs)
    with pytest.raises(EpisodeError) as info:
        read_episode(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: /ee/pose: message 4 ") and "\n" not in msg
    assert re.search(rf"missing field {re.escape(field)}\b", msg), msg
    n, problems = validate_file(path)
    assert len(problems) == 1 and problems[0] == msg  # pt episode validate reports the same


@pytest.mark.parametrize(
    "value, what",
    [
        ("abc", "must be a number, got str 'abc'"),
        (True, "must be a number, got bool"),
        (None, "NaN or null in pose.position.z"),
        ([1], "must be a number, got list"),
    ],
)
def test_a_field_of_the_wrong_type_is_an_error_naming_it(tmp_path, value, what):
    def broken(ns):
        m = _pose(ns)
        m["pose"]["position"]["z"] = value
        return m

    path = _write_poses(tmp_path / "p.mcap", [lambda ns: _pose(ns), broken])
    with pytest.raises(EpisodeError, match=rf"/ee/pose: message 1 .*{re.escape(what)}"):
        read_episode(path)


def test_a_timestamp_that_is_not_a_time_is_an_error(tmp_path):
    def broken(ns):
        m = _pose(ns)
        m["timestamp"] = {"sec": "1", "nsec": 0}
        return m

    path = _write_poses(tmp_path / "p.mcap", [lambda ns: _pose(ns), broken])
    with pytest.raises(EpisodeError, match=r"message 1 .*timestamp must be integer sec and nsec"):
        read_episode(path)


def test_labels_missing_their_values_name_topic_and_index(tmp_path):
    ep = make_episode(with_camera=False)
    path = write_episode(tmp_path / "ep.mcap", ep, compression="none")
    data = path.read_bytes()
    # same length edit: the 3rd twist message loses its "linear" key (renamed), the CRC is recomputed by rewriting
    out = tmp_path / "edited.mcap"
    rewrite_mcap(path, out, "/ee/twist", lambda k, p: p.replace(b'"linear"', b'"lineal"') if k == 2 else p)
    assert len(data) > 0
    with pytest.raises(EpisodeError, match=r"/ee/twist: message 2 .*missing field linear"):
        read_episode(out)
    np.testing.assert_allclose(read_episode(path).velocities, ep.velocities)
