"""A behaviour-cloned policy as the replay drives it: one more policy kind for ``ptcore.sim.replay``.

The replay (``ptcore.sim.replay.replay``) reads ``start_position_``, ``start_orientation_``,
``start_gripper_`` and ``duration_``, and calls ``predict(x, s, orientation=, gripper=)`` at the
policy rate for a :class:`ptcore.policy.PolicyOutput` (it uses ``velocity``, ``attractor_delta``,
``orientation``, ``stiffness``, ``damping``, ``stiffness_scale``, ``gripper``, ``phase_rate`` and
``uncertainty``). :class:`LearnedPolicy` implements exactly that; it has no ``observe`` (the replay
would then stream the simulator's keypoints to it): the scene's keypoints are given once, by
:meth:`LearnedPolicy.reset`, as extracted from the rendered scene.

What the learner observes is the robot's measured state (the tcp pose and the finger opening, read
from the ``Robot`` that :meth:`reset` binds), not the replay's reference ``x``: the dataset's
observations are measured. The predicted equilibrium is commanded as ``attractor_delta = x_d - x``,
so the replay's attractor is x_d itself. The policy's clock is its phase: s advances at 1 /
``duration_`` (the longest training episode), t = s ``duration_``.

The start pose: every generated episode starts at its transported start, which depends on the
scene, so the start is regressed on the scene's keypoints (ridge, :class:`StartRegressor`); with a
single training scene it is that scene's start.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ptcore.learn.data import ACTION_LAYOUT, observation
from ptcore.learn.model import BCModel
from ptcore.policy import PolicyOutput

__all__ = ["LearnedPolicy", "StartRegressor"]


@dataclass
class StartRegressor:
    """Ridge regression of the start pose [position (3), quaternion (4)] on the flattened keypoints,
    in standardised units (``alpha`` the ridge weight per sample)."""

    alpha: float = 1e-3

    def fit(self, K: np.ndarray, P: np.ndarray):
        K, P = np.asarray(K, float), np.asarray(P, float)
        self.k_mean_, self.p_mean_ = K.mean(0), P.mean(0)
        s = K.std(0)
        self.k_std_ = np.where(s > 1e-9, s, 1.0)
        Z = (K - self.k_mean_) / self.k_std_
        A = Z.T @ Z + self.alpha * len(K) * np.eye(Z.shape[1])
        self.coef_ = np.linalg.solve(A, Z.T @ (P - self.p_mean_))
        return self

    def predict(self, k: np.ndarray) -> np.ndarray:
        return self.p_mean_ + ((np.ravel(k) - self.k_mean_) / self.k_std_) @ self.coef_


def _slices():
    out, i = {}, 0
    for k, w in ACTION_LAYOUT.items():
        out[k] = slice(i, i + w)
        i += w
    return out


_A = _slices()


def _spd(M: np.ndarray, floor: float) -> np.ndarray:
    """The symmetric part of a predicted 3 x 3 gain with its eigenvalues kept >= ``floor``."""
    S = 0.5 * (M + M.T)
    w, V = np.linalg.eigh(S)
    return (V * np.maximum(w, floor)) @ V.T


class LearnedPolicy:
    """model: a fitted :class:`BCModel`; start: a fitted :class:`StartRegressor`; duration: s;
    reference_quat: the hemisphere of the quaternions (xyzw); gripper: whether the tool has fingers."""

    def __init__(self, model: BCModel, start: StartRegressor, duration: float, reference_quat, gripper: bool):
        self.model, self.start, self.duration_ = model, start, float(duration)
        self.reference_quat = np.asarray(reference_quat, float)
        self.has_gripper = bool(gripper)
        self.robot = None
        self.keypoints = None

    def reset(self, robot, keypoints: np.ndarray) -> LearnedPolicy:
        """Bind the simulated ``robot`` (a ``ptcore.sim.robot.Robot``) and the scene's ``keypoints``
        (K, 3) for the next replay; sets the start pose regressed on them."""
        self.robot, self.keypoints = robot, np.asarray(keypoints, float)
        p = self.start.predict(self.keypoints)
        self.start_position_ = p[:3]
        q = p[3:7]
        self.start_orientation_ = q / np.linalg.norm(q)
        self.start_gripper_ = 0.08 if self.has_gripper else None
        m, prefix = robot.model, robot.prefix
        self._fingers = (
            [m.joint(f"{prefix}finger_{s}").qposadr[0] for s in ("left", "right")]
            if robot.finger_actuator is not None
            else None
        )
        return self

    def _measured(self):
        r = self.robot
        g = float(r.data.qpos[self._fingers[0]] + r.data.qpos[self._fingers[1]]) if self._fingers else 0.0
        return r.tcp_position(), r.tcp_quat(), g

    def _action(self, pos, quat, g, t) -> np.ndarray:
        """The action vector (:data:`ptcore.learn.data.ACTION_LAYOUT`) of the measured state at clock ``t``."""
        return self.model.predict(observation(pos, quat, g, t, self.keypoints, self.reference_quat))[0]

    def predict(self, x, phase, orientation=None, gripper=None) -> PolicyOutput:
        if self.robot is None:
            raise RuntimeError("LearnedPolicy.predict: call reset(robot, keypoints) before a replay")
        pos, quat, g = self._measured()
        a = self._action(pos, quat, g, float(phase) * self.duration_)
        xd = pos + a[_A["eq_delta"]]
        q = a[_A["eq_quat"]]
        q = q / max(np.linalg.norm(q), 1e-9)
        K = _spd(a[_A["stiffness"]].reshape(3, 3), 1.0)
        D = _spd(a[_A["damping"]].reshape(3, 3), 0.1)
        v = a[_A["eq_vel"]]
        z3, one = np.zeros((1, 3)), np.ones(1)
        return PolicyOutput(
            velocity=v[None],
            gp_velocity=v[None],
            stabilization=z3,
            attractor_delta=(xd - np.asarray(x, float))[None],
            phase_rate=np.array([1.0 / self.duration_]),
            support=one,
            orientation=q[None],
            stiffness=K[None],
            damping=D[None],
            stiffness_scale=one,
            gripper=np.array([float(a[_A["gripper_cmd"]][0])]) if self.has_gripper else None,
            epistemic_var=z3,
            label_var=z3,
            total_var=z3,
            uncertainty=np.zeros(1),
        )
