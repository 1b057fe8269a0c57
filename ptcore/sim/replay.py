"""Replay a fitted policy on the simulated Panda in a task scene and measure the task.

Loop: the MuJoCo model steps at 1 kHz with the Cartesian impedance controller; the policy runs at
``policy_rate`` Hz (100 by default) on a reference position and its own phase belief, and sets the
attractor x_d = x_ref + attractor_delta, which then moves on with the commanded velocity until the
next policy tick; orientation, stiffness, damping and gripper are held in between. The law is
evaluated by MuJoCo inside its steps (``controller="native"``: Python runs at the policy tick and
``mj_step`` integrates the steps up to the next one) or by numpy at every step
(``controller="reference"``); :mod:`ptcore.sim.robot` says what differs.

The reference x_ref is the policy's own state: it integrates the commanded velocity (a rollout of
the policy's dynamical system) and is kept within ``reference_limit`` of the measured tcp. Were
the policy evaluated on the measured tcp (``reference_limit=None``, ILoSA's x_d = x + delta), the
attractor would be re-anchored on the robot at every tick: the spring K (x_d - x) = D v would then
be a pure velocity command and nothing but the weak stabilising pull would correct a position
error, so unmodelled forces (arm inertia coupling, joint friction) let the tcp drift 7-10 mm off
the labels (the reshelving fingers have 5 mm of clearance on each side of the box). With the
reference the labels' stiffness acts on the deviation from the demonstrated motion, as an
impedance should, while the limit bounds what a blocked or pushed robot is pulled with
(|K (x_ref - x)| <= |K| reference_limit) and drags the reference along with it.

Moving scenes (``scene_motion``, :mod:`ptcore.sim.moving`): the motion sets the moved bodies'
state at every simulation step (t = 0 when the policy starts; the settle sees the scene still),
and at ``camera_rate`` Hz a :class:`ptcore.sim.moving.KeypointCamera` observes the task's
keypoints (ground truth + optional noise): a policy with ``observe`` gets ``observe(t, keypoints)``
at the first policy tick at or after each camera frame and ``observe(t)`` at the other ticks,
before its ``predict``. Without a motion and a camera the replay is the one it always was.

Everything is deterministic: MuJoCo is, and the only randomness (an optional perturbation of the
start position, ``start_noise`` metres, and the keypoint noise) comes from ``seed``.
"""

from __future__ import annotations

import errno
import inspect
import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import mujoco
import numpy as np

from ptcore._threads import single_threaded
from ptcore.io import Discard, OutputGuard, OutputSpaceError, disk_full
from ptcore.sim.contacts import ContactSnapshot, GeomPairs
from ptcore.sim.metrics import TOOLS, TRACKERS  # noqa: F401  (TOOLS: the task -> tool table, kept for callers)
from ptcore.sim.moving import DEFAULT_CAMERA_RATE, KeypointCamera, SceneMotion, apply_scene_motion, check_scene_motion
from ptcore.sim.panda import WIPER_PAD_RADIUS
from ptcore.sim.robot import (
    CartesianImpedanceController,
    NativeImpedanceController,
    Robot,
    attach_robot,
    quat_wxyz_to_xyzw,
)
from ptcore.sim.scenes import build_scene, resolve_scene_params, surface_grid
from ptcore.sim.task import sim_task


