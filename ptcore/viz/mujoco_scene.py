"""The MuJoCo scene of a replay in a Rerun recording: the robot, its tool and the task objects.

Entity layout under ``root`` (e.g. ``pairs/<pair>/world/sim``, so that it shares the pair's 3-D
view with the transported path):

    root/bodies/<body name>               one entity per body; its world pose (Transform3D): static
                                          for bodies fixed to the world, on the replay's timeline
                                          for the others (at most ``rate`` Hz, default 100 Hz)
    root/bodies/<body>/geoms/{boxes,capsules,cylinders,spheres}
                                          the body's geoms of that kind, one batch, each instance at
                                          the geom's pose in the body (static)
    root/bodies/<body>/geoms/<geom>       a mesh, plane or height field geom (Mesh3D + its local pose)
    root/contacts                         contact forces as arrows at the contacts (force on the
                                          robot, ``force_scale`` m per N), coloured by magnitude
    root/attractor                        the commanded attractor; root/spring the tcp -> attractor line
    root/stiffness                        the stiffness ellipsoid at the tcp (axes ~ eigenvalues)
    root/camera, root/camera/image        a simulated camera's pose, pinhole and images (optional)

Body names are split at ``/`` into entity path parts (``panda/link1`` -> ``bodies/panda/link1``).
Only poses are logged per tick (from ``qpos`` with ``mj_kinematics``); geometry is logged once.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ptcore.sim.gl import renderer as offscreen_renderer

__all__ = [
    "DEFAULT_RATE",
    "body_entity",
    "log_scene_geometry",
    "log_replay_states",
    "log_replay_scene",
    "replay_blueprint",
    "scene_bounds",
    "framing_eye",
]

DEFAULT_RATE = 100.0  # Hz of the logged poses, contacts, attractor and stiffness
FORCE_SCALE = 0.01  # arrow length per newton (m/N): 10 N -> 10 cm
STIFFNESS_SIZE = 0.05  # half length of the stiffest axis of the stiffness ellipsoid (m)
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


def log_scene_geometry(rec, model: mujoco.MjModel, root: str, groups=(0, 1, 2)) -> dict[int, str]:
    """Log every geom of ``model`` (visual groups ``groups``, alpha > 0) as static Rerun primitives.

    Boxes -> Boxes3D, capsules -> Capsules3D, cylinders -> Cylinders3D, spheres and ellipsoids ->
    Ellipsoids3D, meshes (textured when their material is), planes and height fields -> Mesh3D;
    under ``root/bodies/<body>`` with each geom's pose in its body. Bodies fixed to the world also
    get their (static) world pose here; the others get theirs from :func:`log_replay_states`.
    Returns {body id: entity path} of the bodies logged.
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
            pos = np.array([i[0] for i in items])
            quats = _xyzw(np.array([i[1] for i in items]))
            size = np.array([i[2] for i in items])
            colors = np.array([i[3] for i in items])
            labels = [i[4] for i in items]
            common = dict(colors=colors, labels=labels, show_labels=False)
            if kind == "boxes":
                arch = rr.Boxes3D(centers=pos, half_sizes=size, quaternions=quats, fill_mode="solid", **common)
            elif kind == "capsules":
                arch = rr.Capsules3D(
                    translations=pos,
                    quaternions=quats,
                    radii=size[:, 0],
                    lengths=2 * size[:, 1],
                    fill_mode="solid",
                    **common,
                )
            elif kind == "cylinders":
                arch = rr.Cylinders3D(
                    centers=pos,
                    quaternions=quats,
                    radii=size[:, 0],
                    lengths=2 * size[:, 1],
                    fill_mode="solid",
                    **common,
                )
            else:
                arch = rr.Ellipsoids3D(centers=pos, half_sizes=size, quaternions=quats, fill_mode="solid", **common)
            rec.log(f"{path}/geoms/{kind}", arch, static=True)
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


def framing_eye(lo, hi, direction=(1.0, -1.25, 0.75), margin: float = 1.15):
    """An orbital eye that shows the whole box ``lo``..``hi``: it looks at the box's centre from
    ``direction``, far enough that the box's bounding sphere fits the 3-D view's vertical field of
    view (the viewer's default, about 55 degrees) with ``margin``. Returns ``rrb.EyeControls3D``."""
    import rerun.blueprint as rrb

    lo, hi = np.asarray(lo, float), np.asarray(hi, float)
    c = 0.5 * (lo + hi)
    radius = max(0.5 * float(np.linalg.norm(hi - lo)), 0.05)
    d = np.asarray(direction, float)
    distance = margin * radius / np.sin(np.deg2rad(55.0) / 2)
    return rrb.EyeControls3D(position=c + distance * d / np.linalg.norm(d), look_target=c, eye_up=[0.0, 0.0, 1.0])


