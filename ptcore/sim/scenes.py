"""The simulated tasks' scenes as MuJoCo models (no robot), built from their units (:mod:`ptcore.sim.task`).

``build_scene(task, scene_params)`` loads the unit's ``scene.xml`` and lets the unit pose its objects
from ``scene_params`` (missing keys take the unit's defaults, :func:`default_scene_params`); ``task``
is a registered name or the unit itself. Conventions every scene follows:

- world frame = robot base frame ``base`` at the origin, z up; the table top is the plane z = 0
  (the robot stands on the table), objects lie 0.3-0.8 m in front of the base (+x);
- tags are tag36h11 (ids in the unit's ``tag_ids``); a tag's ``size`` is the edge of its black square;
  the textured patch adds a one-cell white border (patch = 1.25 x size); site ``tag_<id>`` is the
  tag centre with x right / y up along the printed tag and z out of its face (OpenCV's marker
  frame: corners top-left, top-right, bottom-right, bottom-left = (-s/2, s/2), (s/2, s/2),
  (s/2, -s/2), (-s/2, -s/2));
- the camera ``camera`` is fixed per task; :func:`render_observation` returns a
  :class:`~ptcore.episodes.CameraFrame` with the pose of its OPTICAL frame (x right, y down,
  z forward) in base, intrinsics from MuJoCo's vertical field of view and depth in metres along
  the optical axis;
- scene geoms have contype 1, conaffinity 3 (bit 2 is the robot's collision group), tag patches
  are visual only.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore.episodes import CameraFrame
from ptcore.io import atomic_write_bytes
from ptcore.sim import gl
from ptcore.sim.task import sim_task, sim_tasks

SIM_DIR = Path(__file__).resolve().parent
TAG_FAMILY = "tag36h11"
TAG_PX_PER_CELL = 16  # texture resolution: 10 cells (8 tag + 2 border) x 16 px = 160 px
_CAMERA_DEFAULT = {"fovy_deg": 45.0, "width": 1024, "height": 768}


def __getattr__(name: str):
    # the registered scenes' names and tag ids, asked of the units (ptcore.sim.task) when read
    if name == "TASKS":
        return tuple(sim_tasks())
    if name == "TAG_IDS":
        return {n: dict(u.tag_ids) for n, u in sim_tasks().items()}
    raise AttributeError(f"module 'ptcore.sim.scenes' has no attribute {name!r}")


def default_scene_params(task) -> dict:
    """The full parameter dict of ``task``'s default scene (the demonstration's); ``task``: a
    registered name or a :class:`~ptcore.sim.task.SimTask`."""
    unit = sim_task(task)
    params = copy.deepcopy(unit.defaults)
    params["camera"] = {**copy.deepcopy(unit.camera), **_CAMERA_DEFAULT}
    return params


def resolve_scene_params(task, scene_params: dict | None) -> dict:
    """``scene_params`` merged over the defaults (nested dicts merged key by key)."""
    params = default_scene_params(task)
    _merge(params, copy.deepcopy(scene_params or {}), sim_task(task).name)
    return params


def _merge(base: dict, update: dict, where: str) -> None:
    for k, v in update.items():
        if k not in base:
            raise ValueError(f"scene_params: unknown key {where}.{k} (known: {sorted(base)})")
        if isinstance(base[k], dict) and isinstance(v, dict):
            _merge(base[k], v, f"{where}.{k}")
        else:
            base[k] = v


# ----------------------------------------------------------------------------- tags


def tag_image(tag_id: int, px_per_cell: int = TAG_PX_PER_CELL) -> np.ndarray:
    """(10 c, 10 c) uint8 image of tag36h11 ``tag_id`` with its one-cell white border."""
    # OpenCV is heavy: only the tag textures need it
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = cv2.aruco.generateImageMarker(dictionary, int(tag_id), 8 * px_per_cell)
    return np.pad(marker, px_per_cell, constant_values=255)


def tag_asset_path(tag_id: int, asset_dir: Path | None = None) -> Path:
    """The texture of tag ``tag_id`` in ``asset_dir`` (default: the folder of the task whose scene holds it)."""
    if asset_dir is None:
        owners = [u.asset_dir for u in sim_tasks().values() if int(tag_id) in map(int, u.tag_ids.values())]
        if not owners:
            raise ValueError(f"tag {tag_id}: no registered scene holds it")
        asset_dir = owners[0]
    return Path(asset_dir) / f"{TAG_FAMILY}_{int(tag_id):05d}.png"


def write_tag_assets() -> list[Path]:
    """(Re)write the tag textures the scenes' MJCF files reference (deterministic PNGs, each in its
    task's ``assets/`` folder)."""
    # OpenCV is heavy: only the tag textures need it
    import cv2

    out = []
    for unit in sim_tasks().values():
        for tag_id in unit.tag_ids.values():
            path = tag_asset_path(tag_id, unit.asset_dir)
            path.parent.mkdir(parents=True, exist_ok=True)
            ok, buf = cv2.imencode(".png", tag_image(tag_id), [cv2.IMWRITE_PNG_COMPRESSION, 9])
            if not ok:
                raise RuntimeError(f"cannot encode tag {tag_id}")
            _atomic_write(path, buf.tobytes())
            out.append(path)
    return out


