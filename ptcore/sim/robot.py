"""The simulated arm in a scene: attaching it to a task scene, state access, IK and the 1 kHz
Cartesian impedance controller.

Controller (the one of the paper's footnote, franka_human_friendly_controllers, in simulation):

    tau = J_p^T (K (x_d - x) - D xdot) + J_r^T (K_r e_r - D_r omega)
          + qfrc_bias (gravity + Coriolis compensation) + N (K_n (q_n - q) - D_n qdot)

with e_r the rotation vector of R_d R^T, N = I - J^T pinv(J^T) the null-space projector and
q_n the posture the null space pulls to. Torques are clipped to the Panda's limits.

Two implementations of that law:

- :class:`CartesianImpedanceController` (the reference): numpy at every 1 ms step, from the state
  MuJoCo left after the previous step;
- :class:`NativeImpedanceController`: MuJoCo evaluates the law itself inside every step, from
  actuators that the policy tick (100 Hz) configures, so that ``mj_step(model, data, nstep)`` runs
  the 10 steps between ticks without Python. The Cartesian spring and damper are site-transmission
  actuators on the tcp with a reference site at the attractor (a mocap body) in the eigenframes of
  K and D: their moment arm is the tcp Jacobian at the current step, so J_p^T (K (x_d - x) - D xdot)
  and J_r^T (K_r e_r - D_r omega) are exact at 1 kHz; the attractor's motion between ticks
  (x_d + v t) is the actuators' integrator state. Gravity is MuJoCo's ``gravcomp`` (exact at every
  step) and the joints clamp the summed torque to the limits like the reference. Frozen between
  ticks (state at the tick): the null-space projector N (the fixed tendons ``null0/1`` carry its
  two leading eigenvectors; the others are ~1e-6) and the Coriolis/centrifugal part of qfrc_bias
  with the gravity of the tool's moving parts. The damping terms are integrated implicitly by
  implicitfast (they are actuator velocity gains), and the law sees the state of the current step,
  not the previous one's. Requires a model from ``attach_robot(..., impedance_actuators=True)``.
"""

from __future__ import annotations

import math

import mujoco
import numpy as np
from scipy.linalg.lapack import dgesdd as _gesdd

from ptcore.sim import panda as _panda

_WXYZ_TO_XYZW = np.array([1, 2, 3, 0])


def quat_xyzw_to_wxyz(q):
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 3:], q[..., :3]], axis=-1)


def quat_wxyz_to_xyzw(q):
    q = np.asarray(q, dtype=np.float64)
    return np.concatenate([q[..., 1:], q[..., :1]], axis=-1)


def attach_robot(
    scene: mujoco.MjSpec,
    tool: str = "gripper",
    base_pos=(0.0, 0.0, 0.0),
    base_quat_wxyz=(1.0, 0.0, 0.0, 0.0),
    prefix: str = "panda/",
    impedance_actuators: bool = False,
    **tool_options,
) -> mujoco.MjSpec:
    """Attach a Panda (see :func:`ptcore.sim.panda.build_panda`) to ``scene`` at ``base_pos``.

    The scene's base frame is the robot base (``panda_link0``), as in the sample data; the
    timestep is set to 1 ms and the integrator to implicitfast. ``impedance_actuators`` adds what
    :class:`NativeImpedanceController` drives (inert until it is enabled: a model with them runs
    :class:`CartesianImpedanceController` exactly as one without). Returns the same spec."""
    robot = _panda.build_panda(tool=tool, prefix="", gravity_compensation=impedance_actuators, **tool_options)
    # same options in both specs, so that attaching reports no conflict
    scene.option.timestep = robot.option.timestep
    scene.option.integrator = robot.option.integrator
    frame = scene.worldbody.add_frame()
    frame.pos = np.asarray(base_pos, dtype=np.float64)
    frame.quat = np.asarray(base_quat_wxyz, dtype=np.float64)
    scene.attach(robot, prefix=prefix, frame=frame)
    if impedance_actuators:
        _add_impedance_actuators(scene, prefix)
    return scene


