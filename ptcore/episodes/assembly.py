"""Assembling an episode from the decoded messages: the labels on the pose stamps, cameras from
colour, depth and calibration, and velocities by finite differences where the file has none."""

from __future__ import annotations

import bisect
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.episodes.decoding import _PAIR_TOL_NS, _latest
from ptcore.episodes.profile import ROLE_TOPICS
from ptcore.episodes.streaming import EpisodeError, read_metadata
from ptcore.episodes.topics import _CANONICAL, _LABEL_ROLES
from ptcore.episodes.types import CameraFrame, Episode, PointCloud
from ptcore.types import Keypoints

__all__ = [
    "build_episode",
    "check_required",
    "episode_identity",
    "finite_difference_angular_velocities",
    "finite_difference_velocities",
]


_MATCH_TOL_S = 1e-6  # a label stamp this close to a pose stamp is the same instant


def _fill_labels(ep: Episode, path: Path, stamps: dict, values: dict, names: dict | None = None) -> None:
    names = {ROLE_TOPICS[r]: v for r, v in (names or {}).items()}
    t_ns = np.asarray(stamps["/ee/pose"], dtype=np.int64)
    t = t_ns / 1e9
    pose = np.asarray(values["/ee/pose"], dtype=float).reshape(-1, 7)
    q = pose[:, 3:]
    norms = np.linalg.norm(q, axis=1)
    bad = np.abs(norms - 1.0) > 1e-3
    if np.any(bad):
        i = int(np.argmax(bad))
        raise EpisodeError(
            path, names.get("/ee/pose", "/ee/pose"), f"quaternion at t={t[i]:.9f} s has norm {norms[i]:.6g}, not 1"
        )
    ep.stamps, ep.positions, ep.orientations = t, pose[:, :3], q / norms[:, None]
    resampled = []

    def aligned(topic, trailing):
        v = np.asarray(values[topic], dtype=float).reshape(-1, *trailing)
        s = np.asarray(stamps[topic], dtype=np.int64) / 1e9
        if len(s) == len(t) and np.all(np.abs(s - t) <= _MATCH_TOL_S):
            return v
        if len(s) == 0:
            return None
        resampled.append(topic)  # other rates: linear interpolation onto the pose stamps
        flat = v.reshape(len(s), -1)
        out = np.stack([np.interp(t, s, flat[:, j]) for j in range(flat.shape[1])], axis=1)
        return out.reshape(len(t), *trailing)

    checks = {}
    if "/ee/twist" in stamps:
        tw = aligned("/ee/twist", (6,))
        ep.velocities = tw[:, :3]
        ang = tw[:, 3:]
        ep.angular_velocities = None if np.all(np.isnan(ang)) else ang
        checks["/ee/twist"] = ep.velocities
    for topic, attr, shape in (
        ("/ee/stiffness", "stiffness", (3, 3)),
        ("/ee/damping", "damping", (3, 3)),
        ("/ee/gripper", "gripper", ()),
        ("/ee/pose_std", "position_std", (3,)),
        ("/ee/twist_var", "velocity_var", (3,)),
    ):
        if topic in stamps:
            v = aligned(topic, shape)
            setattr(ep, attr, v)
            checks[topic] = v
    for topic, v in checks.items():
        if v is not None and not np.all(np.isfinite(v)):
            raise EpisodeError(path, names.get(topic, topic), "NaN or inf in values")
    if ep.velocities is None:
        ep.velocities = finite_difference_velocities(t, ep.positions)
        ep.metadata["velocities_computed"] = True
    if ep.angular_velocities is None:
        ep.angular_velocities = finite_difference_angular_velocities(t, ep.orientations)
        ep.metadata["angular_velocities_computed"] = True
    if resampled:
        ep.metadata["resampled_topics"] = resampled


def finite_difference_velocities(t: np.ndarray, x: np.ndarray) -> np.ndarray:
    """(M, d) velocities by second-order central differences on uneven stamps (zeros if M < 2)."""
    if len(t) < 2:
        return np.zeros_like(x)
    return np.gradient(x, t, axis=0, edge_order=1)


