"""What a learner observes during a replay: camera frames, the arm's state and the commanded action.

:class:`ObservationRecorder` is a replay ``observer`` (:func:`ptcore.sim.replay.replay` calls it at
every record instant): it renders the task's scene camera and the camera on the hand
(``panda/hand_camera``, :data:`ptcore.sim.panda.HAND_CAMERA`) at ``size`` x ``size`` pixels (RGB
and depth from one render pass), and records the joint positions and velocities, the tcp pose and
velocity, the gripper opening, the commanded impedance action (equilibrium pose, stiffness,
damping, gripper command), the joint torques, the full MuJoCo state and the transported labels'
std at the policy's phase, into preallocated arrays (:meth:`arrays`: the fields of
:class:`ptcore.datasets.RecordedEpisode`).

Frames are rendered without shadows, reflections or multisampling: MuJoCo's 4096-pixel shadow
map costs ~70 ms a frame on a CPU renderer (llvmpipe), the plain pass under 1 ms at 84 x 84.
:func:`render_cameras` renders the same way, so a frame can be rendered again from a state.
"""

from __future__ import annotations

import mujoco
import numpy as np

from ptcore.episodes import CameraFrame
from ptcore.sim import scenes

__all__ = ["CAMERAS", "ObservationRecorder", "camera_name", "render_cameras", "K_ROT", "D_ROT"]

# camera option -> the MuJoCo camera (the robot's own under its prefix)
CAMERAS = {"scene": "camera", "hand": "hand_camera"}
# the rotational impedance of ptcore.sim.robot's controllers (their defaults), for the recorded action
K_ROT = 40.0
D_ROT = 2.0 * np.sqrt(K_ROT * 0.1)

_XYZW = np.array([1, 2, 3, 0])


def camera_name(camera: str, prefix: str = "panda/") -> str:
    if camera not in CAMERAS:
        raise ValueError(f"--cameras: {camera!r} is not a camera (known: {', '.join(CAMERAS)})")
    return CAMERAS[camera] if camera == "scene" else f"{prefix}{CAMERAS[camera]}"


_GL = {"context": None, "size": (0, 0)}


def _gl_context(width: int, height: int):
    """The process's one offscreen GL context (MuJoCo's own, as mujoco.Renderer makes it), kept: a
    context costs ~40 ms to make, and a generation run renders thousands of scenes."""
    ctx = _GL["context"]
    if ctx is None or _GL["size"][0] < width or _GL["size"][1] < height:
        if ctx is not None:
            ctx.free()
        w, h = max(width, _GL["size"][0]), max(height, _GL["size"][1])
        ctx = mujoco.GLContext(w, h)
        _GL.update(context=ctx, size=(w, h))
    ctx.make_current()
    return ctx


