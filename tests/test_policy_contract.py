"""Every policy kind against the replay's contract (:mod:`ptcore.policy.protocol`): the members,
the command's shapes and dtypes at one query and at a batch, the attractor at the goal, and the
save/load round trip where the kind has one."""

from dataclasses import dataclass

import numpy as np
import pytest

from ptcore import OnlinePolicy, PolicyTransport
from ptcore.library import fuse
from ptcore.policy import (
    COMMAND_SHAPES,
    GPPolicy,
    ObservingPolicy,
    ReplayPolicy,
    TransportedPolicy,
    check_command,
)
from ptcore.sim.replay import replay
from ptcore.sim.scripted import reshelving_demo

KINDS = ("gp", "transported", "online", "fused")


def _rot_z(deg):
    t = np.deg2rad(deg)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


@pytest.fixture(scope="module")
def demo():
    return reshelving_demo()


@pytest.fixture(scope="module")
def source(demo):
    return GPPolicy().fit(**demo)


@pytest.fixture(scope="module")
def keypoints():
    """Eight source keypoints around the workspace and a target turned 10 degrees and shifted 3 cm."""
    S = np.random.default_rng(0).uniform([0.3, -0.3, 0.0], [0.7, 0.3, 0.3], (8, 3))
    c = S.mean(0)
    T = (S - c) @ _rot_z(10.0).T + c + np.array([0.03, -0.02, 0.01])
    return S, T


def _make(kind, demo, source, keypoints):
    S, T = keypoints
    if kind == "gp":
        return source
    if kind == "transported":
        return TransportedPolicy(source, PolicyTransport(method="gp").fit(S, T))
    if kind == "online":
        return OnlinePolicy(source, S, PolicyTransport(method="gp").fit(S, T), blend_time=0.0)
    if kind == "fused":  # two copies of the demonstration 1 mm apart, fused into one policy
        sets = [
            {"positions": demo["positions"] + d, "velocities": demo["velocities"], "stamps": demo["stamps"]}
            for d in (0.0, 0.001)
        ]
        return fuse(sets).policy
    raise AssertionError(kind)


@pytest.fixture(scope="module", params=KINDS)
def policy(request, demo, source, keypoints):
    return request.param, _make(request.param, demo, source, keypoints)


def test_every_kind_is_a_replay_policy(policy):
    kind, p = policy
    assert isinstance(p, ReplayPolicy), kind
    assert isinstance(p, ObservingPolicy) == (kind == "online")
    x0 = p.start_position_
    assert isinstance(x0, np.ndarray) and x0.shape == (3,) and x0.dtype == np.float64
    q0 = p.start_orientation_
    assert q0 is None or (np.shape(q0) == (4,) and abs(np.linalg.norm(q0) - 1.0) < 1e-9)
    assert p.start_gripper_ is None or np.isfinite(float(p.start_gripper_))
    assert np.isfinite(p.duration_) and p.duration_ > 0


def test_an_unfitted_policy_is_not_one():
    assert not isinstance(GPPolicy(), ReplayPolicy)


def test_command_shapes_and_dtypes_at_one_query_and_a_batch(policy, demo):
    kind, p = policy
    x, s = p.start_position_, 0.2
    q = np.array([1.0, 0.0, 0.0, 0.0])
    one = p.predict(x, s, orientation=q, gripper=0.04)  # as the replay asks: one query
    check_command(one, 1, kind)
    m = 7
    X = x + np.linspace(-0.02, 0.02, m)[:, None]
    batch = p.predict(X, np.linspace(0.0, 1.0, m), orientation=np.tile(q, (m, 1)), gripper=np.full(m, 0.04))
    check_command(batch, m, kind)
    # the one-query path is the batch's first row (the replay's fast path and the batch agree)
    row = p.predict(X[:1], np.zeros(1), orientation=q[None], gripper=np.full(1, 0.04))
    one0 = p.predict(X[0], 0.0, orientation=q, gripper=0.04)
    for field in COMMAND_SHAPES:
        a, b = getattr(row, field), getattr(one0, field)
        assert (a is None) == (b is None), field
        if a is not None:
            np.testing.assert_allclose(b, a, rtol=1e-9, atol=1e-12, err_msg=f"{kind}: {field}")
    for field in ("stiffness", "damping"):  # SPD gains
        G = getattr(batch, field)
        np.testing.assert_allclose(G, np.swapaxes(G, 1, 2), atol=1e-9)
        assert np.linalg.eigvalsh(G).min() > 0, (kind, field)