def _atomic_write(path: Path, data: bytes) -> None:
    atomic_write_bytes(path, data)


# ----------------------------------------------------------------------------- geometry helpers


def yaw_quat_wxyz(yaw_deg: float) -> np.ndarray:
    a = np.deg2rad(yaw_deg) / 2
    return np.array([np.cos(a), 0.0, 0.0, np.sin(a)])


def look_at_xyaxes(position, target) -> np.ndarray:
    """MuJoCo camera ``xyaxes`` (camera x right, y up, looking along -z) looking at ``target``."""
    p, t = np.asarray(position, float), np.asarray(target, float)
    forward = t - p
    forward /= np.linalg.norm(forward)
    right = np.cross(forward, [0.0, 0.0, 1.0])
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("camera: looking straight down/up is not supported (choose a target off the vertical)")
    right /= np.linalg.norm(right)
    up = np.cross(right, forward)
    return np.concatenate([right, up])


def camera_intrinsics(width: int, height: int, fovy_deg: float) -> np.ndarray:
    """(3, 3) pinhole K of a MuJoCo camera (square pixels, OpenCV pixel-centre convention).

    MuJoCo's ``fovy`` spans the full image height: fy = (H / 2) / tan(fovy / 2). OpenGL puts the
    optical axis at window coordinate W / 2, the corner of pixel W / 2; OpenCV counts from pixel
    centres, hence cx = (W - 1) / 2, cy = (H - 1) / 2.
    """
    f = (height / 2.0) / np.tan(np.deg2rad(fovy_deg) / 2.0)
    return np.array([[f, 0.0, (width - 1) / 2.0], [0.0, f, (height - 1) / 2.0], [0.0, 0.0, 1.0]])


# MuJoCo camera frame (x right, y up, looking along -z) -> optical frame (x right, y down, z forward)
_MJ_TO_OPTICAL = np.diag([1.0, -1.0, -1.0])


def camera_pose(model, data, name: str = "camera") -> np.ndarray:
    """(4, 4) pose of camera ``name``'s optical frame in base."""
    cid = model.camera(name).id
    T = np.eye(4)
    T[:3, :3] = data.cam_xmat[cid].reshape(3, 3) @ _MJ_TO_OPTICAL
    T[:3, 3] = data.cam_xpos[cid]
    return T


# ----------------------------------------------------------------------------- a height-field surface
# (a scene's ``scene_params["surface"]``: footprint, height, slopes, a cylindrical bulge, Gaussian bumps)


def surface_height(surface: dict, x, y) -> np.ndarray:
    """Height z (m, base frame) of the surface ``surface`` (scene_params["surface"]) at base (x, y)."""
    u, v = surface_local(surface, x, y)
    return surface_height_local(surface, u, v)


def surface_height_local(surface: dict, u, v) -> np.ndarray:
    u, v = np.asarray(u, float), np.asarray(v, float)
    lu = surface["size"][0] / 2.0
    su, sv = np.tan(np.deg2rad(surface["slope_deg"][0])), np.tan(np.deg2rad(surface["slope_deg"][1]))
    z = surface["height"] + su * u + sv * v + surface["curvature"] * (1.0 - (u / lu) ** 2)
    for bu, bv, amp, sigma in surface["bumps"]:
        z = z + amp * np.exp(-((u - bu) ** 2 + (v - bv) ** 2) / (2.0 * sigma**2))
    return z


