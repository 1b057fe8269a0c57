"""The three task scenes of the sample data as MuJoCo models (no robot).

``build_scene(task, scene_params)`` loads ``ptcore/sim/<task>.xml`` and poses its objects from
``scene_params`` (missing keys take the defaults of :func:`default_scene_params`). Conventions:

- world frame = robot base frame ``base`` at the origin, z up; the table top is the plane z = 0
  (the robot stands on the table), objects lie 0.3-0.8 m in front of the base (+x);
- tags are tag36h11 (ids in :data:`TAG_IDS`); a tag's ``size`` is the edge of its black square;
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
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

SIM_DIR = Path(__file__).resolve().parent
ASSET_DIR = SIM_DIR / "assets"
TASKS = ("reshelving", "dressing", "cleaning")  # the registered scenes (SCENES, register_scene at the end)
TAG_FAMILY = "tag36h11"
TAG_IDS = {
    "reshelving": {"box": 0, "slot": 1},
    "dressing": {"shoulder": 10, "elbow": 11, "wrist": 12, "hand": 13},
    "cleaning": {},
}
TAG_PX_PER_CELL = 16  # texture resolution: 10 cells (8 tag + 2 border) x 16 px = 160 px
ARM_LENGTHS = {"upper_arm": 0.24, "forearm": 0.22, "hand": 0.142}  # shoulder-elbow, elbow-wrist, wrist-tip

_CAMERAS = {
    "reshelving": {"position": [1.17, 0.05, 0.73], "target": [0.52, 0.05, 0.06]},
    "dressing": {"position": [1.15, 0.0, 0.78], "target": [0.52, 0.02, 0.16]},
    "cleaning": {"position": [1.08, 0.0, 0.72], "target": [0.55, 0.0, 0.03]},
}

_DEFAULTS = {
    "reshelving": {
        "box": {"position": [0.45, -0.18], "yaw_deg": 0.0, "size": [0.07, 0.07, 0.08]},
        "shelf": {"position": [0.55, 0.2], "yaw_deg": 0.0, "height": 0.15},
    },
    "dressing": {
        "shoulder": [0.5, 0.3, 0.2],
        "yaw_deg": -90.0,  # direction of the upper arm (shoulder -> elbow) about +z from +x
        "elbow_deg": 20.0,  # flexion of the forearm about +z relative to the upper arm
        "wrist_deg": 0.0,  # flexion of the hand about +z relative to the forearm
    },
    "cleaning": {
        "surface": {
            "center": [0.55, 0.0],
            "yaw_deg": 0.0,
            "size": [0.36, 0.28],  # footprint along the surface's local u (x) and v (y), m
            "height": 0.04,  # height above the table at the centre, m
            "slope_deg": [0.0, 0.0],  # inclination along u and along v (z rises by tan(angle) per m)
            "curvature": 0.0,  # height of a cylindrical bulge along u: c (1 - (u / (lx/2))^2)
            "bumps": [],  # [[u, v, amplitude, sigma], ...] Gaussian bumps, m
            "resolution": 0.005,  # height-field grid spacing, m
        },
    },
}
_CAMERA_DEFAULT = {"fovy_deg": 45.0, "width": 1024, "height": 768}


def default_scene_params(task: str) -> dict:
    """The full parameter dict of ``task``'s default scene (the demonstration's)."""
    _check_task(task)
    params = copy.deepcopy(_DEFAULTS[task])
    params["camera"] = {**copy.deepcopy(_CAMERAS[task]), **_CAMERA_DEFAULT}
    return params


def resolve_scene_params(task: str, scene_params: dict | None) -> dict:
    """``scene_params`` merged over the defaults (nested dicts merged key by key)."""
    params = default_scene_params(task)
    _merge(params, copy.deepcopy(scene_params or {}), task)
    return params


def _merge(base: dict, update: dict, where: str) -> None:
    for k, v in update.items():
        if k not in base:
            raise ValueError(f"scene_params: unknown key {where}.{k} (known: {sorted(base)})")
        if isinstance(base[k], dict) and isinstance(v, dict):
            _merge(base[k], v, f"{where}.{k}")
        else:
            base[k] = v


def _check_task(task: str) -> None:
    if task not in TASKS:
        raise ValueError(f"task: {task!r} is not one of {TASKS}")


# ----------------------------------------------------------------------------- tags


def tag_image(tag_id: int, px_per_cell: int = TAG_PX_PER_CELL) -> np.ndarray:
    """(10 c, 10 c) uint8 image of tag36h11 ``tag_id`` with its one-cell white border."""
    import cv2

    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    marker = cv2.aruco.generateImageMarker(dictionary, int(tag_id), 8 * px_per_cell)
    return np.pad(marker, px_per_cell, constant_values=255)


def tag_asset_path(tag_id: int) -> Path:
    return ASSET_DIR / f"{TAG_FAMILY}_{int(tag_id):05d}.png"


def write_tag_assets() -> list[Path]:
    """(Re)write the tag textures the MJCF files reference (deterministic PNGs)."""
    import cv2

    ASSET_DIR.mkdir(parents=True, exist_ok=True)
    out = []
    for ids in TAG_IDS.values():
        for tag_id in ids.values():
            path = tag_asset_path(tag_id)
            ok, buf = cv2.imencode(".png", tag_image(tag_id), [cv2.IMWRITE_PNG_COMPRESSION, 9])
            if not ok:
                raise RuntimeError(f"cannot encode tag {tag_id}")
            _atomic_write(path, buf.tobytes())
            out.append(path)
    return out


def _atomic_write(path: Path, data: bytes) -> None:
    from ptcore.io import atomic_write_bytes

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


# ----------------------------------------------------------------------------- the cleaning surface


def surface_height(surface: dict, x, y) -> np.ndarray:
    """Height z (m, base frame) of the cleaning surface ``surface`` (scene_params["surface"]) at base (x, y)."""
    u, v = _surface_local(surface, x, y)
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


def _surface_local(surface: dict, x, y):
    yaw = np.deg2rad(surface["yaw_deg"])
    c, s = np.cos(yaw), np.sin(yaw)
    dx, dy = np.asarray(x, float) - surface["center"][0], np.asarray(y, float) - surface["center"][1]
    return c * dx + s * dy, -s * dx + c * dy


def _surface_grid(surface: dict):
    lu, lv = surface["size"][0] / 2.0, surface["size"][1] / 2.0
    ncol = int(round(2 * lu / surface["resolution"])) + 1
    nrow = int(round(2 * lv / surface["resolution"])) + 1
    u = np.linspace(-lu, lu, ncol)
    v = np.linspace(-lv, lv, nrow)
    U, V = np.meshgrid(u, v)  # row i <-> v[i] (MuJoCo: first row at -y), column j <-> u[j]
    return U, V, surface_height_local(surface, U, V)


# ----------------------------------------------------------------------------- building


def build_scene(task: str, scene_params: dict | None = None):
    """The task's world (table, objects, tags, camera, lights; no robot) as a :class:`mujoco.MjSpec`."""
    import mujoco

    _check_task(task)
    p = resolve_scene_params(task, scene_params)
    spec = mujoco.MjSpec.from_file(str(SIM_DIR / f"{task}.xml"))

    cam = spec.camera("camera")
    cam.pos = np.asarray(p["camera"]["position"], float)
    cam.alt.type = mujoco.mjtOrientation.mjORIENTATION_XYAXES
    cam.alt.xyaxes = look_at_xyaxes(p["camera"]["position"], p["camera"]["target"])
    cam.fovy = float(p["camera"]["fovy_deg"])
    spec.visual.global_.offwidth = max(int(p["camera"]["width"]), 640)
    spec.visual.global_.offheight = max(int(p["camera"]["height"]), 480)

    SCENES[task].pose(spec, p)
    return spec


