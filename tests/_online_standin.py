"""A stand-in for ``ptcore.online.OnlinePolicy`` in the tests of the moving scenes (until the real one is
merged): the push-forward of the source policy through the map, and an ``observe`` that refits the whole
map with PolicyTransport.fit on the new keypoints (nothing else is refitted), blended in over
``blend_time``. Slow and simple on purpose: it tests the simulation's side, not the online method."""

from __future__ import annotations

import dataclasses

import numpy as np

from ptcore.keypoints.apriltag import keypoint_groups
from ptcore.rotations import matrix_to_quat, project_to_so3, quat_to_matrix
from ptcore.transport import PolicyTransport


class StandInOnlinePolicy:
    def __init__(self, source_policy, source_keypoints, transport, blend_time: float = 0.2, min_change: float = 5e-4):
        self.source_policy, self.source_keypoints, self.transport = source_policy, source_keypoints, transport
        self.blend_time, self.min_change = float(blend_time), float(min_change)
        self.previous, self.t_switch, self.t = None, -np.inf, 0.0
        self.updates_, self.n_rejected_ = [], 0
        self._ids = [str(i) for i in source_keypoints.ids]
        x0 = np.asarray(source_policy.start_position_, float)[None]
        self.start_position_ = transport.predict(x0)[0]
        R = project_to_so3(transport.jacobian(x0))[0]
        q0 = source_policy.start_orientation_
        self.start_orientation_ = None if q0 is None else matrix_to_quat(R @ quat_to_matrix(np.asarray(q0, float)))
        self.start_gripper_ = source_policy.start_gripper_
        self.duration_ = source_policy.duration_

    def observe(self, t, target_keypoints=None):
        self.t = float(t)
        if target_keypoints is None:
            return
        index = {str(i): k for k, i in enumerate(target_keypoints.ids)}
        if any(i not in index for i in self._ids):
            self.n_rejected_ += 1
            return
        T = target_keypoints.points[[index[i] for i in self._ids]]
        if np.abs(T - self.transport.target_).max() < self.min_change:
            return
        tp = self.transport
        groups = keypoint_groups(self.source_keypoints.ids) if self.source_keypoints.source == "apriltag" else None
        new = PolicyTransport(tp.method, tp.scale, tp.rotation, tp.seed, **tp.options).fit(tp.source_, T, groups=groups)
        self.previous, self.transport, self.t_switch = tp, new, self.t
        self.updates_.append(self.t)

    def predict(self, x, phase, orientation=None, gripper=None):
        out = self._push(self.transport, x, phase, orientation, gripper)
        w = (self.t - self.t_switch) / self.blend_time if self.blend_time > 0 else 1.0
        if self.previous is not None and w < 1.0:
            w = w * w * (3 - 2 * w)
            old = self._push(self.previous, x, phase, orientation, gripper)
            out = dataclasses.replace(out, velocity=w * out.velocity + (1 - w) * old.velocity,
                                      attractor_delta=w * out.attractor_delta + (1 - w) * old.attractor_delta)
        return out

    def _inverse(self, tp, x):
        a = tp.affine_
        u = (x - a.target_mean_) @ np.linalg.inv(a.A_).T + a.source_mean_
        for _ in range(20):
            r = tp.predict(u) - x
            if np.abs(r).max() < 1e-8:
                break
            u = u - np.linalg.solve(tp.jacobian(u), r[:, :, None])[:, :, 0]
        return u

    def _push(self, tp, x, phase, orientation, gripper):
        x = np.atleast_2d(np.asarray(x, float))
        u = self._inverse(tp, x)
        J = tp.jacobian(u)
        R = project_to_so3(J)
        q_src = None
        if orientation is not None:
            q = np.atleast_2d(np.asarray(orientation, float))
            q_src = matrix_to_quat(np.swapaxes(R, 1, 2) @ quat_to_matrix(q))
        o = self.source_policy.predict(u, phase, orientation=q_src, gripper=gripper)
        vel = np.einsum("mij,mj->mi", J, o.velocity)
        K = R @ o.stiffness @ np.swapaxes(R, 1, 2)
        D = R @ o.damping @ np.swapaxes(R, 1, 2)
        lim = self.source_policy.attractor_limit
        delta = np.clip(np.linalg.solve(K, (D @ vel[:, :, None]))[:, :, 0], -lim, lim)
        q_out = None if o.orientation is None else matrix_to_quat(R @ quat_to_matrix(o.orientation))
        return dataclasses.replace(o, velocity=vel, attractor_delta=delta, orientation=q_out, stiffness=K, damping=D)
