"""GPPolicy: reproduction, convergence, zero prior far away, uncertainty sum, persistence."""

import json

import numpy as np
import pytest

from ptcore.policy import GPPolicy

A = np.array([0.4, -0.2, 0.3])
B = np.array([0.5, 0.2, 0.3])
T = 5.0


def line_demo(n=501):
    t = np.linspace(0.0, T, n)
    s = (1 - np.cos(np.pi * t / T)) / 2  # starts and ends at rest
    P = A + (B - A) * s[:, None]
    V = (B - A) * (np.pi / (2 * T) * np.sin(np.pi * t / T))[:, None]
    return t, P, V


def dist_to_line(P):
    u = (B - A) / np.linalg.norm(B - A)
    return np.linalg.norm(np.cross(P - A, u), axis=1)


@pytest.fixture(scope="module")
def policy():
    t, P, V = line_demo()
    return GPPolicy().fit(P, V, stamps=t)


def test_fit_returns_self_and_subsamples(policy):
    assert policy.n_labels_ == 300
    assert policy.duration_ == pytest.approx(T)
    assert set(policy.channels_) == {"velocity", "phase_rate", "support"}


def test_reproduces_straight_line(policy):
    t, P, V = line_demo()
    r = policy.rollout(A, dt=0.01, duration=T)
    assert np.abs(r.positions - P[::1]).max() < 2e-3  # same timing as the demonstration
    assert np.linalg.norm(r.positions[-1] - B) < 2e-3
    assert dist_to_line(r.positions).max() < 1e-6


@pytest.mark.parametrize("offset", [(0, 0, 0.1), (0.1, 0, 0), (0, -0.1, 0.0), (0.0, 0.07, -0.07)])
def test_rollout_from_10cm_off_converges(policy, offset):
    r = policy.rollout(A + np.array(offset), dt=0.01, duration=2 * T)
    d = dist_to_line(r.positions)
    assert d[0] > 0.02 or np.linalg.norm(offset) == pytest.approx(0.1)
    assert d[int(2.0 / 0.01)] < 0.01  # within 1 cm of the line after 2 s
    assert np.linalg.norm(r.positions[-1] - B) < 5e-3  # and finishes at the demonstrated goal
    assert r.phases[-1] == pytest.approx(1.0)


def test_zero_motion_far_from_labels(policy):
    out = policy.predict(np.array([[3.0, 3.0, 3.0], [0.45, 0.0, 0.3]]), [0.5, 0.5])
    assert np.abs(out.velocity[0]).max() < 1e-9
    assert abs(out.phase_rate[0]) < 1e-9
    assert out.uncertainty[0] == pytest.approx(1.0)
    assert out.stiffness_scale[0] == pytest.approx(0.2)  # lowered where uncertain
    assert out.uncertainty[1] < 0.1 and out.stiffness_scale[1] == 1.0
    np.testing.assert_allclose(
        out.velocity[1], policy.predict(np.array([0.45, 0.0, 0.3]), 0.5).velocity[0], rtol=1e-9, atol=1e-12
    )


def test_total_variance_is_epistemic_plus_label():
    t, P, V = line_demo()
    var = np.tile(np.array([1e-4, 4e-4, 9e-4]), (len(P), 1)) * np.linspace(0.5, 2.0, len(P))[:, None]
    pol = GPPolicy().fit(P, V, stamps=t, velocity_var=var)
    x, s = P[250], 0.5
    out = pol.predict(x, s)
    np.testing.assert_allclose(out.total_var, out.epistemic_var + out.label_var)
    # at a label the transported part is that label's variance (to the kernel's local averaging)
    np.testing.assert_allclose(out.label_var[0], var[250], rtol=0.05)
    # far away it tends to the variance of the nearest labels and the epistemic part to the prior
    far = pol.predict(B + np.array([0, 0, 2.0]), 1.0)
    np.testing.assert_allclose(far.label_var[0], var[-1], rtol=0.05)
    np.testing.assert_allclose(far.epistemic_var[0], pol.channel_scale_[:3] ** 2, rtol=1e-6)
    assert pol.total_velocity_std(x, s).shape == (1, 3)


