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

import functools
import inspect
import os
import time

import mujoco
import numpy as np
from scipy.interpolate import RegularGridInterpolator

from ptcore._threads import single_threaded
from ptcore.sim.contacts import ContactSnapshot
from ptcore.sim.metrics import TOOLS, TRACKERS  # noqa: F401  (the task tables as views of the units, kept for callers)
from ptcore.sim.moving import DEFAULT_CAMERA_RATE, KeypointCamera, SceneMotion, apply_scene_motion, check_scene_motion
from ptcore.sim.panda import WIPER_PAD_RADIUS
from ptcore.sim.recorder import StateRecorder
from ptcore.sim.replay_loop import LoopOutputs, LoopPlan, PolicyTicks, run_native, run_reference
from ptcore.sim.replay_result import ReplayResult, write_json
from ptcore.sim.robot import CartesianImpedanceController, NativeImpedanceController, Robot, attach_robot
from ptcore.sim.scenes import build_scene, resolve_scene_params, surface_grid
from ptcore.sim.task import sim_task
from ptcore.sim.video import video_close, video_frame, video_setup

__all__ = [
    "CONTROLLERS",
    "REPLAY_SURFACE_RESOLUTION",
    "REPLAY_SURFACE_TOLERANCE",
    "ReplayResult",
    "replay",
    "replay_surface_resolution",
    "surface_grid_error",
    "task_model",
    "write_json",
]

_Recorder = StateRecorder  # the recorder a replay builds (looked up here at each replay)

# A cleaning surface's height field in a replay. MuJoCo collides the pad with two prisms per grid
# cell under it (288 at the sample scenes' 5 mm: most of a step's time), so the replay takes the
# coarsest grid whose surface stays within REPLAY_SURFACE_TOLERANCE of the scene's own grid, with at
# least three cells across the pad's diameter so that its contacts spread over its face: a flat,
# tilted or gently curved surface gets 20 mm for the 6 cm pad, the sample scenes' bumps (2 cm high,
# sigma 2.5 cm) about 10 mm. ``surface_resolution`` of task_model overrides it.
REPLAY_SURFACE_TOLERANCE = 5e-4  # m
REPLAY_SURFACE_RESOLUTION = "auto"


def surface_grid_error(surface: dict, spacing: float) -> float:
    """Max |bilinear interpolation of a ``spacing``-m grid of the cleaning ``surface`` - the
    surface| (m) over the scene's own grid (resolved scene parameters)."""
    U, V, H = surface_grid(surface)
    Uc, Vc, Hc = surface_grid({**surface, "resolution": spacing})
    coarse = RegularGridInterpolator((Vc[:, 0], Uc[0]), Hc)
    return float(np.abs(coarse(np.column_stack([V.ravel(), U.ravel()])) - H.ravel()).max())


