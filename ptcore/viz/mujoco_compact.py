"""The MuJoCo scene of a replay in few entities: every box, capsule, cylinder and sphere of the
scene in two entities, in world coordinates (a batch's pair).

An ``.rrd`` costs about 1.5 kB per chunk and 0.7 kB per component column of a chunk beside the
data (the chunk's Arrow schema and its row in the file's footer): one entity per body, each with its
own geoms, made the robot half of the component columns of ``pt demo``'s recording. Here the geoms
of bodies that never move are one static entity (``root/fixed``: a Boxes3D, Capsules3D, Cylinders3D
and Ellipsoids3D batch, each kind's components its own columns); those of moving bodies one entity
(``root/moving``) whose sizes, colours and names are static and whose world poses (MuJoCo's
``geom_xpos`` / ``geom_xmat`` after ``mj_kinematics``) are on the timeline, one row per tick
holding every geom of a kind. Meshes, planes and height fields keep their body's entity
(:func:`ptcore.viz.mujoco_geometry.log_scene_geometry` with ``primitives=False``).
"""

from __future__ import annotations

import mujoco
import numpy as np

from ptcore.rotations import matrix_to_quat
from ptcore.viz.mujoco_geometry import _geom_rgba, _mocap_moved

KINDS = ("boxes", "capsules", "cylinders", "spheres")
_PRIMITIVE = {
    int(mujoco.mjtGeom.mjGEOM_BOX): "boxes",
    int(mujoco.mjtGeom.mjGEOM_CAPSULE): "capsules",
    int(mujoco.mjtGeom.mjGEOM_CYLINDER): "cylinders",
    int(mujoco.mjtGeom.mjGEOM_SPHERE): "spheres",
    int(mujoco.mjtGeom.mjGEOM_ELLIPSOID): "spheres",
}


def moving_bodies(model) -> np.ndarray:
    """(nbody,) bool: the body moves in a replay (not welded to the world, or carried by a mocap body)."""
    return (np.asarray(model.body_weldid) != 0) | _mocap_moved(model)


def primitive_geoms(model, groups=(0, 1, 2)) -> dict[tuple[str, bool], list[int]]:
    """{(kind, moving): geom ids} of the drawn primitives (visual groups ``groups``, alpha > 0)."""
    groups = {int(k) for k in groups}
    moving = moving_bodies(model)
    out: dict[tuple[str, bool], list[int]] = {}
    for g in range(model.ngeom):
        kind = _PRIMITIVE.get(int(model.geom_type[g]))
        if kind is None or int(model.geom_group[g]) not in groups or model.geom_rgba[g][3] <= 0:
            continue
        out.setdefault((kind, bool(moving[int(model.geom_bodyid[g])])), []).append(g)
    return out


def _poses(kind: str, size: np.ndarray, xpos: np.ndarray, xmat: np.ndarray) -> dict:
    """The pose fields of ``kind``'s archetype for geoms at world positions ``xpos`` (..., 3) and
    rotations ``xmat`` (..., 3, 3): Rerun's capsule starts at its translation and runs along +z, MuJoCo's is centred."""
    quats = matrix_to_quat(xmat)
    if kind == "capsules":
        return {"translations": xpos - xmat[..., :, 2] * size[:, 1, None], "quaternions": quats}
    return {"centers": xpos, "quaternions": quats}


def _shape(kind: str, size: np.ndarray, model, geoms: list[int]) -> dict:
    """The static fields of ``kind``'s archetype: sizes, colours, names (for hover and selection)."""
    fields = {
        "colors": np.array([_geom_rgba(model, g) for g in geoms]),
        "labels": [model.geom(g).name or f"geom_{g}" for g in geoms],
        "show_labels": False,
        "fill_mode": "solid",
    }
    if kind in ("capsules", "cylinders"):
        fields.update(radii=size[:, 0], lengths=2 * size[:, 1])
    elif kind == "boxes":
        fields["half_sizes"] = size
    else:  # a sphere's one radius on every axis
        sphere = np.asarray(model.geom_type[geoms]) == int(mujoco.mjtGeom.mjGEOM_SPHERE)
        fields["half_sizes"] = np.where(sphere[:, None], size[:, :1], size)
    return fields


