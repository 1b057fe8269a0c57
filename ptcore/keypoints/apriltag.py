"""AprilTag (tag36h11) keypoints: detect with OpenCV ``cv2.aruco``, pose by IPPE, cube corners in base.

Tag frame (OpenCV's): origin at the tag centre, x to the right and y up on the printed marker,
z out of the marker face (towards a camera that sees it). Corners as detected are in OpenCV's
order: top-left, top-right, bottom-right, bottom-left of the printed marker (clockwise in the image).

Keypoints per tag, tags in increasing id order: the centre (id ``"<tag>"``), then unless
``center_only`` the 8 corners of a cube of side ``cube_side`` centred on the tag and aligned with
its frame (ids ``"<tag>/c0"`` .. ``"<tag>/c7"``; corner k has tag-frame coordinates
``(sx, sy, sz) * cube_side / 2`` with ``sx = -1 if k & 4 == 0 else 1``, ``sy`` from ``k & 2``,
``sz`` from ``k & 1``).

``chain`` (tag ids along a kinematic chain, e.g. the arm's shoulder, elbow, wrist, hand) with
``chain_points`` k > 0 adds, after the tags, k points evenly spaced on the segment between each
two consecutive tag centres (ids ``"<a>-<b>/p1"`` .. ``"<a>-<b>/p<k>"``): a rigid-segment prior,
the map keeps each segment straight instead of bending a straight demonstration path round a
fold at the tag only. Segments with a tag that was not found are left out.

The detection itself (markers and their camera-frame poses: :func:`detect_tags`, :class:`TagDetection`) is
:mod:`ptcore.keypoints.apriltag_detect`, re-exported here.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.keypoints._episode import camera_frames, context, episode_name
from ptcore.keypoints._geometry import check_transform
from ptcore.keypoints.apriltag_detect import REFINE, TagDetection, check_tag_size, detect_tags
from ptcore.types import Keypoints

__all__ = [
    "AprilTagConfig",
    "TagDetection",
    "detect_tags",
    "tag_keypoints",
    "paper_tag_keypoints",
    "tag_poses_from_arrays",
    "keypoint_groups",
    "extract_apriltag",
    "pair_tags",
    "tag_of",
    "check_tag_size",
    "CUBE_SIGNS",
]

# corner k of the cube: signs of (x, y, z) in the tag frame, from the bits of k (x = bit 2, y = bit 1, z = bit 0)
CUBE_SIGNS = np.array(
    [[1 if k & 4 else -1, 1 if k & 2 else -1, 1 if k & 1 else -1] for k in range(8)], dtype=np.float64
)


@dataclass
class AprilTagConfig:
    """How to turn tag detections into keypoints.

    tag_size:    edge of the black square in metres: one float, a ``{tag_id: size}`` dict, or None to
                 read ``metadata["tag_size"]`` (float or dict) from the episode, else the sizes the
                 sample scenes were built with (``metadata["ground_truth"]["tags"][id]["size"]``)
    cube_side:   side of the cube around each tag whose 8 corners are keypoints (metres); None or ``"tag"``
                 = each tag's own size
    center_only: no cube corners, only the tag centres (the paper's dressing task; chain points are still added)
    min_tags:    fewer tags than this (after pairing, for :func:`pair_tags`) is an error
    ids:         only these tag ids (None = every tag found)
    frame:       index of the camera frame to use, or ``"all"``: each tag's pose averaged over every
                 frame that sees it (positions mean, rotations chordal mean)
    chain:       tag ids along a chain of rigid segments (e.g. ``[10, 11, 12, 13]``), ``"sorted"`` (every
                 tag found, in increasing id order), or None; ids that match no tag are a warning
    chain_points: points added on each segment of ``chain`` between its tag centres (0 = none)
    recipe:      ``"cube"`` (centre + the cube's 8 corners, above) or ``"paper"`` (the authors' reshelving
                 keypoints: centre + 12 points of a square of ``square_factor`` x the tag side,
                 :func:`paper_tag_keypoints`)
    square_factor: the paper recipe's square side in tag sides (default 2)
    refine:      corner refinement: ``"ecc"`` (default: the whole marker pattern aligned to the image
                 by an ECC homography, ~0.02 px on synthetic renders), or one of OpenCV's own
                 ``"apriltag"`` | ``"subpix"`` | ``"contour"`` | ``"none"`` (0.15-0.5 px; see docs/keypoints.md)
    """

    tag_size: float | dict | None = None
    cube_side: float | str | None = 0.05
    center_only: bool = False
    min_tags: int = 1
    ids: list | None = None
    frame: int | str = 0
    refine: str = "ecc"
    chain: list | None = None
    chain_points: int = 0
    recipe: str = "cube"
    square_factor: float = 2.0


def _check_config(config: AprilTagConfig) -> None:
    check_tag_size(config.tag_size)
    if config.cube_side is not None:
        v = config.cube_side
        if (
            isinstance(v, bool)
            or not isinstance(v, (int, float, np.integer, np.floating))
            or not (np.isfinite(v) and v > 0)
        ):
            raise ValueError(f"cube_side: expected a positive length in metres or None, got {v!r}")
    if isinstance(config.min_tags, bool) or not isinstance(config.min_tags, (int, np.integer)) or config.min_tags < 1:
        raise ValueError(f"min_tags: expected an integer >= 1, got {config.min_tags!r}")
    if config.refine not in REFINE:
        raise ValueError(f"refine: must be one of {sorted(REFINE)}, got {config.refine!r}")
    _check_chain(config.chain, config.chain_points)
    if config.recipe not in ("cube", "paper"):
        raise ValueError(f'recipe: expected "cube" or "paper", got {config.recipe!r}')
    if (
        isinstance(config.square_factor, bool)
        or not isinstance(config.square_factor, (int, float))
        or not config.square_factor > 0
    ):
        raise ValueError(f"square_factor: expected a positive number, got {config.square_factor!r}")


def _chordal_mean(Rs: np.ndarray) -> np.ndarray:
    U, _, Vt = np.linalg.svd(np.sum(Rs, axis=0))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    return U @ D @ Vt


def tag_keypoints(
    tag_poses: dict,
    cube_side: float | None = 0.05,
    center_only: bool = False,
    stamp: float = 0.0,
    extra: dict | None = None,
    chain: list | None = None,
    chain_points: int = 0,
) -> Keypoints:
    """Keypoints from tag poses in base: ``{tag_id: (T_base_tag (4, 4), size)}`` -> centre (+ 8 cube corners) per tag.

    ``cube_side`` None uses each tag's size. ``chain`` / ``chain_points``: see the module docstring.
    """
    k_chain = _check_chain(chain, chain_points)
    if cube_side == "tag":
        cube_side = None
    elif isinstance(cube_side, str):
        raise ValueError(f'cube_side: expected metres, None or "tag", got {cube_side!r}')
    if k_chain and chain == "sorted":
        chain = sorted(tag_poses, key=int)
    elif k_chain:
        absent = [t for t in chain if str(t) not in {str(k) for k in tag_poses}]
        if absent:
            warnings.warn(
                f"chain: tag id(s) {', '.join(map(str, absent))} matched nothing (tags found: "
                f"{', '.join(str(k) for k in sorted(tag_poses, key=int)) or 'none'}); their segments are left out",
                stacklevel=2,
            )
    ids, pts, tags = [], [], {}
    for tag_id in sorted(tag_poses, key=int):
        T, size = tag_poses[tag_id]
        T = np.asarray(T, dtype=np.float64)
        ids.append(str(tag_id))
        pts.append(T[:3, 3])
        if not center_only:
            half = (size if cube_side is None else float(cube_side)) / 2.0
            corners = (CUBE_SIGNS * half) @ T[:3, :3].T + T[:3, 3]
            ids.extend(f"{tag_id}/c{k}" for k in range(8))
            pts.extend(corners)
        tags[str(tag_id)] = {
            "position": T[:3, 3].tolist(),
            "quaternion": Rotation.from_matrix(T[:3, :3]).as_quat().tolist(),
            "size": float(size),
        }
    if k_chain:
        centres = {str(t): np.asarray(tag_poses[t][0], dtype=np.float64)[:3, 3] for t in tag_poses}
        for a, b in zip(chain[:-1], chain[1:], strict=False):
            a, b = str(a), str(b)
            if a not in centres or b not in centres:
                continue
            for j in range(1, k_chain + 1):
                f = j / (k_chain + 1)
                ids.append(f"{a}-{b}/p{j}")
                pts.append((1.0 - f) * centres[a] + f * centres[b])
    info = dict(extra or {})
    info["tags"] = tags
    return Keypoints(
        ids=ids, points=np.array(pts).reshape(-1, 3), frame_id="base", source="apriltag", stamp=stamp, extra=info
    )


# the paper's 12 points per tag, in units of the tag side: the corners of a square of twice the
# side in the tag plane (OpenCV's corner order), then that square one side along the normal, then
# one side against it
PAPER_TAG_OFFSETS = np.array(
    [[x, y, z] for z in (0.0, 1.0, -1.0) for x, y in ((-1.0, -1.0), (-1.0, 1.0), (1.0, 1.0), (1.0, -1.0))]
)


def paper_tag_keypoints(
    tag_poses: dict, square_factor: float = 2.0, stamp: float = 0.0, extra: dict | None = None
) -> Keypoints:
    """The authors' reshelving keypoints: per tag (increasing id) its centre, then 12 points.

    ``tag_poses``: ``{tag_id: (T_base_tag (4, 4), size)}`` as for :func:`tag_keypoints`. The 12 points
    (ids ``"<tag>/s0"`` .. ``"<tag>/s11"``) are the 4 corners of a square of side
    ``square_factor`` x the tag's side in the tag plane, then that square moved by half of
    ``square_factor`` x the side along the tag normal, then against it (one tag side each way at
    the default factor 2): :data:`PAPER_TAG_OFFSETS` x ``square_factor * size / 2`` in the tag frame.
    """
    factor = float(square_factor)
    if not factor > 0:
        raise ValueError(f"square_factor: expected a positive number, got {square_factor!r}")
    ids, pts, tags = [], [], {}
    for tag_id in sorted(tag_poses, key=int):
        T, size = tag_poses[tag_id]
        T = np.asarray(T, dtype=np.float64)
        if T.shape != (4, 4) or not np.all(np.isfinite(T)):
            raise ValueError(f"tag {tag_id}: pose must be a finite (4, 4) transform, got shape {T.shape}")
        if not float(size) > 0:
            raise ValueError(f"tag {tag_id}: size must be positive, got {size!r}")
        ids.append(str(tag_id))
        pts.append(T[:3, 3])
        ids.extend(f"{tag_id}/s{k}" for k in range(len(PAPER_TAG_OFFSETS)))
        pts.extend((PAPER_TAG_OFFSETS * (factor * float(size) / 2.0)) @ T[:3, :3].T + T[:3, 3])
        tags[str(tag_id)] = {
            "position": T[:3, 3].tolist(),
            "quaternion": Rotation.from_matrix(T[:3, :3]).as_quat().tolist(),
            "size": float(size),
        }
    info = dict(extra or {})
    info["tags"] = tags
    return Keypoints(
        ids=ids, points=np.array(pts).reshape(-1, 3), frame_id="base", source="apriltag", stamp=stamp, extra=info
    )


def tag_poses_from_arrays(tag_id, position, quaternion_xyzw, tag_size) -> dict:
    """Arrays of n tags (the reference data's ``tag_id (n,)``, ``position (n, 3)``,
    ``quaternion_xyzw (n, 4)``, ``tag_size (n,)``) -> ``{tag_id: (T_base_tag, size)}``."""
    ids = np.asarray(tag_id).reshape(-1)
    pos = np.asarray(position, dtype=np.float64).reshape(-1, 3)
    quat = np.asarray(quaternion_xyzw, dtype=np.float64).reshape(-1, 4)
    size = np.broadcast_to(np.asarray(tag_size, dtype=np.float64), ids.shape)
    if not len(ids) == len(pos) == len(quat):
        raise ValueError(f"tag arrays: {len(ids)} ids, {len(pos)} positions, {len(quat)} quaternions")
    norms = np.linalg.norm(quat, axis=1)
    if not np.all(np.isfinite(pos)) or not np.all(np.abs(norms - 1.0) < 1e-3):
        raise ValueError("tag arrays: positions must be finite and quaternion_xyzw unit quaternions (x, y, z, w)")
    poses = {}
    for i, p, q, s in zip(ids, pos, quat, size, strict=False):
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(q).as_matrix()
        T[:3, 3] = p
        poses[int(i)] = (T, float(s))
    return poses


def keypoint_groups(ids) -> list[str]:
    """The observation each keypoint comes from, for ``PolicyTransport.fit(groups=...)``: its tag
    (``"3/c5"`` -> ``"3"``); a chain's segment point (``"3-4/p2"``) is an interpolation, not an
    observation, so it joins its first tag (``"3"``)."""
    return [tag_of(i).split("-", 1)[0] if "/p" in str(i) and "-" in tag_of(i) else tag_of(i) for i in ids]


def _check_chain(chain, chain_points) -> int:
    if isinstance(chain_points, bool) or not isinstance(chain_points, (int, np.integer)) or chain_points < 0:
        raise ValueError(f"chain_points: expected an integer >= 0, got {chain_points!r}")
    if chain_points == 0:
        return 0
    if chain == "sorted":
        return int(chain_points)
    if isinstance(chain, str) and chain != "sorted":
        raise ValueError(f'chain: expected a list of tag ids or "sorted", got {chain!r}')
    if chain is None or isinstance(chain, (str, bytes)) or len(chain) < 2:
        raise ValueError(f"chain: chain_points={chain_points} needs at least 2 tag ids in chain, got {chain!r}")
    if len({str(t) for t in chain}) != len(chain):
        raise ValueError(f"chain: tag ids repeat in {list(chain)!r}")
    return int(chain_points)


def tag_of(point_id) -> str:
    """Tag id (str) of a keypoint id: ``"3/c5"`` -> ``"3"``, ``"3"`` -> ``"3"``."""
    return str(point_id).split("/", 1)[0]


def _episode_tag_size(episode, given):
    """Tag size: given > metadata ``tag_size`` > the sizes the scene was built with
    (``ground_truth.tags.<id>.size``)."""
    if given is not None:
        return given
    meta = getattr(episode, "metadata", None) or {}
    if meta.get("tag_size") is not None:
        return meta["tag_size"]
    tags = (meta.get("ground_truth") or {}).get("tags") if isinstance(meta.get("ground_truth"), dict) else None
    if isinstance(tags, dict) and tags and all(isinstance(t, dict) and "size" in t for t in tags.values()):
        return {str(k): float(t["size"]) for k, t in tags.items()}
    return None


def extract_apriltag(episode, config: AprilTagConfig | None = None) -> Keypoints:
    """AprilTag keypoints of an :class:`~ptcore.episodes.Episode`, in base."""
    config = config or AprilTagConfig()
    _check_config(config)
    tag_size = _episode_tag_size(episode, config.tag_size)
    if config.tag_size is None and tag_size is not None:
        check_tag_size(tag_size, f"{episode_name(episode)}: metadata tag size")
    if tag_size is None:
        with context(episode, "/camera/color"):
            raise ValueError(
                "no tag size: give --tag-size METRES (edge of the black square) or record metadata 'tag_size'"
            )
    frames = camera_frames(episode, config.frame, need=("color", "K", "T_base_camera"))
    poses: dict[int, list] = {}
    detected_px = {}
    for idx, cam in frames:
        with context(episode, "/camera/color", idx):
            T_base_camera = check_transform(cam.T_base_camera)
            dets = detect_tags(cam.color, cam.K, cam.distortion, tag_size, refine=config.refine)
        for d in dets:
            if config.ids is not None and d.tag_id not in {int(i) for i in config.ids}:
                continue
            poses.setdefault(d.tag_id, []).append((T_base_camera @ d.T_camera_tag, d.size))
            detected_px.setdefault(str(d.tag_id), []).append(d.corners_px.tolist())
    if len(poses) < max(1, config.min_tags):
        with context(episode, "/camera/color"):
            found = ", ".join(map(str, sorted(poses))) or "none"
            raise ValueError(
                f"{len(poses)} tag36h11 tag(s) found ({found}), fewer than the {max(1, config.min_tags)} required "
                f"in {len(frames)} image(s)"
            )
    merged = {}
    for tag_id, items in poses.items():
        Ts = np.array([T for T, _ in items])
        T = np.eye(4)
        T[:3, :3] = _chordal_mean(Ts[:, :3, :3]) if len(Ts) > 1 else Ts[0, :3, :3]
        T[:3, 3] = Ts[:, :3, 3].mean(axis=0)
        merged[tag_id] = (T, items[0][1])
    stamp = frames[0][1].stamp
    extra = {"corners_px": detected_px, "frames": [i for i, _ in frames]}
    if config.recipe == "paper":
        return paper_tag_keypoints(merged, config.square_factor, stamp=stamp, extra=extra)
    return tag_keypoints(
        merged,
        config.cube_side,
        config.center_only,
        stamp=stamp,
        extra=extra,
        chain=config.chain,
        chain_points=config.chain_points,
    )


def pair_tags(source: Keypoints, target: Keypoints, min_tags: int = 1) -> tuple[Keypoints, Keypoints]:
    """Keep only the tags found in both sets, in tag-id order; warn naming each dropped tag.

    Works on any keypoint sets whose ids follow the ``"<tag>"`` / ``"<tag>/c<k>"`` scheme; a point
    whose id is missing on the other side is dropped too. Fewer than ``min_tags`` common tags is a
    ValueError.
    """
    src_tags = {tag_of(i) for i in source.ids}
    tgt_tags = {tag_of(i) for i in target.ids}
    for tag in sorted(src_tags - tgt_tags, key=_tag_key):
        warnings.warn(f"tag {tag} is in the source but not in the target: dropped from both", stacklevel=2)
    for tag in sorted(tgt_tags - src_tags, key=_tag_key):
        warnings.warn(f"tag {tag} is in the target but not in the source: dropped from both", stacklevel=2)
    common = src_tags & tgt_tags
    if len(common) < min_tags:
        raise ValueError(
            f"{len(common)} tag(s) common to source and target "
            f"({', '.join(sorted(common, key=_tag_key)) or 'none'}), fewer than the {min_tags} required"
        )
    tgt_index = {str(i): k for k, i in enumerate(target.ids)}
    keep_s, keep_t, ids = [], [], []
    for k, i in enumerate(source.ids):
        if tag_of(i) in common and str(i) in tgt_index:
            keep_s.append(k)
            keep_t.append(tgt_index[str(i)])
            ids.append(source.ids[k])
    order = sorted(range(len(ids)), key=lambda j: (_tag_key(tag_of(ids[j])), keep_s[j]))
    keep_s = [keep_s[j] for j in order]
    keep_t = [keep_t[j] for j in order]

    def sub(kp: Keypoints, keep: list) -> Keypoints:
        return Keypoints(
            ids=[kp.ids[j] for j in keep],
            points=kp.points[keep],
            frame_id=kp.frame_id,
            source=kp.source,
            stamp=kp.stamp,
            extra=dict(kp.extra),
        )

    return sub(source, keep_s), sub(target, keep_t)


def _tag_key(tag: str):
    return (0, int(tag), "") if str(tag).lstrip("-").isdigit() else (1, 0, str(tag))
