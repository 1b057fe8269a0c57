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

from ptcore.rotations import matrix_to_quat
from ptcore.sim.gl import renderer as offscreen_renderer
from ptcore.viz.blueprints import framing_eye, replay_blueprint  # re-exported: they were defined here
from ptcore.viz.drawing import _colormap
from ptcore.viz.mujoco_compact import log_compact_geometry, log_compact_poses, primitive_geoms
from ptcore.viz.mujoco_geometry import (
    _body_names,
    _compact_texture,
    _mocap_moved,
    _xyzw,
    body_entity,
    log_scene_geometry,
    scene_bounds,
)

__all__ = [
    "DEFAULT_RATE",
    "body_entity",
    "log_scene_geometry",
    "log_replay_states",
    "log_replay_scene",
    "replay_blueprint",
    "scene_bounds",
    "framing_eye",
    "_compact_texture",  # importable from here as before (tests of the texture thumbnail)
]

_MESHES = (int(mujoco.mjtGeom.mjGEOM_MESH), int(mujoco.mjtGeom.mjGEOM_PLANE), int(mujoco.mjtGeom.mjGEOM_HFIELD))
DEFAULT_RATE = 100.0  # Hz of the logged poses, contacts, attractor and stiffness
FORCE_SCALE = 0.01  # arrow length per newton (m/N): 10 N -> 10 cm
STIFFNESS_SIZE = 0.05  # half length of the stiffest axis of the stiffness ellipsoid (m)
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
    compact: bool = False,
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
    compact: the primitives' poses as :mod:`ptcore.viz.mujoco_compact` lays them out (one entity per
    kind; only bodies with meshes get a pose of their own).
    :func:`log_scene_geometry` (or, compact, :func:`log_compact_geometry`) logs the geometry.
    Returns {"rate", "ticks", "bodies" (entity paths with poses on the timeline), "contacts",
    "camera_frames"}.
    """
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
    MP = MQ = None
    if mocap_pos is not None and model.nmocap:
        MP = _checked("mocap_pos", mocap_pos, (len(t), model.nmocap, 3))
        MQ = _checked("mocap_quat", mocap_quat, (len(t), model.nmocap, 4))
        MQ = np.concatenate([MQ[..., 3:], MQ[..., :3]], axis=-1)  # xyzw -> MuJoCo's wxyz
    site = None
    if tcp_site is not None:
        try:
            site = model.site(tcp_site).id
        except KeyError:
            raise ValueError(f"tcp_site: the model has no site {tcp_site!r}") from None
    elif attractor is not None or stiffness is not None:
        site = _tcp_site(model)
    bodies, tcp = _log_bodies(rec, model, data, Q, idx, tk, root, timeline, MP, MQ, site, min_motion, compact)
    n_contacts = 0
    if contacts is not None:
        n_contacts = _log_contacts(rec, contacts, t, tk, rate, f"{root}/contacts", timeline, force_scale)
    # the controller's state (attractor, spring, stiffness) at ``control_rate`` (None: every tick)
    sub = np.arange(n) if control_rate is None else _ticks(tk, float(control_rate))
    A = None if attractor is None else _checked("attractor", attractor, (len(t), 3))[idx]
    K = None if stiffness is None else _checked("stiffness", stiffness, (len(t), 3, 3))[idx]
    _log_control(rec, A, K, tcp if site is not None else None, tk[sub], sub, root, timeline, spring)
    frames = 0
    if camera is not None:
        frames = _log_camera(rec, model, data, t, Q, root, timeline, camera, camera_rate, camera_size, MP, MQ)
    return {"rate": rate, "ticks": n, "bodies": bodies, "contacts": n_contacts, "camera_frames": frames}


def _log_bodies(rec, model, data, Q, idx, tk, root, timeline, MP, MQ, site, min_motion, compact=False):
    """The world pose of each moving body with geoms on the ticks ``idx`` (``mj_kinematics``): their
    entity paths, and the tcp site's position on each tick (``site`` None: not computed). ``compact``:
    the moving primitives' world poses (:func:`log_compact_poses`) and only bodies with meshes posed."""
    import rerun as rr

    names = _body_names(model)
    moved = _mocap_moved(model)
    moving = [
        b
        for b in range(1, model.nbody)
        if (int(model.body_weldid[b]) != 0 or moved[b]) and int(model.body_geomnum[b]) > 0
    ]
    primitives = {}
    if compact:
        primitives = {kind: geoms for (kind, moves), geoms in primitive_geoms(model).items() if moves}
        meshes = {int(model.geom_bodyid[g]) for g in range(model.ngeom) if int(model.geom_type[g]) in _MESHES}
        moving = [b for b in moving if b in meshes]
    n = len(idx)
    P = np.empty((n, len(moving), 3))
    R = np.empty((n, len(moving), 4))
    GP = np.empty((n, model.ngeom, 3)) if primitives else None
    GM = np.empty((n, model.ngeom, 3, 3)) if primitives else None
    tcp = np.empty((n, 3))
    for k, i in enumerate(idx):
        data.qpos[:] = Q[i]
        if MP is not None:
            data.mocap_pos[:], data.mocap_quat[:] = MP[i], MQ[i]
        mujoco.mj_kinematics(model, data)
        P[k] = data.xpos[moving]
        R[k] = data.xquat[moving]
        if primitives:
            GP[k], GM[k] = data.geom_xpos, data.geom_xmat.reshape(-1, 3, 3)
        if site is not None:
            tcp[k] = data.site_xpos[site]
    R = _xyzw(R)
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
    if primitives:
        bodies += log_compact_poses(rec, model, primitives, GP, GM, tk, root, timeline, min_motion)
    return bodies, tcp


def _log_contacts(rec, contacts, t, tk, rate, path, timeline, force_scale) -> int:
    """Contact forces as arrows on the ticks ``tk`` (a tick without contacts clears them); their number."""
    import rerun as rr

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
    rec.log(path, rr.Arrows3D.from_fields(radii=0.003), static=True)
    rec.send_columns(
        path,
        indexes=[rr.TimeColumn(timeline, duration=tk)],
        columns=rr.Arrows3D.columns(origins=cp[keep], vectors=cf[keep] * force_scale, colors=colors).partition(counts),
    )
    return int(len(keep))


def _log_control(rec, A, K, tcp, times, sub, root, timeline, spring: bool) -> None:
    """The commanded attractor ``A``, the tcp -> attractor spring and the stiffness ellipsoid ``K``
    (each on the ticks, None: not logged) at the times ``times`` (the ticks ``sub``)."""
    import rerun as rr

    m, ctime = len(sub), [rr.TimeColumn(timeline, duration=times)]
    if A is not None:
        rec.send_columns(
            f"{root}/attractor",
            indexes=ctime,
            columns=rr.Points3D.columns(
                positions=A[sub], radii=np.full(m, 0.006), colors=np.tile([233, 30, 99], (m, 1))
            ),
        )
        if tcp is not None and spring:
            rec.send_columns(
                f"{root}/spring",
                indexes=ctime,
                columns=rr.LineStrips3D.columns(
                    strips=list(np.stack([tcp[sub], A[sub]], axis=1)),
                    radii=np.full(m, 0.0015),
                    colors=np.tile([233, 30, 99], (m, 1)),
                ),
            )
    centers = tcp if tcp is not None else A
    if K is not None and centers is not None:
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
    log_scene_geometry(rec, model, root, primitives=not options.get("compact"))
    if options.get("compact"):
        log_compact_geometry(rec, model, root)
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
