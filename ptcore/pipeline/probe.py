"""The contact force on the arm during a replay, sampled by wrapping the replay's ``Robot``."""

from __future__ import annotations

import mujoco
import numpy as np


def force_probe(robot, rate: float = 100.0):
    """The replay's Robot, recording the contact force on the arm + tool at ``rate`` Hz.

    ``ReplayResult`` carries no force series (its trackers keep aggregates), so this wraps the
    ``Robot`` passed to ``replay(model_data=...)``: each time the loop reads the tcp position it
    sums ``mj_contactForce`` over contacts between robot geoms and the rest of the scene (world
    frame, force on the robot; read-only, so the replay is unchanged). ``force_t`` are sim seconds.
    """
    model = robot.model
    names = [model.body(int(b)).name for b in model.geom_bodyid]
    mine = np.array([n.startswith(robot.prefix) for n in names], dtype=bool)
    base = type(robot)

    class ForceProbe(base):
        def tcp_position(self):
            d = self.data
            if not self.force_t or d.time >= self.force_t[-1] + 1.0 / rate - 1e-9:
                total, f6 = np.zeros(3), np.zeros(6)
                for i in range(d.ncon):
                    c = d.contact[i]
                    g1, g2 = mine[c.geom1], mine[c.geom2]
                    if g1 == g2:
                        continue
                    mujoco.mj_contactForce(model, d, i, f6)
                    fw = c.frame.reshape(3, 3).T @ f6[:3]   # force of geom1 on geom2, world frame
                    total += fw if g2 else -fw
                self.force_t.append(float(d.time))
                self.forces.append(total)
            return base.tcp_position(self)

    probe = ForceProbe(robot.model, robot.data, robot.prefix)
    probe.force_t, probe.forces = [], []
    return probe
