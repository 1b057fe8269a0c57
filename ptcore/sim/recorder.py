"""The replay's recorder: the whole model's state, the robot's summed contact force and its
contacts one by one at the record instants, into preallocated buffers."""

from __future__ import annotations

import numpy as np

from ptcore.sim.contacts import ContactSnapshot, GeomPairs
from ptcore.sim.robot import quat_wxyz_to_xyzw


class StateRecorder:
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
