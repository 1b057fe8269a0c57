"""The native controller (MuJoCo evaluates the impedance law inside its steps) against the 1 kHz
numpy reference: the same torque at a state, the same trajectory and metrics on a pair per task,
and what a replay records (state, contact forces, contacts, commanded attractor and stiffness).

Pairs are the scripted stand-in demonstrations of ptcore.sim.scripted on the task scenes, as in
test_sim_replay.py."""

import mujoco
import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore.policy import GPPolicy
from ptcore.sim import scenes
from ptcore.sim.replay import ReplayResult, replay, task_model
from ptcore.sim.robot import CartesianImpedanceController, NativeImpedanceController
from ptcore.sim.scripted import cleaning_demo, dressing_demo, reshelving_demo
from ptcore.tasks import get_task

Q_TEST = np.array([0.1, -0.5, 0.2, -2.0, 0.1, 1.8, 0.5])
Q_NULL = np.array([0.0, -0.7, 0.0, -2.3, 0.0, 1.6, 0.8])


def _state(task="reshelving", seed=1):
    model, data, robot = task_model(task)
    robot.set_q(Q_TEST)
    data.qvel[robot.dof_adr] = np.random.default_rng(seed).normal(0.0, 0.3, 7)
    return model, data, robot


def _target(robot, seed=2, offset=(0.01, -0.02, 0.015)):
    rng = np.random.default_rng(seed)
    A, B = rng.normal(size=(3, 3)), rng.normal(size=(3, 3))
    K = A @ A.T * 100 + 300 * np.eye(3)  # anisotropic, eigenframes of K and D differ
    D = B @ B.T * 5 + 30 * np.eye(3)
    R_d = Rotation.from_rotvec([0.1, -0.05, 0.2]).as_matrix() @ robot.tcp_matrix()
    return robot.tcp_position() + np.asarray(offset), R_d, K, D


def test_native_torque_is_the_reference_law_at_a_state():
    model, data, robot = _state()
    ref = CartesianImpedanceController(robot, q_null=Q_NULL)
    nat = NativeImpedanceController(robot, q_null=Q_NULL)
    nat.enable()
    mujoco.mj_forward(model, data)
    x_d, R_d, K, D = _target(robot)
    tau_ref = ref.torque(x_d, R_d, K, D, K_rot_scale=0.7)
    nat.set_target(x_d, R_d, K, D, K_rot_scale=0.7, velocity=np.zeros(3))
    mujoco.mj_forward(model, data)
    tau_nat = data.qfrc_actuator[robot.dof_adr]
    assert np.abs(tau_ref).max() > 5.0
    # left out: the null-space projector's eigenvalues beyond the second (~1e-6)
    np.testing.assert_allclose(tau_nat, tau_ref, atol=1e-4)


def test_native_attractor_moves_between_ticks_and_torques_clip_like_the_reference():
    model, data, robot = _state()
    ref = CartesianImpedanceController(robot, q_null=Q_NULL)
    nat = NativeImpedanceController(robot, q_null=Q_NULL)
    nat.enable()
    mujoco.mj_forward(model, data)
    x_d, R_d, K, D = _target(robot)
    v = np.array([0.2, -0.1, 0.05])
    nat.set_target(x_d, R_d, K, D, velocity=v)
    dof = robot.dof_adr
    coriolis_tick = data.qfrc_bias[dof] - data.qfrc_gravcomp[dof]
    n = 7
    mujoco.mj_step(model, data, n)
    mujoco.mj_forward(model, data)
    # the attractor is x_d + v t in both; frozen over the 7 ms: the Coriolis/centrifugal torque
    # (here large: every joint turns at ~0.3 rad/s and accelerates freely) and the null space
    tau_ref = ref.torque(x_d + v * n * model.opt.timestep, R_d, K, D)
    frozen = coriolis_tick - (data.qfrc_bias[dof] - data.qfrc_gravcomp[dof])
    tau_nat = data.qfrc_actuator[dof]
    assert np.abs(tau_nat - tau_ref).max() < 0.1
    np.testing.assert_allclose(tau_nat - frozen, tau_ref, atol=0.01)
    # 0.5 m away with a stiff spring: every joint saturates, clipped to the same limits
    far = robot.tcp_position() + np.array([0.5, 0.3, -0.4])
    nat.set_target(far, R_d, 20 * K, D)
    mujoco.mj_forward(model, data)
    tau_ref = ref.torque(far, R_d, 20 * K, D)
    assert np.sum(np.isclose(np.abs(tau_ref), robot.torque_limits)) >= 3
    np.testing.assert_allclose(data.qfrc_actuator[robot.dof_adr], tau_ref, atol=1e-4)