def replay_surface_resolution(
    surface: dict, pad_radius: float = WIPER_PAD_RADIUS, tolerance: float = REPLAY_SURFACE_TOLERANCE
) -> float:
    """Grid spacing (m) of a cleaning ``surface`` (resolved scene parameters) in a replay: the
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
    """Run ``policy`` (a fitted :class:`ptcore.policy.ReplayPolicy`, e.g. a GPPolicy) in the task scene.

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
    _check_options(task, reference_limit, controller, scene_motion, policy_rate, camera_rate)
    observes = callable(getattr(policy, "observe", None))
    if camera_rate is None and observes:
        camera_rate = DEFAULT_CAMERA_RATE
    if model_data is None:
        model_data = task_model(task, scene_params, spec, scene_motion=scene_motion or None)
    model, data, robot = model_data
    dt = model.opt.timestep
    if record_rate is not None and not (np.isfinite(record_rate) and 0 < record_rate <= 1.0 / dt):
        raise ValueError(f"record_rate: must be in (0, {1.0 / dt:g}] Hz or None, got {record_rate!r}")
    if observer is not None and record_rate is None:
        raise ValueError("observer: needs a record_rate (it is called at the record instants)")
    if controller == "native" or _has_impedance_actuators(model, robot):
        # inert until enabled below (the reference then runs as on a model without them); a model
        # without the actuators is refused here for the native controller, before any work
        NativeImpedanceController(robot).disable()
    start_error, g0 = _start_pose(policy, model, data, robot, seed, start_noise, start_position, start_orientation)
    ctrl, native = _controllers(controller, model, data, robot)
    contacts = ContactSnapshot(model, data)  # one read of the contacts per instant, for the tracker and the recorder
    tracker = _tracker(task, model, data, robot, contacts, metrics_options)
    camera = None
    if camera_rate is not None:
        camera = KeypointCamera(
            task, model, data, robot.prefix, noise=keypoint_noise, seed=seed, options=keypoint_options
        )
    plan = _plan(policy, robot, dt, policy_rate, duration, settle, record_rate, video_fps)
    n_records = _n_records(plan)
    recorder = _Recorder(model, data, robot.prefix, mocap=bool(scene_motion), contacts=contacts, capacity=n_records)
    renderer, frames_dir, writer, _, video_out = video_setup(model, video, video_fps, video_size, dt)
    state = dict(
        s=0.0, g=g0, xd_tick=plan.x_hold, v_cmd=np.zeros(3), R_d=plan.R_hold, K=plan.K0, D=plan.D0, kscale=1.0,
        t_tick=0.0, x_ref=None,
    )  # fmt: skip
    stream = _KeypointStream(policy, camera, camera_rate, observes)
    ticks = PolicyTicks(
        policy, robot, tracker, state, plan.sub, dt, reference_limit,
        observe=stream.observe if (camera is not None or observes) else None,
    )  # fmt: skip
    start_motion = functools.partial(_scene_motion, scene_motion, model, data, robot.prefix)
    io = LoopOutputs(recorder, observer, renderer, frames_dir, writer, video_frame, start_motion)
    wall0 = time.perf_counter()
    motion = _run(model, data, robot, ctrl, native, ticks, plan, io, video_out, video)
    wall = time.perf_counter() - wall0
    metrics = _metrics(tracker, policy, motion, observes, start_error)
    return ReplayResult(
        task=task,
        success=bool(metrics["success"]),
        metrics=metrics,
        **ticks.logs(),
        sim_seconds=(plan.n_settle + plan.n_run) * dt,
        wall_seconds=wall,
        extra={"tracker": tracker},
        controller=controller,
        **recorder.arrays(),
        **stream.arrays(),
    )


def _scene_motion(scene_motion, model, data, prefix):
    """The scene motion stepped from the end of the settle on (None for a still scene)."""
    return SceneMotion(scene_motion, model, data, prefix) if scene_motion else None


def _controllers(controller, model, data, robot):
    """(the numpy reference controller, the native one enabled or None): the reference is built
    in both cases, for its null-space posture."""
    ctrl = CartesianImpedanceController(robot)
    native = NativeImpedanceController(robot, q_null=ctrl.q_null) if controller == "native" else None
    if native is not None:
        native.enable()
        mujoco.mj_forward(model, data)
    return ctrl, native


def _tracker(task, model, data, robot, contacts, metrics_options):
    """The task's metric tracker, sharing the replay's contact snapshot where it takes one."""
    tracker_cls = sim_task(task).metrics
    tracker_options = dict(metrics_options or {})
    if "contacts" in inspect.signature(tracker_cls).parameters:  # a registered tracker may predate the snapshot
        tracker_options["contacts"] = contacts
    return tracker_cls(model, data, robot, **tracker_options)


def _run(model, data, robot, ctrl, native, ticks, plan, io, video_out, video):
    """The loop with the controller chosen, then the model made inert again and the video kept
    (or discarded when the loop failed); returns the scene motion (or None)."""
    dt = model.opt.timestep
    video_ok = False
    try:
        with single_threaded():  # one BLAS-thread limit for the loop (the policy's own guard is then free)
            if native is None:
                motion = run_reference(model, data, robot, ctrl, ticks, plan, io, dt)
            else:
                motion = run_native(model, data, robot, native, ticks, plan, io, dt)
        video_ok = True
    finally:
        if native is not None:
            native.disable()
        video_close(io.renderer, io.writer, video_out, video_ok, video)
    return motion