def compile_scene(task: str, scene_params: dict | None = None):
    """(model, data) of the built scene after ``mj_forward``."""
    import mujoco

    model = build_scene(task, scene_params).compile()
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    return model, data


# ----------------------------------------------------------------------------- ground truth


def _site_pose(model, data, name):
    from scipy.spatial.transform import Rotation

    sid = model.site(name).id
    R = data.site_xmat[sid].reshape(3, 3)
    return data.site_xpos[sid].copy(), Rotation.from_matrix(R).as_quat(), R.copy()


def tag_corners(position, R, size) -> np.ndarray:
    """(4, 3) corners of a tag in base: top-left, top-right, bottom-right, bottom-left (OpenCV order)."""
    h = size / 2.0
    local = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
    return np.asarray(position) + local @ np.asarray(R).T


def ground_truth(task: str, scene_params: dict | None = None, model=None, data=None) -> dict:
    """Ground truth of a scene in base: tag poses (+ corners), slot/box poses, arm joints, or the surface."""
    p = resolve_scene_params(task, scene_params)
    if model is None:
        model, data = compile_scene(task, p)
    out: dict = {"frame_id": "base", "tag_family": TAG_FAMILY, "tags": {}}
    for name, tag_id in TAG_IDS[task].items():
        pos, quat, R = _site_pose(model, data, f"tag_{tag_id}")
        size = _tag_size(model, tag_id)
        out["tags"][str(tag_id)] = {
            "name": name,
            "position": pos.tolist(),
            "quaternion": quat.tolist(),
            "size": size,
            "corners": tag_corners(pos, R, size).tolist(),
        }
    SCENES[task].truth(model, data, p, out)
    return out