def test_an_inert_model_runs_the_reference_and_a_plain_one_is_refused():
    from ptcore.sim.robot import Robot, attach_robot

    spec = scenes.build_scene("reshelving")
    attach_robot(spec, tool="gripper")
    model = spec.compile()
    data = mujoco.MjData(model)
    with pytest.raises(ValueError, match="impedance_actuators"):
        NativeImpedanceController(Robot(model, data))
    model, data, robot = task_model("reshelving")
    nat = NativeImpedanceController(robot)
    imp = nat.all_ids
    assert model.ngravcomp > 0 and np.all(model.body_gravcomp == 0)  # compiled in, switched off
    assert not model.actuator_gainprm[imp].any() and not model.actuator_biasprm[imp].any()
    nat.enable()
    x_d, R_d, K, D = _target(robot)
    nat.set_target(x_d, R_d, K, D)
    assert np.all(model.body_gravcomp[nat.arm_bodies] == 1) and model.actuator_biasprm[imp].any()
    nat.disable()
    assert (
        np.all(model.body_gravcomp == 0)
        and not model.actuator_gainprm[imp].any()
        and not model.actuator_biasprm[imp].any()
    )


@pytest.fixture(scope="module")
def pairs():
    """(policy, task, scene_params) per task: scripted demonstrations, replayed where they were made."""
    out = {"reshelving": (GPPolicy().fit(**reshelving_demo()), None)}
    gt = scenes.ground_truth("dressing")["arm"]
    out["dressing"] = (GPPolicy().fit(**dressing_demo(gt["hand_tip"], gt["wrist"], gt["elbow"], gt["shoulder"])), None)
    # the tilted surface of test_sim_replay's cleaning test, the strokes laid on it
    params = {"surface": {"size": [0.2, 0.16], "height": 0.06, "slope_deg": [10.0, 0.0]}}
    s = scenes.resolve_scene_params("cleaning", params)["surface"]
    lab = cleaning_demo(center=(0.55, 0.0, 0.0), half=(0.06, 0.045), strokes=3)
    P = lab["positions"].copy()
    P[:, 2] += scenes.surface_height(s, P[:, 0], P[:, 1])
    R = Rotation.align_vectors([-scenes.surface_normal(s, 0.55, 0.0)], [[0, 0, 1.0]])[0]
    lab.update(
        positions=P, velocities=np.gradient(P, lab["stamps"], axis=0), orientations=np.tile(R.as_quat(), (len(P), 1))
    )
    out["cleaning"] = (GPPolicy(**get_task("cleaning").policy.options).fit(**lab), params)
    return out


def _fresh_reference(monkeypatch):
    """The reference reading the state of the current step (mj_forward first) instead of the
    previous step's: the size of a one-step change of the controller's input, the integrator-level
    perturbation the native controller makes."""
    torque = CartesianImpedanceController.torque

    def fresh(self, *args, **kwargs):
        mujoco.mj_forward(self.robot.model, self.robot.data)
        return torque(self, *args, **kwargs)

    monkeypatch.setattr(CartesianImpedanceController, "torque", fresh)


METRIC_TOL = {  # absolute floors; beside them the reference's own one-step sensitivity counts
    "position_error": 0.002,
    "yaw_error_deg": 0.5,
    "max_lift": 0.002,
    "progress": 0.01,
    "min_distance": 0.001,
    "peak_contact_force": 0.5,
    "coverage": 0.02,
    "force_mean": 0.5,
    "sponge_force_mean": 0.2,
    "alignment_deg_mean": 0.2,
}


