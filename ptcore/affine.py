"""The affine part gamma of the transportation map: gamma(x) = A (x - mean(S)) + mean(T)."""

from __future__ import annotations

import warnings

import numpy as np


class AffineMap:
    """Best rotation (Kabsch, det +1) and optional isotropic scale (Umeyama) from source to target.

    Follows the paper's Sec. "Affine transformation": with ``U S V^T = (S - S_mean)^T (T - T_mean)``
    the rotation is ``V U^T``, with the last column of V flipped when the determinant is negative.
    The rotation is unique when the cross-covariance has rank >= d - 1; below that (a single
    keypoint, collinear keypoints in 3D, all keypoints coincident) it is set to the identity with a
    warning, as the paper prescribes for the non-unique case. (A planar keypoint set in 3D has rank
    2 and a unique proper rotation, so it keeps it.)

    Fitted attributes: ``A_`` (d, d) = scale * rotation, ``rotation_`` (d, d), ``scale_`` float,
    ``source_mean_`` (d,), ``target_mean_`` (d,), ``rank_`` int.
    """

    def __init__(self, rotation: bool = True, scale: bool = False, rank_tol: float = 1e-9):
        self.rotation = rotation
        self.scale = scale
        self.rank_tol = rank_tol

    def fit(self, source: np.ndarray, target: np.ndarray) -> AffineMap:
        """source, target: (N, d) paired keypoints -> self."""
        d = source.shape[1]
        self.source_mean_ = source.mean(axis=0)
        self.target_mean_ = target.mean(axis=0)
        sc = source - self.source_mean_
        tc = target - self.target_mean_
        U, sigma, Vt = np.linalg.svd(sc.T @ tc)
        extent = max(np.abs(sc).max(initial=0.0), np.abs(tc).max(initial=0.0), 1e-300)
        self.rank_ = int(np.sum(sigma > self.rank_tol * extent * extent * len(source)))
        R = np.eye(d)
        if self.rotation:
            if self.rank_ >= d - 1:
                V = Vt.T
                if np.linalg.det(V @ U.T) < 0:
                    V[:, -1] *= -1.0
                R = V @ U.T
            else:
                warnings.warn(
                    f"AffineMap: keypoint cross-covariance has rank {self.rank_} < {d - 1} "
                    f"({len(source)} keypoint(s), collinear or coincident); rotation set to identity",
                    RuntimeWarning,
                    stacklevel=3,
                )
        c = 1.0
        if self.scale:
            spread = float(np.sum(sc * sc))
            c = float(np.sum(tc * (sc @ R.T))) / spread if spread > 0 else 0.0
            if not c > 0:
                warnings.warn(
                    "AffineMap: scale is undefined for these keypoints (no spread or negative fit); scale set to 1",
                    RuntimeWarning,
                    stacklevel=3,
                )
                c = 1.0
        self.rotation_ = R
        self.scale_ = c
        self.A_ = c * R
        return self

    def __call__(self, x: np.ndarray) -> np.ndarray:
        """x (M, d) -> gamma(x) (M, d)."""
        return (x - self.source_mean_) @ self.A_.T + self.target_mean_

    def get_state(self) -> dict[str, np.ndarray]:
        return {
            "A": self.A_,
            "rotation": self.rotation_,
            "scale": np.array(self.scale_),
            "source_mean": self.source_mean_,
            "target_mean": self.target_mean_,
            "rank": np.array(self.rank_),
        }

    @classmethod
    def from_state(cls, arrays: dict[str, np.ndarray], rotation: bool, scale: bool) -> AffineMap:
        m = cls(rotation=rotation, scale=scale)
        m.A_ = arrays["A"]
        m.rotation_ = arrays["rotation"]
        m.scale_ = float(arrays["scale"])
        m.source_mean_ = arrays["source_mean"]
        m.target_mean_ = arrays["target_mean"]
        m.rank_ = int(arrays["rank"])
        return m


#: ``rotation="auto"`` with groups that each determine their own rotation (a tag's centre and
#: corners): the rotation is kept when every group's own rotation is within this many degrees of
#: the global one (the scene moved rigidly), or when the global rotation brings every group's
#: orientation at least this many degrees nearer its own than no rotation does (the objects turned
#: separately but all the same way, as a box turned 90 deg on a shelf turned 35 deg); else left out
#: (the global rotation takes some group away from its own orientation: it is none of theirs)
AUTO_RIGID_TOL_DEG = 5.0
#: otherwise, fewer keypoint groups than this leave the rotation out of gamma
AUTO_MIN_GROUPS = 5
#: ... and so does a keypoint set whose second principal spread is below this fraction of the first
AUTO_COLLINEAR_TOL = 0.15
#: ... otherwise the rotation is kept when its leave-one-group-out RMSE is below this fraction of
#: the translation's
AUTO_LOO_GAIN = 0.9