# ----------------------------------------------------------------------------- the replay


def _ticks(t: np.ndarray, rate: float) -> np.ndarray:
    """Indices of the first sample in each 1/rate bin of ``t`` (sorted), plus the last sample."""
    if not np.isfinite(rate):
        return np.arange(len(t))
    bins = np.floor((t - t[0]) * rate + 1e-6)
    keep = np.flatnonzero(np.r_[True, np.diff(bins) > 0])
    if keep[-1] != len(t) - 1:
        keep = np.r_[keep, len(t) - 1]
    return keep


def _checked(name: str, value, shape: tuple) -> np.ndarray:
    a = np.asarray(value, float)
    if a.ndim != len(shape) or any(s is not None and a.shape[k] != s for k, s in enumerate(shape)):
        want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
        raise ValueError(f"{name}: expected shape {want}, got {a.shape}")
    if not np.all(np.isfinite(a)):
        raise ValueError(f"{name}: contains NaN or inf")
    return a


def _contact_partition(tick_t: np.ndarray, contact_t: np.ndarray, tol: float) -> tuple[np.ndarray, np.ndarray]:
    """(contact indices kept, count per tick): each tick shows the contacts of the one contact time
    nearest to it (within ``tol``), so denser contact samples are not drawn on top of each other."""
    if not len(contact_t) or not len(tick_t):
        return np.zeros(0, int), np.zeros(len(tick_t), int)
    times, inverse = np.unique(contact_t, return_inverse=True)
    j = np.clip(np.searchsorted(tick_t, times), 1, len(tick_t) - 1) if len(tick_t) > 1 else np.zeros(len(times), int)
    if len(tick_t) > 1:
        j = np.where(np.abs(tick_t[j - 1] - times) <= np.abs(tick_t[j] - times), j - 1, j)
    dist = np.abs(tick_t[j] - times)
    best = np.full(len(tick_t), -1)
    best_d = np.full(len(tick_t), np.inf)
    for k in np.argsort(dist, kind="stable"):
        if dist[k] <= tol and dist[k] < best_d[j[k]]:
            best[j[k]], best_d[j[k]] = k, dist[k]
    time_tick = np.full(len(times), -1)
    time_tick[best[best >= 0]] = np.flatnonzero(best >= 0)
    tick_of_contact = time_tick[inverse]
    keep = np.flatnonzero(tick_of_contact >= 0)
    keep = keep[np.argsort(tick_of_contact[keep], kind="stable")]
    return keep, np.bincount(tick_of_contact[keep], minlength=len(tick_t))


def _stiffness_ellipsoids(K: np.ndarray, size: float) -> tuple[np.ndarray, np.ndarray]:
    """(n, 3, 3) SPD -> half sizes (n, 3) (the replay's stiffest axis = ``size``), quaternions xyzw (n, 4)."""
    from ptcore.rotations import matrix_to_quat

    w, V = np.linalg.eigh(0.5 * (K + np.swapaxes(K, 1, 2)))
    V[np.linalg.det(V) < 0, :, 2] *= -1
    w = np.maximum(w, 0.0)
    top = float(w.max()) if w.size and w.max() > 0 else 1.0
    return size * np.maximum(w / top, 0.05), matrix_to_quat(V)


def _tcp_site(model) -> int | None:
    for s in range(model.nsite):
        if model.site(s).name.endswith("tcp"):
            return s
    return None


