"""Recording profiles: which topic of a recording holds which role, and the robot's base frame.

A profile is a TOML file (every key optional; the project's own layout is the default)::

    base_frame = "fr3_link0"
    [topics]
    pose = "/franka_robot_state_broadcaster/current_pose"
    color = "/camera/camera/color/image_raw"
    tf = ["/tf", "/tf_static"]
    [episode]
    task = "cleaning"

Without a profile, a topic whose role is unambiguous by message type is used (see
:func:`guess_roles`); ``pt episode info --profile-out`` writes that guess as a starter profile.
"""

from __future__ import annotations

import json
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

__all__ = [
    "RecordingProfile",
    "ProfileError",
    "load_profile",
    "as_profile",
    "ROLES",
    "ROLE_TOPICS",
    "ROLE_TYPES",
    "normalize_type",
    "guess_roles",
    "profile_toml",
]

# role -> the project's own topic for it (the default layout)
ROLE_TOPICS: dict[str, str] = {
    "pose": "/ee/pose",
    "twist": "/ee/twist",
    "stiffness": "/ee/stiffness",
    "damping": "/ee/damping",
    "gripper": "/ee/gripper",
    "pose_std": "/ee/pose_std",
    "twist_var": "/ee/twist_var",
    "color": "/camera/color",
    "depth": "/camera/depth",
    "calibration": "/camera/calibration",
    "tf": "/tf",
    "points": "/scene/points",
    "keypoints": "/scene/keypoints",
}
ROLES = tuple(ROLE_TOPICS)

# role -> message types it accepts (names as normalize_type gives them: ROS 1 and ROS 2 spell alike)
ROLE_TYPES: dict[str, tuple[str, ...]] = {
    "pose": (
        "foxglove.PoseInFrame",
        "geometry_msgs/PoseStamped",
        "geometry_msgs/TransformStamped",
        "foxglove.FrameTransform",
        "foxglove.PosesInFrame",
    ),
    "twist": ("ptcore.Twist", "geometry_msgs/TwistStamped"),
    "stiffness": ("ptcore.Matrix3", "std_msgs/Float64MultiArray"),
    "damping": ("ptcore.Matrix3", "std_msgs/Float64MultiArray"),
    "gripper": ("ptcore.Scalar", "sensor_msgs/JointState"),
    "pose_std": ("ptcore.Vector3Stamped", "geometry_msgs/Vector3Stamped"),
    "twist_var": ("ptcore.Vector3Stamped", "geometry_msgs/Vector3Stamped"),
    "color": ("foxglove.CompressedImage", "foxglove.RawImage", "sensor_msgs/Image", "sensor_msgs/CompressedImage"),
    "depth": ("foxglove.RawImage", "sensor_msgs/Image", "sensor_msgs/CompressedImage"),
    "calibration": ("foxglove.CameraCalibration", "sensor_msgs/CameraInfo"),
    "tf": (
        "foxglove.FrameTransform",
        "foxglove.FrameTransforms",
        "tf2_msgs/TFMessage",
        "tf/tfMessage",
        "geometry_msgs/TransformStamped",
    ),
    "points": ("foxglove.PointCloud", "sensor_msgs/PointCloud2"),
    "keypoints": ("ptcore.Keypoints", "foxglove.PosesInFrame"),
}

# types a role is guessed from when the file does not use the project's topic (narrower than ROLE_TYPES)
_GUESS_TYPES: dict[str, tuple[str, ...]] = {
    "pose": ("foxglove.PoseInFrame", "geometry_msgs/PoseStamped"),
    "twist": ("ptcore.Twist", "geometry_msgs/TwistStamped"),
    "stiffness": ("ptcore.Matrix3", "std_msgs/Float64MultiArray"),
    "damping": ("ptcore.Matrix3", "std_msgs/Float64MultiArray"),
    "gripper": ("ptcore.Scalar", "sensor_msgs/JointState"),
    "color": ROLE_TYPES["color"],
    "depth": ROLE_TYPES["depth"],
    "calibration": ROLE_TYPES["calibration"],
    "points": ROLE_TYPES["points"],
    "keypoints": ("ptcore.Keypoints",),
}
# name hints that separate topics of one type (a Float64MultiArray is stiffness or damping, ...)
_HINTS = {
    "stiffness": ("stiff",),
    "damping": ("damp",),
    "gripper": ("gripper", "hand", "finger"),
    "depth": ("depth",),
    "color": ("color", "rgb", "image"),
}
_EPISODE_KEYS = ("task", "role")
_TOP_KEYS = ("base_frame", "topics", "episode", "gripper_joints")


