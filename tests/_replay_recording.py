"""A replay recorded the way ReplayResult's recorded fields hold it (record_t, qpos, contacts,
attractor, stiffness), through the public replay API: the policy passed to ``replay`` is wrapped
so that every policy tick also samples the simulation state (read-only, the replay is unchanged).
"""

from __future__ import annotations

import numpy as np

import mujoco

from ptcore.sim.replay import replay, task_model


class _RecordingPolicy:
    """Delegates to ``policy``; at each policy tick of the run records the state of ``data``."""

    def __init__(self, policy, model, data, settle: float, robot_prefix: str = "panda/"):
        self._policy, self._model, self._data, self._settle = policy, model, data, settle
        names = [model.body(int(b)).name for b in model.geom_bodyid]
        self._robot_geom = np.array([n.startswith(robot_prefix) for n in names], dtype=bool)
        self.log = {k: [] for k in ("record_t", "qpos", "qvel", "attractor", "stiffness", "forces",
                                    "contact_t", "contact_pos", "contact_force")}

    def __getattr__(self, name):
        return getattr(self._policy, name)

    def predict(self, x, s, **kw):
        out = self._policy.predict(x, s, **kw)
        d, m, log = self._data, self._model, self.log
        if d.time < self._settle - 1e-9:  # the replay's hold before the policy starts
            return out
        t = float(d.time - self._settle)
        if log["record_t"] and t <= log["record_t"][-1]:
            return out
        log["record_t"].append(t)
        log["qpos"].append(d.qpos.copy())
        log["qvel"].append(d.qvel.copy())
        log["attractor"].append(np.asarray(x, float).reshape(3) + out.attractor_delta[0])
        log["stiffness"].append(np.asarray(out.stiffness[0], float))
        total, f6 = np.zeros(3), np.zeros(6)
        for i in range(d.ncon):
            c = d.contact[i]
            r1, r2 = self._robot_geom[c.geom1], self._robot_geom[c.geom2]
            if r1 == r2 or c.efc_address < 0:
                continue
            mujoco.mj_contactForce(m, d, i, f6)
            fw = c.frame.reshape(3, 3).T @ f6[:3]  # geom1 on geom2, world frame
            fw = fw if r2 else -fw                 # on the robot
            total += fw
            log["contact_t"].append(t)
            log["contact_pos"].append(c.pos.copy())
            log["contact_force"].append(fw)
        log["forces"].append(total)
        return out


def recorded_replay(policy, task: str, scene_params: dict | None = None, settle: float = 0.1, **replay_kw):
    """(ReplayResult, model, recorded dict of arrays named like ReplayResult's recorded fields)."""
    model, data, robot = task_model(task, scene_params)
    probe = _RecordingPolicy(policy, model, data, settle)
    result = replay(probe, task, scene_params, settle=settle, model_data=(model, data, robot), **replay_kw)
    rec = {k: np.asarray(v, float) for k, v in probe.log.items()}
    rec["contact_pos"] = rec["contact_pos"].reshape(-1, 3)
    rec["contact_force"] = rec["contact_force"].reshape(-1, 3)
    rec["force_t"] = rec["record_t"]
    return result, model, rec