def choose_rotation(source: np.ndarray, target: np.ndarray, groups=None, scale: bool = False) -> tuple[bool, str]:
    """Whether the keypoints determine the rotation of gamma, and why (one line).

    A rotation estimated from a few keypoints, or from keypoints along a line, is applied to
    every label, however far from them: an error of a few degrees moves a label 0.7 m away by
    centimetres, and on the real dressing data (4 tag centres) the approach's start by 50-62 cm.
    ``groups`` (N,) labels keypoints that are not independent observations (the centre and the
    corners of one tag); without it every keypoint is its own group.

    Where every group determines its own rotation (its keypoints span a plane or more: a tag's
    cube corners observe the tag's orientation), the rule is whether they agree: each group's own
    rotation (Kabsch on its keypoints) within :data:`AUTO_RIGID_TOL_DEG` of the global one -> the
    scene moved as one rigid body and the rotation is kept; the global rotation brings every
    group's orientation at least :data:`AUTO_RIGID_TOL_DEG` nearer its own than no rotation does
    (angle(R_g) - angle(R_g R^T)) -> the objects turned separately but the same way, and the
    rotation is kept too (the residual, at a 10 cm lengthscale, does not carry a box's own 45-90
    deg turn to the approach above it); otherwise (an object that stayed while another turned, an
    arm bent) the global rotation takes some group away from its own orientation, and it is left
    out (the residual carries each group's own motion). Otherwise, in order: fewer than
    :data:`AUTO_MIN_GROUPS` groups -> no rotation; source nearly collinear (second principal
    spread < :data:`AUTO_COLLINEAR_TOL` x the first) -> no rotation; else the rotation if its
    leave-one-group-out RMSE of gamma is < :data:`AUTO_LOO_GAIN` x that of the translation.
    """
    n = len(source)
    g = np.arange(n) if groups is None else np.asarray([str(v) for v in groups])
    if len(g) != n:
        raise ValueError(f"groups: {len(g)} labels for {n} keypoints")
    names = list(dict.fromkeys(g.tolist()))
    if groups is not None:
        rigid = _rigid_groups(source, target, g, names, scale)
        if rigid is not None:
            return rigid
    if len(names) < AUTO_MIN_GROUPS:
        return False, f"rotation off: {len(names)} keypoint group(s) < {AUTO_MIN_GROUPS} do not determine it"
    sv = np.linalg.svd(source - source.mean(axis=0), compute_uv=False)
    ratio = float(sv[1] / sv[0]) if sv[0] > 0 else 0.0
    if ratio < AUTO_COLLINEAR_TOL:
        return False, f"rotation off: keypoints nearly collinear (spread ratio {ratio:.2f} < {AUTO_COLLINEAR_TOL})"
    loo = {}
    for rot in (True, False):
        sq = []
        for name in names:
            out = g == name
            with warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)
                m = AffineMap(rotation=rot, scale=scale).fit(source[~out], target[~out])
            sq.append(np.sum((m(source[out]) - target[out]) ** 2, axis=1))
        loo[rot] = float(np.sqrt(np.mean(np.concatenate(sq))))
    keep = loo[True] < AUTO_LOO_GAIN * loo[False]
    return bool(keep), (
        f"rotation {'on' if keep else 'off'}: leave-one-group-out RMSE {loo[True]:.3g} with it, "
        f"{loo[False]:.3g} without ({len(names)} groups)"
    )


def rotation_angle_deg(R: np.ndarray) -> float:
    """The angle (degrees) of a rotation matrix R (d, d), d in {2, 3}."""
    if R.shape == (2, 2):
        return float(np.degrees(abs(np.arctan2(R[1, 0], R[0, 0]))))
    return float(np.degrees(np.arccos(np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0))))


def _rigid_groups(source, target, g, names, scale):
    """The rule for groups that each determine their own rotation, or None where one does not."""
    d = source.shape[1]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)
        own = {}
        for name in names:
            m = AffineMap(scale=scale).fit(source[g == name], target[g == name])
            if (g == name).sum() < d or m.rank_ < d - 1:
                return None
            own[name] = m.rotation_
        R = AffineMap(scale=scale).fit(source, target).rotation_
    apart = {name: rotation_angle_deg(Rg @ R.T) for name, Rg in own.items()}
    worst = max(apart, key=apart.get)
    if apart[worst] <= AUTO_RIGID_TOL_DEG:
        return True, (
            f"rotation on: every group's own rotation within {apart[worst]:.1f} deg of the global "
            f"{rotation_angle_deg(R):.1f} deg ({len(names)} groups move rigidly)"
        )
    # each group observes its own orientation: the global rotation helps where it brings every one of
    # them nearer its own than no rotation does (by more than an observation's tolerance)
    nearer = {name: rotation_angle_deg(Rg) - apart[name] for name, Rg in own.items()}
    least = min(nearer, key=nearer.get)
    if nearer[least] >= AUTO_RIGID_TOL_DEG:
        return True, (
            f"rotation on: the global {rotation_angle_deg(R):.1f} deg brings every group's orientation "
            f"at least {nearer[least]:.1f} deg nearer its own (group {least}; {len(names)} groups turned "
            "separately, the same way)"
        )
    return False, (
        f"rotation off: group {worst}'s own rotation is {apart[worst]:.1f} deg from the global "
        f"{rotation_angle_deg(R):.1f} deg ({len(names)} groups do not move rigidly); it would bring group "
        f"{least} {nearer[least]:.1f} deg nearer its own orientation (< {AUTO_RIGID_TOL_DEG:g})"
    )