def surface_normal(surface: dict, x, y, eps: float = 1e-5) -> np.ndarray:
    """(..., 3) unit upward normal of the surface at base (x, y) (central differences)."""
    x, y = np.asarray(x, float), np.asarray(y, float)
    dzdx = (surface_height(surface, x + eps, y) - surface_height(surface, x - eps, y)) / (2 * eps)
    dzdy = (surface_height(surface, x, y + eps) - surface_height(surface, x, y - eps)) / (2 * eps)
    n = np.stack([-dzdx, -dzdy, np.ones_like(dzdx)], axis=-1)
    return n / np.linalg.norm(n, axis=-1, keepdims=True)


def surface_to_base(surface: dict, u, v) -> tuple[np.ndarray, np.ndarray]:
    """Base (x, y) of the surface's local coordinates (u, v)."""
    yaw = np.deg2rad(surface["yaw_deg"])
    c, s = np.cos(yaw), np.sin(yaw)
    u, v = np.asarray(u, float), np.asarray(v, float)
    return surface["center"][0] + c * u - s * v, surface["center"][1] + s * u + c * v


def surface_local(surface: dict, x, y):
    """The surface's local coordinates (u, v) of base (x, y)."""
    yaw = np.deg2rad(surface["yaw_deg"])
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = np.asarray(x, float) - surface["center"][0], np.asarray(y, float) - surface["center"][1]
    return c * dx + s * dy, -s * dx + c * dy


def surface_grid(surface: dict):
    """(U, V, H) of the surface's height-field grid (spacing ``surface["resolution"]``), local coordinates."""
    lu, lv = surface["size"][0] / 2.0, surface["size"][1] / 2.0
    ncol = int(round(2 * lu / surface["resolution"])) + 1
    nrow = int(round(2 * lv / surface["resolution"])) + 1
    u = np.linspace(-lu, lu, ncol)
    v = np.linspace(-lv, lv, nrow)
    U, V = np.meshgrid(u, v)  # row i <-> v[i] (MuJoCo: first row at -y), column j <-> u[j]
    return U, V, surface_height_local(surface, U, V)


# ----------------------------------------------------------------------------- building


def build_scene(task, scene_params: dict | None = None):
    """The task's world (table, objects, tags, camera, lights; no robot) as a :class:`mujoco.MjSpec`:
    the unit's ``scene.xml`` posed by the unit from the resolved ``scene_params``."""
    # mujoco is heavy and must load after ptcore.sim.gl has chosen MUJOCO_GL
    import mujoco

    unit = sim_task(task)
    p = resolve_scene_params(unit, scene_params)
    spec = mujoco.MjSpec.from_file(str(unit.xml))

    cam = spec.camera("camera")
    cam.pos = np.asarray(p["camera"]["position"], float)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = look_at_xyaxes(p["camera"]["position"], p["camera"]["target"])
    cam.fovy = float(p["camera"]["fovy_deg"])
    spec.visual.global_.offwidth = max(int(p["camera"]["width"]), 640)
    spec.visual.global_.offheight = max(int(p["camera"]["height"]), 480)

    unit.pose(spec, p)
    return spec


def compile_scene(task, scene_params: dict | None = None):
    """(model, data) of the built scene after ``mj_forward``."""
    # mujoco is heavy and must load after ptcore.sim.gl has chosen MUJOCO_GL
    import mujoco

    model = build_scene(task, scene_params).compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


# ----------------------------------------------------------------------------- ground truth


def site_pose(model, data, name):
    """(position (3,), quaternion xyzw (4,), rotation (3, 3)) of site ``name`` in base."""
    sid = model.site(name).id
    R = data.site_xmat[sid].reshape(3, 3)
    return data.site_xpos[sid].copy(), Rotation.from_matrix(R).as_quat(), R.copy()


def tag_corners(position, R, size) -> np.ndarray:
    """(4, 3) corners of a tag in base: top-left, top-right, bottom-right, bottom-left (OpenCV order)."""
    h = size / 2.0
    local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    return np.asarray(position) + local @ np.asarray(R).T