NULL_RANK = 2  # null-space eigenvectors carried by tendons (a 6-D task on 7 joints leaves one ~1)


def _add_impedance_actuators(scene: mujoco.MjSpec, prefix: str) -> None:
    """The mocap attractor with its three frames, the 9 site actuators on the tcp and the null-space
    tendons with their actuators; all gains zero (no force) until a controller sets them."""
    att = scene.worldbody.add_body()
    att.name = f"{prefix}attractor"
    att.mocap = True
    for frame in ("stiffness", "damping", "orientation"):
        site = att.add_site()
        site.name = f"{prefix}attractor_{frame}"
        site.group = 5
    for kind, frame, dyn in (("k", "stiffness", True), ("d", "damping", False), ("r", "orientation", False)):
        for i in range(3):
            a = scene.add_actuator()
            a.name = f"{prefix}imp_{kind}{i}"
            a.trntype = mujoco.mjtTrn.mjTRN_SITE
            a.target = f"{prefix}tcp"
            a.refsite = f"{prefix}attractor_{frame}"
            gear = np.zeros(6)
            gear[i if kind != "r" else 3 + i] = 1.0
            a.gear = gear
            a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
            a.gainprm = np.zeros(10)
            a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
            a.biasprm = np.zeros(10)
            a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE
            if dyn:
                # act integrates ctrl = u_i . v: the attractor's displacement since the tick
                a.dyntype = mujoco.mjtDyn.mjDYN_INTEGRATOR
                a.actlimited = mujoco.mjtLimited.mjLIMITED_FALSE
    for k in range(NULL_RANK):
        t = scene.add_tendon()
        t.name = f"{prefix}null{k}"
        for j in range(1, 8):
            t.wrap_joint(f"{prefix}joint{j}", 1.0)  # coefficients are set per tick
        a = scene.add_actuator()
        a.name = f"{prefix}imp_n{k}"
        a.trntype = mujoco.mjtTrn.mjTRN_TENDON
        a.target = t.name
        a.gaintype = mujoco.mjtGain.mjGAIN_FIXED
        a.gainprm = np.zeros(10)
        a.biastype = mujoco.mjtBias.mjBIAS_AFFINE
        a.biasprm = np.zeros(10)
        a.ctrllimited = mujoco.mjtLimited.mjLIMITED_FALSE


def _as_slice(ids: np.ndarray):
    """``ids`` as a slice when they are consecutive and ascending (cheaper indexing), else as they are."""
    ids = np.asarray(ids)
    if len(ids) and np.all(np.diff(ids) == 1):
        return slice(int(ids[0]), int(ids[-1]) + 1)
    return ids


def _sym_eig3(M, w: np.ndarray, vec: np.ndarray, quat: np.ndarray) -> None:
    """Symmetric 3 x 3 ``M`` = V diag(w) V^T into ``w`` (3,), ``vec`` (9,) V row-major (a rotation:
    eigenvectors by column) and ``quat`` (4,) its quaternion w, x, y, z (MuJoCo's mju_eig3)."""
    mujoco.mju_eig3(w, vec, quat, np.asarray(M, dtype=np.float64).reshape(9))


def _rotvec_from_matrix(R: np.ndarray) -> np.ndarray:
    q = np.empty(4)
    mujoco.mju_mat2Quat(q, R.reshape(9))
    v = np.empty(3)
    mujoco.mju_quat2Vel(v, q, 1.0)
    return v