class ProfileError(ValueError):
    """A one-line error about a recording profile, naming the file and the key."""


def normalize_type(name: str | None) -> str:
    """``geometry_msgs/msg/PoseStamped`` and ``geometry_msgs/PoseStamped`` -> ``geometry_msgs/PoseStamped``."""
    return (name or "").replace("/msg/", "/")


@dataclass(frozen=True)
class RecordingProfile:
    """What a recording's topics are (``topics``: role -> topic, ``tf``: list), in which ``base_frame``.

    ``episode`` fills the episode metadata the file itself lacks (``task``, ``role``);
    ``gripper_joints``: the JointState joints whose positions sum to the gripper opening
    (default: every joint named ``*finger*``, the Franka hand's two fingers). ``source``: the file.
    """

    base_frame: str = "base"
    topics: dict = field(default_factory=dict)
    episode: dict = field(default_factory=dict)
    gripper_joints: tuple[str, ...] = ()
    source: str | None = None

    def topic(self, role: str) -> str | None:
        value = self.topics.get(role)
        return value if isinstance(value, str) else None

    @property
    def tf_topics(self) -> tuple[str, ...] | None:
        value = self.topics.get("tf")
        if value is None:
            return None
        return (value,) if isinstance(value, str) else tuple(value)

    def to_dict(self) -> dict:
        """JSON-able content (what changes what is read: for cache keys and configs)."""
        out = {
            "base_frame": self.base_frame,
            "topics": {k: (list(v) if not isinstance(v, str) else v) for k, v in sorted(self.topics.items())},
            "episode": dict(sorted(self.episode.items())),
        }
        if self.gripper_joints:
            out["gripper_joints"] = list(self.gripper_joints)
        return out

    @classmethod
    def from_dict(cls, data: dict, source: str | None = None) -> RecordingProfile:
        where = source or "profile"
        if not isinstance(data, dict):
            raise ProfileError(f"{where}: a profile is a table of keys, got {type(data).__name__}")
        for key in data:
            if key not in _TOP_KEYS:
                raise ProfileError(f"{where}: {key}: unknown key (profile keys: {', '.join(_TOP_KEYS)})")
        base = data.get("base_frame", "base")
        if not isinstance(base, str) or not base:
            raise ProfileError(f"{where}: base_frame: must be a non-empty string, got {base!r}")
        topics = data.get("topics", {})
        if not isinstance(topics, dict):
            raise ProfileError(f"{where}: topics: must be a table role = topic")
        clean = {}
        for role, topic in topics.items():
            if role not in ROLES:
                raise ProfileError(f"{where}: topics.{role}: not a role (roles: {', '.join(ROLES)})")
            if role == "tf" and isinstance(topic, list) and topic and all(isinstance(t, str) and t for t in topic):
                clean[role] = tuple(topic)
            elif isinstance(topic, str) and topic:
                clean[role] = topic
            else:
                what = "a topic name or a list of them" if role == "tf" else "a topic name"
                raise ProfileError(f"{where}: topics.{role}: must be {what}, got {topic!r}")
        episode = data.get("episode", {})
        if not isinstance(episode, dict):
            raise ProfileError(f"{where}: episode: must be a table (task = ..., role = ...)")
        for key, value in episode.items():
            if key not in _EPISODE_KEYS:
                raise ProfileError(f"{where}: episode.{key}: unknown key (episode keys: {', '.join(_EPISODE_KEYS)})")
            if not isinstance(value, str) or not value:
                raise ProfileError(f"{where}: episode.{key}: must be a non-empty string, got {value!r}")
        if episode.get("role", "demonstration") not in ("demonstration", "scene"):
            raise ProfileError(f"{where}: episode.role: must be 'demonstration' or 'scene', got {episode['role']!r}")
        joints = data.get("gripper_joints", ())
        joints = (joints,) if isinstance(joints, str) else joints
        if not isinstance(joints, (list, tuple)) or not all(isinstance(j, str) and j for j in joints):
            raise ProfileError(f"{where}: gripper_joints: must be a joint name or a list of them, got {joints!r}")
        return cls(base_frame=base, topics=clean, episode=dict(episode), gripper_joints=tuple(joints), source=source)


def load_profile(path: str | Path) -> RecordingProfile:
    """Read a TOML recording profile; a bad file or key is a one-line :class:`ProfileError`."""
    path = Path(path)
    try:
        text = path.read_text()
    except FileNotFoundError:
        raise ProfileError(f"{path}: no such profile file") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise ProfileError(f"{path}: cannot read the profile ({type(exc).__name__}: {exc})") from None
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ProfileError(f"{path}: not valid TOML ({' '.join(str(exc).split())})") from None
    return RecordingProfile.from_dict(data, source=str(path))


