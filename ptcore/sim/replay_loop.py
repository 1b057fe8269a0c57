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

from ptcore.policy.protocol import TickCommand, tick_command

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
    observer receives it. The policy is asked through its ``predict_tick`` where it has one (a
    :class:`ptcore.policy.protocol.TickCommand`, no arrays for what the tick does not read), else
    through ``predict``. The log of every tick is one tuple appended to a list (cheaper per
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
        self.command = getattr(policy, "predict_tick", None) or self._command_from_predict
        # the tcp's rows of MjData (their memory is MjData's for its lifetime) and a quaternion buffer
        self._tcp_pos = robot.data.site_xpos[robot.site_id]
        self._tcp_mat = robot.data.site_xmat[robot.site_id]
        self._quat = np.empty(4)
        self.rows: list[tuple] = []  # (t, x, q, xd, s, g, u, K, D) per tick

    def _command_from_predict(self, x, s, orientation, gripper) -> TickCommand:
        return tick_command(self.policy.predict(x, s, orientation=np.array(orientation), gripper=gripper))

    def tick(self, t: float) -> None:
        st = self.st
        if self.observe is not None:
            self.observe(t)
        # 3-vectors on Python floats (numpy costs ~1 us a call on arrays that small)
        m0, m1, m2 = x_meas = self._tcp_pos.tolist()
        lim = self.reference_limit
        if lim is None or st["x_ref"] is None:
            r0, r1, r2 = m0, m1, m2
        else:
            x0, x1, x2 = st["x_ref"].tolist()
            v0, v1, v2 = st["v_cmd"].tolist()
            dt = t - st["t_tick"]
            r0, r1, r2 = x0 + v0 * dt, x1 + v1 * dt, x2 + v2 * dt
            d0, d1, d2 = r0 - m0, r1 - m1, r2 - m2
            n_dev = math.sqrt(d0 * d0 + d1 * d1 + d2 * d2)
            if n_dev > lim:
                f = lim / n_dev
                r0, r1, r2 = m0 + d0 * f, m1 + d1 * f, m2 + d2 * f
        x_ref = np.array((r0, r1, r2))
        mujoco.mju_mat2Quat(self._quat, self._tcp_mat)
        w, qx, qy, qz = self._quat.tolist()
        qcur = [qx, qy, qz, w]  # x, y, z, w
        cmd = self.command(x_ref, st["s"], qcur, st["g"])
        st["x_ref"] = x_ref
        st["v_cmd"] = cmd.velocity
        a0, a1, a2 = cmd.attractor_delta
        st["xd_tick"] = xd = np.array((r0 + a0, r1 + a1, r2 + a2))
        st["t_tick"] = t
        q = cmd.orientation
        if q is not None:
            R = np.empty(9)
            mujoco.mju_quat2Mat(R, np.array((q[3], q[0], q[1], q[2])))
            st["R_d"] = R.reshape(3, 3)
        K, D = cmd.stiffness, cmd.damping
        st["K"], st["D"], st["kscale"] = K, D, cmd.stiffness_scale
        if cmd.gripper is not None:
            st["g"] = cmd.gripper
        st["s"] = s = min(max(st["s"] + cmd.phase_rate * self.sub * self.dt, 0.0), 1.0)
        self.tracker.update(t)
        g_log = st["g"] if self.has_fingers else np.nan
        self.rows.append((t, x_meas, qcur, xd, s, g_log, cmd.uncertainty, K, D))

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