def finite_difference_angular_velocities(t: np.ndarray, q: np.ndarray) -> np.ndarray:
    """(M, 3) angular velocities in base (rad/s) from xyzw quaternions, central differences."""
    m = len(t)
    if m < 2:
        return np.zeros((m, 3))
    R = Rotation.from_quat(q)
    i0 = np.r_[0, np.arange(m - 2), m - 2]
    i1 = np.r_[1, np.arange(2, m), m - 1]
    d = R[i1] * R[i0].inv()  # rotation in base from i0 to i1
    return d.as_rotvec() / (t[i1] - t[i0])[:, None]


def _assemble_cameras(colors, depths, calibs) -> list[CameraFrame]:
    frames = [CameraFrame(stamp=ns / 1e9, color=img, frame_id=fid) for ns, fid, img in colors]
    keys = [ns for ns, _, _ in colors]
    for ns, fid, depth in depths:
        i = bisect.bisect_left(keys, ns)
        best = None
        for j in (i - 1, i):
            if (
                0 <= j < len(keys)
                and abs(keys[j] - ns) <= _PAIR_TOL_NS
                and frames[j].depth is None
                and frames[j].frame_id == fid
                and (best is None or abs(keys[j] - ns) < abs(keys[best] - ns))
            ):
                best = j
        if best is None:
            frames.append(CameraFrame(stamp=ns / 1e9, depth=depth, frame_id=fid))
        else:
            frames[best].depth = depth
    frames.sort(key=lambda fr: fr.stamp)
    for fr in frames:
        ns = int(round(fr.stamp * 1e9))
        mine = [c for c in calibs if c[1] == fr.frame_id] or calibs
        if mine:
            _, _, K, D = _latest(mine, ns)
            fr.K, fr.distortion = K.copy(), None if D is None else D.copy()
    return frames


def episode_identity(path: Path, profile, base: str, seen: set) -> tuple[dict, str, str]:
    """(metadata, role, task) of the episode: its metadata record, then the profile's, then what
    its topics say (a pose makes a demonstration)."""
    meta = read_metadata(path)
    role = meta.pop("role", None)
    task = meta.pop("task", None)
    if profile is not None:
        role = role if role is not None else profile.episode.get("role")
        task = task if task is not None else profile.episode.get("task")
        if base != "base":
            meta["base_frame"] = base
    if role is None:
        role = "demonstration" if "pose" in seen else "scene"
    if task is None:
        task = "unknown"
    return meta, str(role), str(task)


def check_required(path: Path, role: str, want, seen: set, name_of: dict, profile, channels: dict) -> None:
    """A one-line error for a topic the episode's role needs and the file lacks."""
    pose_topic = pose_topic_name(name_of, profile)
    listing = f" (topics in the file: {', '.join(sorted(channels)) or 'none'})" if profile is not None else ""
    if role == "demonstration" and (want is None or "pose" in want) and "pose" not in seen:
        raise EpisodeError(
            path,
            pose_topic,
            f"missing required topic (a demonstration needs /ee/pose, or the pose role named in a profile){listing}",
        )
    if role == "scene":
        obs = ("color", "depth", "points", "keypoints")
        asked = obs if want is None else [r for r in want if r in obs]
        if asked and not any(r in seen for r in asked):
            names = [_CANONICAL[r] for r in obs if r in asked]
            raise EpisodeError(
                path,
                "/" + "|".join(t.strip("/") for t in names),
                f"missing required topic (a scene needs one observation topic){listing}",
            )
    labels_seen = [_CANONICAL[r] for r in _LABEL_ROLES if r in seen]
    if labels_seen and "pose" not in seen:
        raise EpisodeError(path, pose_topic, f"missing: labels {labels_seen} need /ee/pose time stamps")


def pose_topic_name(name_of: dict, profile) -> str:
    return name_of.get("pose") or (profile.topic("pose") if profile is not None else None) or "/ee/pose"


class BaseFrames:
    """Transforms into the base frame through the episode's TF tree, a one-line error naming the
    topic and the frames the file has when one is missing."""

    def __init__(self, path: Path, tree, base: str, tf_names: str):
        self.path, self.tree, self.base, self.tf_names = path, tree, base, tf_names

    def to_base(self, frame: str, ns: int, what: str, topic: str) -> np.ndarray:
        base, tree = self.base, self.tree
        if frame in ("", base) or (frame == "base" and not tree):
            return np.eye(4)
        T = tree.lookup(frame, base, ns)
        if T is None:
            have = ", ".join(sorted(tree.frames)) or "none"
            raise EpisodeError(
                self.path,
                topic,
                f"{what}: no transform from frame {frame!r} to the base frame {base!r} "
                f"in {self.tf_names} (frames in the file: {have})",
            )
        return T