def log_replay_states(
    rec,
    model: mujoco.MjModel,
    record_t,
    qpos,
    root: str,
    timeline: str = "time",
    rate: float | None = None,
    contacts=None,
    attractor=None,
    stiffness=None,
    tcp_site: str | None = None,
    force_scale: float = FORCE_SCALE,
    camera: str | None = None,
    camera_rate: float = 5.0,
    camera_size: tuple[int, int] = (240, 320),
    mocap_pos=None,
    mocap_quat=None,
    min_motion: float | None = None,
    control_rate: float | None = None,
    spring: bool = True,
) -> dict:
    """Log a replay's states on ``timeline`` (seconds; ``record_t`` as the replay's ``t``).

    record_t (T,) s, increasing; qpos (T, nq) as MuJoCo's ``data.qpos``. The world pose of each
    moving body with geoms (computed with ``mj_kinematics``) goes to ``root/bodies/<body>`` with
    ``rr.send_columns``, subsampled to ``rate`` Hz (None: :data:`DEFAULT_RATE`, 100 Hz; ``float('inf')``: every sample).
    contacts: (contact_t (C,), contact_pos (C, 3), contact_force (C, 3)) of individual contacts,
    the force on the robot in the world frame: arrows at the contacts, ``force_scale`` m per N,
    coloured by magnitude (viridis, the replay's largest force yellow), on the same ticks (a tick
    without contacts clears them). attractor (T, 3) and stiffness (T, 3, 3) on ``record_t``: the
    commanded attractor, the tcp -> attractor spring and the stiffness ellipsoid at the tcp site
    (``tcp_site``, default the site whose name ends in ``tcp``). camera: a model camera's name, to
    log its rendered images at ``camera_rate`` Hz (JPEG, ``camera_size`` = (height, width); needs
    an offscreen OpenGL context: ``ptcore.sim.gl``). mocap_pos (T, nmocap, 3) / mocap_quat (T, nmocap, 4)
    xyzw: the mocap bodies' poses of a moving scene (qpos does not hold them; their bodies and
    those hanging from them are then logged on the timeline). min_motion (m): a body's pose is logged
    only on the ticks where it moved by more than this (or turned by more than ``min_motion`` / 0.1 m
    rad) since its last logged pose, and on the first and last tick (None: every tick); the viewer
    shows the latest pose, so a resting body costs nothing. control_rate (Hz): the attractor, spring and
    stiffness at this lower rate (None: on every tick); spring False: no tcp -> attractor line.
    :func:`log_scene_geometry` logs the geometry.
    Returns {"rate", "ticks", "bodies" (entity paths with poses on the timeline), "contacts",
    "camera_frames"}.
    """
    import rerun as rr

    from ptcore.viz.rerun_log import _colormap

    t = _checked("record_t", record_t, (None,))
    Q = _checked("qpos", qpos, (len(t), model.nq))
    if len(t) == 0:
        raise ValueError("record_t: the replay has no samples")
    if np.any(np.diff(t) <= 0):
        raise ValueError("record_t: must be strictly increasing")
    rate = DEFAULT_RATE if rate is None else float(rate)
    if not rate > 0:
        raise ValueError(f"rate: must be a positive number of Hz, got {rate!r}")
    idx = _ticks(t, rate)
    tk = t[idx]
    n = len(idx)

    data = mujoco.MjData(model)
    names = _body_names(model)
    MP = MQ = None
    if mocap_pos is not None and model.nmocap:
        MP = _checked("mocap_pos", mocap_pos, (len(t), model.nmocap, 3))
        MQ = _checked("mocap_quat", mocap_quat, (len(t), model.nmocap, 4))
        MQ = np.concatenate([MQ[..., 3:], MQ[..., :3]], axis=-1)  # xyzw -> MuJoCo's wxyz
    moved = _mocap_moved(model)
    moving = [
        b
        for b in range(1, model.nbody)
        if (int(model.body_weldid[b]) != 0 or moved[b]) and int(model.body_geomnum[b]) > 0
    ]
    site = None
    if tcp_site is not None:
        try:
            site = model.site(tcp_site).id
        except KeyError:
            raise ValueError(f"tcp_site: the model has no site {tcp_site!r}") from None
    elif attractor is not None or stiffness is not None:
        site = _tcp_site(model)
    P = np.empty((n, len(moving), 3))
    R = np.empty((n, len(moving), 4))
    tcp = np.empty((n, 3))
    for k, i in enumerate(idx):
        data.qpos[:] = Q[i]
        if MP is not None:
            data.mocap_pos[:], data.mocap_quat[:] = MP[i], MQ[i]
        mujoco.mj_kinematics(model, data)
        P[k] = data.xpos[moving]
        R[k] = data.xquat[moving]
        if site is not None:
            tcp[k] = data.site_xpos[site]
    R = _xyzw(R)
    time = [rr.TimeColumn(timeline, duration=tk)]
    bodies = []
    for j, b in enumerate(moving):
        path = body_entity(root, names[b])
        rows = _moved_rows(P[:, j], R[:, j], min_motion) if min_motion else slice(None)
        rec.send_columns(
            path,
            indexes=[rr.TimeColumn(timeline, duration=tk[rows])],
            columns=rr.Transform3D.columns(translation=P[rows, j], quaternion=R[rows, j]),
        )
        bodies.append(path)

    n_contacts = 0
    if contacts is not None:
        ct, cp, cf = contacts
        ct = _checked("contact_t", ct, (None,))
        cp = _checked("contact_pos", cp, (len(ct), 3))
        cf = _checked("contact_force", cf, (len(ct), 3))
        step = float(np.median(np.diff(t))) if len(t) > 1 else 1.0 / rate
        keep, counts = _contact_partition(tk, ct, tol=max(0.5 * step, 0.5 / rate if np.isfinite(rate) else 0.0))
        mag = np.linalg.norm(cf, axis=1)
        colors = _colormap(mag[keep], vmax=max(float(mag.max()) if len(mag) else 0.0, 1.0))
        # the radius is static, one value for every arrow: a cleaning pad has ~10 contacts per tick
        # on the height field, which makes the contacts the largest part of a replay
        rec.log(f"{root}/contacts", rr.Arrows3D.from_fields(radii=0.003), static=True)
        rec.send_columns(
            f"{root}/contacts",
            indexes=time,
            columns=rr.Arrows3D.columns(origins=cp[keep], vectors=cf[keep] * force_scale, colors=colors).partition(
                counts
            ),
        )
        n_contacts = int(len(keep))

    # the controller's state (attractor, spring, stiffness) at ``control_rate`` (None: every tick)
    sub = np.arange(n) if control_rate is None else _ticks(tk, float(control_rate))
    m, ctime = len(sub), [rr.TimeColumn(timeline, duration=tk[sub])]
    if attractor is not None:
        A = _checked("attractor", attractor, (len(t), 3))[idx]
        rec.send_columns(
            f"{root}/attractor",
            indexes=ctime,
            columns=rr.Points3D.columns(
                positions=A[sub], radii=np.full(m, 0.006), colors=np.tile([233, 30, 99], (m, 1))
            ),
        )
        if site is not None and spring:
            rec.send_columns(
                f"{root}/spring",
                indexes=ctime,
                columns=rr.LineStrips3D.columns(
                    strips=list(np.stack([tcp[sub], A[sub]], axis=1)),
                    radii=np.full(m, 0.0015),
                    colors=np.tile([233, 30, 99], (m, 1)),
                ),
            )
    if stiffness is not None:
        K = _checked("stiffness", stiffness, (len(t), 3, 3))[idx]
        centers = tcp if site is not None else (A if attractor is not None else None)
        if centers is not None:
            half, quats = _stiffness_ellipsoids(K[sub], STIFFNESS_SIZE)
            rec.send_columns(
                f"{root}/stiffness",
                indexes=ctime,
                columns=rr.Ellipsoids3D.columns(
                    centers=centers[sub],
                    half_sizes=half,
                    quaternions=quats,
                    colors=np.tile([171, 71, 188], (m, 1)),
                    line_radii=np.full(m, 0.0008),
                ),
            )
    frames = 0
    if camera is not None:
        frames = _log_camera(rec, model, data, t, Q, root, timeline, camera, camera_rate, camera_size, MP, MQ)
    return {"rate": rate, "ticks": n, "bodies": bodies, "contacts": n_contacts, "camera_frames": frames}


