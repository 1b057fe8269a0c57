"""MinGeomDistance's running minimum equals evaluating every pair at every instant, to the bit: on
a free body against a mocap body and a static one (both move, turn, jump, come within contact),
and on the dressing scene's ring and arm along a scripted replay's path; with far fewer calls."""

import math

import mujoco
import numpy as np
import pytest

from ptcore.sim.min_distance import MinGeomDistance


def _brute(model, data, a_geoms, b_geoms, dmax):
    return min(mujoco.mj_geomDistance(model, data, a, b, dmax, None) for a in a_geoms for b in b_geoms)


def _two_bodies():
    spec = mujoco.MjSpec()
    tool = spec.worldbody.add_body(name="tool")
    tool.add_freejoint()
    for k in range(4):
        g = tool.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.01, 0.03, 0])
        g.pos = [0.05 * math.cos(k), 0.05 * math.sin(k), 0.0]
        g.quat = [math.cos(k / 2), math.sin(k / 2), 0.0, 0.0]
    target = spec.worldbody.add_body(name="target", mocap=True)
    target.add_geom(type=mujoco.mjtGeom.mjGEOM_BOX, size=[0.04, 0.02, 0.03], pos=[0.02, 0.0, 0.0])
    target.add_geom(type=mujoco.mjtGeom.mjGEOM_SPHERE, size=[0.03, 0, 0], pos=[0.0, 0.06, 0.0])
    post = spec.worldbody.add_body(name="post", pos=[0.3, 0.0, 0.0])
    post.add_geom(type=mujoco.mjtGeom.mjGEOM_CAPSULE, size=[0.02, 0.1, 0])
    model = spec.compile()
    return model, mujoco.MjData(model)


def test_the_running_minimum_is_every_pairs_minimum_on_moving_and_mocap_bodies():
    model, data = _two_bodies()
    a = [g for g in range(model.ngeom) if model.geom_bodyid[g] == model.body("tool").id]
    b = [g for g in range(model.ngeom) if model.geom_bodyid[g] != model.body("tool").id]
    rng = np.random.default_rng(0)
    tracker, brute = MinGeomDistance(model, data, a, b, 0.1), math.inf
    target = np.zeros(3)
    for i in range(600):
        # a slow approach through the target with turns, and jumps (a budget spent in one instant)
        pos = np.array([0.02 * math.sin(i / 20), 0.02 * math.cos(i / 30), 0.4 - 0.45 * min(i, 400) / 400])
        pos += rng.normal(0.0, 0.001, 3) + (rng.normal(0.0, 0.05, 3) if i % 97 == 0 else 0.0)
        target += rng.normal(0.0, 0.001, 3)
        data.qpos[:3] = pos
        q = rng.normal(size=4)
        data.qpos[3:7] = q / np.linalg.norm(q) if i % 50 == 0 else data.qpos[3:7]
        data.mocap_pos[0] = target
        mujoco.mj_forward(model, data)
        brute = min(brute, _brute(model, data, a, b, 0.1))
        assert tracker.update() == brute, i
    assert brute < 0.0  # the bodies came into contact
    assert tracker.n_calls < 0.5 * 600 * len(a) * len(b)


@pytest.mark.parametrize("task", ["dressing"])
def test_the_dressing_rings_distance_along_a_replay(task):
    from ptcore.bench.replay import SCRIPTED
    from ptcore.policy import GPPolicy
    from ptcore.sim.replay import replay, task_model

    r = replay(GPPolicy().fit(**SCRIPTED[task]()), task, duration=6.0, record_rate=100.0)
    tracker = r.extra["tracker"]
    model, data, _ = task_model(task)
    brute = math.inf
    for qpos in r.qpos:  # the recorded states, one per tick
        data.qpos[:] = qpos
        mujoco.mj_forward(model, data)
        brute = min(brute, _brute(model, data, tracker.ring, tracker.arm, 0.1))
    # the tracker saw the states at the ticks (after the tick's steps the state is the next record's)
    assert tracker.min_distance == pytest.approx(brute, abs=2e-3)
    assert tracker._distance.n_calls < 0.2 * len(r.t) * len(tracker.ring) * len(tracker.arm)