def ground_truth(task, scene_params: dict | None = None, model=None, data=None) -> dict:
    """Ground truth of a scene in base: tag poses (+ corners) and the unit's own entries (``SimTask.truth``)."""
    unit = sim_task(task)
    p = resolve_scene_params(unit, scene_params)
    if model is None:
        model, data = compile_scene(unit, p)
    out: dict = {"frame_id": "base", "tag_family": TAG_FAMILY, "tags": {}}
    for name, tag_id in unit.tag_ids.items():
        pos, quat, R = site_pose(model, data, f"tag_{tag_id}")
        size = tag_size(model, tag_id)
        out["tags"][str(tag_id)] = {
            "name": name,
            "position": pos.tolist(),
            "quaternion": quat.tolist(),
            "size": size,
            "corners": tag_corners(pos, R, size).tolist(),
        }
    unit.truth(model, data, p, out)
    return out


def tag_size(model, tag_id: int) -> float:
    """The black square's edge (m) of tag ``tag_id``'s patch in a compiled model."""
    gid = model.geom(f"tag_{tag_id}").id
    mid = model.geom_dataid[gid]
    verts = model.mesh_vert[model.mesh_vertadr[mid] : model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
    patch = float(np.ptp(verts, axis=0).max())
    return round(patch * 0.8, 6)  # black square = 8 of the 10 cells


# ----------------------------------------------------------------------------- rendering


def render_observation(
    task,
    scene_params: dict | None = None,
    stamp: float = 0.0,
    model=None,
    data=None,
    depth_quantum: float | None = None,
):
    """Render the fixed camera: a :class:`~ptcore.episodes.CameraFrame` (colour, depth, K, pose).

    depth_quantum: round depth to multiples of this many metres (a power of two such as 2**-13
    keeps the values exact in float32 and lets the file compress ~3x; None = MuJoCo's raw depth).
    """

    p = resolve_scene_params(task, scene_params)
    if model is None:
        model, data = compile_scene(task, p)
    w, h = int(p["camera"]["width"]), int(p["camera"]["height"])
    renderer = gl.renderer(model, h, w)
    try:
        renderer.update_scene(data, camera="camera")
        color = renderer.render().copy()
        renderer.enable_depth_rendering()
        renderer.update_scene(data, camera="camera")
        depth = renderer.render().astype(np.float32)
    finally:
        renderer.close()
    far = model.vis.map.zfar * model.stat.extent
    depth[depth >= 0.999 * far] = 0.0  # nothing hit: no reading
    if depth_quantum:
        depth = (np.round(depth / depth_quantum) * depth_quantum).astype(np.float32)
    return CameraFrame(
        stamp=float(stamp),
        color=color,
        depth=depth,
        K=camera_intrinsics(w, h, p["camera"]["fovy_deg"]),
        distortion=np.zeros(5),
        T_base_camera=camera_pose(model, data),
        frame_id="camera",
    )


def depth_to_points(
    depth: np.ndarray, K: np.ndarray, T_base_camera: np.ndarray, stride: int = 1
) -> tuple[np.ndarray, np.ndarray]:
    """Back-project a depth image (metres along the optical axis) to base.

    Returns (P, 3) points and their (P, 2) pixel coordinates (u, v); pixels with depth 0/NaN are skipped.
    """
    H, W = depth.shape
    v, u = np.mgrid[0:H:stride, 0:W:stride]
    z = depth[::stride, ::stride].astype(np.float64)
    ok = np.isfinite(z) & (z > 0)
    u, v, z = u[ok], v[ok], z[ok]
    x = (u - K[0, 2]) / K[0, 0] * z
    y = (v - K[1, 2]) / K[1, 1] * z
    pc = np.column_stack([x, y, z])
    return pc @ T_base_camera[:3, :3].T + T_base_camera[:3, 3], np.column_stack([u, v])


def surface_point_cloud(surface: dict, frame, stride: int = 4, margin: float = 0.01) -> np.ndarray:
    """The surface seen by ``frame``: depth back-projected to base, cropped to the surface footprint."""
    pts, _ = depth_to_points(frame.depth, frame.K, frame.T_base_camera, stride=stride)
    u, v = surface_local(surface, pts[:, 0], pts[:, 1])
    lu, lv = surface["size"][0] / 2 - margin, surface["size"][1] / 2 - margin
    keep = (np.abs(u) <= lu) & (np.abs(v) <= lv) & (pts[:, 2] > 0.003)
    return pts[keep]


def scene_params_json(params: dict) -> str:
    return json.dumps(params, sort_keys=True)