@pytest.mark.parametrize("task", ["reshelving", "dressing", "cleaning"])
def test_native_replay_follows_the_reference(task, pairs, monkeypatch):
    policy, params = pairs[task]
    kw = dict(duration=6.0) if task == "cleaning" else {}  # approach and the first strokes in contact
    ref = replay(policy, task, params, controller="reference", **kw)
    nat = replay(policy, task, params, controller="native", **kw)
    with monkeypatch.context() as mp:
        _fresh_reference(mp)
        fresh = replay(policy, task, params, controller="reference", **kw)
    assert nat.success == ref.success == fresh.success
    assert ref.success or task == "cleaning"
    if task == "cleaning":
        assert ref.metrics["contact_fraction"] > 0.3 and ref.metrics["coverage"] > 0.2
    assert nat.controller == "native" and ref.controller == "reference"
    assert nat.positions.shape == ref.positions.shape
    dist = np.linalg.norm(nat.positions - ref.positions, axis=1).max()
    spread = np.linalg.norm(fresh.positions - ref.positions, axis=1).max()
    # within 1 mm, or (contact-rich cleaning on a height field) within what reading the state one
    # step later does to the reference itself
    assert dist < max(1e-3, 1.5 * spread), (dist, spread)
    if task == "cleaning":
        # contact-rich metrics on a height field scatter from run to run (the contact solver's summed
        # force over four 10 um start perturbations of the reference: 11.0-13.3 N): means of three
        # runs per controller, against the spread of either's runs
        refs = [ref] + [
            replay(policy, task, params, controller="reference", start_noise=1e-5, seed=s, **kw) for s in (1, 2)
        ]
        nats = [nat] + [
            replay(policy, task, params, controller="native", start_noise=1e-5, seed=s, **kw) for s in (1, 2)
        ]
        for k, tol in ((k, tol) for k, tol in METRIC_TOL.items() if k in ref.metrics):
            a, b = [np.array([r.metrics[k] for r in runs]) for runs in (nats, refs)]
            noise = max(np.ptp(a), np.ptp(b), abs(fresh.metrics[k] - ref.metrics[k]))
            assert abs(a.mean() - b.mean()) <= max(tol, noise), (k, a, b)
    else:
        for k, tol in METRIC_TOL.items():
            if k in ref.metrics:
                noise = abs(fresh.metrics[k] - ref.metrics[k])
                assert abs(nat.metrics[k] - ref.metrics[k]) <= max(tol, 2 * noise), (
                    k,
                    nat.metrics[k],
                    ref.metrics[k],
                    noise,
                )
    for k, v in ref.metrics.items():
        if isinstance(v, bool):
            assert nat.metrics[k] == v, k


def _probe_force(model, data, prefix="panda/"):
    """The pipeline's definition: sum of mj_contactForce over robot-vs-rest contacts, on the robot."""
    mine = np.array([model.body(int(b)).name.startswith(prefix) for b in model.geom_bodyid])
    total, f6 = np.zeros(3), np.zeros(6)
    for i in range(data.ncon):
        c = data.contact[i]
        if mine[c.geom1] == mine[c.geom2]:
            continue
        mujoco.mj_contactForce(model, data, i, f6)
        fw = c.frame.reshape(3, 3).T @ f6[:3]
        total += fw if mine[c.geom2] else -fw
    return total