class OffscreenCamera:
    """Offscreen rendering of one model at ``width`` x ``height``: RGB and metric depth from one pass.

    mujoco.Renderer makes a GL context and a 150 % font atlas per model (~0.3 s on a CPU renderer) and
    renders a second time for depth; here the process keeps one GL context, the model's MjrContext has
    the smallest font (no text is drawn) and one pass is read twice. ``shadows``: MuJoCo's shadow map
    (4096 px: ~70 ms a frame on llvmpipe) and reflections."""

    def __init__(self, model, width: int, height: int | None = None, shadows: bool = False):
        self.width, self.height = int(width), int(height or width)
        self.model = model
        self.shadows = bool(shadows)
        _gl_context(max(self.width, model.vis.global_.offwidth), max(self.height, model.vis.global_.offheight))
        self.context = mujoco.MjrContext(model, mujoco.mjtFontScale.mjFONTSCALE_50)
        mujoco.mjr_setBuffer(mujoco.mjtFramebuffer.mjFB_OFFSCREEN, self.context)
        self.context.readDepthMap = mujoco.mjtDepthMap.mjDEPTH_ZEROFAR  # the depth mapping mujoco.Renderer reads
        self.scene = mujoco.MjvScene(model, maxgeom=10000)
        self.option = mujoco.MjvOption()
        self.camera = mujoco.MjvCamera()
        self.camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        self.rect = mujoco.MjrRect(0, 0, self.width, self.height)
        extent = model.stat.extent
        near, far = np.float32(model.vis.map.znear * extent), np.float32(model.vis.map.zfar * extent)
        # OpenGL's reversed-z depth buffer -> metres along the optical axis, as mujoco.Renderer converts it
        c = np.float32(-0.5) * (-(far + near) / (far - near)) - np.float32(0.5)
        d = np.float32(-0.5) * (-(np.float32(2) * far * near) / (far - near))
        self._c, self._d, self._far = float(c), float(d), float(far)
        self._z = np.empty((self.height, self.width), np.float32)
        self._rgb = np.empty((self.height, self.width, 3), np.uint8)

    def render(
        self, data, camera: str, rgb_out: np.ndarray, depth_out: np.ndarray | None, depth_pass: bool = False
    ) -> None:
        """``depth_pass``: read depth from a second, segmentation-coloured pass, as mujoco.Renderer
        does (with multisampling the first pass's depth mixes foreground and background at edges)."""
        _gl_context(self.width, self.height)
        self.camera.fixedcamid = mujoco.mj_name2id(self.model, mujoco.mjtObj.mjOBJ_CAMERA, camera)
        mujoco.mjv_updateScene(self.model, data, self.option, None, self.camera, mujoco.mjtCatBit.mjCAT_ALL, self.scene)
        flags = self.scene.flags
        flags[mujoco.mjtRndFlag.mjRND_SHADOW] = self.shadows
        flags[mujoco.mjtRndFlag.mjRND_REFLECTION] = self.shadows
        mujoco.mjr_render(self.rect, self.scene, self.context)
        one_pass = depth_out is not None and not depth_pass
        mujoco.mjr_readPixels(self._rgb, self._z if one_pass else None, self.rect, self.context)
        rgb_out[...] = self._rgb[::-1]  # OpenGL's rows start at the bottom (mujoco.Renderer flips them too)
        if depth_out is not None and depth_pass:
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = True
            mujoco.mjr_render(self.rect, self.scene, self.context)
            mujoco.mjr_readPixels(None, self._z, self.rect, self.context)
            flags[mujoco.mjtRndFlag.mjRND_SEGMENT] = flags[mujoco.mjtRndFlag.mjRND_IDCOLOR] = False
        if depth_out is not None:
            z = self._d / (self._z[::-1].astype(np.float64) + self._c)
            z[z >= 0.999 * self._far] = 0.0  # nothing hit: no reading
            depth_out[...] = z

    def close(self) -> None:
        self.context.free()


def no_multisampling(model) -> None:
    """Offscreen renders of ``model`` without multisampling, as the recorder renders a dataset's frames."""
    model.vis.quality.offsamples = 0


def render_cameras(model, data, cameras, size: int, prefix: str = "panda/", depth: bool = True) -> dict:
    """{camera: (rgb (H, W, 3) uint8, depth (H, W) float32 m or None)} of the current state, rendered as
    :class:`ObservationRecorder` renders (a fresh renderer: for checking a recorded frame)."""
    no_multisampling(model)
    cam = OffscreenCamera(model, size)
    out = {}
    try:
        for c in cameras:
            rgb = np.empty((size, size, 3), np.uint8)
            dep = np.empty((size, size), np.float32) if depth else None
            cam.render(data, camera_name(c, prefix), rgb, dep)
            out[c] = (rgb, dep)
    finally:
        cam.close()
    return out


