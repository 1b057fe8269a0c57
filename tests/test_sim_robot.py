"""The simulated Panda: published kinematics, static holding under the impedance controller, IK."""

import mujoco
import numpy as np
import pytest

from ptcore.sim.panda import HOME, TORQUE_LIMITS, build_panda, dh_forward
from ptcore.sim.robot import CartesianImpedanceController, Robot, attach_robot


def make(tool):
    spec = mujoco.MjSpec()
    floor = spec.worldbody.add_geom()
    floor.type = mujoco.mjtGeom.mjGEOM_PLANE
    floor.size = [2, 2, 0.1]
    attach_robot(spec, tool=tool)
    model = spec.compile()
    data = mujoco.MjData(model)
    return model, data, Robot(model, data)


def test_kinematics_match_published_dh():
    model, data, robot = make("none")
    rng = np.random.default_rng(1)
    Rz = np.array(
        [[np.cos(-np.pi / 4), -np.sin(-np.pi / 4), 0], [np.sin(-np.pi / 4), np.cos(-np.pi / 4), 0], [0, 0, 1]]
    )
    for q in [np.array(HOME), rng.uniform(-1.0, 1.0, 7)]:
        robot.set_q(q)
        T = dh_forward(q)
        np.testing.assert_allclose(robot.tcp_position(), T[:3, 3], atol=1e-12)
        np.testing.assert_allclose(robot.tcp_matrix(), T[:3, :3] @ Rz, atol=1e-12)
    # the classic ready pose puts the flange at (0.307, 0, 0.590) (Franka documentation)
    np.testing.assert_allclose(dh_forward(HOME)[:3, 3], [0.30689, 0.0, 0.59028], atol=1e-4)
    assert model.opt.timestep == 0.001
    np.testing.assert_allclose(model.actuator_ctrlrange[:7, 1], TORQUE_LIMITS)
    # total arm mass as identified (~18 kg without the hand)
    assert 17.5 < model.body_subtreemass[model.body("panda/link0").id] < 21.0


@pytest.mark.parametrize("tool", ["gripper", "wiper", "ring"])
def test_controller_holds_static_pose_against_gravity(tool):
    model, data, robot = make(tool)
    q0 = np.array(HOME) + np.array([0.3, 0.2, -0.2, 0.3, 0.2, -0.3, 0.1])
    robot.set_q(q0)
    x0, R0 = robot.tcp_position(), robot.tcp_matrix()
    ctrl = CartesianImpedanceController(robot)
    K, D = 600.0 * np.eye(3), 2 * np.sqrt(600.0 * 2.0) * np.eye(3)
    err = []
    for _ in range(500):  # 0.5 s at 1 kHz
        ctrl.apply(x0, R0, K, D)
        robot.set_gripper(0.08)
        mujoco.mj_step(model, data)
        err.append(np.linalg.norm(robot.tcp_position() - x0))
    assert max(err) < 1e-3
    # without gravity compensation the same stiffness sags by centimetres: the test can fail
    robot.set_q(q0)
    for _ in range(500):
        tau = ctrl.torque(x0, R0, K, D) - data.qfrc_bias[robot.dof_adr]
        data.ctrl[robot.actuator_ids] = tau
        mujoco.mj_step(model, data)
    assert np.linalg.norm(robot.tcp_position() - x0) > 5e-3


def test_impedance_tracks_moving_attractor():
    model, data, robot = make("gripper")
    robot.set_q(HOME)
    x0, R0 = robot.tcp_position(), robot.tcp_matrix()
    ctrl = CartesianImpedanceController(robot)
    K, D = 1000.0 * np.eye(3), 2 * np.sqrt(1000.0 * 2.0) * np.eye(3)
    v = np.array([0.0, 0.1, 0.0])
    for i in range(1, 801):
        xd = x0 + v * i * 1e-3 + np.linalg.solve(K, D @ v)  # attractor ahead by K^-1 D v
        ctrl.apply(xd, R0, K, D)
        mujoco.mj_step(model, data)
    vel, _ = robot.tcp_velocity()
    np.testing.assert_allclose(vel, v, atol=0.01)
    np.testing.assert_allclose(robot.tcp_position(), x0 + v * 0.8, atol=3e-3)


def test_ik_reaches_pose_and_rejects_unreachable():
    model, data, robot = make("gripper")
    robot.solve_ik([0.5, 0.1, 0.3], [1.0, 0.0, 0.0, 0.0])
    np.testing.assert_allclose(robot.tcp_position(), [0.5, 0.1, 0.3], atol=1e-4)
    with pytest.raises(ValueError, match="IK"):
        robot.solve_ik([1.5, 0.0, 0.3])


def test_gripper_opening_follows_command():
    model, data, robot = make("gripper")
    robot.set_q(HOME)
    ctrl = CartesianImpedanceController(robot)
    x0, R0 = robot.tcp_position(), robot.tcp_matrix()
    for w in (0.08, 0.03):
        robot.set_gripper(w)
        for _ in range(300):
            ctrl.apply(x0, R0, 600 * np.eye(3), 50 * np.eye(3))
            mujoco.mj_step(model, data)
        assert robot.gripper_opening() == pytest.approx(w, abs=1e-3)


def test_unknown_tool():
    with pytest.raises(ValueError, match="tool"):
        build_panda(tool="hammer")
