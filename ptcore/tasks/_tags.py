"""Ground-truth keypoints of a simulated tag scene: the keypoint recipe applied to the tags' true poses."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.configs import KeypointConfig
from ptcore.keypoints.apriltag import paper_tag_keypoints, tag_keypoints
from ptcore.types import Keypoints


def tag_ground_truth_keypoints(episode, keypoints: KeypointConfig) -> Keypoints:
    """The recipe's keypoints (centre, cube corners, chain points) at the tags of ``ground_truth``."""
    gt = episode.metadata.get("ground_truth")
    tags = (gt or {}).get("tags") if isinstance(gt, dict) else None
    if not tags:
        raise ValueError(f"{episode.path}: metadata ground_truth has no tags to take keypoints from")
    poses = {}
    for tag_id, t in tags.items():
        T = np.eye(4)
        T[:3, :3] = Rotation.from_quat(t["quaternion"]).as_matrix()
        T[:3, 3] = t["position"]
        poses[tag_id] = (T, float(t["size"]))
    o = keypoints.options
    if o.get("recipe", "cube") == "paper":
        kp = paper_tag_keypoints(poses, float(o.get("square_factor", 2.0)))
        return Keypoints(ids=kp.ids, points=kp.points, source="given", extra=kp.extra)
    kp = tag_keypoints(
        poses,
        cube_side=o.get("cube_side", 0.05),
        center_only=bool(o.get("center_only", False)),
        chain=o.get("chain"),
        chain_points=int(o.get("chain_points", 0)),
    )
    return Keypoints(ids=kp.ids, points=kp.points, source="given", extra=kp.extra)
