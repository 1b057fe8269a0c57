"""The replay's loop: the policy at its ticks and the physics steps between them.

:class:`PolicyTicks` is the policy side (its reference position, its phase belief, the command it
holds between ticks and the per-tick log, preallocated); :func:`run_native` and
:func:`run_reference` step the model with one of the two controllers of :mod:`ptcore.sim.robot`.
:mod:`ptcore.sim.replay` explains the law and sets both up.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

import mujoco
import numpy as np

_XYZW_TO_WXYZ = np.array([3, 0, 1, 2])


def quat_matrix(q_xyzw) -> np.ndarray:
    """(3, 3) rotation matrix of a quaternion x, y, z, w."""
    R = np.empty(9)
    mujoco.mju_quat2Mat(R, np.asarray(q_xyzw, dtype=np.float64)[_XYZW_TO_WXYZ])
    return R.reshape(3, 3)


@dataclass
class LoopPlan:
    """The step counts of one replay: ``n_settle`` steps holding the start pose (``x_hold``,
    ``R_hold``, ``K0``, ``D0``), then ``n_run`` steps of the policy, ticking every ``sub`` steps,
    recording every ``rec_every`` (0: never) and rendering every ``frame_every``."""

    n_settle: int
    n_run: int
    sub: int
    rec_every: int
    frame_every: int
    x_hold: np.ndarray
    R_hold: np.ndarray
    K0: np.ndarray
    D0: np.ndarray


@dataclass
class LoopOutputs:
    """Who is called during the loop: the state ``recorder`` and the ``observer`` (at the record
    instants), the video (``renderer`` None: no video) and ``start_motion`` (after the settle: the
    scene motion stepped at every step, or None)."""

    recorder: object
    observer: Callable | None
    renderer: object
    frames_dir: object
    writer: object
    video_frame: Callable
    start_motion: Callable


class PolicyTicks:
    """The policy at its ticks, on its reference position and phase belief (see
    :mod:`ptcore.sim.replay`). ``state`` is the command held between ticks (``xd_tick``, ``v_cmd``,
    ``t_tick``, ``R_d``, ``K``, ``D``, ``kscale``, ``g``, the phase ``s``, ``x_ref``), as the
    observer receives it. The log of every tick is one tuple appended to a list (cheaper per
    tick than writing rows of preallocated arrays: ~0.3 against ~1.5 us for the nine fields),
    turned into arrays once, by :meth:`logs`."""

    def __init__(
        self,
        policy,
        robot,
        tracker,
        state: dict,
        sub: int,
        dt: float,
        reference_limit: float | None,
        observe: Callable | None = None,
    ):
        self.policy, self.robot, self.tracker, self.st = policy, robot, tracker, state
        self.sub, self.dt = sub, dt  # the phase integrates its rate over one tick of sub steps
        self.reference_limit = reference_limit
        self.observe = observe
        self.has_fingers = robot.finger_actuator is not None
        self.rows: list[tuple] = []  # (t, x, q, xd, s, g, u, K, D) per tick

    def tick(self, t: float) -> None:
        st, robot = self.st, self.robot
        if self.observe is not None:
            self.observe(t)
        x_meas = robot.tcp_position()
        x_ref = st["x_ref"]
        lim = self.reference_limit
        if lim is None or x_ref is None:
            x_ref = x_meas.copy()
        else:
            x_ref = x_ref + st["v_cmd"] * (t - st["t_tick"])
            dev = x_ref - x_meas
            n_dev = math.sqrt(float(dev @ dev))
            if n_dev > lim:
                x_ref = x_meas + dev * (lim / n_dev)
        qcur = robot.tcp_quat()
        out = self.policy.predict(x_ref, st["s"], orientation=qcur, gripper=st["g"])
        st["x_ref"] = x_ref
        st["v_cmd"] = out.velocity[0]
        st["xd_tick"] = x_ref + out.attractor_delta[0]
        st["t_tick"] = t
        if out.orientation is not None:
            st["R_d"] = quat_matrix(out.orientation[0])
        st["K"], st["D"], st["kscale"] = out.stiffness[0], out.damping[0], float(out.stiffness_scale[0])
        if out.gripper is not None:
            st["g"] = float(out.gripper[0])
        st["s"] = min(max(st["s"] + float(out.phase_rate[0]) * self.sub * self.dt, 0.0), 1.0)
        self.tracker.update(t)
        g_log = st["g"] if self.has_fingers else np.nan
        self.rows.append((t, x_meas, qcur, st["xd_tick"], st["s"], g_log, out.uncertainty[0], st["K"], st["D"]))

    def logs(self) -> dict:
        """The ticks' log, trimmed: t, positions, orientations, attractors, phases, gripper,
        uncertainty, stiffness, damping (ReplayResult's fields)."""
        cols = list(zip(*self.rows, strict=True)) if self.rows else [()] * 9
        t, x, q, xd, s, g, u, K, D = (np.asarray(c, dtype=np.float64) for c in cols)
        return dict(
            t=t,
            positions=x.reshape(-1, 3),
            orientations=q.reshape(-1, 4),
            attractors=xd.reshape(-1, 3),
            phases=s,
            gripper=g,
            uncertainty=u,
            stiffness=K.reshape(-1, 3, 3),
            damping=D.reshape(-1, 3, 3),
        )


def run_reference(model, data, robot, ctrl, ticks: PolicyTicks, plan: LoopPlan, io: LoopOutputs, dt: float):
    """The numpy controller at every step; returns the scene motion (or None)."""
    st = ticks.st
    for _ in range(plan.n_settle):
        ctrl.apply(plan.x_hold, plan.R_hold, plan.K0, plan.D0)
        mujoco.mj_step(model, data)
    motion = io.start_motion()
    sub, rec_every, frame_every = plan.sub, plan.rec_every, plan.frame_every
    for i in range(plan.n_run):
        t = i * dt
        if motion is not None:
            motion.step(t)
        if i % sub == 0:
            ticks.tick(t)
        if rec_every and i % rec_every == 0:
            io.recorder.record(t)
            if io.observer is not None:
                io.observer(t, st)
        xd = st["xd_tick"] + st["v_cmd"] * (t - st["t_tick"])
        ctrl.apply(xd, st["R_d"], st["K"], st["D"], K_rot_scale=st["kscale"])
        robot.set_gripper(st["g"])
        mujoco.mj_step(model, data)
        if io.renderer is not None and i % frame_every == 0:
            io.video_frame(io.renderer, data, io.frames_dir, io.writer, i // frame_every)
    return motion


def run_native(model, data, robot, native, ticks: PolicyTicks, plan: LoopPlan, io: LoopOutputs, dt: float):
    """MuJoCo evaluates the law inside its steps: Python runs at the ticks, the record instants
    and the video frames, and ``mj_step`` integrates the steps in between in one call; returns
    the scene motion (or None)."""
    st = ticks.st
    sub, rec_every, frame_every, n_run = plan.sub, plan.rec_every, plan.frame_every, plan.n_run
    for k in range(0, plan.n_settle, sub):
        native.set_target(plan.x_hold, plan.R_hold, plan.K0, plan.D0)
        mujoco.mj_step(model, data, min(sub, plan.n_settle - k))
    motion = io.start_motion()
    renderer, recorder, observer = io.renderer, io.recorder, io.observer
    i = 0
    while i < n_run:
        t = i * dt
        if motion is not None:
            motion.step(t)
        if i % sub == 0:
            ticks.tick(t)
            native.set_target(
                st["xd_tick"], st["R_d"], st["K"], st["D"], K_rot_scale=st["kscale"], velocity=st["v_cmd"]
            )
            robot.set_gripper(st["g"])
        if rec_every and i % rec_every == 0:
            recorder.record(t)
            if observer is not None:
                observer(t, st)
        if renderer is not None and i % frame_every == 0:
            io.video_frame(renderer, data, io.frames_dir, io.writer, i // frame_every)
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
    return motion