def test_orientation_stiffness_gripper_channels():
    t, P, V = line_demo()
    from scipy.spatial.transform import Rotation

    q = Rotation.from_euler("z", np.linspace(0, 1.0, len(P))[:, None]).as_quat()
    q[::2] *= -1  # sign flips must not matter
    K = np.array([np.diag([300.0 + 400 * s, 500.0, 800.0]) for s in np.linspace(0, 1, len(P))])
    D = 2 * np.sqrt(K)
    G = np.where(t > T / 2, 0.0, 0.08)
    pol = GPPolicy().fit(P, V, stamps=t, orientations=q, stiffness=K, damping=D, gripper=G)
    out = pol.predict(P[[100, 400]], [0.2, 0.8], orientation=[0, 0, 0, 1], gripper=0.04)
    ang = Rotation.from_quat(out.orientation).as_euler("xyz")[:, 2]
    np.testing.assert_allclose(ang, [0.2, 0.8], atol=0.02)
    np.testing.assert_allclose(out.stiffness[:, 0, 0], [380, 620], rtol=0.03)
    assert np.all(np.linalg.eigvalsh(out.damping) > 0)
    np.testing.assert_allclose(out.gripper, [0.08, 0.0], atol=0.004)
    # far away: orientation and gripper stay where they are
    far = pol.predict(B + 3.0, 0.5, orientation=[0, 0, 0, 1], gripper=0.04)
    np.testing.assert_allclose(np.abs(far.orientation[0]), [0, 0, 0, 1], atol=1e-9)
    assert far.gripper[0] == pytest.approx(0.04)
    # the attractor makes the steady-state impedance velocity equal the commanded one
    np.testing.assert_allclose(
        out.stiffness @ out.attractor_delta[:, :, None], out.damping @ out.velocity[:, :, None], rtol=1e-9
    )


def test_save_load_roundtrip(tmp_path, policy):
    policy.save(tmp_path / "p")
    meta = json.loads((tmp_path / "p" / "policy.json").read_text())
    assert meta["format"].startswith("ptcore.GPPolicy")
    loaded = GPPolicy.load(tmp_path / "p")
    x = np.array([[0.42, -0.1, 0.31], [1.0, 1.0, 1.0]])
    a, b = policy.predict(x, [0.3, 0.9]), loaded.predict(x, [0.3, 0.9])
    np.testing.assert_array_equal(a.velocity, b.velocity)
    np.testing.assert_array_equal(a.total_var, b.total_var)
    with np.load(tmp_path / "p" / "policy.npz", allow_pickle=False) as z:
        assert "alpha" in z.files
    (tmp_path / "p" / "policy.json").write_text("{not json")
    with pytest.raises(ValueError, match="corrupt"):
        GPPolicy.load(tmp_path / "p")
    with pytest.raises(FileNotFoundError):
        GPPolicy.load(tmp_path / "nothing")


def test_vector_field_shape_and_decay(policy):
    vf = policy.vector_field(center=(0.45, 0.0, 0.3), extent=1.0, n=11, phase=0.5)
    assert vf["velocity"].shape == (11, 11, 3) and vf["total_std"].shape == (11, 11, 3)
    speed = np.linalg.norm(vf["velocity"], axis=-1)
    assert speed[5, 5] > 0.05 and speed[0, 0] < 0.3 * speed[5, 5]


def test_bad_input():
    t, P, V = line_demo(20)
    with pytest.raises(ValueError, match="velocities"):
        GPPolicy().fit(P, V[:5])
    P2 = P.copy()
    P2[3, 1] = np.nan
    with pytest.raises(ValueError, match="NaN"):
        GPPolicy().fit(P2, V)
    with pytest.raises(ValueError, match="not fitted"):
        GPPolicy().predict(P[:1], 0.0)
    with pytest.raises(ValueError, match="stamps"):
        GPPolicy().fit(P, V, stamps=np.zeros(len(P)))