@dataclass
class ReplayResult:
    """Outcome of one replay.

    task, success, metrics (flat dict of numbers, includes ``success``);
    t (T,) s at the policy rate; positions (T, 3) and orientations (T, 4) xyzw of the tcp;
    attractors (T, 3) the commanded attractor at each tick; phases (T,); gripper (T,) commanded
    opening (NaN without a gripper); uncertainty (T,) the policy's normalised total std;
    stiffness, damping (T, 3, 3) commanded at each tick (after stiffness lowering);
    sim_seconds, wall_seconds; controller (``native`` or ``reference``).

    At ``record_rate`` (R samples, same clock as ``t``: 0 when the policy starts): record_t (R,),
    qpos (R, nq), qvel (R, nv) of the whole model; force_t (R,) and forces (R, 3): the contact force
    on the robot and its tool, world frame, summed over contacts between robot geoms and the rest
    (``mj_contactForce``); and those contacts one by one, flat (C of them): contact_tick (C,) the
    index into record_t, contact_t (C,), contact_pos (C, 3), contact_force (C, 3) on the robot,
    world frame, contact_geom (C, 2) (robot geom id, other geom id); body_names (B,) and
    body_pos (R, B, 3), body_quat (R, B, 4) xyzw: every body's world pose, for a viewer. Contacts
    and body poses are those of the step that ended at the sample (as the controller and the
    metrics see them; qpos is the state that step reached, 1 ms later).

    A moving scene adds mocap_pos (R, nmocap, 3) and mocap_quat (R, nmocap, 4) xyzw at the record
    instants (the displaced bodies' poses, which qpos does not hold); a keypoint camera adds
    keypoint_t (K,), keypoints (K, N, 3) and keypoint_ids (N,) of the frames it observed, and
    map_update_t (U,): the frames after which the policy's count of map updates (``updates_``) grew.
    """

    task: str
    success: bool
    metrics: dict
    t: np.ndarray
    positions: np.ndarray
    orientations: np.ndarray
    attractors: np.ndarray
    phases: np.ndarray
    gripper: np.ndarray
    uncertainty: np.ndarray
    sim_seconds: float = 0.0
    wall_seconds: float = 0.0
    extra: dict = field(default_factory=dict)
    controller: str = "reference"
    stiffness: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    damping: np.ndarray = field(default_factory=lambda: np.zeros((0, 3, 3)))
    record_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    qpos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    qvel: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    force_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    forces: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_tick: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    contact_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    contact_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_force: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    contact_geom: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), dtype=np.int64))
    body_names: tuple = ()
    body_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    body_quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 4)))
    mocap_pos: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    mocap_quat: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 4)))
    keypoint_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    keypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 0, 3)))
    keypoint_ids: tuple = ()
    map_update_t: np.ndarray = field(default_factory=lambda: np.zeros(0))

    MOVING_ARRAYS = ("mocap_pos", "mocap_quat", "keypoint_t", "keypoints", "map_update_t")  # saved when not empty
    ARRAYS = (
        "t",
        "positions",
        "orientations",
        "attractors",
        "phases",
        "gripper",
        "uncertainty",
        "stiffness",
        "damping",
        "record_t",
        "qpos",
        "qvel",
        "force_t",
        "forces",
        "contact_tick",
        "contact_t",
        "contact_pos",
        "contact_force",
        "contact_geom",
        "body_pos",
        "body_quat",
    )

    def to_json(self) -> dict:
        return {
            "task": self.task,
            "success": bool(self.success),
            **{k: v for k, v in self.metrics.items() if k != "success"},
        }

    def save_npz(self, path) -> None:
        with OutputGuard(overwrite=True).file(path, suffix=".npz") as tmp, open(tmp, "wb") as f:
            # compressed: the body poses of a still scene repeat; names as a unicode array (no pickle)
            moving = {k: getattr(self, k) for k in self.MOVING_ARRAYS if getattr(self, k).size}
            if self.keypoint_ids:
                moving["keypoint_ids"] = np.array([str(i) for i in self.keypoint_ids], dtype=str)
            np.savez_compressed(
                f,
                body_names=np.array(self.body_names, dtype=str),
                **{k: getattr(self, k) for k in self.ARRAYS},
                **moving,
            )


# A surface's height field in a replay (the cleaning scene's). MuJoCo collides the pad with two prisms per grid
# cell under it (288 at the sample scenes' 5 mm: most of a step's time), so the replay takes the
# coarsest grid whose surface stays within REPLAY_SURFACE_TOLERANCE of the scene's own grid, with at
# least three cells across the pad's diameter so that its contacts spread over its face: a flat,
# tilted or gently curved surface gets 20 mm for the 6 cm pad, the sample scenes' bumps (2 cm high,
# sigma 2.5 cm) about 10 mm. ``surface_resolution`` of task_model overrides it.
REPLAY_SURFACE_TOLERANCE = 5e-4  # m
REPLAY_SURFACE_RESOLUTION = "auto"


def surface_grid_error(surface: dict, spacing: float) -> float:
    """Max |bilinear interpolation of a ``spacing``-m grid of the ``surface`` - the
    surface| (m) over the scene's own grid (resolved scene parameters)."""
    from scipy.interpolate import RegularGridInterpolator

    U, V, H = surface_grid(surface)
    Uc, Vc, Hc = surface_grid({**surface, "resolution": spacing})
    coarse = RegularGridInterpolator((Vc[:, 0], Uc[0]), Hc)
    return float(np.abs(coarse(np.column_stack([V.ravel(), U.ravel()])) - H.ravel()).max())