class Robot:
    """Handles to one attached arm in a compiled model: joints, dofs, actuators, the tcp site."""

    def __init__(self, model: mujoco.MjModel, data: mujoco.MjData, prefix: str = "panda/"):
        self.model, self.data, self.prefix = model, data, prefix
        try:
            self.joint_ids = np.array([model.joint(f"{prefix}joint{i}").id for i in range(1, 8)])
            self.actuator_ids = np.array([model.actuator(f"{prefix}tau{i}").id for i in range(1, 8)])
            self.site_id = model.site(f"{prefix}tcp").id
        except KeyError as exc:
            raise ValueError(f"model has no Panda with prefix {prefix!r} ({exc})") from exc
        self.qpos_adr = model.jnt_qposadr[self.joint_ids]
        self.dof_adr = model.jnt_dofadr[self.joint_ids]
        # the arm's dofs are consecutive in any tree MuJoCo builds from attach_robot: slices are cheaper
        if np.all(np.diff(self.qpos_adr) == 1):
            self.qpos_adr = slice(int(self.qpos_adr[0]), int(self.qpos_adr[0]) + 7)
        if np.all(np.diff(self.dof_adr) == 1):
            self.dof_adr = slice(int(self.dof_adr[0]), int(self.dof_adr[0]) + 7)
        self.finger_actuator = (
            model.actuator(f"{prefix}fingers").id if _has(model.actuator, f"{prefix}fingers") else None
        )
        self.torque_limits = np.array(_panda.TORQUE_LIMITS)
        self._jacp = np.zeros((3, model.nv))
        self._jacr = np.zeros((3, model.nv))

    @property
    def q(self) -> np.ndarray:
        return self.data.qpos[self.qpos_adr].copy()

    @property
    def qd(self) -> np.ndarray:
        return self.data.qvel[self.dof_adr].copy()

    def set_q(self, q) -> None:
        self.data.qpos[self.qpos_adr] = q
        self.data.qvel[self.dof_adr] = 0.0
        mujoco.mj_forward(self.model, self.data)

    def tcp_position(self) -> np.ndarray:
        return self.data.site_xpos[self.site_id].copy()

    def tcp_matrix(self) -> np.ndarray:
        return self.data.site_xmat[self.site_id].reshape(3, 3).copy()

    def tcp_quat(self) -> np.ndarray:
        """xyzw."""
        q = np.empty(4)
        mujoco.mju_mat2Quat(q, self.data.site_xmat[self.site_id])
        return q[_WXYZ_TO_XYZW]

    def jacobian(self) -> tuple[np.ndarray, np.ndarray]:
        """(3, 7) translational and (3, 7) rotational Jacobians of the tcp site."""
        mujoco.mj_jacSite(self.model, self.data, self._jacp, self._jacr, self.site_id)
        return self._jacp[:, self.dof_adr], self._jacr[:, self.dof_adr]

    def tcp_velocity(self) -> tuple[np.ndarray, np.ndarray]:
        Jp, Jr = self.jacobian()
        qd = self.qd
        return Jp @ qd, Jr @ qd

    def set_gripper(self, opening: float) -> None:
        if self.finger_actuator is not None:
            self.data.ctrl[self.finger_actuator] = min(max(float(opening), 0.0), 0.08)

    def gripper_opening(self) -> float | None:
        if self.finger_actuator is None:
            return None
        j = self.model.joint(f"{self.prefix}finger_left")
        return 2.0 * float(self.data.qpos[j.qposadr[0]])

    def solve_ik(
        self, position, quat_xyzw=None, q0=None, iters: int = 300, tol: float = 1e-5, restarts: int = 12
    ) -> np.ndarray:
        """Damped least squares IK for the tcp pose; sets and returns q (7,).

        Starts from ``q0`` (default: the ready pose), then from deterministic variations of it
        (wrist turned, base turned, seeded random postures). Raises ValueError when no start reaches
        the pose within 1 mm / 1 degree."""
        base = np.array(_panda.HOME if q0 is None else q0, dtype=np.float64)
        lo = np.array([r[0] for r in _panda.JOINT_LIMITS])
        hi = np.array([r[1] for r in _panda.JOINT_LIMITS])
        starts = [base]
        for dq7 in (np.pi / 2, -np.pi / 2):
            starts.append(base + np.array([0, 0, 0, 0, 0, 0, dq7]))
        yaw = np.arctan2(position[1], position[0])
        starts.append(base + np.array([yaw, 0, 0, 0, 0, 0, 0]))
        rng = np.random.default_rng(0)
        starts += [rng.uniform(lo + 0.2, hi - 0.2) for _ in range(restarts)]
        best = (np.inf, None, "")
        for q in starts:
            q, pe, re = self._ik_from(np.clip(q, lo + 1e-3, hi - 1e-3), position, quat_xyzw, lo, hi, iters, tol)
            if pe <= 1e-3 and re <= np.radians(1.0):
                self.set_q(q)
                return q
            score = pe + 0.1 * re
            if score < best[0]:
                best = (score, q, f"position error {pe * 1000:.1f} mm, rotation error {np.degrees(re):.1f} deg")
        self.set_q(best[1])
        raise ValueError(f"IK: pose not reachable (best: {best[2]})")

    def _ik_from(self, q, position, quat_xyzw, lo, hi, iters, tol):
        target_R = None
        if quat_xyzw is not None:
            target_R = np.empty(9)
            mujoco.mju_quat2Mat(
                target_R, quat_xyzw_to_wxyz(np.asarray(quat_xyzw, dtype=np.float64) / np.linalg.norm(quat_xyzw))
            )
            target_R = target_R.reshape(3, 3)
        home = np.array(_panda.HOME)
        position = np.asarray(position, dtype=np.float64)
        for _ in range(iters):
            self.set_q(q)
            e = position - self.tcp_position()
            Jp, Jr = self.jacobian()
            if target_R is not None:
                err = np.concatenate([e, _rotvec_from_matrix(target_R @ self.tcp_matrix().T)])
                J = np.vstack([Jp, Jr])
            else:
                err, J = e, Jp
            if np.linalg.norm(err) < tol:
                break
            dq = J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(len(err)), err)
            # a little pull to the ready posture in the null space keeps the solution natural
            N = np.eye(7) - np.linalg.pinv(J) @ J
            dq += N @ (0.05 * (home - q))
            q = np.clip(q + np.clip(dq, -0.2, 0.2), lo + 1e-3, hi - 1e-3)
        self.set_q(q)
        pe = float(np.linalg.norm(position - self.tcp_position()))
        re = float(np.linalg.norm(_rotvec_from_matrix(target_R @ self.tcp_matrix().T))) if target_R is not None else 0.0
        return q, pe, re


