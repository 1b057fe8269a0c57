"""MimicGen-style transport: the demonstration cut where the contact changes, each segment moved rigidly
with the object it acts on (Mandlekar et al., CoRL 2023, "MimicGen").

MimicGen splits a demonstration into object-centric subtask segments (a grasp, a placement) and
moves each segment with the pose of its object in the new scene: x' = T_new T_demo^-1 x. Here:

- **Segments**: the gripper command changes (a grasp closes, a release opens: the gripper label
  crosses the middle of its range). A demonstration without gripper changes (a ring, a sponge) is
  cut where the object nearest to the tool changes (the tool passing from the hand to the elbow).
- **Objects**: the keypoint groups (an AprilTag's centre and cube corners, :func:`keypoint_groups`;
  keypoints without groups, such as a surface grid, are one object). A segment acts on the object
  nearest to the tool where it ends (where the grasp closes on the box, where the release leaves the
  box on the slot), the last one on the object nearest where it begins.
- **Transforms**: each object's rigid transform (Kabsch, det +1, no scale) from its demonstration
  keypoints to the new scene's. Across a segment boundary the transform is blended over
  ``blend_time`` seconds (rotation by slerp, translation linearly: MimicGen's interpolation segment
  between subtasks), so the motion stays continuous.

Positions, orientations, stiffness and damping are moved with the segment's transform (R K R^T),
velocities rotated (and differentiated again inside the blends); no uncertainty (a rigid transform
has none): ``position_std`` is zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from ptcore.affine import AffineMap
from ptcore.baselines.contract import is_scene, resample

__all__ = ["RigidPerObject", "RigidSegments"]


@dataclass
class RigidSegments:
    """The transported labels (arrays as the demonstration's) and how they were cut."""

    positions: np.ndarray
    orientations: np.ndarray | None
    velocities: np.ndarray | None
    angular_velocities: np.ndarray | None
    stiffness: np.ndarray | None
    damping: np.ndarray | None
    position_std: np.ndarray
    boundaries: list  # label index where each segment after the first starts
    objects: list  # the object (group name) of each segment
    cut_by: str  # "gripper", "nearest object" or "none"


class RigidPerObject:
    """The MimicGen-style baseline (module docstring). ``fit(source, target, groups)`` with the paired
    keypoints and their group per keypoint; ``transport(stamps, positions, ...)`` -> :class:`RigidSegments`."""

    method = "rigid-per-object"

    def __init__(self, blend_time: float = 0.5):
        if not blend_time >= 0:
            raise ValueError(f"blend_time: must be >= 0 s, got {blend_time!r}")
        self.blend_time = float(blend_time)

    def fit(self, trajectory=None, source=None, target=None, groups=None, stamps=None) -> RigidPerObject:
        """The paired keypoints' per-object transforms -> self. The baselines' form
        ``fit(trajectory, source, target)``: ``trajectory`` (T, 3) positions (with ``stamps`` (T,)
        s for the blends; default 100 Hz, the rate of ptcore's demonstrations) that :meth:`rollout`
        moves, :class:`~ptcore.baselines.Scene` source and target with keypoints (and the
        source's ``groups``). The label form (what ``pt generate`` calls, then
        :meth:`transport`): ``fit(source_keypoints, target_keypoints, groups)``."""
        if is_scene(source) and is_scene(target) and trajectory is not None:
            if source is None or target is None:
                raise ValueError("source/target: RigidPerObject needs both scenes (their keypoints)")
            x = np.asarray(trajectory, float)
            self.trajectory_ = x
            self.stamps_ = np.arange(len(x)) * 0.01 if stamps is None else np.asarray(stamps, float)
            groups = source.groups if groups is None else groups
            source, target = (
                source.need("keypoints", "source", self.method),
                target.need("keypoints", "target", self.method),
            )
        else:  # the label form: fit(source_keypoints, target_keypoints, groups)
            source, target, groups = trajectory, source, target if groups is None else groups
        source, target = np.asarray(source, float), np.asarray(target, float)
        if source.shape != target.shape or source.ndim != 2 or source.shape[1] != 3:
            raise ValueError(f"keypoints: source {source.shape} and target {target.shape} must be the same (N, 3)")
        groups = ["all"] * len(source) if groups is None else [str(g) for g in groups]
        self.objects_ = list(dict.fromkeys(groups))
        self.transforms_, self.centres_ = {}, {}
        g = np.asarray(groups)
        for name in self.objects_:
            k = g == name
            if k.sum() >= 3:
                a = AffineMap(rotation=True, scale=False).fit(source[k], target[k])
                R, c_s, c_t = a.rotation_, a.source_mean_, a.target_mean_
            else:  # one or two points: a translation (no rotation is observed)
                R, c_s, c_t = np.eye(3), source[k].mean(0), target[k].mean(0)
            self.transforms_[name] = (R, c_t - R @ c_s)
            self.centres_[name] = c_s
        return self

    def rollout(self, n_points: int | None = None) -> np.ndarray:
        """The trajectory of :meth:`fit` moved segment by segment, at ``n_points`` nodes (default: its T)."""
        if not hasattr(self, "trajectory_"):
            raise ValueError("RigidPerObject: no trajectory; call fit(trajectory, source, target) first")
        return resample(self.transport(self.stamps_, self.trajectory_).positions, n_points)

    def _segments(self, positions, gripper):
        centres = np.array([self.centres_[o] for o in self.objects_])
        nearest = np.argmin(np.linalg.norm(positions[:, None, :] - centres[None], axis=2), axis=1)
        if gripper is not None and np.all(np.isfinite(gripper)) and np.ptp(gripper) > 1e-4:
            closed = gripper < 0.5 * (np.max(gripper) + np.min(gripper))
            bounds = [int(i) + 1 for i in np.flatnonzero(np.diff(closed.astype(int)) != 0)]
            cut_by = "gripper"
            # each segment acts on the object nearest the tool at the contact change that ends it
            ends = bounds + [bounds[-1] if bounds else 0]
            objects = [self.objects_[nearest[min(e, len(positions) - 1)]] for e in ends]
        elif len(self.objects_) > 1:
            bounds = [int(i) + 1 for i in np.flatnonzero(np.diff(nearest) != 0)]
            cut_by = "nearest object"
            starts = [0] + bounds
            objects = [self.objects_[nearest[s]] for s in starts]
        else:
            bounds, cut_by, objects = [], "none", [self.objects_[0]]
        return bounds, objects, cut_by

    def transport(
        self,
        stamps,
        positions,
        orientations=None,
        velocities=None,
        angular_velocities=None,
        stiffness=None,
        damping=None,
        gripper=None,
    ) -> RigidSegments:
        t = np.asarray(stamps, float)
        x = np.asarray(positions, float)
        bounds, objects, cut_by = self._segments(x, None if gripper is None else np.asarray(gripper, float))
        M = len(x)
        # per label: the rotation (as a Rotation) and translation of its segment, blended after each boundary
        seg = np.zeros(M, dtype=int)
        for b in bounds:
            seg[b:] += 1
        Rs = Rotation.from_matrix(np.array([self.transforms_[objects[s]][0] for s in seg]))
        ts = np.array([self.transforms_[objects[s]][1] for s in seg])
        blended = np.zeros(M, dtype=bool)
        for k, b in enumerate(bounds):
            if self.blend_time <= 0 or b <= 0 or b >= M:
                continue
            w = (t - t[b]) / self.blend_time
            idx = np.flatnonzero((w >= 0) & (w < 1) & (seg == k + 1))
            if not len(idx):
                continue
            a = w[idx] ** 3 * (10 - 15 * w[idx] + 6 * w[idx] ** 2)  # minimum jerk
            Ra, ta = self.transforms_[objects[k]]
            Rb, tb = self.transforms_[objects[k + 1]]
            slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([Ra, Rb])))
            rot = slerp(a)
            quats = Rs.as_quat()
            quats[idx] = rot.as_quat()
            Rs = Rotation.from_quat(quats)
            ts[idx] = (1 - a)[:, None] * ta + a[:, None] * tb
            blended[idx] = True
        Rm = Rs.as_matrix()
        xp = np.einsum("mij,mj->mi", Rm, x) + ts
        out_q = None if orientations is None else (Rs * Rotation.from_quat(np.asarray(orientations, float))).as_quat()
        v = w_ = None
        if velocities is not None:
            v = np.einsum("mij,mj->mi", Rm, np.asarray(velocities, float))
            if blended.any() and M > 1:
                v[blended] = np.gradient(xp, t, axis=0)[blended]
        if angular_velocities is not None:
            w_ = np.einsum("mij,mj->mi", Rm, np.asarray(angular_velocities, float))

        def conj(A):
            return None if A is None else np.einsum("mij,mjk,mlk->mil", Rm, np.asarray(A, float), Rm)

        return RigidSegments(
            positions=xp,
            orientations=out_q,
            velocities=v,
            angular_velocities=w_,
            stiffness=conj(stiffness),
            damping=conj(damping),
            position_std=np.zeros_like(xp),
            boundaries=bounds,
            objects=objects,
            cut_by=cut_by,
        )