class ObservationRecorder:
    """A replay observer recording ``cameras`` (names of :data:`CAMERAS`) at ``size`` px and the state.

    label_std: (M,) the transported labels' position std (norm over axes) and label_phase (M,) their
    phase in [0, 1]: the std recorded at an instant is the labels' at the policy's phase belief.
    capacity: the number of instants expected (the arrays grow when more come). tail: stop recording this
    many seconds after the policy's phase reached its end (None: record the whole replay; the replay and
    its metrics run on either way)."""

    def __init__(
        self,
        model,
        data,
        robot,
        cameras=("scene", "hand"),
        size: int = 84,
        depth: bool = True,
        label_std=None,
        label_phase=None,
        capacity: int = 0,
        tail: float | None = None,
    ):
        self.model, self.data, self.robot = model, data, robot
        self.cameras = tuple(cameras)
        self.names = [camera_name(c, robot.prefix) for c in self.cameras]
        for name in self.names:
            if mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_CAMERA, name) < 0:
                raise ValueError(f"--cameras: the model has no camera {name!r}")
        self.size, self.depth = int(size), bool(depth)
        self.tail, self._t_end = (None if tail is None else float(tail)), None
        no_multisampling(model)
        self._cam = OffscreenCamera(model, self.size) if self.cameras else None
        self.label_std = None if label_std is None else np.asarray(label_std, float)
        self.label_phase = None if label_phase is None else np.asarray(label_phase, float)
        self.n = 0
        cap = max(int(capacity), 1)
        s = self.size
        self._rgb = {c: np.empty((cap, s, s, 3), np.uint8) for c in self.cameras}
        self._depth = {c: np.empty((cap, s, s), np.float32) for c in self.cameras} if self.depth else {}
        widths = {
            "t": 1,
            "joint_pos": 7,
            "joint_vel": 7,
            "eef_pos": 3,
            "eef_quat": 4,
            "eef_vel": 6,
            "gripper": 1,
            "eq_pos": 3,
            "eq_quat": 4,
            "stiffness": 6,
            "damping": 6,
            "gripper_cmd": 1,
            "stiffness_matrix": 9,
            "damping_matrix": 9,
            "joint_torque": 7,
            "label_std": 1,
            "phase": 1,
        }
        self._low = {k: np.empty((cap, w)) for k, w in widths.items()}
        self._state = np.empty((cap, model.nq + model.nv))
        self._fingers = (
            [model.joint(f"{robot.prefix}finger_{s}").qposadr[0] for s in ("left", "right")]
            if robot.finger_actuator is not None
            else None
        )
        self._quat = np.empty(4)

    def _grow(self) -> None:
        def grow(a):
            return np.concatenate([a, np.empty_like(a)])

        self._rgb = {k: grow(v) for k, v in self._rgb.items()}
        self._depth = {k: grow(v) for k, v in self._depth.items()}
        self._low = {k: grow(v) for k, v in self._low.items()}
        self._state = grow(self._state)

    def __call__(self, t: float, cmd: dict) -> None:
        if self.tail is not None:
            if float(cmd["s"]) >= 1.0 and self._t_end is None:
                self._t_end = t
            if self._t_end is not None and t > self._t_end + self.tail:
                return  # the policy finished its phase `tail` s ago: the rest of the replay only settles
        k = self.n
        if k == len(self._state):
            self._grow()
        m, d, r = self.model, self.data, self.robot
        if self._cam is not None:
            for c, name in zip(self.cameras, self.names, strict=False):
                self._cam.render(d, name, self._rgb[c][k], self._depth[c][k] if self.depth else None)
        low = self._low
        low["t"][k] = t
        low["joint_pos"][k] = d.qpos[r.qpos_adr]
        low["joint_vel"][k] = d.qvel[r.dof_adr]
        low["eef_pos"][k] = d.site_xpos[r.site_id]
        mujoco.mju_mat2Quat(self._quat, d.site_xmat[r.site_id])
        low["eef_quat"][k] = self._quat[_XYZW]
        v, w = r.tcp_velocity()
        low["eef_vel"][k, :3], low["eef_vel"][k, 3:] = v, w
        low["gripper"][k] = (d.qpos[self._fingers[0]] + d.qpos[self._fingers[1]]) if self._fingers else 0.0
        low["eq_pos"][k] = cmd["xd_tick"] + cmd["v_cmd"] * (t - cmd["t_tick"])
        mujoco.mju_mat2Quat(self._quat, np.ascontiguousarray(cmd["R_d"]).ravel())
        low["eq_quat"][k] = self._quat[_XYZW]
        K, D, ks = np.asarray(cmd["K"]), np.asarray(cmd["D"]), float(cmd["kscale"])
        low["stiffness"][k, :3], low["stiffness"][k, 3:] = np.diag(K), K_ROT * ks
        low["damping"][k, :3], low["damping"][k, 3:] = np.diag(D), D_ROT * np.sqrt(ks)
        low["stiffness_matrix"][k], low["damping_matrix"][k] = K.ravel(), D.ravel()
        g = cmd["g"]
        low["gripper_cmd"][k] = g if self._fingers and np.isfinite(g) else 0.0
        low["joint_torque"][k] = d.qfrc_actuator[r.dof_adr]
        s = float(cmd["s"])
        low["phase"][k] = s
        low["label_std"][k] = np.interp(s, self.label_phase, self.label_std) if self.label_std is not None else 0.0
        self._state[k, : m.nq], self._state[k, m.nq :] = d.qpos, d.qvel
        self.n = k + 1

    def close(self) -> None:
        if self._cam is not None:
            self._cam.close()
            self._cam = None

    def arrays(self) -> dict:
        """``timestamps``, ``images``, ``depth``, ``low_dim``, ``actions``, ``states``, ``label_std`` as
        :class:`ptcore.datasets.RecordedEpisode` takes them (float32 except states and timestamps)."""
        n, low = self.n, self._low
        f32 = np.float32
        return {
            "timestamps": low["t"][:n, 0].copy(),
            "images": {c: self._rgb[c][:n].copy() for c in self.cameras},
            "depth": {c: self._depth[c][:n].copy() for c in self.cameras} if self.depth else {},
            "low_dim": {
                k: low[k][:n].astype(f32)
                for k in ("joint_pos", "joint_vel", "eef_pos", "eef_quat", "eef_vel", "gripper", "phase")
            },
            "actions": {
                k: low[k][:n].astype(f32)
                for k in (
                    "eq_pos",
                    "eq_quat",
                    "stiffness",
                    "damping",
                    "gripper_cmd",
                    "joint_torque",
                    "stiffness_matrix",
                    "damping_matrix",
                )
            },
            "states": self._state[:n].copy(),
            "label_std": low["label_std"][:n, 0].astype(f32),
        }


def render_scene_camera(scene: str, params: dict, model=None, data=None, depth_quantum: float | None = None):
    """The task camera's :class:`~ptcore.episodes.CameraFrame` of a scene (no robot), as
    :func:`ptcore.sim.scenes.render_observation` renders it (same camera, resolution, shadows and
    multisampling: the image a keypoint extractor reads), in one render pass on the process's GL context."""
    p = scenes.resolve_scene_params(scene, params)
    if model is None:
        model, data = scenes.compile_scene(scene, p)
    w, h = int(p["camera"]["width"]), int(p["camera"]["height"])
    cam = OffscreenCamera(model, w, h, shadows=True)
    color = np.empty((h, w, 3), np.uint8)
    depth = np.empty((h, w), np.float32)
    try:
        cam.render(data, "camera", color, depth, depth_pass=True)
    finally:
        cam.close()
    if depth_quantum:
        depth = (np.round(depth / depth_quantum) * depth_quantum).astype(np.float32)
    return CameraFrame(
        stamp=0.0,
        color=color,
        depth=depth,
        K=scenes.camera_intrinsics(w, h, p["camera"]["fovy_deg"]),
        distortion=np.zeros(5),
        T_base_camera=scenes.camera_pose(model, data),
        frame_id="camera",
    )
