"""The static MuJoCo scene in Rerun: one entity per body, its geoms as batched primitives or meshes
(textures, planes, height fields), and the box a scene spans (entity layout:
:mod:`ptcore.viz.mujoco_scene`)."""

from __future__ import annotations

import mujoco
import numpy as np

PLANE_HALF_SIZE = 1.5  # half extent (m) drawn for an infinite MuJoCo plane
_DEFAULT_RGBA = np.array([0.5, 0.5, 0.5, 1.0])  # MuJoCo's geom rgba when none is given


def body_entity(root: str, name: str) -> str:
    """``root/bodies/<name>`` with ``name`` split at ``/`` into escaped entity path parts."""
    import rerun as rr

    parts = [rr.escape_entity_path_part(p) for p in str(name).split("/") if p]
    return f"{root}/bodies/" + "/".join(parts or ["unnamed"])


def _body_names(model) -> list[str]:
    return [model.body(b).name or f"body_{b}" for b in range(model.nbody)]


def _mocap_moved(model) -> np.ndarray:
    """(nbody,) bool: the body is a mocap body or hangs from one (a moving scene displaces it)."""
    moved = np.zeros(model.nbody, dtype=bool)
    for b in range(1, model.nbody):  # parents come before their children
        moved[b] = int(model.body_mocapid[b]) >= 0 or moved[int(model.body_parentid[b])]
    return moved


def _xyzw(q_wxyz: np.ndarray) -> np.ndarray:
    q = np.asarray(q_wxyz, float)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def _texture(model, mat: int) -> np.ndarray | None:
    """(H, W, C) uint8 RGB(A) image of material ``mat``'s 2-D colour texture, or None."""
    if mat < 0:
        return None
    tex = int(model.mat_texid[mat, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)])
    if tex < 0 or int(model.tex_nchannel[tex]) not in (3, 4):
        return None
    H, W, C = int(model.tex_height[tex]), int(model.tex_width[tex]), int(model.tex_nchannel[tex])
    adr = int(model.tex_adr[tex])
    return np.asarray(model.tex_data[adr : adr + H * W * C], np.uint8).reshape(-1, W, C)


def _compact_texture(image: np.ndarray, smallest: int = 32) -> np.ndarray:
    """``image`` shrunk by the largest factor k whose k x k blocks are each one colour (an AprilTag's
    cells blown up to pixels), while both sides stay at least ``smallest``: the same picture in
    1/k^2 of the bytes (a 160 px tag texture is 77 kB in every pair of a batch)."""
    H, W = image.shape[:2]
    for k in range(min(H, W) // smallest, 1, -1):
        if H % k or W % k:
            continue
        small = image[::k, ::k]
        if np.array_equal(np.repeat(np.repeat(small, k, axis=0), k, axis=1), image):
            return np.ascontiguousarray(small)
    return image


def _geom_rgba(model, g: int) -> np.ndarray:
    """The colour MuJoCo draws: the material's unless the geom sets its own rgba; a textured
    material's times the texture's mean colour (for geoms drawn without the texture)."""
    rgba = np.asarray(model.geom_rgba[g], float)
    mat = int(model.geom_matid[g])
    if mat >= 0 and np.allclose(rgba, _DEFAULT_RGBA):
        rgba = np.asarray(model.mat_rgba[mat], float).copy()
        image = _texture(model, mat)
        if image is not None:
            rgba[:3] *= image[..., :3].reshape(-1, 3).mean(0) / 255.0
    return (np.clip(rgba, 0.0, 1.0) * 255).round().astype(np.uint8)


def _quat_rotate(q_wxyz: np.ndarray, v: np.ndarray) -> np.ndarray:
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q_wxyz, float))
    return R.reshape(3, 3) @ v


def _plane_mesh(size) -> tuple[np.ndarray, np.ndarray]:
    hx = size[0] if size[0] > 0 else PLANE_HALF_SIZE
    hy = size[1] if size[1] > 0 else PLANE_HALF_SIZE
    v = np.array([[-hx, -hy, 0], [hx, -hy, 0], [hx, hy, 0], [-hx, hy, 0]], float)
    return v, np.array([[0, 1, 2], [0, 2, 3]], np.uint32)


def _hfield_mesh(model, h: int) -> tuple[np.ndarray, np.ndarray]:
    """Top surface of height field ``h`` in its geom frame (MuJoCo: rows along y, columns along x)."""
    nr, nc = int(model.hfield_nrow[h]), int(model.hfield_ncol[h])
    sx, sy, sz, _ = model.hfield_size[h]
    adr = int(model.hfield_adr[h])
    z = np.asarray(model.hfield_data[adr : adr + nr * nc], float).reshape(nr, nc) * sz
    xx, yy = np.meshgrid(np.linspace(-sx, sx, nc), np.linspace(-sy, sy, nr))
    verts = np.column_stack([xx.ravel(), yy.ravel(), z.ravel()])
    i = np.arange(nr * nc).reshape(nr, nc)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, 1:].ravel(), i[1:, :-1].ravel()
    tris = np.concatenate([np.column_stack([a, b, c]), np.column_stack([a, c, d])]).astype(np.uint32)
    return verts, tris