def as_profile(profile) -> RecordingProfile | None:
    """None, a path to a TOML file, a dict of profile keys, or a :class:`RecordingProfile`."""
    if profile is None or isinstance(profile, RecordingProfile):
        return profile
    if isinstance(profile, (str, Path)):
        return load_profile(profile)
    if isinstance(profile, dict):
        return RecordingProfile.from_dict(profile)
    raise TypeError(f"profile: expected None, a path or a RecordingProfile, got {type(profile).__name__}")


def guess_roles(channels: dict[str, str], profile: RecordingProfile | None = None) -> tuple[dict, dict]:
    """(role -> topic (``tf``: list of topics), notes) for a file's ``channels`` (topic -> type).

    The profile's topics come first; then the project's own topic for a role; then, for a role
    still open, the one topic whose type fits it (name hints separate colour from depth, stiffness
    from damping). ``notes``: role -> why it was left open (two candidates, ...). Types are not
    checked here (see :func:`check_role_types`).
    """
    channels = {t: normalize_type(s) for t, s in channels.items()}
    roles: dict = {}
    notes: dict[str, str] = {}
    if profile is not None:
        for role in ROLES:
            if role == "tf":
                if profile.tf_topics is not None:
                    roles["tf"] = list(profile.tf_topics)
            elif profile.topic(role) is not None:
                roles[role] = profile.topic(role)
    taken = {t for v in roles.values() for t in ([v] if isinstance(v, str) else v)}
    for role, topic in ROLE_TOPICS.items():
        if role not in roles and topic in channels and topic not in taken and role != "tf":
            roles[role] = topic
            taken.add(topic)
    if "tf" not in roles:
        tf = [
            t
            for t, s in channels.items()
            if s in ROLE_TYPES["tf"] and t not in taken and (s != "geometry_msgs/TransformStamped" or "tf" in t.lower())
        ]
        if tf:
            roles["tf"] = tf
            taken.update(tf)
    for role, types in _GUESS_TYPES.items():
        if role in roles:
            continue
        cands = [t for t, s in channels.items() if s in types and t not in taken]
        hints = _HINTS.get(role)
        if role == "color":
            cands = [t for t in cands if "depth" not in t.lower()]
        elif hints and (len(cands) > 1 or role in ("depth", "stiffness", "damping")):
            cands = [t for t in cands if any(h in t.lower() for h in hints)]
        if len(cands) > 1:
            cands = _prefer(role, cands, channels, roles)
        if len(cands) == 1:
            roles[role] = cands[0]
            taken.add(cands[0])
        elif len(cands) > 1:
            notes[role] = f"ambiguous: {', '.join(cands)} (name one in the profile's [topics])"
    return roles, notes


def _prefer(role: str, cands: list[str], channels: dict, roles: dict) -> list[str]:
    """Tie-breaks among topics of one type, each applied only when it leaves at least one:
    raw images over compressed ones, depth aligned to colour (it shares the colour calibration),
    the calibration beside the colour topic, the measured (``current``) pose over desired ones."""

    def keep(pred):
        nonlocal cands
        chosen = [t for t in cands if pred(t)]
        if chosen:
            cands = chosen

    if role in ("color", "depth"):
        keep(lambda t: channels[t] in ("sensor_msgs/Image", "foxglove.RawImage"))
    if role == "depth":
        keep(lambda t: "aligned" in t.lower())
    if role == "calibration" and "color" in roles:
        color = roles["color"]
        keep(lambda t: t.rsplit("/", 1)[0] == color.rsplit("/", 1)[0])
        keep(lambda t: "aligned" not in t.lower() and "depth" not in t.lower())
    if role == "pose":
        keep(lambda t: "current" in t.lower() or "measured" in t.lower())
    return cands


def profile_toml(roles: dict, base_frame: str = "base", episode: dict | None = None, header: str = "") -> str:
    """A starter profile (TOML text) from a role -> topic mapping."""
    q = json.dumps  # TOML basic strings take JSON's escapes
    lines = [f"# {line}" for line in header.splitlines()] if header else []
    lines.append(f"base_frame = {q(base_frame)}")
    lines.append("")
    lines.append("[topics]")
    for role in ROLES:
        if role not in roles:
            continue
        v = roles[role]
        lines.append(f"{role} = {q(v) if isinstance(v, str) else '[' + ', '.join(q(t) for t in v) + ']'}")
    if episode:
        lines += ["", "[episode]"] + [f"{k} = {q(str(v))}" for k, v in episode.items() if k in _EPISODE_KEYS]
    return "\n".join(lines) + "\n"