def _archetype(kind: str):
    import rerun as rr

    return {"boxes": rr.Boxes3D, "capsules": rr.Capsules3D, "cylinders": rr.Cylinders3D, "spheres": rr.Ellipsoids3D}[
        kind
    ]


def log_compact_geometry(rec, model: mujoco.MjModel, root: str, groups=(0, 1, 2)) -> dict[str, list[int]]:
    """Log the primitives of ``model``: ``root/fixed`` (static, at their world pose) and the static
    fields of ``root/moving`` (their poses come from :func:`log_compact_poses`), each in one call
    (one chunk). Returns {kind: moving geom ids}."""
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    moving: dict[str, list[int]] = {}
    parts: dict[bool, list] = {True: [], False: []}
    for (kind, moves), geoms in sorted(primitive_geoms(model, groups).items()):
        size = np.asarray(model.geom_size[geoms], float)
        fields = _shape(kind, size, model, geoms)
        if moves:
            moving[kind] = geoms
        else:
            fields.update(_poses(kind, size, data.geom_xpos[geoms], data.geom_xmat[geoms].reshape(-1, 3, 3)))
        parts[moves].append(_archetype(kind).from_fields(**fields))
    for moves, archetypes in parts.items():
        if archetypes:
            rec.log(f"{root}/{'moving' if moves else 'fixed'}", *archetypes, static=True)
    return moving


def _moved_ticks(P: np.ndarray, R: np.ndarray, min_motion: float | None) -> np.ndarray:
    """Ticks where any geom moved more than ``min_motion`` m (or turned more than ``min_motion`` /
    0.1 m rad) from its pose on the last tick kept; the first and last ticks too (None: every tick)."""
    n = len(P)
    if min_motion is None or n <= 2:
        return np.arange(n)
    turn = float(min_motion) / 0.1
    keep, last = [0], 0
    for i in range(1, n - 1):
        dp = np.linalg.norm(P[i] - P[last], axis=-1).max()
        # the angle between two rotations from their matrices: trace(Ra^T Rb) = 1 + 2 cos(angle)
        c = np.clip((np.einsum("gij,gij->g", R[i], R[last]) - 1.0) / 2.0, -1.0, 1.0)
        if dp > min_motion or float(np.arccos(c).max()) > turn:
            keep.append(i)
            last = i
    keep.append(n - 1)
    return np.asarray(keep)


def log_compact_poses(
    rec,
    model,
    moving: dict[str, list[int]],
    xpos: np.ndarray,
    xmat: np.ndarray,
    tk,
    root: str,
    timeline: str,
    min_motion,
) -> list[str]:
    """The world poses of the moving primitives on the ticks ``tk``: ``xpos`` (n, ngeom, 3) and
    ``xmat`` (n, ngeom, 3, 3) of every geom on each tick, one chunk per kind. Returns
    ``root/moving (<kind>)`` per kind logged."""
    import rerun as rr

    paths = []
    for kind, geoms in moving.items():
        P, R = xpos[:, geoms], xmat[:, geoms]
        rows = _moved_ticks(P, R, min_motion)
        size = np.tile(np.asarray(model.geom_size[geoms], float), (len(rows), 1))  # one row per geom per tick
        pose = _poses(kind, size, P[rows].reshape(-1, 3), R[rows].reshape(-1, 3, 3))
        path = f"{root}/moving"
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn(timeline, duration=np.asarray(tk)[rows])],
            columns=_archetype(kind).columns(**pose).partition(np.full(len(rows), len(geoms))),
        )
        paths.append(f"{path} ({kind})")
    return paths