def _labels_to_base(got, frames: BaseFrames, name_of: dict, pose_topic: str) -> None:
    """The pose (and twist) labels of ``got`` moved into the base frame, in place; the poses'
    quaternions checked."""
    path, base, tree = frames.path, frames.base, frames.tree
    stamps, values = got.stamps, got.values
    key = "/ee/pose"
    pose = np.asarray(values[key], dtype=float).reshape(-1, 7)
    norms = np.linalg.norm(pose[:, 3:], axis=1)
    if np.any(np.abs(norms - 1.0) > 1e-3):
        i = int(np.argmax(np.abs(norms - 1.0) > 1e-3))
        raise EpisodeError(
            path,
            pose_topic,
            f"quaternion at t={stamps[key][i] / 1e9:.9f} s (message {i}) has norm {norms[i]:.6g}, not 1",
        )
    for i, frame in enumerate(got.frames[key]):
        if frame not in ("", base):
            if frame != "base" and not tree and base == "base":
                raise EpisodeError(path, pose_topic, f"frame_id {frame!r} is not 'base' and the file has no TF")
            T = frames.to_base(frame, stamps[key][i], "pose", pose_topic)
            if not np.allclose(T, np.eye(4)):
                pose[i, :3] = T[:3, :3] @ pose[i, :3] + T[:3, 3]
                pose[i, 3:] = (Rotation.from_matrix(T[:3, :3]) * Rotation.from_quat(pose[i, 3:])).as_quat()
    values[key] = pose
    if "/ee/twist" in values:
        tw = np.asarray(values["/ee/twist"], dtype=float).reshape(-1, 6)
        for i, frame in enumerate(got.frames["/ee/twist"]):
            if frame not in ("", base):
                R = frames.to_base(frame, stamps["/ee/twist"][i], "twist", name_of.get("twist", "/ee/twist"))[:3, :3]
                tw[i, :3], tw[i, 3:] = R @ tw[i, :3], R @ tw[i, 3:]
        values["/ee/twist"] = tw


def build_episode(path: Path, role: str, task: str, meta: dict, got, base: str, name_of: dict, profile) -> Episode:
    """The :class:`Episode` of the collected messages (a :class:`ptcore.episodes.decoding.MessageCollector`),
    everything in the base frame."""
    frames = BaseFrames(path, got.tree, base, name_of.get("tf", "/tf"))
    ep = Episode(path=path, role=role, task=task, metadata=meta)
    if "pose" in got.seen:
        _labels_to_base(got, frames, name_of, pose_topic_name(name_of, profile))
        _fill_labels(ep, path, got.stamps, got.values, name_of)
    ep.cameras = _assemble_cameras(got.colors, got.depths, got.calibs)
    for fr in ep.cameras:
        ns = int(round(fr.stamp * 1e9))
        if fr.frame_id in ("", base):
            fr.T_base_camera = np.eye(4)
        elif got.tree:
            topic = name_of.get("color") or name_of.get("depth", "/camera")
            fr.T_base_camera = frames.to_base(fr.frame_id, ns, "camera", topic)
    for ns, frame, pts, topic in got.clouds:
        if frame not in ("", base, "base"):
            T = frames.to_base(frame, ns, "point cloud", topic)
            pts = pts @ T[:3, :3].T + T[:3, 3]
        ep.point_clouds.append(PointCloud(stamp=ns / 1e9, points=pts, frame_id="base"))
    for ns, frame, ids, pts, src, topic in got.keypoints:
        if frame not in ("", base, "base") and len(pts):
            T = frames.to_base(frame, ns, "keypoints", topic)
            pts = pts @ T[:3, :3].T + T[:3, 3]
        ep.keypoints.append(
            Keypoints(
                ids=list(ids),
                points=np.asarray(pts, dtype=float).reshape(-1, 3),
                frame_id="base",
                source=src or "given",
                stamp=ns / 1e9,
            )
        )
    return ep