def _has(view, name: str) -> bool:
    try:
        view(name)
        return True
    except KeyError:
        return False


class CartesianImpedanceController:
    """tau for :class:`Robot` at the current state towards (x_d, R_d) with stiffness K, damping D.

    K_rot, D_rot: rotational stiffness (Nm/rad) and damping; K_null, D_null: null-space posture
    gains towards ``q_null`` (default: the posture at construction)."""

    def __init__(
        self,
        robot: Robot,
        K_rot: float = 40.0,
        D_rot: float | None = None,
        K_null: float = 5.0,
        D_null: float | None = None,
        q_null=None,
    ):
        self.robot = robot
        self.K_rot = K_rot
        self.D_rot = 2.0 * np.sqrt(K_rot * 0.1) if D_rot is None else D_rot
        self.K_null = K_null
        self.D_null = 2.0 * np.sqrt(K_null * 0.1) if D_null is None else D_null
        self.q_null = robot.q if q_null is None else np.asarray(q_null, dtype=np.float64)
        self._eye7, self._eye6 = np.eye(7), np.eye(6)

    def torque(self, x_d, R_d, K, D, K_rot_scale: float = 1.0) -> np.ndarray:
        r = self.robot
        Jp, Jr = r.jacobian()
        data = r.data
        qd = data.qvel[r.dof_adr]
        x = data.site_xpos[r.site_id]
        F = K @ (x_d - x) - D @ (Jp @ qd)
        tau = Jp.T @ F
        if R_d is not None:
            R = data.site_xmat[r.site_id].reshape(3, 3)
            e_r = _rotvec_from_matrix(R_d @ R.T)
            tau += Jr.T @ ((self.K_rot * K_rot_scale) * e_r - (self.D_rot * np.sqrt(K_rot_scale)) * (Jr @ qd))
        J = np.vstack([Jp, Jr])
        # null-space projector I - J^T (J J^T)^-1 J (the damping keeps it defined at singularities)
        N = self._eye7 - J.T @ np.linalg.solve(J @ J.T + 1e-6 * self._eye6, J)
        tau += N @ (self.K_null * (self.q_null - data.qpos[r.qpos_adr]) - self.D_null * qd)
        tau += data.qfrc_bias[r.dof_adr]
        return np.minimum(np.maximum(tau, -r.torque_limits), r.torque_limits)

    def apply(self, x_d, R_d, K, D, K_rot_scale: float = 1.0) -> np.ndarray:
        tau = self.torque(x_d, R_d, K, D, K_rot_scale)
        self.robot.data.ctrl[self.robot.actuator_ids] = tau
        return tau