def test_replay_records_state_forces_and_contacts(pairs):
    policy, params = pairs["reshelving"]
    model, data, robot = task_model("reshelving", params)
    probed = []
    record = __import__("ptcore.sim.replay", fromlist=["_Recorder"])._Recorder.record

    def spy(self, t):
        probed.append(_probe_force(self.model, self.data))
        record(self, t)

    import ptcore.sim.replay as rp

    rp._Recorder.record, saved = spy, rp._Recorder.record
    try:
        r = replay(policy, "reshelving", params, model_data=(model, data, robot), duration=6.0)
    finally:
        rp._Recorder.record = saved
    T, R = len(r.t), len(r.record_t)
    assert R == T == 600
    np.testing.assert_allclose(r.record_t, r.t)
    assert r.qpos.shape == (R, model.nq) and r.qvel.shape == (R, model.nv)
    np.testing.assert_allclose(r.qpos[:, robot.qpos_adr][0], r.qpos[0, robot.qpos_adr])
    assert r.forces.shape == (R, 3) and np.array_equal(r.force_t, r.record_t)
    np.testing.assert_allclose(r.forces, np.array(probed), atol=1e-9)
    # the grasp: the pads squeeze the box, the box weighs on the fingers (~0.1 kg lifted)
    assert np.linalg.norm(r.forces, axis=1).max() > 1.0
    C = len(r.contact_tick)
    assert (
        C > 0 and r.contact_pos.shape == (C, 3) and r.contact_force.shape == (C, 3) and r.contact_geom.shape == (C, 2)
    )
    assert np.all(np.diff(r.contact_tick) >= 0) and r.contact_tick.max() < R
    np.testing.assert_allclose(r.contact_t, r.record_t[r.contact_tick])
    summed = np.zeros((R, 3))
    np.add.at(summed, r.contact_tick, r.contact_force)
    np.testing.assert_allclose(summed, r.forces, atol=1e-9)
    pads = {model.geom("panda/pad_left").id, model.geom("panda/pad_right").id}
    assert pads & set(r.contact_geom[:, 0].tolist())
    assert model.geom("box_geom").id in set(r.contact_geom[:, 1].tolist())
    # body poses for a viewer: the box rises with the grasp, the tcp body follows the logged tcp
    B = model.nbody
    assert r.body_pos.shape == (R, B, 3) and r.body_quat.shape == (R, B, 4) and len(r.body_names) == B
    np.testing.assert_allclose(np.linalg.norm(r.body_quat, axis=2), 1.0, atol=1e-9)
    box = r.body_names.index("box")
    assert r.body_pos[:, box, 2].max() - r.body_pos[0, box, 2] > 0.05
    assert np.all(r.body_pos[:, 0] == 0)  # the world
    assert r.stiffness.shape == (T, 3, 3) and r.damping.shape == (T, 3, 3) and r.attractors.shape == (T, 3)
    assert np.all(np.linalg.eigvalsh(r.stiffness) > 0)
    # commanded attractor = reference position + K^-1 D v, so it leads the tcp by mm to cm
    lead = np.linalg.norm(r.attractors - r.positions, axis=1)
    assert 1e-4 < np.median(lead) < 0.05


def test_record_rate_and_determinism(pairs, tmp_path):
    policy, params = pairs["reshelving"]
    kw = dict(duration=0.5, settle=0.05, start_noise=0.01, seed=3)
    a = replay(policy, "reshelving", params, record_rate=250.0, **kw)
    b = replay(policy, "reshelving", params, record_rate=250.0, **kw)
    assert len(a.record_t) == 125 and np.allclose(np.diff(a.record_t), 0.004)
    for k in ReplayResult.ARRAYS:
        np.testing.assert_array_equal(getattr(a, k), getattr(b, k), err_msg=k)
    # recording never changes the motion
    c = replay(policy, "reshelving", params, record_rate=None, **kw)
    np.testing.assert_array_equal(a.positions, c.positions)
    assert len(c.record_t) == 0 and c.qpos.shape[0] == 0
    a.save_npz(tmp_path / "r.npz")
    with np.load(tmp_path / "r.npz") as z:
        assert z["qpos"].shape == a.qpos.shape and z["contact_force"].shape == a.contact_force.shape
        assert list(z["body_names"]) == list(a.body_names) and z["body_pos"].shape == a.body_pos.shape
    for bad in (0.0, -5.0, 2000.0, float("nan")):
        with pytest.raises(ValueError, match="record_rate"):
            replay(policy, "reshelving", params, record_rate=bad, duration=0.1)
    with pytest.raises(ValueError, match="controller"):
        replay(policy, "reshelving", params, controller="fast", duration=0.1)