def _tag_size(model, tag_id: int) -> float:
    gid = model.geom(f"tag_{tag_id}").id
    mid = model.geom_dataid[gid]
    verts = model.mesh_vert[model.mesh_vertadr[mid] : model.mesh_vertadr[mid] + model.mesh_vertnum[mid]]
    patch = float(np.ptp(verts, axis=0).max())
    return round(patch * 0.8, 6)  # black square = 8 of the 10 cells


# ----------------------------------------------------------------------------- rendering


def render_observation(
    task: str,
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

    from ptcore.episodes import CameraFrame
    from ptcore.sim import gl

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
    """The cleaning surface seen by ``frame``: depth back-projected to base, cropped to the surface footprint."""
    pts, _ = depth_to_points(frame.depth, frame.K, frame.T_base_camera, stride=stride)
    u, v = _surface_local(surface, pts[:, 0], pts[:, 1])
    lu, lv = surface["size"][0] / 2 - margin, surface["size"][1] / 2 - margin
    keep = (np.abs(u) <= lu) & (np.abs(v) <= lv) & (pts[:, 2] > 0.003)
    return pts[keep]


def scene_params_json(params: dict) -> str:
    return json.dumps(params, sort_keys=True)


# ----------------------------------------------------------------------------- the scenes, one function each


def _pose_reshelving(spec, p: dict) -> None:
    box, shelf = p["box"], p["shelf"]
    sx, sy, sz = (float(v) / 2 for v in box["size"])
    body = spec.body("box")
    body.pos = np.array([box["position"][0], box["position"][1], sz])
    body.quat = yaw_quat_wxyz(box["yaw_deg"])
    spec.geom("box_geom").size = np.array([sx, sy, sz])
    spec.geom("tag_0").pos = np.array([0.0, 0.0, sz + 2e-4])
    spec.site("tag_0").pos = np.array([0.0, 0.0, sz + 2e-4])
    if min(sx, sy) * 2 < 0.07 - 1e-9:
        spec.mesh("tag_patch_box").scale = np.array([2 * min(sx, sy), 2 * min(sx, sy), 1.0])
    body = spec.body("shelf")
    body.pos = np.array([shelf["position"][0], shelf["position"][1], 0.0])
    body.quat = yaw_quat_wxyz(shelf["yaw_deg"])
    h = float(shelf["height"])
    spec.geom("shelf_board").pos = np.array([0.0, 0.0, h - 0.01])
    for k in range(4):
        g = spec.geom(f"shelf_post_{k}")
        g.pos = np.array([g.pos[0], g.pos[1], (h - 0.02) / 2])
        g.size = np.array([0.015, 0.015, (h - 0.02) / 2])
    for k in range(2):
        g = spec.geom(f"shelf_divider_{k}")
        g.pos = np.array([0.0, g.pos[1], h + 0.02])
    spec.geom("tag_1").pos = np.array([0.0, 0.0, h + 2e-4])
    spec.site("tag_1").pos = np.array([0.0, 0.0, h + 2e-4])
    spec.site("slot").pos = np.array([0.0, 0.0, h])


def _pose_dressing(spec, p: dict) -> None:
    up = spec.body("upper_arm")
    up.pos = np.asarray(p["shoulder"], float)
    up.quat = yaw_quat_wxyz(p["yaw_deg"])
    spec.body("forearm").quat = yaw_quat_wxyz(p["elbow_deg"])
    spec.body("hand").quat = yaw_quat_wxyz(p["wrist_deg"])
    z = float(p["shoulder"][2])
    if z < 0.14:
        raise ValueError(f"scene_params: shoulder height {z} m leaves no room under the arm (>= 0.14)")
    spec.geom("torso_post").fromto = np.array([-0.13, 0.0, -z, -0.13, 0.0, -0.13])


def _pose_cleaning(spec, p: dict) -> None:
    s = p["surface"]
    U, V, H = _surface_grid(s)
    hmin, hmax = float(H.min()), float(H.max())
    if hmin < 0.005:
        raise ValueError(f"scene_params: surface dips to {hmin:.4f} m, below the table (needs >= 0.005)")
    hf = spec.hfield("surface")
    hf.nrow, hf.ncol = H.shape
    span = max(hmax - hmin, 1e-4)
    hf.size = np.array([s["size"][0] / 2, s["size"][1] / 2, span, hmin])
    hf.userdata = ((H - hmin) / span).ravel().tolist()
    body = spec.body("surface")
    body.pos = np.array([s["center"][0], s["center"][1], hmin])
    body.quat = yaw_quat_wxyz(s["yaw_deg"])
    spec.site("surface_center").pos = np.array([0.0, 0.0, float(surface_height_local(s, 0.0, 0.0)) - hmin])


def _truth_reshelving(model, data, p: dict, out: dict) -> None:
    pos, quat, _ = _site_pose(model, data, "slot")
    out["slot"] = {
        "position": pos.tolist(),
        "quaternion": quat.tolist(),
        "description": "centre of the slot on the shelf board top; the box is placed with its bottom centre here",
    }
    bid = model.body("box").id
    from scipy.spatial.transform import Rotation

    out["box"] = {
        "position": data.xpos[bid].tolist(),
        "quaternion": Rotation.from_matrix(data.xmat[bid].reshape(3, 3)).as_quat().tolist(),
        "size": list(map(float, p["box"]["size"])),
    }


def _truth_dressing(model, data, p: dict, out: dict) -> None:
    out["arm"] = {
        name: _site_pose(model, data, name)[0].tolist() for name in ("shoulder", "elbow", "wrist", "hand_tip")
    }
    out["arm"]["radii"] = {"upper_arm": 0.045, "forearm": 0.038, "hand": 0.032}


def _truth_cleaning(model, data, p: dict, out: dict) -> None:
    s = p["surface"]
    lu, lv = s["size"][0] / 2, s["size"][1] / 2
    uu, vv = np.meshgrid(np.linspace(-0.8 * lu, 0.8 * lu, 5), np.linspace(-0.8 * lv, 0.8 * lv, 5))
    x, y = surface_to_base(s, uu.ravel(), vv.ravel())
    z = surface_height(s, x, y)
    cx, cy = surface_to_base(s, 0.0, 0.0)
    out["surface"] = {
        "params": s,
        "height_function": "z = height + tan(slope_u) u + tan(slope_v) v + curvature (1 - (u / (lu/2))^2) "
        "+ sum amp exp(-((u-bu)^2 + (v-bv)^2) / (2 sigma^2)), (u, v) = surface coordinates "
        "(yaw_deg about z at center); ptcore.sim.scenes.surface_height",
        "samples": np.column_stack([x, y, z]).tolist(),
        "center": [float(cx), float(cy), float(surface_height(s, cx, cy))],
        "normal_at_center": surface_normal(s, cx, cy).tolist(),
    }


# ----------------------------------------------------------------------------- the registry


@dataclass(frozen=True)
class Scene:
    """How one scene is posed from its parameters and what its ground truth holds (beyond the tags).

    pose(spec, params): move the objects of ``ptcore/sim/<name>.xml``; truth(model, data, params, out):
    add the scene's own entries to the ground-truth dict ``out``."""

    pose: Callable[[Any, dict], None]
    truth: Callable[[Any, Any, dict, dict], None]


SCENES: dict[str, Scene] = {
    "reshelving": Scene(_pose_reshelving, _truth_reshelving),
    "dressing": Scene(_pose_dressing, _truth_dressing),
    "cleaning": Scene(_pose_cleaning, _truth_cleaning),
}


def register_scene(name: str, scene: Scene, defaults: dict, camera: dict, tag_ids: dict | None = None) -> Scene:
    """Add a scene (its MJCF at ``ptcore/sim/<name>.xml``): default parameters, camera pose, tag ids."""
    global TASKS
    SCENES[name] = scene
    _DEFAULTS[name] = copy.deepcopy(defaults)
    _CAMERAS[name] = dict(camera)
    TAG_IDS[name] = dict(tag_ids or {})
    TASKS = tuple(SCENES)
    return scene