def _moved_rows(P: np.ndarray, Q: np.ndarray, min_motion: float) -> np.ndarray:
    """Rows of the poses (P (n, 3), quaternions Q (n, 4)) that moved more than ``min_motion`` m, or
    turned more than ``min_motion / 0.1`` rad, from the last row kept; the first and last rows too."""
    n = len(P)
    if n <= 2:
        return np.arange(n)
    keep, last = [0], 0
    turn = float(min_motion) / 0.1
    for i in range(1, n - 1):
        moved = np.linalg.norm(P[i] - P[last]) > min_motion
        if not moved:
            c = min(abs(float(Q[i] @ Q[last])), 1.0)
            moved = 2.0 * np.arccos(c) > turn
        if moved:
            keep.append(i)
            last = i
    keep.append(n - 1)
    return np.asarray(keep)


def log_replay_scene(rec, model: mujoco.MjModel, replay, root: str, rate: float | None = None, **options) -> dict:
    """:func:`log_scene_geometry` + :func:`log_replay_states` from a replay's recorded fields.

    ``replay``: a ReplayResult or a dict (e.g. the pipeline's trajectory dict) with ``record_t``
    and ``qpos``, and optionally ``contact_t`` / ``contact_pos`` / ``contact_force``, ``attractor``,
    ``stiffness`` (all on the replay's time, t = 0 when the policy starts). ``options`` go to
    :func:`log_replay_states`. Returns its summary."""

    def field(name):
        value = replay.get(name) if isinstance(replay, dict) else getattr(replay, name, None)
        return None if value is None else np.asarray(value)

    record_t, qpos = field("record_t"), field("qpos")
    if record_t is None or qpos is None:
        raise ValueError("replay: has no recorded record_t / qpos to show the robot with")
    contacts = None
    if field("contact_t") is not None:
        contacts = (field("contact_t"), field("contact_pos"), field("contact_force"))
    log_scene_geometry(rec, model, root)
    return log_replay_states(
        rec,
        model,
        record_t,
        qpos,
        root,
        rate=rate,
        contacts=contacts,
        attractor=field("attractor"),
        stiffness=field("stiffness"),
        mocap_pos=field("mocap_pos"),
        mocap_quat=field("mocap_quat"),
        **options,
    )