def _mesh_archetype(model, g: int, rgba: np.ndarray):
    """Mesh3D of mesh geom ``g`` (vertices in the geom frame), textured when its material has an RGB texture."""
    import rerun as rr

    m = int(model.geom_dataid[g])
    va, vn = int(model.mesh_vertadr[m]), int(model.mesh_vertnum[m])
    fa, fn = int(model.mesh_faceadr[m]), int(model.mesh_facenum[m])
    verts = np.asarray(model.mesh_vert[va : va + vn], float)
    faces = np.asarray(model.mesh_face[fa : fa + fn], np.int64)
    mat = int(model.geom_matid[g])
    tex = int(model.mat_texid[mat, int(mujoco.mjtTextureRole.mjTEXROLE_RGB)]) if mat >= 0 else -1
    ta = int(model.mesh_texcoordadr[m])
    image = _texture(model, mat)
    if image is not None:
        image = _compact_texture(image)
    if image is not None and ta >= 0 and int(model.tex_type[tex]) == int(mujoco.mjtTexture.mjTEXTURE_2D):
        # texture coordinates are per face corner in MuJoCo: one vertex per corner
        uv = np.asarray(model.mesh_texcoord[ta : ta + int(model.mesh_texcoordnum[m])], float)
        corner_uv = uv[np.asarray(model.mesh_facetexcoord[fa : fa + fn], np.int64).ravel()]
        return rr.Mesh3D(
            vertex_positions=verts[faces.ravel()],
            triangle_indices=np.arange(3 * fn, dtype=np.uint32).reshape(fn, 3),
            vertex_texcoords=corner_uv,
            albedo_texture=image,
        )
    return rr.Mesh3D(vertex_positions=verts, triangle_indices=faces.astype(np.uint32), albedo_factor=rgba)


def _primitives(kind: str, items: list):
    """One Rerun batch of a body's geoms of ``kind`` (boxes, capsules, cylinders, spheres) from
    (position, quaternion wxyz, size, rgba, label) per geom, in the body's frame."""
    import rerun as rr

    pos = np.array([i[0] for i in items])
    quats = _xyzw(np.array([i[1] for i in items]))
    size = np.array([i[2] for i in items])
    common = dict(colors=np.array([i[3] for i in items]), labels=[i[4] for i in items], show_labels=False)
    if kind == "boxes":
        return rr.Boxes3D(centers=pos, half_sizes=size, quaternions=quats, fill_mode="solid", **common)
    if kind == "capsules":
        return rr.Capsules3D(
            translations=pos, quaternions=quats, radii=size[:, 0], lengths=2 * size[:, 1], fill_mode="solid", **common
        )
    if kind == "cylinders":
        return rr.Cylinders3D(
            centers=pos, quaternions=quats, radii=size[:, 0], lengths=2 * size[:, 1], fill_mode="solid", **common
        )
    return rr.Ellipsoids3D(centers=pos, half_sizes=size, quaternions=quats, fill_mode="solid", **common)


