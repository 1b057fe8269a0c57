"""The MCAP episode writer's label messages, read back with the mcap library: the bytes ``json.dumps`` of
each message dict in its schema would give, the same topics, schemas, encodings, times and sequence
numbers, in time order with the topics' order at equal times."""

from __future__ import annotations

import json

import numpy as np
import pytest
from mcap.reader import make_reader

from ptcore.episodes import write_episode
from ptcore.episodes.schemas import TOPIC_SCHEMAS
from tests._episodes_common import make_episode


def _time(n: int) -> dict:
    return {"sec": n // 1_000_000_000, "nsec": n % 1_000_000_000}


def _xyz(v) -> dict:
    return {"x": float(v[0]), "y": float(v[1]), "z": float(v[2])}


def _label_dicts(ep) -> dict[str, list[tuple[int, dict]]]:
    """The label topics' messages as dicts in their schemas (schemas/), written out field by field."""
    ns = [int(round(float(s) * 1e9)) for s in ep.stamps]
    out: dict[str, list] = {"/ee/pose": [], "/ee/twist": []}
    for i, n in enumerate(ns):
        q = ep.orientations[i]
        pose = {"position": _xyz(ep.positions[i]), "orientation": {**_xyz(q), "w": float(q[3])}}
        out["/ee/pose"].append((n, {"timestamp": _time(n), "frame_id": "base", "pose": pose}))
        twist = {"timestamp": _time(n), "frame_id": "base", "linear": _xyz(ep.velocities[i])}
        if ep.angular_velocities is not None:
            twist["angular"] = _xyz(ep.angular_velocities[i])
        out["/ee/twist"].append((n, twist))
    for topic, arr in (("/ee/stiffness", ep.stiffness), ("/ee/damping", ep.damping)):
        out[topic] = [
            (n, {"timestamp": _time(n), "frame_id": "base", "matrix": [float(v) for v in arr[i].reshape(9)]})
            for i, n in enumerate(ns)
        ]
    out["/ee/gripper"] = [(n, {"timestamp": _time(n), "value": float(ep.gripper[i])}) for i, n in enumerate(ns)]
    for topic, arr in (("/ee/pose_std", ep.position_std), ("/ee/twist_var", ep.velocity_var)):
        out[topic] = [
            (n, {"timestamp": _time(n), "frame_id": "base", "vector": _xyz(arr[i])}) for i, n in enumerate(ns)
        ]
    return out


def _read(path):
    with open(path, "rb") as f:
        reader = make_reader(f)
        return [(s.name, s.encoding, c.topic, c.message_encoding, m) for s, c, m in reader.iter_messages()]


@pytest.mark.parametrize("angular", [True, False])
def test_label_messages_are_the_json_of_their_message_dicts(tmp_path, angular):
    ep = make_episode(m=57)
    ep.positions[3] = [-0.0, 1e-17, 123456789.125]  # a negative zero, a tiny and a large value: repr as json writes
    if not angular:
        ep.angular_velocities = None
    path = write_episode(tmp_path / "ep.mcap", ep)
    read = _read(path)
    expected = _label_dicts(ep)
    for topic, messages in expected.items():
        got = [(sn, se, me, m) for sn, se, t, me, m in read if t == topic]
        assert len(got) == len(messages), topic
        for k, ((sn, se, me, m), (n, d)) in enumerate(zip(got, messages, strict=True)):
            assert (sn, se, me) == (TOPIC_SCHEMAS[topic][0], "jsonschema", "json")
            assert m.data == json.dumps(d, separators=(",", ":"), allow_nan=False).encode(), (topic, k)
            assert (m.log_time, m.publish_time, m.sequence) == (n, n, k)
    assert ("angular" in json.loads(next(m.data for *_, t, _, m in read if t == "/ee/twist"))) is angular


def test_messages_are_in_time_order_with_the_topics_order_at_equal_times(tmp_path):
    ep = make_episode(m=9)
    read = _read(write_episode(tmp_path / "ep.mcap", ep))
    times = [m.log_time for *_, m in read]
    assert times == sorted(times)
    last = [t for _, _, t, _, m in read if m.log_time == times[-1]]
    assert last == [
        "/ee/pose",
        "/ee/twist",
        "/ee/stiffness",
        "/ee/damping",
        "/ee/gripper",
        "/ee/pose_std",
        "/ee/twist_var",
    ]
    # the camera, cloud and keypoint messages at t = 0 come before the labels (first stamp 0.1 s)
    early = [t for _, _, t, _, m in read if m.log_time == 0]
    assert early == [
        "/camera/calibration",
        "/tf",
        "/camera/color",
        "/camera/depth",
        "/scene/points",
        "/scene/keypoints",
    ]


def test_a_pose_without_orientations_is_refused_naming_the_field(tmp_path):
    ep = make_episode(m=5, with_camera=False)
    ep.orientations = None
    with pytest.raises(ValueError, match=r"ep\.mcap: /ee/pose: orientations"):
        write_episode(tmp_path / "ep.mcap", ep)
    assert not (tmp_path / "ep.mcap").exists()


def test_non_float_label_arrays_are_written_as_floats(tmp_path):
    ep = make_episode(m=4, with_camera=False)
    ep.gripper = np.array([1, 0, 1, 0])  # Episode makes them float64: the message says 1.0, as before
    read = _read(write_episode(tmp_path / "ep.mcap", ep))
    values = [json.loads(m.data)["value"] for *_, t, _, m in read if t == "/ee/gripper"]
    assert values == [1.0, 0.0, 1.0, 0.0] and all(isinstance(v, float) for v in values)