def _log_camera(rec, model, data, t, Q, root, timeline, camera, rate, size, MP=None, MQ=None) -> int:
    import rerun as rr

    try:
        cam = model.camera(camera).id
    except KeyError:
        raise ValueError(f"camera: the model has no camera {camera!r}") from None
    H, W = int(size[0]), int(size[1])
    f = 0.5 * H / np.tan(np.deg2rad(float(model.cam_fovy[cam])) / 2)
    # MuJoCo cameras look along -z with y up: Rerun's RUB
    rec.log(
        f"{root}/camera",
        rr.Pinhole(
            focal_length=float(f), width=W, height=H, camera_xyz=rr.ViewCoordinates.RUB, image_plane_distance=0.1
        ),
        static=True,
    )
    renderer = offscreen_renderer(model, H, W)
    try:
        frames = 0
        for i in _ticks(t, rate):
            data.qpos[:] = Q[i]
            if MP is not None:
                data.mocap_pos[:], data.mocap_quat[:] = MP[i], MQ[i]
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            renderer.update_scene(data, camera=cam)
            rec.set_time(timeline, duration=float(t[i]))
            rec.log(
                f"{root}/camera",
                rr.Transform3D(translation=data.cam_xpos[cam], mat3x3=data.cam_xmat[cam].reshape(3, 3)),
            )
            rec.log(f"{root}/camera/image", rr.Image(renderer.render()).compress(jpeg_quality=80))
            frames += 1
    finally:
        renderer.close()
    return frames


# ----------------------------------------------------------------------------- blueprint


def replay_blueprint(name: str, root: str | None = None, has: dict | None = None):
    """The replay tab of pair ``name``: the 3-D scene (robot, objects, contacts, attractor and
    stiffness, the transported path and its 2-sigma ellipsoids, the executed path) beside the
    contact force and policy uncertainty plots (and the simulated camera when
    ``has["sim_camera"]``). The eye frames ``has["scene_box"]`` (lo + hi, the robot and the scene
    over the replay, :func:`scene_bounds`), else ``has["look"]`` (as PairLogger's). Rerun's time
    cursor is one per recording, so scrubbing any plot moves the robot. ``root`` defaults to
    ``<pair>/world/sim``. Returns an ``rrb.Horizontal`` to use as a tab."""
    import rerun.blueprint as rrb

    from ptcore.viz.rerun_log import VIEW_3D_BACKGROUND, pair_prefix

    P = pair_prefix(name)
    root = root or f"{P}/world/sim"
    contents = [
        f"+ {root}/**",
        f"+ {P}/world/transported/path",
        f"+ {P}/world/transported/uncertainty",
        f"+ {P}/world/replay/**",
    ]
    box = (has or {}).get("scene_box")
    look = (has or {}).get("look")
    if box:
        eye = framing_eye(box[:3], box[3:])
    else:
        c = np.asarray(look[:3], float) if look else np.array([0.45, 0.0, 0.25])
        r = max(float(look[3]), 0.35) if look else 0.6
        eye = rrb.EyeControls3D(position=c + r * np.array([0.9, -1.2, 0.8]), look_target=c, eye_up=[0.0, 0.0, 1.0])
    # no line grid (the floor is drawn) and a solid background: cheaper frames (rerun_log.pair_blueprint)
    view3d = rrb.Spatial3DView(
        origin=f"{P}/world",
        contents=contents,
        name="replay",
        eye_controls=eye,
        line_grid=False,
        background=VIEW_3D_BACKGROUND,
    )
    side = [
        rrb.TimeSeriesView(origin=f"{P}/replay/force", name="contact force (N)"),
        rrb.TimeSeriesView(
            origin=f"{P}/replay/uncertainty", name="policy uncertainty", axis_y=rrb.ScalarAxis(range=(0.0, 1.0))
        ),
    ]
    if (has or {}).get("sim_camera"):
        side.insert(0, rrb.Spatial2DView(origin=f"{root}/camera", name="simulated camera"))
    return rrb.Horizontal(view3d, rrb.Vertical(*side), column_shares=[3, 1], name=f"{name}: replay")