def _check_options(task, reference_limit, controller, scene_motion, policy_rate, camera_rate) -> None:
    """One-line errors for the replay's options that need no model, before any work."""
    sim_task(task)  # an unknown task: a one-line error naming the registered ones
    if reference_limit is not None and not (np.isfinite(reference_limit) and reference_limit > 0):
        raise ValueError(f"reference_limit: must be a positive number of metres or None, got {reference_limit!r}")
    if controller not in CONTROLLERS:
        raise ValueError(f"controller: {controller!r} is not one of {CONTROLLERS}")
    if scene_motion:
        check_scene_motion(scene_motion)
    if camera_rate is not None and not (np.isfinite(camera_rate) and 0 < camera_rate <= policy_rate):
        raise ValueError(
            f"camera_rate: must be in (0, {policy_rate:g}] Hz (the policy rate) or None, got {camera_rate!r}"
        )


def _start_pose(policy, model, data, robot, seed, start_noise, start_position, start_orientation):
    """Put the arm (by IK) at the start pose, perturbed by ``start_noise`` (seeded), fingers at the
    start opening; returns (distance of the tcp from the start position, start opening)."""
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
    return start_error, g0


def _plan(policy, robot, dt, policy_rate, duration, settle, record_rate, video_fps) -> LoopPlan:
    """The step counts of the replay and the pose held during the settle."""
    x_hold = robot.tcp_position()
    hold = policy.predict(x_hold, 0.0)
    T = (1.3 * policy.duration_ + 1.0) if duration is None else float(duration)
    return LoopPlan(
        n_settle=int(round(settle / dt)),
        n_run=int(round(T / dt)),
        sub=max(1, int(round(1.0 / (policy_rate * dt)))),
        rec_every=max(1, int(round(1.0 / (record_rate * dt)))) if record_rate is not None else 0,
        frame_every=max(1, int(round(1.0 / (video_fps * dt)))),
        x_hold=x_hold,
        R_hold=robot.tcp_matrix(),
        K0=hold.stiffness[0],
        D0=hold.damping[0],
    )


def _n_records(plan: LoopPlan) -> int:
    return -(-plan.n_run // plan.rec_every) if plan.rec_every else 0  # the instants i % rec_every == 0


class _KeypointStream:
    """The keypoint camera's frames at the policy ticks and the policy's ``observe`` (module docstring)."""

    def __init__(self, policy, camera, camera_rate, observes: bool):
        self.policy, self.camera, self.camera_rate, self.observes = policy, camera, camera_rate, observes
        self.t, self.kp, self.ids, self.updates = [], [], None, []
        self.next, self.n_updates = 0, 0

    def observe(self, t: float) -> None:
        # the camera frame due at this tick, if any, then the policy's observe
        kp = None
        if self.camera is not None and t >= self.next / self.camera_rate - 1e-9:
            kp = self.camera.observe(t)
            self.next = int(np.floor(t * self.camera_rate + 1e-9)) + 1
            if self.ids is None:
                self.ids = tuple(kp.ids)
            self.t.append(t)
            self.kp.append(kp.points.copy())
        if self.observes:
            self.policy.observe(t, kp) if kp is not None else self.policy.observe(t)
            n = len(getattr(self.policy, "updates_", ()) or ())
            if n > self.n_updates:
                self.n_updates = n
                self.updates.append(t)

    def arrays(self) -> dict:
        if not self.t:
            return {}
        return dict(
            keypoint_t=np.asarray(self.t, float),
            keypoints=np.asarray(self.kp, float),
            keypoint_ids=self.ids,
            map_update_t=np.asarray(self.updates, float),
        )


def _metrics(tracker, policy, motion, observes: bool, start_error: float) -> dict:
    metrics = tracker.result()
    metrics["start_error"] = start_error
    if motion is not None:
        for name, held in motion.held_t_.items():
            metrics[f"motion_{name}_held_t"] = held
    if observes:
        metrics["map_updates"] = len(getattr(policy, "updates_", ()) or ())
        if hasattr(policy, "n_rejected_"):
            metrics["map_updates_rejected"] = int(policy.n_rejected_)
    return metrics


def _has_impedance_actuators(model, robot) -> bool:
    try:
        model.actuator(f"{robot.prefix}imp_k0")
        return True
    except KeyError:
        return False
