"""rosbag2 recordings with sqlite3 storage and ROS 1 bags, written by rosbags' own writers, read as the JSON sample.

The files are made at test time from the sample data: rosbags' rosbag2 writer with sqlite3
storage (metadata versions 8 and 9, and 4-7 as older rosbag2 releases leave them: no message
definitions, no type hashes), split into two ``.db3`` files; rosbags' rosbag1 writer with Noetic
types (uncompressed, bz2 and lz4 chunks, the camera pose on a latched ``/tf_static``).
"""

from __future__ import annotations

import os
import sqlite3
from pathlib import Path

import numpy as np
import pytest
import yaml
from _recordings import FRANKA_TOPICS, downgrade_rosbag2, franka_profile_text, write_rosbag1, write_rosbag2
from test_episodes_recordings import REFERENCE, _real_episodes, assert_same_episode

from ptcore.episodes import EpisodeError, read_episode, write_episode
from ptcore.episodes.sources import discover_episodes, recording_kind

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
FILES = ["reshelving/demonstration", "reshelving/scene_1", "cleaning/scene_3", "dressing/demonstration"]
CONTAINERS = {
    "sqlite3": lambda p, ep: write_rosbag2(p, ep, storage="sqlite3"),
    "ros1": lambda p, ep: write_rosbag1(p.with_suffix(".bag"), ep),
    "ros1-bz2": lambda p, ep: write_rosbag1(p.with_suffix(".bag"), ep, compression="bz2"),
    "ros1-lz4": lambda p, ep: write_rosbag1(p.with_suffix(".bag"), ep, compression="lz4"),
}


def _task_profile(tmp_path: Path, task: str) -> Path:
    """ROS 1 bags have no episode metadata record: the task comes from the profile's [episode]."""
    p = tmp_path / f"{task}.toml"
    p.write_text(f'[episode]\ntask = "{task}"\n')
    return p


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    root = tmp_path_factory.mktemp("bags")
    out = {}
    for stem in FILES:
        ep = read_episode(DATA / f"{stem}.mcap")
        for kind, fn in CONTAINERS.items():
            out[(kind, stem)] = fn(root / f"{kind}_{stem.replace('/', '_')}", ep)
    return out


class _Run:
    def __init__(self, returncode, stdout, stderr):
        self.returncode, self.stdout, self.stderr = returncode, stdout, stderr


def _pt(capsys, *args):
    """``pt ARGS`` in this process (an exception escaping main would be a traceback: the test fails)."""
    from ptcore.cli import main

    capsys.readouterr()
    rc = main([str(a) for a in args])
    out = capsys.readouterr()
    return _Run(rc, out.out, out.err)


# ----------------------------------------------------------------------------- reading


@pytest.mark.parametrize("kind", list(CONTAINERS))
@pytest.mark.parametrize("stem", FILES)
def test_a_bag_written_by_rosbags_reads_as_the_json_sample(bags, tmp_path, kind, stem):
    ref = read_episode(DATA / f"{stem}.mcap")
    path = bags[(kind, stem)]
    if kind == "sqlite3":  # custom_data carries the episode metadata
        ep = read_episode(path)
        assert recording_kind(path) == "rosbag2-sqlite3"
        assert_same_episode(ref, ep)
    else:
        ep = read_episode(path, profile=_task_profile(tmp_path, ref.task))
        assert recording_kind(path) == "ros1"
        assert_same_episode(ref, ep, metadata=False)  # labels to 1e-6, images pixel-exact, depth and clouds exact


@pytest.mark.parametrize("version", [4, 5, 6, 7, 8, 9])
def test_sqlite3_rosbag2_of_every_metadata_version_reads(tmp_path, version):
    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    bag = write_rosbag2(tmp_path / "bag", ref, storage="sqlite3", version=max(version, 8))
    if version < 8:
        downgrade_rosbag2(bag, version)
    db = sqlite3.connect(bag / "bag.db3")
    tables = {r[0] for r in db.execute("SELECT name FROM sqlite_master WHERE type='table'")}
    db.close()
    assert ("message_definitions" in tables) == (version >= 8)  # before Iron: types from rosbags' Humble store
    ep = read_episode(bag)
    if version >= 6:
        assert_same_episode(ref, ep)
    np.testing.assert_allclose(ep.positions, ref.positions, rtol=0, atol=1e-12)
    np.testing.assert_array_equal(ep.cameras[0].color, ref.cameras[0].color)
    assert ep.task == (ref.task if version >= 6 else "unknown")  # custom_data arrived in version 6