def log_scene_geometry(
    rec, model: mujoco.MjModel, root: str, groups=(0, 1, 2), primitives: bool = True
) -> dict[int, str]:
    """Log every geom of ``model`` (visual groups ``groups``, alpha > 0) as static Rerun primitives.

    Boxes -> Boxes3D, capsules -> Capsules3D, cylinders -> Cylinders3D, spheres and ellipsoids ->
    Ellipsoids3D, meshes (textured when their material is), planes and height fields -> Mesh3D;
    under ``root/bodies/<body>`` with each geom's pose in its body. Bodies fixed to the world also
    get their (static) world pose here; the others get theirs from :func:`log_replay_states`.
    Returns {body id: entity path} of the bodies logged. ``primitives`` False: only the meshes,
    planes and height fields (:mod:`ptcore.viz.mujoco_compact` logs the rest).
    """
    import rerun as rr

    names = _body_names(model)
    data = mujoco.MjData(model)
    mujoco.mj_kinematics(model, data)
    groups = set(int(k) for k in groups)
    per_body: dict[int, dict[str, list]] = {}
    meshes: list[tuple[int, int]] = []
    T = mujoco.mjtGeom
    for g in range(model.ngeom):
        if int(model.geom_group[g]) not in groups or model.geom_rgba[g][3] <= 0:
            continue
        b, kind = int(model.geom_bodyid[g]), int(model.geom_type[g])
        if not primitives and kind not in (T.mjGEOM_MESH, T.mjGEOM_PLANE, T.mjGEOM_HFIELD):
            continue
        pos, quat = np.asarray(model.geom_pos[g], float), np.asarray(model.geom_quat[g], float)
        size, rgba = np.asarray(model.geom_size[g], float), _geom_rgba(model, g)
        label = model.geom(g).name or f"geom_{g}"
        batch = per_body.setdefault(b, {})
        if kind == T.mjGEOM_BOX:
            batch.setdefault("boxes", []).append((pos, quat, size, rgba, label))
        elif kind == T.mjGEOM_CAPSULE:
            # Rerun's capsule starts at its translation and runs along +z; MuJoCo's is centred
            start = pos - _quat_rotate(quat, np.array([0.0, 0.0, size[1]]))
            batch.setdefault("capsules", []).append((start, quat, size, rgba, label))
        elif kind == T.mjGEOM_CYLINDER:
            batch.setdefault("cylinders", []).append((pos, quat, size, rgba, label))
        elif kind in (T.mjGEOM_SPHERE, T.mjGEOM_ELLIPSOID):
            half = np.full(3, size[0]) if kind == T.mjGEOM_SPHERE else size
            batch.setdefault("spheres", []).append((pos, quat, half, rgba, label))
        elif kind in (T.mjGEOM_MESH, T.mjGEOM_PLANE, T.mjGEOM_HFIELD):
            meshes.append((g, b))
            per_body.setdefault(b, {})
    used = {}
    for b, batch in per_body.items():
        path = used[b] = body_entity(root, names[b])
        for kind, items in batch.items():
            rec.log(f"{path}/geoms/{kind}", _primitives(kind, items), static=True)
    for g, b in meshes:
        kind = int(model.geom_type[g])
        rgba = _geom_rgba(model, g)
        if kind == T.mjGEOM_MESH:
            arch = _mesh_archetype(model, g, rgba)
        else:
            if kind == T.mjGEOM_PLANE:
                verts, tris = _plane_mesh(model.geom_size[g])
            else:
                verts, tris = _hfield_mesh(model, int(model.geom_dataid[g]))
            arch = rr.Mesh3D(vertex_positions=verts, triangle_indices=tris, albedo_factor=rgba)
        name = rr.escape_entity_path_part(model.geom(g).name or f"geom_{g}")
        rec.log(
            f"{used[b]}/geoms/{name}",
            rr.Transform3D(translation=model.geom_pos[g], quaternion=_xyzw(model.geom_quat[g])),
            arch,
            static=True,
        )
    moved = _mocap_moved(model)
    for b, path in used.items():
        if int(model.body_weldid[b]) == 0 and not moved[b]:  # fixed to the world: one pose for the whole recording
            rec.log(path, rr.Transform3D(translation=data.xpos[b], quaternion=_xyzw(data.xquat[b])), static=True)
    return used


def scene_bounds(
    model: mujoco.MjModel, qpos=None, samples: int = 12, mocap_pos=None, mocap_quat=None, groups=(0, 1, 2)
) -> tuple[np.ndarray, np.ndarray]:
    """(lo, hi) world box around every drawn geom (planes excepted: they are infinite) at up to
    ``samples`` states of ``qpos`` (T, nq) (None: the model's reference pose), from MuJoCo's own
    geom boxes (``geom_aabb``): the part of the scene a view must frame to show the whole robot."""
    data = mujoco.MjData(model)
    groups = set(int(k) for k in groups)
    geoms = np.array(
        [
            g
            for g in range(model.ngeom)
            if int(model.geom_group[g]) in groups
            and model.geom_rgba[g][3] > 0
            and int(model.geom_type[g]) != int(mujoco.mjtGeom.mjGEOM_PLANE)
        ],
        int,
    )
    if not len(geoms):
        return np.zeros(3), np.zeros(3)
    Q = None if qpos is None else np.asarray(qpos, float).reshape(-1, model.nq)
    rows = [None] if Q is None or not len(Q) else _subsample_rows(len(Q), samples)
    centre, half = model.geom_aabb[geoms, :3], model.geom_aabb[geoms, 3:]
    lo, hi = np.full(3, np.inf), np.full(3, -np.inf)
    for i in rows:
        if i is not None:
            data.qpos[:] = Q[i]
            if mocap_pos is not None and model.nmocap:
                data.mocap_pos[:] = np.asarray(mocap_pos, float)[i]
                data.mocap_quat[:] = _wxyz(np.asarray(mocap_quat, float)[i])
        mujoco.mj_kinematics(model, data)
        R = data.geom_xmat[geoms].reshape(-1, 3, 3)
        c = data.geom_xpos[geoms] + np.einsum("gij,gj->gi", R, centre)
        h = np.einsum("gij,gj->gi", np.abs(R), half)
        lo, hi = np.minimum(lo, (c - h).min(0)), np.maximum(hi, (c + h).max(0))
    return lo, hi


def _subsample_rows(n: int, k: int) -> list[int]:
    return sorted(set(np.linspace(0, n - 1, min(n, k)).round().astype(int).tolist()))


def _wxyz(q_xyzw: np.ndarray) -> np.ndarray:
    return np.concatenate([q_xyzw[..., 3:], q_xyzw[..., :3]], axis=-1)