def replay_surface_resolution(
    surface: dict, pad_radius: float = WIPER_PAD_RADIUS, tolerance: float = REPLAY_SURFACE_TOLERANCE
) -> float:
    """Grid spacing (m) of a ``surface`` (resolved scene parameters) in a replay: the
    coarsest of pad diameter / 3, then 0.8 times less each, whose :func:`surface_grid_error` is
    within ``tolerance`` m; the scene's own spacing when none is."""
    own = float(surface["resolution"])
    g = 2.0 * pad_radius / 3.0
    while g > own * 1.0001:
        if surface_grid_error(surface, g) <= tolerance:
            return g
        g *= 0.8
    return own


def task_model(
    task: str,
    scene_params: dict | None = None,
    spec: mujoco.MjSpec | None = None,
    tool: str | None = None,
    scene_motion: dict | None = None,
    surface_resolution: float | str | None = REPLAY_SURFACE_RESOLUTION,
    **tool_options,
):
    """Compile the task scene with the arm attached: (model, data, Robot).

    The scene comes from ``spec`` or from ``ptcore.sim.scenes.build_scene(task, scene_params)``
    as the task's unit prepares it for a replay (``SimTask.replay_scene_params``: a surface's height
    field on the grid of :func:`replay_surface_resolution` with ``surface_resolution="auto"``, on one
    of at least ``surface_resolution`` m (a number), or on the scene's own ``surface.resolution``
    (None)); the tool defaults to the unit's (gripper / ring / wiper), and the unit adds what the
    tool holds (``SimTask.attach_tool``). The model carries the actuators of
    :class:`ptcore.sim.robot.NativeImpedanceController`, inert (no gravcomp, zero gains) until a
    replay enables them. ``scene_motion``: the bodies it displaces become mocap bodies
    (:func:`ptcore.sim.moving.apply_scene_motion`)."""
    if not (
        surface_resolution is None
        or surface_resolution == "auto"
        or (isinstance(surface_resolution, (int, float)) and np.isfinite(surface_resolution) and surface_resolution > 0)
    ):
        raise ValueError(
            f"surface_resolution: must be 'auto', a positive number of metres or None, got {surface_resolution!r}"
        )
    unit = sim_task(task)
    if spec is None:
        params = unit.replay_scene_params(resolve_scene_params(unit, scene_params), surface_resolution)
        spec = build_scene(unit, params)
    if scene_motion:
        apply_scene_motion(spec, scene_motion)
    attach_robot(spec, tool=tool or unit.tool, impedance_actuators=True, **tool_options)
    if tool is None or tool == unit.tool:
        unit.attach_tool(spec, "panda/")
    model = spec.compile()
    data = mujoco.MjData(model)
    robot = Robot(model, data)
    NativeImpedanceController(robot).disable()
    return model, data, robot


CONTROLLERS = ("native", "reference")