@pytest.mark.parametrize("compression", ["message", "file"])
def test_a_zstd_compressed_sqlite3_rosbag2_reads(tmp_path, compression):
    """``ros2 bag record --compression-mode message|file --compression-format zstd``."""
    ref = read_episode(DATA / "cleaning/scene_3.mcap")
    bag = write_rosbag2(tmp_path / "bag", ref, storage="sqlite3", compression=compression)
    assert any(f.suffix == ".zstd" for f in bag.iterdir()) == (compression == "file")
    assert_same_episode(ref, read_episode(bag))


def _cut(ep, lo, hi, cameras):
    import dataclasses

    out = dataclasses.replace(ep, cameras=list(ep.cameras) if cameras else [], point_clouds=[], keypoints=[])
    for f in (
        "stamps",
        "positions",
        "orientations",
        "velocities",
        "angular_velocities",
        "stiffness",
        "damping",
        "gripper",
    ):
        v = getattr(ep, f)
        setattr(out, f, None if v is None else v[lo:hi])
    return out


def test_a_sqlite3_rosbag2_split_into_two_db3_files_reads_as_one_episode(tmp_path):
    """``ros2 bag record --max-bag-size`` leaves ``<name>_0.db3``, ``<name>_1.db3``; metadata.yaml lists both."""
    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    m = len(ref)
    parts = [
        write_rosbag2(tmp_path / f"part{k}", _cut(ref, lo, hi, k == 0), storage="sqlite3")
        for k, (lo, hi) in enumerate(((0, m // 2), (m // 2, m)))
    ]
    bag = tmp_path / "demo"
    bag.mkdir()
    meta = yaml.safe_load((parts[0] / "metadata.yaml").read_text())
    for k, part in enumerate(parts):
        (part / f"part{k}.db3").rename(bag / f"demo_{k}.db3")
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = ["demo_0.db3", "demo_1.db3"]
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    ep = read_episode(bag)
    assert_same_episode(ref, ep)


def test_a_latched_tf_static_in_a_ros1_bag_holds_for_the_whole_episode(bags):
    from rosbags.rosbag1 import Reader

    path = bags[("ros1-lz4", "reshelving/scene_1")]
    with Reader(path) as r:
        latched = {c.topic: c.ext.latching for c in r.connections}
    assert latched["/tf_static"] == 1
    ref = read_episode(DATA / "reshelving/scene_1.mcap")
    np.testing.assert_allclose(read_episode(path).cameras[0].T_base_camera, ref.cameras[0].T_base_camera, atol=1e-9)


# ----------------------------------------------------------------------------- transport


def _franka_humble(tmp_path, stem):
    """A Humble user's bag: sqlite3, metadata version 5 (no message definitions), user topics, fr3_link0."""
    ref = read_episode(DATA / f"{stem}.mcap")
    bag = write_rosbag2(
        tmp_path / stem.replace("/", "_"),
        ref,
        topics=FRANKA_TOPICS,
        base="fr3_link0",
        optical=True,
        storage="sqlite3",
        version=8,
    )
    return downgrade_rosbag2(bag, 5)


def test_generalize_on_bags_gives_the_json_samples_transported_pose(tmp_path, bags):
    from ptcore.pipeline import generalize

    ref = generalize(DATA / "reshelving/demonstration.mcap", DATA / "reshelving/scene_1.mcap").transported
    profile = tmp_path / "franka.toml"
    profile.write_text(franka_profile_text(task="reshelving"))
    humble = [
        read_episode(_franka_humble(tmp_path, s), profile=profile)
        for s in ("reshelving/demonstration", "reshelving/scene_1")
    ]
    task = _task_profile(tmp_path, "reshelving")
    noetic = [
        read_episode(bags[("ros1-bz2", s)], profile=task) for s in ("reshelving/demonstration", "reshelving/scene_1")
    ]
    # neither a Humble bag (no custom_data before metadata version 6) nor a ROS 1 bag carries the
    # episode metadata: the tag size is given, as on the command line (-K tag_size=0.056)
    config = {"keypoint_options": {"tag_size": 0.056}}
    for d, s in (humble, noetic):
        got = generalize(d, s, config=config).transported
        assert np.max(np.linalg.norm(got.positions - ref.positions, axis=1)) < 0.5e-3
        np.testing.assert_allclose(np.abs(np.sum(got.orientations * ref.orientations, axis=1)), 1.0, atol=1e-6)


@pytest.mark.reference
@pytest.mark.skipif(
    not REFERENCE.is_dir(), reason="needs ../shared/reference-data (the authors' real robot recordings)"
)
def test_real_robot_cleaning_as_a_humble_bag_and_a_noetic_bag_reads_and_transports_alike(tmp_path):
    from ptcore.pipeline import PipelineConfig, generalize

    demo, scene = _real_episodes()
    profile = tmp_path / "panda.toml"
    profile.write_text(franka_profile_text(task="cleaning", base="panda_link0"))
    humble = []
    for name, ep in (("demo", demo), ("scene", scene)):
        bag = write_rosbag2(
            tmp_path / name,
            ep,
            topics=FRANKA_TOPICS,
            base="panda_link0",
            optical=True,
            metadata=False,
            storage="sqlite3",
            version=8,
        )
        humble.append(read_episode(downgrade_rosbag2(bag, 5), profile=profile))
    task = _task_profile(tmp_path, "cleaning")
    noetic = [
        read_episode(write_rosbag1(tmp_path / f"{name}.bag", ep, compression="lz4"), profile=task)
        for name, ep in (("demo", demo), ("scene", scene))
    ]
    config = PipelineConfig(keypoints="points")
    ref = generalize(demo, scene, config=config).transported
    for d, s in (humble, noetic):
        # real quaternions (norms 0.999995), real surface points in float32 (through the optical frame for Humble)
        assert_same_episode(demo, d, cloud_atol=2e-6, metadata=False)
        assert_same_episode(scene, s, cloud_atol=2e-6, metadata=False)
        got = generalize(d, s, config=config).transported
        assert np.max(np.linalg.norm(got.positions - ref.positions, axis=1)) < 0.5e-3


# ----------------------------------------------------------------------------- bad input


def _truncated_db3(tmp_path):
    bag = write_rosbag2(tmp_path / "bag", read_episode(DATA / "reshelving/scene_1.mcap"), storage="sqlite3")
    db = bag / "bag.db3"
    data = db.read_bytes()
    db.write_bytes(data[: len(data) // 2])
    return bag, db, "truncated sqlite3 database"


def _broken_chunk(tmp_path):
    from rosbags.rosbag1 import Reader

    path = write_rosbag1(
        tmp_path / "demo.bag",
        read_episode(DATA / "reshelving/demonstration.mcap"),
        compression="bz2",
        chunk_threshold=16 << 10,
    )
    with Reader(path) as r:
        chunks = sorted(r.chunks.values(), key=lambda c: c.datapos)
    assert len(chunks) > 3
    c = chunks[len(chunks) // 2]
    with open(path, "r+b") as f:
        f.seek(c.datapos + c.datasize // 2)
        f.write(b"\x00" * 16)
    return path, path, "damaged ROS 1 bag: a chunk cannot be read"


def _no_definition(tmp_path):
    path = write_rosbag1(
        tmp_path / "demo.bag", read_episode(DATA / "reshelving/demonstration.mcap"), skip_definition=("/ee/pose",)
    )
    return path, path, "/ee/pose: type geometry_msgs/PoseStamped: the bag has no message definition"


def _missing_file(tmp_path):
    bag = write_rosbag2(tmp_path / "bag", read_episode(DATA / "reshelving/scene_1.mcap"), storage="sqlite3")
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())
    meta["rosbag2_bagfile_information"]["relative_file_paths"].append("bag_1.db3")
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    return bag, bag / "metadata.yaml", "lists 'bag_1.db3', which is not in the folder"


def _not_a_recording(tmp_path):
    path = tmp_path / "notes.bag"
    path.write_text("my notes on the recording\n")
    return path, path, "not an MCAP file, a ROS 1 bag (v2.0) or a rosbag2 recording"


@pytest.mark.parametrize("make", [_truncated_db3, _broken_chunk, _no_definition, _missing_file, _not_a_recording])
def test_bad_input_is_one_line_naming_the_file_and_nothing_is_written(tmp_path, make, capsys):
    path, named, what = make(tmp_path)
    with pytest.raises(ValueError) as info:
        read_episode(path)
    text = str(info.value)
    assert text.startswith(f"{named}: ") and what in text and "\n" not in text, text
    assert "MCAP file:" not in text and "corrupt MCAP" not in text  # a bag is never called a damaged MCAP file
    out = tmp_path / "out"
    out.mkdir()
    for args, rc in (
        (("episode", "validate", path), 1),
        (("episode", "info", path), 1),
        (("episode", "convert", path, out / "x.mcap"), 1),
    ):
        r = _pt(capsys, *args)
        assert r.returncode == rc, (args, r.stdout, r.stderr)
        assert "Traceback" not in r.stderr + r.stdout and str(named) in r.stderr + r.stdout
        lines = [ln for ln in r.stderr.splitlines() if ln.strip()]
        assert len(lines) <= 1, r.stderr
    assert os.listdir(out) == []  # nothing written, no temp file left


def test_a_truncated_ros1_bag_says_its_index_cannot_be_read(tmp_path):
    path = write_rosbag1(tmp_path / "demo.bag", read_episode(DATA / "reshelving/demonstration.mcap"))
    data = path.read_bytes()
    path.write_bytes(data[: len(data) - 2000])
    with pytest.raises(EpisodeError, match=r"demo.bag: \(no topic read\): damaged ROS 1 bag: its index cannot be read"):
        read_episode(path)


# ----------------------------------------------------------------------------- discovery and commands


def test_discovery_takes_mcap_files_rosbag2_folders_of_either_storage_and_bags(tmp_path):
    from ptcore.pipeline import find_episodes

    scene = read_episode(DATA / "reshelving/scene_1.mcap")
    (tmp_path / "demonstration.mcap").write_bytes((DATA / "reshelving/demonstration.mcap").read_bytes())
    write_rosbag2(tmp_path / "scene_mcap", scene)
    write_rosbag2(tmp_path / "scene_sqlite", scene, storage="sqlite3")
    write_rosbag1(tmp_path / "scene_ros1.bag", scene, compression="lz4")
    (tmp_path / "sub").mkdir()
    write_rosbag1(tmp_path / "sub" / "demo_ros1.bag", read_episode(DATA / "reshelving/demonstration.mcap"))
    (tmp_path / "old.bag").write_bytes(b"#ROSBAG V1.2\n")
    found, skipped = discover_episodes(tmp_path)
    assert found == sorted(
        [
            tmp_path / "demonstration.mcap",
            tmp_path / "scene_mcap",
            tmp_path / "scene_sqlite",
            tmp_path / "scene_ros1.bag",
            tmp_path / "sub" / "demo_ros1.bag",
        ]
    )
    assert [(p.name, "only v2.0 is read" in why) for p, why in skipped] == [("old.bag", True)]
    assert {p.name: recording_kind(p) for p in found} == {
        "demonstration.mcap": "mcap",
        "scene_mcap": "rosbag2",
        "scene_sqlite": "rosbag2-sqlite3",
        "scene_ros1.bag": "ros1",
        "demo_ros1.bag": "ros1",
    }
    assert (
        recording_kind(tmp_path) is None
        and recording_kind(tmp_path / "scene_sqlite" / "scene_sqlite.db3") == "rosbag2-sqlite3"
    )
    scenes, _ = find_episodes([tmp_path], role="scene")
    assert scenes == [tmp_path / "scene_mcap", tmp_path / "scene_ros1.bag", tmp_path / "scene_sqlite"]


def test_info_and_starter_profile_on_a_humble_bag(tmp_path, capsys):
    bag = _franka_humble(tmp_path, "cleaning/scene_3")
    out = tmp_path / "starter.toml"
    r = _pt(capsys, "episode", "info", bag, "--profile-out", out)
    assert r.returncode == 0, r.stderr
    assert "(rosbag2 sqlite3, 1 file(s), " in r.stdout and "sensor_msgs/msg/PointCloud2" in r.stdout
    ref = read_episode(DATA / "cleaning/scene_3.mcap")
    ep = read_episode(bag, profile=out)
    assert ep.metadata["base_frame"] == "fr3_link0"
    np.testing.assert_allclose(ep.point_clouds[0].points, ref.point_clouds[0].points, atol=2e-6)
    np.testing.assert_array_equal(ep.cameras[0].color, ref.cameras[0].color)


def test_convert_writes_the_roles_topics_the_profile_applied_and_the_metadata_record(tmp_path, capsys):
    from mcap.reader import make_reader

    profile = tmp_path / "franka.toml"
    profile.write_text(franka_profile_text(task="cleaning"))
    bag = _franka_humble(tmp_path, "cleaning/scene_3")
    out = tmp_path / "scene.mcap"
    r = _pt(capsys, "episode", "convert", bag, out, "--profile", profile)
    assert r.returncode == 0, r.stderr
    with open(out, "rb") as f:  # the reading side's own library
        reader = make_reader(f)
        summary = reader.get_summary()
        topics = {c.topic for c in summary.channels.values()}
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
    assert topics == {"/camera/color", "/camera/depth", "/camera/calibration", "/tf", "/scene/points"}
    assert meta["episode"]["task"] == "cleaning" and meta["episode"]["role"] == "scene"
    assert meta["episode"]["base_frame"] == "fr3_link0"
    ref = read_episode(DATA / "cleaning/scene_3.mcap")
    ep = read_episode(out)
    assert_same_episode(ref, ep, cloud_atol=2e-6, metadata=False)
    assert ep.metadata["converted_from"] == {"path": bag.name, "container": "rosbag2 recording (sqlite3 storage)"}
    before = out.read_bytes()
    r = _pt(capsys, "episode", "convert", bag, out, "--profile", profile)  # exists: refused, untouched
    assert r.returncode == 1 and "already exists" in r.stderr and out.read_bytes() == before
    r = _pt(capsys, "episode", "convert", out, out)
    assert r.returncode == 1 and "is an input of this run" in r.stderr


def test_ros2_output_with_sqlite3_storage_reads_back_with_rosbags_and_the_reader(tmp_path):
    from rosbags.rosbag2 import Reader

    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    p = tmp_path / "franka.toml"
    p.write_text(franka_profile_text())
    out = write_episode(tmp_path / "out" / "transported", ref, format="ros2", profile=p, storage="sqlite3")
    assert sorted(os.listdir(out)) == ["metadata.yaml", "transported.db3"]
    assert sorted(os.listdir(tmp_path / "out")) == ["transported"]
    info = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert info["storage_identifier"] == "sqlite3" and info["version"] == 8
    with Reader(out) as r:  # the reading side's own library
        types = {c.topic: c.msgtype for c in r.connections}
        n = sum(1 for _ in r.messages())
    assert types[FRANKA_TOPICS["pose"]] == "geometry_msgs/msg/PoseStamped" and n == 5 * len(ref)
    back = read_episode(out, profile=p)
    for f in ("positions", "orientations", "velocities", "angular_velocities", "stiffness", "damping", "gripper"):
        np.testing.assert_allclose(getattr(back, f), getattr(ref, f), atol=1e-12, err_msg=f)
    assert back.task == ref.task


def test_generalize_writes_a_sqlite3_rosbag2_with_storage_and_refuses_storage_without_ros2(tmp_path, capsys):
    demo, scene = DATA / "reshelving/demonstration.mcap", DATA / "reshelving/scene_1.mcap"
    out = tmp_path / "transported"
    r = _pt(
        capsys,
        "generalize",
        demo,
        scene,
        "-o",
        out,
        "--output-format",
        "ros2",
        "--storage",
        "sqlite3",
        "--no-prefect",
        "--cache",
        "none",
    )
    assert r.returncode == 0, r.stderr
    assert sorted(os.listdir(out)) == ["metadata.yaml", "transported.db3"]
    assert read_episode(out).positions.shape[1] == 3
    r = _pt(capsys, "generalize", demo, scene, "-o", tmp_path / "x.mcap", "--storage", "sqlite3", "--no-prefect")
    assert r.returncode == 1 and "--storage sqlite3" in r.stderr and "--output-format ros2" in r.stderr
    assert not (tmp_path / "x.mcap").exists()


def test_a_bag_is_known_by_its_content_not_its_name(tmp_path, bags):
    """A ROS 1 bag saved as .mcap is read as a bag; a damaged .mcap is still reported as MCAP damage."""
    renamed = tmp_path / "demo.mcap"
    renamed.write_bytes(bags[("ros1", "reshelving/demonstration")].read_bytes())
    assert recording_kind(renamed) == "ros1"
    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    np.testing.assert_allclose(read_episode(renamed).positions, ref.positions, atol=1e-12)
    lone = tmp_path / "lone.db3"  # a .db3 without its metadata.yaml: rosbags reads the database alone
    lone.write_bytes(
        (bags[("sqlite3", "reshelving/demonstration")] / "sqlite3_reshelving_demonstration.db3").read_bytes()
    )
    assert recording_kind(lone) == "rosbag2-sqlite3"
    np.testing.assert_allclose(read_episode(lone).positions, ref.positions, atol=1e-12)
    broken = tmp_path / "broken.mcap"
    broken.write_bytes(b"\x00" * 64)
    with pytest.raises(EpisodeError, match="broken.mcap: .*MCAP"):
        read_episode(broken)


def test_reading_labels_of_a_ros1_bag_holds_the_index_of_their_topics_only(tmp_path):
    """rosbags keeps one object per message of every connection it indexes; other topics' index is skipped."""
    from ptcore.episodes import LABEL_TOPICS
    from ptcore.episodes.rosbag1 import _open

    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    path = write_rosbag1(tmp_path / "demo.bag", ref, chunk_threshold=4 << 10)  # many chunks, each a few messages
    reader = _open(path, topics=["/ee/pose"])
    try:
        held = {c.topic: len(reader.indexes[c.id]) for c in reader.connections}
        n_chunks = len(reader.chunk_infos)
    finally:
        reader.close()
    assert n_chunks > 20 and held["/ee/pose"] == len(ref)
    assert sum(held.values()) - held["/ee/pose"] <= 10  # at most the first index record, which rosbags parses itself
    ep = read_episode(path, topics=LABEL_TOPICS)
    for f in ("stamps", "positions", "orientations", "velocities", "stiffness", "damping", "gripper"):
        np.testing.assert_allclose(getattr(ep, f), getattr(ref, f), rtol=0, atol=1e-12, err_msg=f)
    assert ep.cameras == []


def _set_definition(bag: Path, typename: str, encoding: str, text: str) -> None:
    db = sqlite3.connect(bag / f"{bag.name}.db3")
    with db:
        n = db.execute(
            "UPDATE message_definitions SET encoding = ?, encoded_message_definition = ? WHERE topic_type = ?",
            (encoding, text, typename),
        ).rowcount
    db.close()
    assert n == 1


def test_sqlite3_message_definitions_in_ros2idl_read_and_a_garbled_one_is_one_line(tmp_path):
    from test_episodes_recordings import _IDL

    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    bag = write_rosbag2(tmp_path / "idl", ref, storage="sqlite3")
    sep = "=" * 80 + "\n"
    _set_definition(
        bag,
        "geometry_msgs/msg/PoseStamped",
        "ros2idl",
        "".join(f"{sep}IDL: {name}\n{text}\n" for name, text in _IDL.items()),
    )
    ep = read_episode(bag)
    np.testing.assert_allclose(ep.positions, ref.positions, rtol=0, atol=1e-12)
    np.testing.assert_allclose(ep.orientations, ref.orientations, rtol=0, atol=1e-12)

    bad = write_rosbag2(tmp_path / "bad", ref, storage="sqlite3")
    _set_definition(bad, "geometry_msgs/msg/TwistStamped", "ros2msg", "this is not { a message definition")
    with pytest.raises(
        EpisodeError,
        match=r"bad/bad.db3: /ee/twist: type geometry_msgs/msg/TwistStamped: the bag's message "
        r"definition cannot be parsed \(",
    ):
        read_episode(bad)
    assert len(read_episode(bad, topics=["/ee/pose"])) == len(ref)  # a topic not read is never resolved