class NativeImpedanceController:
    """The law of :class:`CartesianImpedanceController`, evaluated by MuJoCo inside every step.

    ``set_target(x_d, R_d, K, D, K_rot_scale, velocity)`` at a policy tick configures the
    actuators of ``attach_robot(..., impedance_actuators=True)`` for the steps up to the next one
    (the attractor moves on with ``velocity``); the module docstring lists what is held between
    ticks. ``enable()`` turns on the gravity compensation it relies on, ``disable()`` makes the model
    inert again (for :class:`CartesianImpedanceController`). Same gains as the reference."""

    def __init__(
        self,
        robot: Robot,
        K_rot: float = 40.0,
        D_rot: float | None = None,
        K_null: float = 5.0,
        D_null: float | None = None,
        q_null=None,
    ):
        self.robot = robot
        m, p = robot.model, robot.prefix
        self.K_rot = K_rot
        self.D_rot = 2.0 * np.sqrt(K_rot * 0.1) if D_rot is None else D_rot
        self.K_null = K_null
        self.D_null = 2.0 * np.sqrt(K_null * 0.1) if D_null is None else D_null
        self.q_null = robot.q if q_null is None else np.asarray(q_null, dtype=np.float64)
        try:
            self.k_ids = np.array([m.actuator(f"{p}imp_k{i}").id for i in range(3)])
            self.d_ids = np.array([m.actuator(f"{p}imp_d{i}").id for i in range(3)])
            self.r_ids = np.array([m.actuator(f"{p}imp_r{i}").id for i in range(3)])
            self.n_ids = np.array([m.actuator(f"{p}imp_n{k}").id for k in range(NULL_RANK)])
            self.mocap = int(m.body_mocapid[m.body(f"{p}attractor").id])
            self.sites = np.array([m.site(f"{p}attractor_{f}").id for f in ("stiffness", "damping", "orientation")])
            tendons = [m.tendon(f"{p}null{k}").id for k in range(NULL_RANK)]
        except KeyError as exc:
            raise ValueError(
                f"model has no impedance actuators for {p!r} ({exc}); build it with "
                "attach_robot(..., impedance_actuators=True) or ptcore.sim.replay.task_model"
            ) from exc
        if m.ngravcomp == 0:
            raise ValueError(
                "model: the arm has no gravcomp bodies; build it with attach_robot(..., impedance_actuators=True)"
            )
        # the compiler marks the sites as coinciding with the body (identity pose at compile time),
        # which would make kinematics skip their quaternions: set per tick here
        m.site_sameframe[self.sites] = 0
        self.k_act = m.actuator_actadr[self.k_ids]
        self.wrap = np.array([m.tendon_adr[t] for t in tendons])
        self.arm_bodies = np.array([m.body(f"{p}{n}").id for n in [f"link{i}" for i in range(1, 8)] + ["flange"]])
        self.all_ids = np.concatenate([self.k_ids, self.d_ids, self.r_ids, self.n_ids])
        # per-tick writes through slices where the ids are consecutive (as attach_robot builds them)
        self._k, self._all, self._sites = _as_slice(self.k_ids), _as_slice(self.all_ids), _as_slice(self.sites)
        self._k_act, self._tau = _as_slice(self.k_act), _as_slice(robot.actuator_ids)
        self._vecs, self._quats, self._w = np.zeros((2, 9)), np.zeros((3, 4)), np.zeros((2, 3))
        self._frame_K = self._vecs[0].reshape(3, 3)  # a view: the stiffness's eigenvectors, by column
        self._sqrt_lam = np.ones((NULL_RANK, 1))
        self._wrap_starts = tuple(self.wrap[:NULL_RANK].tolist())
        a0 = self._wrap_starts[0]
        consecutive = self._wrap_starts == tuple(range(a0, a0 + 7 * NULL_RANK, 7))
        # the coefficient rows as a view of the model's wrap_prm (or a buffer copied into it)
        self._wrap_rows = m.wrap_prm[a0 : a0 + 7 * NULL_RANK].reshape(NULL_RANK, 7) if consecutive else None
        self._coef = self._wrap_rows if consecutive else np.empty((NULL_RANK, 7))
        self._bias = np.zeros((len(self.all_ids), 3))
        self._bias[9:, 1:] = -self.K_null, -self.D_null
        # views bound once (each index of an array builds a new view object)
        self._w_K, self._w_D, self._vec_K, self._vec_D = self._w[0], self._w[1], self._vecs[0], self._vecs[1]
        self._quat_K, self._quat_D, self._quat_R = self._quats[0], self._quats[1], self._quats[2]
        self._bias_k, self._bias_d = self._bias[0:3, 1], self._bias[3:6, 2]
        self._bias_r, self._bias_n = self._bias[6:9, 1:], self._bias[9:, 0]
        self._gains = (None, None)  # the bytes of the last K and D decomposed
        self._rot_gains = (None, None)  # the last rotational stiffness and damping written
        self._jac = np.zeros((6, m.nv))
        self._jacp, self._jacr = self._jac[:3], self._jac[3:]
        dof = robot.dof_adr
        self._jac_arm = self._jac[:, dof] if isinstance(dof, slice) else None  # a view where it can be
        # the bindings build a new array view at every attribute access: keep them
        d = robot.data
        self._biasprm, self._gainprm, self._site_quat, self._wrap_prm = (
            m.actuator_biasprm,
            m.actuator_gainprm,
            m.site_quat,
            m.wrap_prm,
        )
        self._act, self._ctrl, self._mocap_pos = d.act, d.ctrl, d.mocap_pos
        self._qfrc_bias, self._qfrc_gravcomp = d.qfrc_bias, d.qfrc_gravcomp
        dof = robot.dof_adr
        if isinstance(dof, slice) and isinstance(self._tau, slice):
            self._coriolis = (d.qfrc_bias[dof], d.qfrc_gravcomp[dof], d.ctrl[self._tau])
        else:
            self._coriolis = None

    def enable(self) -> None:
        """Gravity compensation on (call mj_forward before the first set_target)."""
        self.robot.model.body_gravcomp[self.arm_bodies] = 1.0
        self.robot.data.mocap_quat[self.mocap] = (1.0, 0.0, 0.0, 0.0)

    def disable(self) -> None:
        """Back to an inert model: no gravcomp, no actuator force from the impedance actuators."""
        m, d = self.robot.model, self.robot.data
        m.body_gravcomp[self.arm_bodies] = 0.0
        m.actuator_gainprm[self.all_ids] = 0.0
        m.actuator_biasprm[self.all_ids] = 0.0
        d.ctrl[self.all_ids] = 0.0
        d.act[self.k_act] = 0.0
        self._gains = self._rot_gains = (None, None)  # the next set_target writes every gain again

    def set_target(self, x_d, R_d, K, D, K_rot_scale: float = 1.0, velocity=None) -> None:
        """Configure the steps up to the next tick: attractor ``x_d`` (3,) moving on with
        ``velocity`` (3,) m/s, orientation ``R_d`` (3, 3) (None: no rotational spring), stiffness
        ``K`` and damping ``D`` (3, 3), rotational gains scaled like the reference's."""
        r = self.robot
        m, d = r.model, r.data
        # MuJoCo's 3 x 3 symmetric eigensolver: K = V diag(w) V^T with V a rotation, and its
        # quaternion for the site frame at once (half the cost of LAPACK's dsyevd through scipy plus
        # the handedness fix and mat2Quat; numpy's eigh costs ~10x more)
        # a gain equal to the last tick's to the bit has the same decomposition (held gains are the rule)
        gains = (K.tobytes(), D.tobytes()) if type(K) is np.ndarray and type(D) is np.ndarray else (None, None)
        if gains[0] is None or gains != self._gains:
            _sym_eig3(K, self._w_K, self._vec_K, self._quat_K)
            _sym_eig3(D, self._w_D, self._vec_D, self._quat_D)
            self._gains = gains
            # force = gain act + b0 + b1 length + b2 velocity, per actuator (rows k0-2 d0-2 r0-2
            # n0-1): the translational rows' gains and springs change with K and D only
            np.negative(self._w_K, out=self._bias_k)
            np.negative(self._w_D, out=self._bias_d)
            self._gainprm[self._k, 0] = self._w_K
        self._mocap_pos[self.mocap] = x_d
        quats = self._quats
        if R_d is None:
            quats[2] = (1.0, 0.0, 0.0, 0.0)
        else:
            mujoco.mju_mat2Quat(self._quat_R, np.asarray(R_d, dtype=np.float64).reshape(9))
        self._site_quat[self._sites] = quats
        # math.sqrt rounds as np.sqrt (IEEE) at a tenth of its cost on a float
        k_rot, d_rot = (
            (self.K_rot * K_rot_scale, self.D_rot * math.sqrt(K_rot_scale)) if R_d is not None else (0.0, 0.0)
        )
        # null space, frozen at the tick. With J = U S V^T the reference's projector
        # N = I - J^T (J J^T + 1e-6 I)^-1 J is V diag(1e-6 / (s_i^2 + 1e-6), 1) V^T: its leading
        # eigenvectors are J's null vector (eigenvalue 1) and its weakest singular direction
        mujoco.mj_jacSite(m, d, self._jacp, self._jacr, r.site_id)
        jac = self._jac_arm if self._jac_arm is not None else self._jac[:, r.dof_adr]
        _, sv, Vt, _ = _gesdd(jac, compute_uv=1, full_matrices=1)
        sqrt_lam = self._sqrt_lam  # (rank, 1) ascending; the last (J's null vector) stays 1
        for k, s in enumerate(sv[7 - NULL_RANK :].tolist()):  # the scalars numpy would compute, without its calls
            sqrt_lam[k, 0] = math.sqrt(1e-6 / (s * s + 1e-6))
        # the tendons' coefficient rows, written in place where their wraps are consecutive
        coef = np.multiply(Vt[7 - NULL_RANK :], sqrt_lam, out=self._coef)  # (rank, 7)
        if coef is not self._wrap_rows:
            wrap = self._wrap_prm
            for k, a in enumerate(self._wrap_starts):
                wrap[a : a + 7] = coef[k]
        if (k_rot, d_rot) != self._rot_gains:  # they change with the stiffness scale only
            self._bias_r[:] = (-k_rot, -d_rot)
            self._rot_gains = (k_rot, d_rot)
        self._bias_n[:] = self.K_null * (coef @ self.q_null)
        self._biasprm[self._all, :3] = self._bias
        self._act[self._k_act] = 0.0
        ctrl = self._ctrl
        ctrl[self._k] = 0.0 if velocity is None else np.asarray(velocity, dtype=np.float64) @ self._frame_K
        # what gravcomp does not cover: Coriolis/centrifugal and the tool's moving parts, frozen
        if self._coriolis is not None:
            np.subtract(*self._coriolis[:2], out=self._coriolis[2])
        else:
            dof = r.dof_adr
            ctrl[self._tau] = self._qfrc_bias[dof] - self._qfrc_gravcomp[dof]