def replay(
    policy,
    task: str,
    scene_params: dict | None = None,
    spec: mujoco.MjSpec | None = None,
    duration: float | None = None,
    policy_rate: float = 100.0,
    seed: int = 0,
    start_noise: float = 0.0,
    start_position=None,
    start_orientation=None,
    settle: float = 0.3,
    video: str | os.PathLike | None = None,
    video_fps: int = 25,
    video_size: tuple[int, int] = (480, 640),
    metrics_options: dict | None = None,
    model_data=None,
    reference_limit: float | None = 0.02,
    controller: str = "native",
    record_rate: float | None = 100.0,
    scene_motion: dict | None = None,
    camera_rate: float | None = None,
    keypoint_noise: float = 0.0,
    keypoint_options: dict | None = None,
    observer=None,
) -> ReplayResult:
    """Run ``policy`` (a fitted :class:`ptcore.policy.GPPolicy`) in the task scene.

    The arm starts (by IK) at the policy's first label pose, or ``start_position`` /
    ``start_orientation`` (xyzw), perturbed by ``start_noise`` metres (seeded), holds it for
    ``settle`` s, then runs the policy for ``duration`` s (default: 1.3 x the demonstration + 1 s).
    ``video``: an .mp4 path, or a directory for PNG frames. ``reference_limit`` (m): how far the
    policy's reference position may lead or trail the measured tcp (module docstring); None
    evaluates the policy on the measured tcp. ``controller``: ``native`` (MuJoCo evaluates the
    impedance law inside its steps, Python runs at the policy rate) or ``reference`` (the numpy
    controller at every step); see :mod:`ptcore.sim.robot`. ``record_rate`` (Hz, None: nothing):
    the rate of the state, force and contact records. ``model_data`` (model, data, Robot) from
    :func:`task_model`. ``scene_motion``: a moving scene (:mod:`ptcore.sim.moving`; JSON);
    ``camera_rate`` (Hz): observe the task's keypoints at this rate (default: 20 Hz for a policy
    with ``observe``, else only with an explicit rate), with ``keypoint_noise`` metres of noise on
    the tag corners and ``keypoint_options`` over the task's keypoint recipe. ``observer``: called
    as ``observer(t, command)`` at every record instant (before that instant's step; ``command``: the
    commanded ``xd_tick``, ``v_cmd``, ``t_tick``, ``R_d``, ``K``, ``D``, ``kscale``, ``g`` and the phase ``s``), e.g. a
    :class:`ptcore.sim.observation.ObservationRecorder`. Returns a :class:`ReplayResult`."""
    import time

    tracker_cls = sim_task(task).metrics
    if reference_limit is not None and not (np.isfinite(reference_limit) and reference_limit > 0):
        raise ValueError(f"reference_limit: must be a positive number of metres or None, got {reference_limit!r}")
    if controller not in CONTROLLERS:
        raise ValueError(f"controller: {controller!r} is not one of {CONTROLLERS}")
    if scene_motion:
        check_scene_motion(scene_motion)
    observes = callable(getattr(policy, "observe", None))
    if camera_rate is None and observes:
        camera_rate = DEFAULT_CAMERA_RATE
    if camera_rate is not None and not (np.isfinite(camera_rate) and 0 < camera_rate <= policy_rate):
        raise ValueError(
            f"camera_rate: must be in (0, {policy_rate:g}] Hz (the policy rate) or None, got {camera_rate!r}"
        )
    model, data, robot = (
        model_data
        if model_data is not None
        else task_model(task, scene_params, spec, scene_motion=scene_motion or None)
    )
    dt = model.opt.timestep
    if record_rate is not None and not (np.isfinite(record_rate) and 0 < record_rate <= 1.0 / dt):
        raise ValueError(f"record_rate: must be in (0, {1.0 / dt:g}] Hz or None, got {record_rate!r}")
    if observer is not None and record_rate is None:
        raise ValueError("observer: needs a record_rate (it is called at the record instants)")
    if controller == "native" or _has_impedance_actuators(model, robot):
        # inert until enabled below (the reference then runs as on a model without them); a model
        # without the actuators is refused here for the native controller, before any work
        NativeImpedanceController(robot).disable()
    rng = np.random.default_rng(seed)
    x0 = np.asarray(policy.start_position_ if start_position is None else start_position, dtype=np.float64)
    q0 = policy.start_orientation_ if start_orientation is None else start_orientation
    if start_noise > 0:
        x0 = x0 + rng.normal(0.0, start_noise, 3)
    try:
        robot.solve_ik(x0, q0)
    except ValueError:
        # the best posture found is set: start from it when close (the policy pulls it onto the
        # labels); a transported start can leave the arm's workspace by a few millimetres
        if np.linalg.norm(robot.tcp_position() - x0) > 0.03:
            raise
    mujoco.mj_forward(model, data)
    start_error = float(np.linalg.norm(robot.tcp_position() - x0))
    g0 = policy.start_gripper_ if policy.start_gripper_ is not None else 0.08
    robot.set_gripper(g0)
    if robot.finger_actuator is not None:
        j = model.joint(f"{robot.prefix}finger_left")
        data.qpos[j.qposadr[0]] = data.qpos[model.joint(f"{robot.prefix}finger_right").qposadr[0]] = g0 / 2
        mujoco.mj_forward(model, data)
    ctrl = CartesianImpedanceController(robot)
    if controller == "native":
        native = NativeImpedanceController(robot, q_null=ctrl.q_null)
        native.enable()
        mujoco.mj_forward(model, data)
    else:
        native = None
    contacts = ContactSnapshot(model, data)  # one read of the contacts per instant, for the tracker and the recorder
    tracker_options = dict(metrics_options or {})
    if "contacts" in inspect.signature(tracker_cls).parameters:  # a registered tracker may predate the snapshot
        tracker_options["contacts"] = contacts
    tracker = tracker_cls(model, data, robot, **tracker_options)
    camera = (
        KeypointCamera(task, model, data, robot.prefix, noise=keypoint_noise, seed=seed, options=keypoint_options)
        if camera_rate is not None
        else None
    )
    motion = None
    stream = {"t": [], "kp": [], "ids": None, "updates": [], "next": 0, "n_updates": 0}

    sub = max(1, int(round(1.0 / (policy_rate * dt))))
    T = (1.3 * policy.duration_ + 1.0) if duration is None else float(duration)
    n_settle = int(round(settle / dt))
    n_run = int(round(T / dt))
    R_hold = robot.tcp_matrix()
    x_hold = robot.tcp_position()
    K0 = policy.predict(x_hold, 0.0).stiffness[0]
    D0 = policy.predict(x_hold, 0.0).damping[0]
    rec_every = max(1, int(round(1.0 / (record_rate * dt)))) if record_rate is not None else 0
    n_records = -(-n_run // rec_every) if rec_every else 0  # the instants i % rec_every == 0 of range(n_run)
    recorder = _Recorder(model, data, robot.prefix, mocap=bool(scene_motion), contacts=contacts, capacity=n_records)

    renderer, frames_dir, writer, frame_every, video_out = _video_setup(model, video, video_fps, video_size, dt)
    log = {k: [] for k in ("t", "x", "q", "xd", "s", "g", "u", "K", "D")}
    st = dict(
        s=0.0, g=g0, xd_tick=x_hold, v_cmd=np.zeros(3), R_d=R_hold, K=K0, D=D0, kscale=1.0, t_tick=0.0, x_ref=None
    )

    def observe(t):
        # the camera frame due at this tick, if any, then the policy's observe (module docstring)
        kp = None
        if camera is not None and t >= stream["next"] / camera_rate - 1e-9:
            kp = camera.observe(t)
            stream["next"] = int(np.floor(t * camera_rate + 1e-9)) + 1
            if stream["ids"] is None:
                stream["ids"] = tuple(kp.ids)
            stream["t"].append(t)
            stream["kp"].append(kp.points.copy())
        if observes:
            policy.observe(t, kp) if kp is not None else policy.observe(t)
            n = len(getattr(policy, "updates_", ()) or ())
            if n > stream["n_updates"]:
                stream["n_updates"] = n
                stream["updates"].append(t)

    def tick(t):
        # the policy at its rate, on its reference position and phase belief (module docstring)
        if camera is not None or observes:
            observe(t)
        x_meas = robot.tcp_position()
        x_ref = st["x_ref"]
        if reference_limit is None or x_ref is None:
            x_ref = x_meas.copy()
        else:
            x_ref = x_ref + st["v_cmd"] * (t - st["t_tick"])
            dev = x_ref - x_meas
            n_dev = math.sqrt(float(dev @ dev))
            if n_dev > reference_limit:
                x_ref = x_meas + dev * (reference_limit / n_dev)
        qcur = robot.tcp_quat()
        out = policy.predict(x_ref, st["s"], orientation=qcur, gripper=st["g"])
        st["x_ref"] = x_ref
        st["v_cmd"] = out.velocity[0]
        st["xd_tick"] = x_ref + out.attractor_delta[0]
        st["t_tick"] = t
        if out.orientation is not None:
            st["R_d"] = _quat_matrix(out.orientation[0])
        st["K"], st["D"], st["kscale"] = out.stiffness[0], out.damping[0], float(out.stiffness_scale[0])
        if out.gripper is not None:
            st["g"] = float(out.gripper[0])
        st["s"] = min(max(st["s"] + float(out.phase_rate[0]) * sub * dt, 0.0), 1.0)
        tracker.update(t)
        g_log = st["g"] if robot.finger_actuator is not None else np.nan
        for k, v in zip(
            log, (t, x_meas, qcur, st["xd_tick"], st["s"], g_log, out.uncertainty[0], st["K"], st["D"]), strict=False
        ):
            log[k].append(v)

    wall0 = time.perf_counter()
    video_ok = False
    try:
        with single_threaded():  # one BLAS-thread limit for the loop (the policy's own guard is then free)
            if native is None:
                for _ in range(n_settle):
                    ctrl.apply(x_hold, R_hold, K0, D0)
                    mujoco.mj_step(model, data)
                motion = SceneMotion(scene_motion, model, data, robot.prefix) if scene_motion else None
                for i in range(n_run):
                    t = i * dt
                    if motion is not None:
                        motion.step(t)
                    if i % sub == 0:
                        tick(t)
                    if rec_every and i % rec_every == 0:
                        recorder.record(t)
                        if observer is not None:
                            observer(t, st)
                    xd = st["xd_tick"] + st["v_cmd"] * (t - st["t_tick"])
                    ctrl.apply(xd, st["R_d"], st["K"], st["D"], K_rot_scale=st["kscale"])
                    robot.set_gripper(st["g"])
                    mujoco.mj_step(model, data)
                    if renderer is not None and i % frame_every == 0:
                        _video_frame(renderer, data, frames_dir, writer, i // frame_every)
            else:
                for k in range(0, n_settle, sub):
                    native.set_target(x_hold, R_hold, K0, D0)
                    mujoco.mj_step(model, data, min(sub, n_settle - k))
                motion = SceneMotion(scene_motion, model, data, robot.prefix) if scene_motion else None
                i = 0
                while i < n_run:
                    t = i * dt
                    if motion is not None:
                        motion.step(t)
                    if i % sub == 0:
                        tick(t)
                        native.set_target(
                            st["xd_tick"], st["R_d"], st["K"], st["D"], K_rot_scale=st["kscale"], velocity=st["v_cmd"]
                        )
                        robot.set_gripper(st["g"])
                    if rec_every and i % rec_every == 0:
                        recorder.record(t)
                        if observer is not None:
                            observer(t, st)
                    if renderer is not None and i % frame_every == 0:
                        _video_frame(renderer, data, frames_dir, writer, i // frame_every)
                    nxt = (i // sub + 1) * sub
                    if rec_every:
                        nxt = min(nxt, (i // rec_every + 1) * rec_every)
                    if renderer is not None:
                        nxt = min(nxt, (i // frame_every + 1) * frame_every)
                    if motion is not None:
                        nxt = i + 1  # the motion sets the moved bodies at every step
                    nxt = min(nxt, n_run)
                    mujoco.mj_step(model, data, nxt - i)
                    i = nxt
        video_ok = True
    finally:
        if native is not None:
            native.disable()
        _video_close(renderer, writer, video_out, video_ok, video)
    wall = time.perf_counter() - wall0
    metrics = tracker.result()
    metrics["start_error"] = start_error
    if motion is not None:
        for name, held in motion.held_t_.items():
            metrics[f"motion_{name}_held_t"] = held
    if observes:
        metrics["map_updates"] = len(getattr(policy, "updates_", ()) or ())
        if hasattr(policy, "n_rejected_"):
            metrics["map_updates_rejected"] = int(policy.n_rejected_)
    rec = recorder.arrays()
    if stream["t"]:
        rec.update(
            keypoint_t=np.asarray(stream["t"], float),
            keypoints=np.asarray(stream["kp"], float),
            keypoint_ids=stream["ids"],
            map_update_t=np.asarray(stream["updates"], float),
        )
    return ReplayResult(
        task=task,
        success=bool(metrics["success"]),
        metrics=metrics,
        t=np.asarray(log["t"]),
        positions=np.asarray(log["x"]),
        orientations=np.asarray(log["q"]),
        attractors=np.asarray(log["xd"]),
        phases=np.asarray(log["s"]),
        gripper=np.asarray(log["g"], dtype=np.float64),
        uncertainty=np.asarray(log["u"]),
        sim_seconds=(n_settle + n_run) * dt,
        wall_seconds=wall,
        extra={"tracker": tracker},
        controller=controller,
        stiffness=np.asarray(log["K"]).reshape(-1, 3, 3),
        damping=np.asarray(log["D"]).reshape(-1, 3, 3),
        **rec,
    )


def _has_impedance_actuators(model, robot) -> bool:
    try:
        model.actuator(f"{robot.prefix}imp_k0")
        return True
    except KeyError:
        return False


class _Recorder:
    """State, summed robot contact force and the robot's contacts at the record instants.

    Cheap per instant: copies into buffers preallocated for ``capacity`` instants (grown when
    more come) and ``mj_contactForce`` of the robot's contacts through the contact snapshot that
    the task tracker shares; the contacts' world frame, sign and per-instant sums are computed
    once, in :meth:`arrays`."""

    def __init__(
        self, model, data, prefix: str, mocap: bool = False, contacts: ContactSnapshot | None = None, capacity: int = 0
    ):
        self.model, self.data = model, data
        self.contacts = ContactSnapshot(model, data) if contacts is None else contacts
        self.mocap = mocap and model.nmocap > 0
        names = [model.body(int(b)).name for b in model.geom_bodyid]
        self.mine = np.array([n.startswith(prefix) for n in names], dtype=bool)
        self._robot_other = GeomPairs(self.mine, ~self.mine)
        self.body_names = tuple(model.body(b).name for b in range(model.nbody))
        # MjData's arrays keep their memory: views read once
        self._sources = [data.qpos, data.qvel, data.xpos, data.xquat]
        if self.mocap:
            self._sources += [data.mocap_pos, data.mocap_quat]
        capacity = max(int(capacity), 1)
        self._t = np.empty(capacity)
        self._buffers = [np.empty((capacity,) + a.shape) for a in self._sources]
        self.n = 0
        # per instant with robot contacts: its index, and its contacts' contact-frame forces (n, 3),
        # frames (n, 9), positions (n, 3), geom pairs (n, 2) and whether geom2 is the robot's (n,)
        self._c_tick, self._c_force, self._c_frame, self._c_pos, self._c_geom, self._c_robot2 = [], [], [], [], [], []

    def record(self, t: float) -> None:
        k = self.n
        if k == len(self._t):
            self._grow()
        self._t[k] = t
        for buf, src in zip(self._buffers, self._sources, strict=False):
            buf[k] = src
        self.n = k + 1
        c = self.contacts.refresh()
        if not c.ncon:
            return
        idx, robot1 = c.between(self._robot_other)
        if not len(idx):
            return
        self._c_tick.append(k)
        self._c_force.append(c.forces(idx)[:, :3])
        self._c_frame.append(c.frame[idx])
        self._c_pos.append(c.pos[idx])
        self._c_geom.append(c.geom[idx])
        self._c_robot2.append(~robot1)

    def _grow(self) -> None:
        n = len(self._t)
        self._t = np.concatenate([self._t, np.empty(n)])
        self._buffers = [np.concatenate([b, np.empty_like(b)]) for b in self._buffers]

    def arrays(self) -> dict:
        R, m = self.n, self.model
        t = self._t[:R].copy()
        state = [b[:R].copy() for b in self._buffers]
        forces = np.zeros((R, 3))
        if self._c_tick:
            counts = [len(p) for p in self._c_pos]
            tick = np.repeat(np.asarray(self._c_tick, dtype=np.int64), counts)
            frames = np.concatenate(self._c_frame).reshape(-1, 3, 3)
            # contact frame -> world: the force of geom1 on geom2; on the robot when geom2 is the robot's
            fw = np.matmul(np.concatenate(self._c_force)[:, None, :], frames)[:, 0]  # sum_j f_j frame_ji
            robot2 = np.concatenate(self._c_robot2)
            fw[~robot2] *= -1.0
            end = np.cumsum(counts)
            for k, a, b in zip(self._c_tick, (end - counts).tolist(), end.tolist(), strict=False):
                forces[k] = fw[a:b].sum(0)  # per instant: numpy's summation order, as it always was
            pos = np.concatenate(self._c_pos)
            pair = np.concatenate(self._c_geom).astype(np.int64)
            pair[robot2] = pair[robot2, ::-1]  # (robot geom, other geom)
        else:
            tick = np.zeros(0, dtype=np.int64)
            fw, pos, pair = np.zeros((0, 3)), np.zeros((0, 3)), np.zeros((0, 2), dtype=np.int64)
        moving = {}
        if self.mocap:
            moving = dict(mocap_pos=state[4], mocap_quat=quat_wxyz_to_xyzw(state[5]))
        return dict(
            **moving,
            record_t=t,
            qpos=state[0].reshape(R, m.nq),
            qvel=state[1].reshape(R, m.nv),
            force_t=t.copy(),
            forces=forces,
            contact_tick=tick,
            contact_t=t[tick],
            contact_pos=pos,
            contact_force=fw,
            contact_geom=pair,
            body_names=self.body_names,
            body_pos=state[2].reshape(R, m.nbody, 3),
            body_quat=quat_wxyz_to_xyzw(state[3].reshape(R, m.nbody, 4)),
        )


def _quat_matrix(q_xyzw) -> np.ndarray:
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q_xyzw, dtype=np.float64)[_XYZW_TO_WXYZ])
    return R.reshape(3, 3)


_XYZW_TO_WXYZ = np.array([3, 0, 1, 2])


def _video_setup(model, video, fps, size, dt):
    """(renderer, frames folder, mp4 writer, render every n steps, the guarded output) of ``--video``.

    The .mp4 (or the PNG folder) is written under a temporary name beside its target through the
    output guard and renamed by :func:`_video_close` when the replay ends: a failed or interrupted
    replay leaves no partial video.
    """
    if video is None:
        return None, None, None, 1, None
    from ptcore.sim.gl import renderer as make_renderer

    h, w = size
    renderer = make_renderer(model, h, w)
    every = max(1, int(round(1.0 / (fps * dt))))
    path = Path(video)
    guard = OutputGuard(overwrite=True)
    if path.suffix.lower() == ".mp4":
        import cv2

        out = guard.file(path, suffix=".mp4")
        tmp = out.__enter__()
        writer = cv2.VideoWriter(str(tmp), cv2.VideoWriter_fourcc(*"mp4v"), fps, (w, h))
        if not writer.isOpened():
            out.__exit__(Discard, Discard("no mp4 encoder"), None)
            renderer.close()
            raise ValueError(f"--video: cannot write {path} (no mp4 encoder); give a directory for PNG frames")
        return renderer, path, writer, every, out
    out = guard.folder(path) if not path.is_dir() or not any(path.iterdir()) else None
    frames = out.__enter__() if out is not None else path  # an existing folder with files: frames added in place
    _FRAME_TARGETS[Path(frames)] = path
    return renderer, frames, None, every, out


_FRAME_TARGETS: dict[Path, Path] = {}  # the temporary PNG folder of a --video folder -> the folder named


def _video_frame(renderer, data, frames_dir, writer, k):
    """Render frame ``k`` into the mp4 ``writer`` (``frames_dir``: then the .mp4's path) or as a PNG into ``frames_dir``."""
    cam = "camera" if _has_camera(renderer.model if hasattr(renderer, "model") else None) else -1
    renderer.update_scene(data, camera=cam)
    img = renderer.render()
    if writer is not None:
        writer.write(img[:, :, ::-1])
        if disk_full(frames_dir):  # OpenCV drops frames it cannot write with a warning each: stop at once
            raise OutputSpaceError(f"{frames_dir}: no space left on device")
    else:
        import cv2

        frame = frames_dir / f"frame_{k:05d}.png"
        if not cv2.imwrite(str(frame), img[:, :, ::-1]):  # OpenCV reports a failed write only so
            target = _FRAME_TARGETS.get(Path(frames_dir), frames_dir)
            if disk_full(frames_dir):
                raise OutputSpaceError(f"{target}: no space left on device")
            raise OSError(errno.EIO, f"cannot write frame {frame.name}", str(target))


def _has_camera(model) -> bool:
    if model is None:
        return False
    try:
        model.camera("camera")
        return True
    except KeyError:
        return False


def _video_close(renderer, writer, out=None, ok: bool = True, path=None):
    if writer is not None:
        writer.release()
    if renderer is not None:
        renderer.close()
    if out is not None:
        if ok and writer is not None and path is not None and disk_full(Path(path).parent):
            # OpenCV's VideoWriter drops frames it cannot write without a word: a full disk fails here
            full = OSError(errno.ENOSPC, "no space left on device")
            out.__exit__(OSError, full, None)  # raises the guard's one-line error, removes the temporary file
            raise full
        if ok:
            out.__exit__(None, None, None)
        else:
            out.__exit__(Discard, Discard("replay failed"), None)


def write_json(data: dict, path) -> None:
    """Write JSON atomically through the output guard (temporary file beside it, then renamed)."""
    from ptcore.io import atomic_write_text

    atomic_write_text(path, json.dumps(data, indent=2))