def test_check_command_names_the_field(source):
    out = source.predict(source.start_position_, 0.0)
    check_command(out)
    out.velocity = out.velocity.astype(np.float32)
    with pytest.raises(ValueError, match="velocity must be a float64 array"):
        check_command(out)
    out.velocity = np.zeros((2, 3))
    with pytest.raises(ValueError, match=r"velocity has shape \(2, 3\), expected \(1, 3\)"):
        check_command(out)


def test_zero_velocity_attractor_at_the_goal(policy, demo):
    """At the goal (the demonstration's end point, pushed through the map for the transported kinds,
    phase 1) the commanded velocity is ~0. The demonstration ends at rest (min-jerk segments); the
    tolerance is 2 % of its peak speed (0.3 m/s peak: 6 mm/s, 0.06 mm of drift per 10 ms tick;
    the GP's smoothing of the final deceleration leaves ~1 mm/s at the last label). At the peak
    of the motion the same policy commands most of the peak speed: the check is not met by a
    policy that never moves."""
    kind, p = policy
    speed = np.linalg.norm(demo["velocities"], axis=1)
    peak, i_peak = speed.max(), int(speed.argmax())
    goal, fastest = demo["positions"][-1], demo["positions"][i_peak]
    if kind in ("transported", "online"):
        tp = p.transport if kind == "transported" else p.transport_
        goal, fastest = tp.predict(goal[None])[0], tp.predict(fastest[None])[0]
    s_peak = (demo["stamps"][i_peak] - demo["stamps"][0]) / (demo["stamps"][-1] - demo["stamps"][0])
    assert np.linalg.norm(p.predict(fastest, s_peak).velocity[0]) > 0.8 * peak, kind
    out = p.predict(goal, 1.0)
    assert np.linalg.norm(out.velocity[0]) < 0.02 * peak, kind
    # and the attractor sits on the goal: no spring pulls the robot away from it
    assert np.linalg.norm(out.attractor_delta[0]) < 1e-3, kind


@pytest.mark.parametrize("kind", ["gp", "fused"])
def test_save_load_round_trip(kind, demo, source, keypoints, tmp_path):
    """GP policies (the fused one is one) save as npz + JSON (no pickle) and load to the same
    commands; the push-forward kinds hold a map and a source policy and have no file of their own."""
    p = _make(kind, demo, source, keypoints)
    path = p.save(tmp_path / kind)
    assert sorted(f.name for f in path.iterdir()) == ["policy.json", "policy.npz"]
    with np.load(path / "policy.npz", allow_pickle=False) as z:  # readable without pickle
        assert len(z.files) > 0
    back = GPPolicy.load(path)
    assert isinstance(back, ReplayPolicy)
    X = demo["positions"][::50]
    s = np.linspace(0.0, 1.0, len(X))
    a, b = p.predict(X, s), back.predict(X, s)
    for field in COMMAND_SHAPES:
        va, vb = getattr(a, field), getattr(b, field)
        assert (va is None) == (vb is None), field
        if va is not None:
            # the loaded factor and weights are the saved float64 arrays: the same numbers up to
            # the re-association of a few products
            np.testing.assert_allclose(vb, va, rtol=1e-9, atol=1e-12, err_msg=f"{kind}: {field}")


def test_the_protocol_is_all_the_replay_needs(source):
    """A policy with only the protocol's members (a learned one would look like this) replays: it
    holds the start pose with zero velocity, so the tcp stays within 0.1 mm of it."""

    @dataclass
    class Command:
        velocity: np.ndarray
        attractor_delta: np.ndarray
        phase_rate: np.ndarray
        orientation: np.ndarray | None
        stiffness: np.ndarray
        damping: np.ndarray
        stiffness_scale: np.ndarray
        gripper: np.ndarray | None
        uncertainty: np.ndarray

    class Hold:
        start_position_ = source.start_position_
        start_orientation_ = source.start_orientation_
        start_gripper_ = 0.08
        duration_ = 1.0

        def predict(self, x, phase, orientation=None, gripper=None):
            m = len(np.atleast_2d(x))
            z = np.zeros((m, 3))
            eye = np.broadcast_to(np.eye(3), (m, 3, 3))
            q = None if self.start_orientation_ is None else np.tile(self.start_orientation_, (m, 1))
            return Command(z, z.copy(), np.ones(m), q, 800.0 * eye, 60.0 * eye, np.ones(m), None, np.zeros(m))

    hold = Hold()
    assert isinstance(hold, ReplayPolicy)
    check_command(hold.predict(hold.start_position_, 0.0))
    r = replay(hold, "reshelving", duration=0.5, settle=0.1)
    assert r.positions.shape == (50, 3) and r.stiffness.shape == (50, 3, 3)
    # the IK start (~1 um off) held by 800 N/m against what gravity compensation leaves: ~1 um
    assert np.linalg.norm(r.positions - hold.start_position_, axis=1).max() < 1e-4
