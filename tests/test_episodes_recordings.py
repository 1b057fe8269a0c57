"""Recordings written by other people's tools read as the project's own files (and transport alike).

The files are generated at test time from the sample data by the tools themselves: rosbags'
rosbag2 writer (CDR), the foxglove-sdk MCAP writer (protobuf) and mcap-ros1-support's writer.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
import pytest
from _recordings import FRANKA_TOPICS, OPTICAL, franka_profile_text, write_foxglove, write_ros1, write_rosbag2

from ptcore.episodes import EpisodeError, load_profile, read_episode, write_episode

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
WRITERS = {"rosbag2": write_rosbag2, "foxglove": write_foxglove, "ros1": write_ros1}
FILES = ["reshelving/demonstration", "reshelving/scene_1", "cleaning/scene_3", "dressing/demonstration"]


def _name(writer: str, stem: str) -> str:
    return stem.replace("/", "_") + ("" if writer == "rosbag2" else ".mcap")


@pytest.fixture(scope="module")
def recordings(tmp_path_factory):
    root = tmp_path_factory.mktemp("recordings")
    out = {}
    for w in WRITERS:
        (root / w).mkdir()
    for stem in FILES:
        ep = read_episode(DATA / f"{stem}.mcap")
        for w, fn in WRITERS.items():
            out[(w, stem)] = fn(root / w / _name(w, stem), ep)
    return out


def assert_same_episode(ref, ep, *, depth_atol=0.0, cloud_atol=0.0, metadata=True):
    assert ep.role == ref.role and ep.task == ref.task
    for f in (
        "stamps",
        "positions",
        "orientations",
        "velocities",
        "angular_velocities",
        "stiffness",
        "damping",
        "gripper",
        "position_std",
        "velocity_var",
    ):
        a, b = getattr(ref, f), getattr(ep, f)
        assert (a is None) == (b is None), f
        if a is not None:
            np.testing.assert_allclose(b, a, rtol=0, atol=1e-6, err_msg=f)
    assert len(ep.cameras) == len(ref.cameras)
    for c, d in zip(ref.cameras, ep.cameras, strict=False):
        assert d.stamp == c.stamp
        np.testing.assert_array_equal(d.color, c.color)  # pixel-exact
        np.testing.assert_allclose(d.depth, c.depth, rtol=0, atol=depth_atol)
        np.testing.assert_allclose(d.K, c.K, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d.distortion, c.distortion, rtol=0, atol=1e-12)
        np.testing.assert_allclose(d.T_base_camera, c.T_base_camera, rtol=0, atol=1e-9)
    assert len(ep.point_clouds) == len(ref.point_clouds)
    for c, d in zip(ref.point_clouds, ep.point_clouds, strict=False):
        assert d.points.shape == c.points.shape and d.frame_id == "base"
        np.testing.assert_allclose(d.points, c.points, rtol=0, atol=cloud_atol)
    if metadata:
        assert {k: v for k, v in ep.metadata.items() if k != "base_frame"} == ref.metadata


@pytest.mark.parametrize("writer", list(WRITERS))
@pytest.mark.parametrize("stem", FILES)
def test_a_recording_written_by_another_tool_reads_as_the_json_sample(recordings, writer, stem):
    ref = read_episode(DATA / f"{stem}.mcap")
    ep = read_episode(recordings[(writer, stem)])
    assert_same_episode(ref, ep)


def test_16uc1_depth_reads_in_metres_to_the_millimetre(tmp_path):
    ref = read_episode(DATA / "reshelving/scene_1.mcap")
    ep = read_episode(write_rosbag2(tmp_path / "bag", ref, depth_16uc1=True, compressed_color=True))
    assert_same_episode(ref, ep, depth_atol=0.5e-3 + 1e-6)
    assert ep.cameras[0].depth.dtype == np.float32


def _franka(tmp_path, stem, metadata=True):
    ref = read_episode(DATA / f"{stem}.mcap")
    bag = write_rosbag2(
        tmp_path / stem.replace("/", "_"), ref, topics=FRANKA_TOPICS, base="fr3_link0", optical=True, metadata=metadata
    )
    return ref, bag


def test_a_rosbag2_with_user_topics_a_base_link_and_an_optical_frame_cloud_reads_with_a_profile(tmp_path):
    profile = tmp_path / "franka.toml"
    profile.write_text(franka_profile_text(task="cleaning"))
    ref, bag = _franka(tmp_path, "cleaning/scene_3", metadata=False)
    ep = read_episode(bag, profile=profile)
    # the cloud was written in the camera's optical frame (float32) and comes back in fr3_link0
    assert_same_episode(ref, ep, cloud_atol=2e-6, metadata=False)
    assert ep.task == "cleaning" and ep.role == "scene" and ep.metadata["base_frame"] == "fr3_link0"
    assert ep.cameras[0].frame_id == OPTICAL
    # without the profile the roles are still found by type, but the base frame is unknown
    with pytest.raises(
        EpisodeError, match="no transform from frame 'camera_color_optical_frame' to the base frame 'base'"
    ):
        read_episode(bag)


def test_the_profile_example_transports_like_the_json_sample(tmp_path):
    from ptcore.pipeline import generalize

    profile = tmp_path / "franka.toml"
    profile.write_text(franka_profile_text())
    demo = DATA / "reshelving/demonstration.mcap"
    scene = DATA / "reshelving/scene_1.mcap"
    ref = generalize(demo, scene).transported
    _, bag_d = _franka(tmp_path, "reshelving/demonstration")
    _, bag_s = _franka(tmp_path, "reshelving/scene_1")
    d, s = read_episode(bag_d, profile=profile), read_episode(bag_s, profile=profile)
    got = generalize(d, s).transported
    assert np.max(np.linalg.norm(got.positions - ref.positions, axis=1)) < 0.5e-3


@pytest.mark.parametrize("writer", list(WRITERS))
def test_generalize_on_each_tools_files_gives_the_json_samples_transported_pose(recordings, writer):
    from ptcore.pipeline import generalize

    ref = generalize(DATA / "reshelving/demonstration.mcap", DATA / "reshelving/scene_1.mcap").transported
    got = generalize(
        recordings[(writer, "reshelving/demonstration")], recordings[(writer, "reshelving/scene_1")]
    ).transported
    assert np.max(np.linalg.norm(got.positions - ref.positions, axis=1)) < 0.5e-3
    np.testing.assert_allclose(got.orientations, ref.orientations, atol=1e-6)


def test_generalize_with_16uc1_depth_stays_within_2_mm(tmp_path):
    from ptcore.pipeline import generalize

    # cleaning without its clouds: the grid keypoints come from the depth image (millimetres in 16UC1)
    demo, scene = read_episode(DATA / "cleaning/demonstration.mcap"), read_episode(DATA / "cleaning/scene_1.mcap")
    demo.point_clouds, scene.point_clouds = [], []
    ref = generalize(demo, scene).transported
    d = write_rosbag2(tmp_path / "d", demo, depth_16uc1=True)
    s = write_rosbag2(tmp_path / "s", scene, depth_16uc1=True)
    got = generalize(d, s).transported
    err = np.max(np.linalg.norm(got.positions - ref.positions, axis=1))
    assert 0 < err < 2e-3  # the depth did change (0.12 mm quantum -> 1 mm), the transport by under 2 mm


# ----------------------------------------------------------------------------- topics that are not needed


def _add_foreign_topics(src: Path, dst: Path, garbage: bool = True) -> Path:
    """``src`` (the project's JSON layout) plus a CDR /joint_states and a protobuf /diagnostics topic.

    With ``garbage`` their payloads are not valid CDR/protobuf: reading works only if they are never decoded.
    """
    from mcap.reader import make_reader
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    js_def, _ = ts.generate_msgdef("sensor_msgs/msg/JointState", ros_version=2)
    with open(src, "rb") as f_in, open(dst, "wb") as f_out:
        reader = make_reader(f_in)
        w = Writer(f_out)
        w.start(profile="", library="test")
        schemas, channels = {}, {}
        extra_s = w.register_schema(name="sensor_msgs/msg/JointState", encoding="ros2msg", data=js_def.encode())
        extra_c = w.register_channel(topic="/joint_states", message_encoding="cdr", schema_id=extra_s)
        pb_s = w.register_schema(name="diagnostic.Status", encoding="protobuf", data=b"\x01\x02not a descriptor")
        pb_c = w.register_channel(topic="/diagnostics", message_encoding="protobuf", schema_id=pb_s)
        for schema, channel, message in reader.iter_messages():
            if schema.id not in schemas:
                schemas[schema.id] = w.register_schema(name=schema.name, encoding=schema.encoding, data=schema.data)
            if channel.id not in channels:
                channels[channel.id] = w.register_channel(
                    topic=channel.topic, message_encoding=channel.message_encoding, schema_id=schemas[schema.id]
                )
            w.add_message(
                channel_id=channels[channel.id],
                log_time=message.log_time,
                publish_time=message.publish_time,
                data=message.data,
            )
            w.add_message(
                channel_id=extra_c,
                log_time=message.log_time,
                publish_time=message.log_time,
                data=b"\xff" * 7 if garbage else b"",
            )
            w.add_message(channel_id=pb_c, log_time=message.log_time, publish_time=message.log_time, data=b"\xff\xff")
        for record in reader.iter_metadata():
            w.add_metadata(record.name, record.metadata)
        w.finish()
    return dst


def test_a_json_episode_with_extra_cdr_and_protobuf_topics_reads_as_before(tmp_path):
    src = DATA / "reshelving/demonstration.mcap"
    path = _add_foreign_topics(src, tmp_path / "extra.mcap")
    assert_same_episode(read_episode(src), read_episode(path))
    # the same topics with a role make the reader decode them, and their damage is one line
    bad = tmp_path / "bad.toml"
    bad.write_text('[topics]\ngripper = "/joint_states"\n')
    with pytest.raises(EpisodeError, match=r"/joint_states: message 0 .*cannot be decoded as cdr") as info:
        read_episode(path, profile=bad)
    assert "\n" not in str(info.value)


def test_info_lists_skipped_topics_with_encoding_and_schema_and_the_roles(tmp_path, capsys):
    from ptcore.cli import main

    path = _add_foreign_topics(DATA / "reshelving/demonstration.mcap", tmp_path / "extra.mcap")
    assert main(["episode", "info", str(path)]) == 0
    out = capsys.readouterr().out
    line = next(x for x in out.splitlines() if "/joint_states" in x)
    assert "cdr" in line and "sensor_msgs/msg/JointState" in line and "skipped" in line
    line = next(x for x in out.splitlines() if "/diagnostics" in x)
    assert "protobuf" in line and "skipped" in line
    line = next(x for x in out.splitlines() if x.strip().startswith("/ee/pose "))
    assert "role pose" in line


# ----------------------------------------------------------------------------- profiles


def test_info_writes_a_starter_profile_that_reads_the_recording(tmp_path, capsys):
    from ptcore.cli import main

    ref, bag = _franka(tmp_path, "cleaning/scene_3")
    out = tmp_path / "guess.toml"
    assert main(["episode", "info", str(bag), "--profile-out", str(out)]) == 0
    text = capsys.readouterr().out
    assert "role color" in next(x for x in text.splitlines() if "/camera/camera/color/image_raw " in x)
    profile = load_profile(out)
    assert profile.base_frame == "fr3_link0"  # the frame of the TF tree's root
    assert profile.topic("depth") == FRANKA_TOPICS["depth"] and profile.topic("points") == FRANKA_TOPICS["points"]
    assert profile.topic("calibration") == FRANKA_TOPICS["calibration"]
    assert_same_episode(ref, read_episode(bag, profile=out), cloud_atol=2e-6)
    # never over an existing file
    assert main(["episode", "info", str(bag), "--profile-out", str(out)]) == 2
    assert "exists" in capsys.readouterr().err


@pytest.mark.parametrize(
    "text, match",
    [
        ('[topics]\nposition = "/x"\n', r"topics\.position: not a role \(roles: pose, twist"),
        ('basefame = "x"\n', r"basefame: unknown key"),
        ("[topics]\ntf = 3\n", r"topics\.tf: must be a topic name or a list of them"),
        ("[episode]\ntask = 3\n", r"episode\.task: must be a non-empty string"),
        ("base_frame = \n", r"not valid TOML"),
    ],
)
def test_a_bad_profile_is_one_line_naming_file_and_key(tmp_path, text, match):
    from ptcore.episodes import ProfileError

    path = tmp_path / "p.toml"
    path.write_text(text)
    with pytest.raises(ProfileError, match=match) as info:
        load_profile(path)
    assert str(info.value).startswith(f"{path}: ") and "\n" not in str(info.value)
    assert isinstance(info.value, ValueError)


def test_a_topic_of_the_wrong_type_for_its_role_names_topic_type_and_what_to_do(tmp_path):
    _, bag = _franka(tmp_path, "cleaning/scene_3")
    p = tmp_path / "p.toml"
    p.write_text('base_frame = "fr3_link0"\n[topics]\ncolor = "/camera/camera/color/camera_info"\n')
    with pytest.raises(EpisodeError) as info:
        read_episode(bag, profile=p)
    msg = str(info.value)
    assert "/camera/camera/color/camera_info: type 'sensor_msgs/msg/CameraInfo' (cdr) cannot be the color role" in msg
    assert "sensor_msgs/Image" in msg and "name another topic in the profile" in msg and "\n" not in msg


def test_a_profile_whose_topics_are_not_in_the_file_lists_the_files_topics(tmp_path):
    p = tmp_path / "p.toml"
    p.write_text('[topics]\npose = "/robot/pose"\n')
    with pytest.raises(
        EpisodeError,
        match=r"/robot/pose: none of the profile's topics is in the file \(topics in the file: "
        r"/camera/calibration, /camera/color",
    ):
        read_episode(DATA / "reshelving/demonstration.mcap", profile=p)


def test_an_encoding_without_a_decoder_names_topic_encoding_and_what_to_do(tmp_path):
    from mcap.writer import Writer

    path = tmp_path / "fb.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="", library="test")
        s = w.register_schema(name="foxglove.PoseInFrame", encoding="flatbuffer", data=b"\x00")
        c = w.register_channel(topic="/ee/pose", message_encoding="flatbuffer", schema_id=s)
        w.add_message(channel_id=c, log_time=0, publish_time=0, data=b"\x00" * 8)
        w.finish()
    with pytest.raises(EpisodeError) as info:
        read_episode(path)
    msg = str(info.value)
    assert msg.startswith(f"{path}: /ee/pose: type foxglove.PoseInFrame: message encoding 'flatbuffer' has no decoder")
    assert "convert the topic" in msg and "\n" not in msg


def test_a_missing_tf_link_names_both_frames_and_the_frames_the_file_has(tmp_path):
    ref = read_episode(DATA / "cleaning/scene_3.mcap")
    bag = write_rosbag2(tmp_path / "bag", ref, topics=FRANKA_TOPICS, base="world", optical=True)
    p = tmp_path / "p.toml"
    p.write_text(franka_profile_text(base="fr3_link0"))
    with pytest.raises(EpisodeError) as info:
        read_episode(bag, profile=p)
    msg = str(info.value)
    assert "no transform from frame 'camera_color_optical_frame' to the base frame 'fr3_link0'" in msg
    assert "(frames in the file: camera_color_optical_frame, camera_link, world)" in msg and "\n" not in msg


def test_gripper_from_a_named_joint(tmp_path):
    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    bag = write_rosbag2(tmp_path / "bag", ref, topics=FRANKA_TOPICS, base="fr3_link0", optical=True)
    p = tmp_path / "p.toml"
    p.write_text('gripper_joints = ["fr3_finger_joint1"]\n' + franka_profile_text())
    ep = read_episode(bag, profile=p)
    np.testing.assert_allclose(ep.gripper, ref.gripper / 2, atol=1e-12)


# ----------------------------------------------------------------------------- rosbag2 output


def test_ros2_output_is_a_rosbag2_folder_that_reads_back_with_the_profile(tmp_path):
    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    p = tmp_path / "franka.toml"
    p.write_text(franka_profile_text())
    out = write_episode(tmp_path / "out" / "transported", ref, format="ros2", profile=p)
    assert sorted(os.listdir(out)) == ["metadata.yaml", "transported.mcap"]
    assert sorted(os.listdir(tmp_path / "out")) == ["transported"]  # no temp folder left
    import yaml

    info = yaml.safe_load((out / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    types = {t["topic_metadata"]["name"]: t["topic_metadata"]["type"] for t in info["topics_with_message_count"]}
    assert types[FRANKA_TOPICS["pose"]] == "geometry_msgs/msg/PoseStamped"
    assert types[FRANKA_TOPICS["stiffness"]] == "std_msgs/msg/Float64MultiArray"
    back = read_episode(out, profile=p)
    for f in ("positions", "orientations", "velocities", "angular_velocities", "stiffness", "damping", "gripper"):
        np.testing.assert_allclose(getattr(back, f), getattr(ref, f), atol=1e-12, err_msg=f)
    assert back.task == ref.task and back.metadata["scene_params"] == ref.metadata["scene_params"]
    with pytest.raises(FileExistsError):
        write_episode(out, ref, format="ros2", profile=p)
    (tmp_path / "file").write_text("x")
    with pytest.raises(ValueError, match="not a rosbag2 folder"):
        write_episode(tmp_path / "file", ref, format="ros2", overwrite=True)
    assert (tmp_path / "file").read_text() == "x"
    with pytest.raises(ValueError, match="refusing to overwrite an input"):
        write_episode(out, back, format="ros2", overwrite=True)


# ----------------------------------------------------------------------------- batch discovery


def test_discovery_takes_mcap_files_and_rosbag2_folders_and_says_what_it_skips(tmp_path):
    from ptcore.episodes import discover_episodes

    ref = read_episode(DATA / "reshelving/scene_1.mcap")
    write_rosbag2(tmp_path / "scene_bag", ref)
    (tmp_path / "demonstration.mcap").write_bytes((DATA / "reshelving/demonstration.mcap").read_bytes())
    (tmp_path / "old.db3").write_bytes(b"SQLite format 3\x00")
    (tmp_path / "broken_bag").mkdir()
    (tmp_path / "broken_bag" / "metadata.yaml").write_text(
        "rosbag2_bagfile_information:\n  storage_identifier: sqlite3\n"
    )
    found, skipped = discover_episodes(tmp_path)
    assert found == [tmp_path / "demonstration.mcap", tmp_path / "scene_bag"]
    reasons = dict(skipped)
    # sqlite3 storage is read (tests/test_episodes_ros_bags.py); these two are damaged
    assert "truncated or not an sqlite3 database" in reasons[tmp_path / "old.db3"]
    assert "without .db3 files" in reasons[tmp_path / "broken_bag"]


# ----------------------------------------------------------------------------- ros2idl schemas

_IDL = {
    "builtin_interfaces/msg/Time": "module builtin_interfaces { module msg { struct Time { "
    "int32 sec; uint32 nanosec; }; }; };",
    "std_msgs/msg/Header": '#include "builtin_interfaces/msg/Time.idl"\nmodule std_msgs { module msg { struct Header { '
    "builtin_interfaces::msg::Time stamp; string frame_id; }; }; };",
    "geometry_msgs/msg/Point": "module geometry_msgs { module msg { struct Point { "
    "double x; double y; double z; }; }; };",
    "geometry_msgs/msg/Quaternion": "module geometry_msgs { module msg { struct Quaternion { "
    "double x; double y; double z; double w; }; }; };",
    "geometry_msgs/msg/Pose": '#include "geometry_msgs/msg/Point.idl"\nmodule geometry_msgs { module msg { '
    "struct Pose { geometry_msgs::msg::Point position; geometry_msgs::msg::Quaternion orientation; }; }; };",
    "geometry_msgs/msg/PoseStamped": "module geometry_msgs { module msg { struct PoseStamped { "
    "std_msgs::msg::Header header; geometry_msgs::msg::Pose pose; }; }; };",
}


def test_cdr_messages_with_a_ros2idl_schema_read(tmp_path):
    from mcap.writer import Writer
    from rosbags.typesys import Stores, get_typestore

    ref = read_episode(DATA / "reshelving/demonstration.mcap")
    names = ["geometry_msgs/msg/PoseStamped"] + [n for n in _IDL if n != "geometry_msgs/msg/PoseStamped"]
    text = _IDL[names[0]] + "".join("\n" + "=" * 80 + f"\nIDL: {n}\n" + _IDL[n] for n in names[1:])
    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    path = tmp_path / "idl.mcap"
    with open(path, "wb") as f:
        w = Writer(f)
        w.start(profile="ros2", library="test")
        sid = w.register_schema(name="geometry_msgs/msg/PoseStamped", encoding="ros2idl", data=text.encode())
        ch = w.register_channel(topic="/robot/pose", message_encoding="cdr", schema_id=sid)
        for i, s in enumerate(ref.stamps):
            ns = int(round(s * 1e9))
            p, q = ref.positions[i], ref.orientations[i]
            m = T["geometry_msgs/msg/PoseStamped"](
                header=T["std_msgs/msg/Header"](
                    stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base"
                ),
                pose=T["geometry_msgs/msg/Pose"](
                    position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                    orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                ),
            )
            w.add_message(
                channel_id=ch, log_time=ns, publish_time=ns, data=ts.serialize_cdr(m, "geometry_msgs/msg/PoseStamped")
            )
        w.finish()
    ep = read_episode(path)  # the one pose-typed topic takes the pose role without a profile
    np.testing.assert_allclose(ep.positions, ref.positions, atol=1e-12)
    np.testing.assert_allclose(ep.orientations, ref.orientations, atol=1e-12)
    assert ep.role == "demonstration" and ep.metadata["velocities_computed"] is True


# ----------------------------------------------------------------------------- the commands


def test_episode_commands_take_rosbag2_folders_and_profiles(tmp_path, capsys):
    from ptcore.cli import main

    ref, bag = _franka(tmp_path, "cleaning/scene_3")
    p = tmp_path / "franka.toml"
    p.write_text(franka_profile_text())
    assert main(["episode", "validate", str(bag), "--profile", str(p)]) == 0
    out = capsys.readouterr().out
    assert out.startswith(f"{bag}: OK (") and "messages valid" in out
    assert main(["episode", "info", str(bag), "--profile", str(p)]) == 0
    out = capsys.readouterr().out
    assert "rosbag2, 1 file(s)" in out
    assert "role points" in next(x for x in out.splitlines() if FRANKA_TOPICS["points"] + " " in x)
    # without the profile the optical-frame cloud has no way into 'base': validate says so in one line
    assert main(["episode", "validate", str(bag)]) == 1
    out = capsys.readouterr().out.splitlines()
    assert out[0].startswith(f"{bag}: INVALID (")
    assert "no transform from frame 'camera_color_optical_frame' to the base frame 'base'" in out[1]
    bad = tmp_path / "bad.toml"
    bad.write_text('[topics]\nposition = "/x"\n')
    before = sorted(os.listdir(tmp_path))
    for cmd in ("info", "validate"):
        assert main(["episode", cmd, str(bag), "--profile", str(bad)]) == 2
        err = capsys.readouterr().err.strip()
        assert err.count("\n") == 0 and f"{bad}: topics.position: not a role" in err
    assert sorted(os.listdir(tmp_path)) == before


# ----------------------------------------------------------------------------- real robot data

REFERENCE = REPO.parent / "shared" / "reference-data" / "robot" / "cleaning"


def _real_episodes():
    from scipy.spatial.transform import Rotation

    from ptcore.episodes import CameraFrame, Episode, PointCloud

    s, t = np.load(REFERENCE / "source.npz"), np.load(REFERENCE / "target_1.npz")
    T = np.eye(4)  # a camera 1 m above the table in front of the robot, looking down and back
    T[:3, :3] = Rotation.from_euler("xyz", [np.pi - 0.5, 0.0, -np.pi / 2]).as_matrix()
    T[:3, 3] = [0.9, 0.05, 1.0]

    def cam():
        return CameraFrame(
            stamp=0.0,
            color=np.zeros((4, 6, 3), np.uint8),
            depth=np.ones((4, 6), np.float32),
            K=np.array([[5.0, 0, 2.5], [0, 5.0, 1.5], [0, 0, 1]]),
            distortion=np.zeros(5),
            T_base_camera=T,
        )

    q = s["demo_quaternion"] / np.linalg.norm(s["demo_quaternion"], axis=1)[:, None]
    stamps = 0.1 + np.arange(len(q)) / 20  # the authors' recorder ran at 20 Hz
    demo = Episode(
        role="demonstration",
        task="cleaning",
        stamps=stamps,
        positions=s["demo_position"],
        orientations=q,
        velocities=np.gradient(s["demo_position"], stamps, axis=0),
        angular_velocities=np.zeros((len(q), 3)),
        cameras=[cam()],
        point_clouds=[PointCloud(stamp=0.0, points=s["source_points"])],
    )
    scene = Episode(
        role="scene", task="cleaning", cameras=[cam()], point_clouds=[PointCloud(stamp=0.0, points=t["target_points"])]
    )
    return demo, scene


@pytest.mark.reference
@pytest.mark.skipif(
    not REFERENCE.is_dir(), reason="needs ../shared/reference-data (the authors' real robot recordings)"
)
def test_real_robot_cleaning_recorded_as_a_rosbag2_with_user_topics_reads_and_transports_alike(tmp_path):
    from ptcore.pipeline import PipelineConfig, generalize

    demo, scene = _real_episodes()
    profile = tmp_path / "panda.toml"
    profile.write_text(franka_profile_text(task="cleaning", base="panda_link0"))
    bags = [
        write_rosbag2(tmp_path / name, ep, topics=FRANKA_TOPICS, base="panda_link0", optical=True, metadata=False)
        for name, ep in (("demo", demo), ("scene", scene))
    ]
    d, s = (read_episode(b, profile=profile) for b in bags)
    # real quaternions (norms 0.999995), real surface points through the optical frame and back in float32
    assert_same_episode(demo, d, cloud_atol=2e-6, metadata=False)
    assert_same_episode(scene, s, cloud_atol=2e-6, metadata=False)
    config = PipelineConfig(keypoints="points")
    ref = generalize(demo, scene, config=config).transported
    got = generalize(d, s, config=config).transported
    assert np.max(np.linalg.norm(got.positions - ref.positions, axis=1)) < 0.5e-3


def test_poses_in_another_frame_come_into_the_base_frame_through_tf_also_when_reading_labels_only(tmp_path):
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore
    from scipy.spatial.transform import Rotation

    from ptcore.episodes import LABEL_TOPICS

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    ref = read_episode(DATA / "reshelving/demonstration.mcap", topics=LABEL_TOPICS)
    R = Rotation.from_euler("z", 90, degrees=True)
    offset = np.array([0.1, -0.2, 0.05])  # fr3_link0 <- world: p_base = R p_world + offset

    def header(ns, frame):
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id=frame
        )

    with Writer(tmp_path / "bag", version=9, storage_plugin=StoragePlugin.MCAP) as w:
        tf = w.add_connection("/tf_static", "tf2_msgs/msg/TFMessage", typestore=ts)
        pose = w.add_connection("/robot/pose", "geometry_msgs/msg/PoseStamped", typestore=ts)
        q = R.as_quat()
        w.write(
            tf,
            0,
            ts.serialize_cdr(
                T["tf2_msgs/msg/TFMessage"](
                    transforms=[
                        T["geometry_msgs/msg/TransformStamped"](
                            header=header(0, "fr3_link0"),
                            child_frame_id="world",
                            transform=T["geometry_msgs/msg/Transform"](
                                translation=T["geometry_msgs/msg/Vector3"](x=offset[0], y=offset[1], z=offset[2]),
                                rotation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                            ),
                        )
                    ]
                ),
                "tf2_msgs/msg/TFMessage",
            ),
        )
        for i, s in enumerate(ref.stamps):
            ns = int(round(s * 1e9))
            p = R.inv().apply(ref.positions[i] - offset)
            qw = (R.inv() * Rotation.from_quat(ref.orientations[i])).as_quat()
            w.write(
                pose,
                ns,
                ts.serialize_cdr(
                    T["geometry_msgs/msg/PoseStamped"](
                        header=header(ns, "world"),
                        pose=T["geometry_msgs/msg/Pose"](
                            position=T["geometry_msgs/msg/Point"](x=p[0], y=p[1], z=p[2]),
                            orientation=T["geometry_msgs/msg/Quaternion"](x=qw[0], y=qw[1], z=qw[2], w=qw[3]),
                        ),
                    ),
                    "geometry_msgs/msg/PoseStamped",
                ),
            )
    profile = tmp_path / "p.toml"
    profile.write_text('base_frame = "fr3_link0"\n[topics]\npose = "/robot/pose"\ntf = "/tf_static"\n')
    for topics in (None, LABEL_TOPICS):
        ep = read_episode(tmp_path / "bag", topics=topics, profile=profile)
        np.testing.assert_allclose(ep.positions, ref.positions, atol=1e-12)
        dots = np.abs(np.sum(ep.orientations * ref.orientations, axis=1))
        np.testing.assert_allclose(dots, 1.0, atol=1e-12)


def test_a_rosbag2_split_into_two_files_reads_as_one_episode(tmp_path):
    """``ros2 bag record --max-bag-size`` leaves several files; their channel ids need not agree."""
    import yaml
    from rosbags.rosbag2 import StoragePlugin, Writer
    from rosbags.typesys import Stores, get_typestore

    ts = get_typestore(Stores.ROS2_HUMBLE)
    T = ts.types
    ref = read_episode(DATA / "reshelving/demonstration.mcap", topics=["/ee/pose", "/ee/twist"])
    m = len(ref)

    def header(ns):
        return T["std_msgs/msg/Header"](
            stamp=T["builtin_interfaces/msg/Time"](sec=ns // 10**9, nanosec=ns % 10**9), frame_id="base"
        )

    def v3(v, cls="geometry_msgs/msg/Vector3"):
        return T[cls](x=float(v[0]), y=float(v[1]), z=float(v[2]))

    parts = []
    for k, (lo, hi, order) in enumerate(((0, m // 2, ("pose", "twist")), (m // 2, m, ("twist", "pose")))):
        with Writer(tmp_path / f"part{k}", version=9, storage_plugin=StoragePlugin.MCAP) as w:
            conns = {}
            for role in order:  # the second file registers the twist first: other channel and schema ids
                conns[role] = w.add_connection(
                    f"/ee/{role}",
                    "geometry_msgs/msg/PoseStamped" if role == "pose" else "geometry_msgs/msg/TwistStamped",
                    typestore=ts,
                )
            for i in range(lo, hi):
                ns = int(round(ref.stamps[i] * 1e9))
                q = ref.orientations[i]
                w.write(
                    conns["pose"],
                    ns,
                    ts.serialize_cdr(
                        T["geometry_msgs/msg/PoseStamped"](
                            header=header(ns),
                            pose=T["geometry_msgs/msg/Pose"](
                                position=v3(ref.positions[i], "geometry_msgs/msg/Point"),
                                orientation=T["geometry_msgs/msg/Quaternion"](x=q[0], y=q[1], z=q[2], w=q[3]),
                            ),
                        ),
                        "geometry_msgs/msg/PoseStamped",
                    ),
                )
                w.write(
                    conns["twist"],
                    ns,
                    ts.serialize_cdr(
                        T["geometry_msgs/msg/TwistStamped"](
                            header=header(ns),
                            twist=T["geometry_msgs/msg/Twist"](
                                linear=v3(ref.velocities[i]), angular=v3(ref.angular_velocities[i])
                            ),
                        ),
                        "geometry_msgs/msg/TwistStamped",
                    ),
                )
        parts.append(tmp_path / f"part{k}")
    bag = tmp_path / "bag"
    bag.mkdir()
    meta = yaml.safe_load((parts[0] / "metadata.yaml").read_text())
    names = []
    for k, part in enumerate(parts):
        (part / f"part{k}.mcap").rename(bag / f"bag_{k}.mcap")
        names.append(f"bag_{k}.mcap")
    meta["rosbag2_bagfile_information"]["relative_file_paths"] = names
    (bag / "metadata.yaml").write_text(yaml.safe_dump(meta))
    ep = read_episode(bag)
    for f in ("stamps", "positions", "orientations", "velocities", "angular_velocities"):
        np.testing.assert_allclose(getattr(ep, f), getattr(ref, f), atol=1e-12, err_msg=f)
