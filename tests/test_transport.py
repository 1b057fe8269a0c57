"""The transportation map and label transport against the paper's equations."""

import warnings

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore import PolicyTransport
from ptcore.rotations import matrix_to_quat, project_to_so3, quat_to_matrix


def _deform3(x):
    """A smooth non-rigid deformation (a bump and a shear), metres."""
    out = x.copy()
    out[:, 2] += 0.05 * np.exp(-np.sum((x[:, :2] - 0.5) ** 2, axis=1) / 0.05)
    out[:, 0] += 0.03 * np.sin(2 * x[:, 1])
    return out


def _deform2(x):
    out = x.copy()
    out[:, 1] += 0.2 * np.sin(1.5 * x[:, 0])
    return out


def _labels(rng, m, d):
    x = rng.uniform(0, 1, (m, d))
    v = rng.normal(size=(m, d))
    return x, v


# ---------------------------------------------------------------- rigid and scaled motions
@pytest.mark.parametrize("method", ["affine", "gp"])
@pytest.mark.parametrize("scaled", [False, True])
def test_rigid_and_scaled_motion_transported_exactly_3d(rng, method, scaled):
    R = Rotation.from_euler("xyz", [0.4, -0.3, 1.1]).as_matrix()
    c = 1.7 if scaled else 1.0
    t = np.array([0.3, -0.2, 0.5])
    S = rng.uniform(0, 1, (25, 3))
    T = c * S @ R.T + t
    tp = PolicyTransport(method=method, scale=scaled).fit(S, T)
    x, v = _labels(rng, 40, 3)
    q = Rotation.random(40, random_state=1).as_quat()
    K = np.diag([1000.0, 500.0, 200.0])
    D = 2 * np.sqrt(K)
    out = tp.transport(x, velocities=v, orientations=q, stiffness=K, damping=D)
    np.testing.assert_allclose(out.positions, c * x @ R.T + t, atol=1e-6)
    np.testing.assert_allclose(out.velocities, c * v @ R.T, atol=1e-6)
    np.testing.assert_allclose(out.jacobian, np.broadcast_to(c * R, (40, 3, 3)), atol=1e-6)
    np.testing.assert_allclose(out.jacobian_det, c**3, rtol=1e-6)
    expected_q = (Rotation.from_matrix(R) * Rotation.from_quat(q)).as_quat()
    # quaternions are defined up to sign
    dots = np.abs(np.sum(out.orientations * expected_q, axis=1))
    np.testing.assert_allclose(dots, 1.0, atol=1e-6)
    np.testing.assert_allclose(out.stiffness, np.broadcast_to(R @ K @ R.T, (40, 3, 3)), atol=1e-6)
    np.testing.assert_allclose(out.damping, np.broadcast_to(R @ D @ R.T, (40, 3, 3)), atol=1e-6)
    assert tp.keypoint_rmse < 1e-6
    assert out.det_positive_fraction == 1.0


def test_rigid_motion_2d(rng):
    a = 0.8
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    S = rng.uniform(0, 10, (12, 2))
    T = S @ R.T + [4.0, -1.0]
    tp = PolicyTransport(method="gp").fit(S, T)
    x, v = _labels(rng, 30, 2)
    K = np.array([[300.0, 50.0], [50.0, 100.0]])
    out = tp.transport(x, velocities=v, stiffness=K)
    np.testing.assert_allclose(out.positions, x @ R.T + [4.0, -1.0], atol=1e-6)
    np.testing.assert_allclose(out.velocities, v @ R.T, atol=1e-6)
    np.testing.assert_allclose(out.stiffness[0], R @ K @ R.T, atol=1e-6)


def test_reflection_is_never_fitted(rng):
    S = rng.uniform(0, 1, (20, 3))
    T = S * [1, 1, -1]  # a mirror image: the best proper rotation is not a reflection
    tp = PolicyTransport(method="affine").fit(S, T)
    assert np.linalg.det(tp.affine_.rotation_) == pytest.approx(1.0)


def test_umeyama_scale_recovered(rng):
    S = rng.uniform(0, 1, (30, 3))
    tp = PolicyTransport(method="affine", scale=True).fit(S, 2.5 * S + 1.0)
    assert tp.affine_.scale_ == pytest.approx(2.5, rel=1e-9)
    np.testing.assert_allclose(tp.affine_.rotation_, np.eye(3), atol=1e-9)


# ------------------------------------------------------------ degenerate keypoint sets
def test_single_keypoint_is_a_translation_with_a_warning():
    with pytest.warns(RuntimeWarning, match="rotation set to identity"):
        tp = PolicyTransport(method="gp").fit([[0.1, 0.2, 0.3]], [[1.0, 1.0, 1.0]])
    np.testing.assert_allclose(tp.predict([[0.0, 0.0, 0.0]]), [[0.9, 0.8, 0.7]], atol=1e-9)
    np.testing.assert_allclose(tp.affine_.rotation_, np.eye(3))


def test_collinear_keypoints_in_3d_warn_and_keep_identity_rotation():
    S = np.array([[0, 0, 0], [1, 0, 0], [2, 0, 0]], dtype=float)
    with pytest.warns(RuntimeWarning, match="rank 1"):
        tp = PolicyTransport(method="affine").fit(S, S + [0, 0, 1])
    np.testing.assert_allclose(tp.affine_.rotation_, np.eye(3))


def test_planar_keypoints_keep_a_unique_rotation(rng):
    # Rank 2 in 3D (e.g. a flat surface): the proper rotation is still unique; no warning.
    S = np.c_[rng.uniform(0, 1, (30, 2)), np.zeros(30)]
    R = Rotation.from_euler("z", 0.7).as_matrix() @ Rotation.from_euler("x", 0.3).as_matrix()
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        tp = PolicyTransport(method="affine").fit(S, S @ R.T)
    np.testing.assert_allclose(tp.affine_.rotation_, R, atol=1e-9)


# ------------------------------------------------------------------ the GP residual
@pytest.fixture(scope="module")
def deformed3():
    rng = np.random.default_rng(3)
    g = np.linspace(0, 1, 8)
    S = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    S = np.c_[S, 0.02 * rng.normal(size=len(S))]
    T = _deform3(S)
    return S, T, PolicyTransport(method="gp").fit(S, T)


def test_gp_matches_keypoints(deformed3):
    S, T, tp = deformed3
    assert tp.keypoint_rmse < 2e-3  # the deformation is 5 cm; matched to the mm
    assert tp.keypoint_rmse < 0.05 * np.sqrt(np.mean(np.sum((T - S) ** 2, 1)))


@pytest.mark.parametrize("dim", [2, 3])
def test_jacobian_matches_central_finite_differences(dim):
    rng = np.random.default_rng(dim)
    S = rng.uniform(0, 1, (40, dim))
    T = _deform3(S) if dim == 3 else _deform2(S)
    tp = PolicyTransport(method="gp", rotation=True).fit(S, T @ np.eye(dim))
    x = rng.uniform(-0.2, 1.2, (15, dim))
    J = tp.jacobian(x)
    h = 1e-4  # smaller steps are dominated by round-off in predict (alpha is large: K is ill-conditioned)
    fd = np.stack([(tp.predict(x + h * e) - tp.predict(x - h * e)) / (2 * h) for e in np.eye(dim)], axis=-1)
    np.testing.assert_allclose(J, fd, atol=1e-6)
    assert np.abs(J - tp.affine_.A_).max() > 1e-2  # the residual contributes: not a vacuous check


def _posterior_cov(model, a, b):
    """Posterior covariance of psi between query sets a and b (normalised units removed)."""
    d = a.shape[1]
    ls, sf2 = np.exp(model.theta_[:d]), np.exp(model.theta_[d])
    ua = model.frame_(a) / ls
    ub = model.frame_(b) / ls
    U = model.train_u_ / ls
    k = lambda p, q: sf2 * np.exp(-0.5 * ((p[:, None] - q[None]) ** 2).sum(-1))
    from scipy.linalg import cho_solve

    return (k(ua, ub) - k(ua, U) @ cho_solve((model.chol_, True), k(U, ub))) * model.y_scale_**2


def test_jacobian_variance_is_the_k11_posterior(deformed3):
    """Var(d psi/dx_j) from eq. derivative_gp equals the finite-difference limit of the posterior
    covariance: [C(x+, x+) + C(x-, x-) - 2 C(x+, x-)] / (2h)^2 (x_j along the base axes, which
    are not the kernel's principal axes, so the K^11 cross terms count too)."""
    _, _, tp = deformed3
    model = tp.residual_
    x = np.array([[0.3, 0.6, 0.05], [1.4, -0.3, 0.2], [0.5, 0.5, 0.5]])
    _, var = model.jacobian(x, return_var=True)
    h = 1e-4
    for j in range(3):
        e = np.zeros(3)
        e[j] = h
        for m in range(len(x)):
            p, q = x[m : m + 1] + e, x[m : m + 1] - e
            fd = (_posterior_cov(model, p, p) + _posterior_cov(model, q, q) - 2 * _posterior_cov(model, p, q))[0, 0] / (
                2 * h
            ) ** 2
            assert var[m, 0, j] == pytest.approx(fd, rel=1e-3, abs=1e-9)
            np.testing.assert_allclose(var[m, :, j], var[m, 0, j])  # shared kernel: same for all outputs


def test_velocity_variance_is_the_papers_formula(deformed3):
    _, _, tp = deformed3
    rng = np.random.default_rng(5)
    x, v = _labels(rng, 10, 3)
    out = tp.transport(x, velocities=v)
    _, jvar = tp.residual_.jacobian(tp.affine_(x), return_var=True)
    axdot = v @ tp.affine_.A_.T
    expected = np.array([[np.sum(jvar[m, i] * axdot[m] ** 2) for i in range(3)] for m in range(10)])
    np.testing.assert_allclose(out.velocity_var, expected, rtol=1e-12)
    assert np.all(out.velocity_var > 0)


def test_far_from_keypoints_phi_is_gamma_and_std_grows(deformed3):
    S, _, tp = deformed3
    direction = np.array([1.0, 0.4, 0.8]) / np.linalg.norm([1.0, 0.4, 0.8])
    dist = np.array([0.7, 0.9, 1.1, 1.4, 5.0, 50.0])  # from the edge of the keypoints outwards
    x = S.mean(0) + dist[:, None] * direction
    mean, std = tp.predict(x, return_std=True)
    assert np.all(np.diff(std[:4, 0]) > 0)  # grows with distance ...
    assert np.all(np.diff(std[:, 0]) >= -1e-12)  # ... until it saturates at the prior std
    assert std[-1, 0] == pytest.approx(np.sqrt(tp.residual_.signal_var_), rel=1e-6)
    np.testing.assert_allclose(mean[-1], tp.affine_(x[-1:])[0], atol=1e-9)
    J = tp.jacobian(x[-1:])
    np.testing.assert_allclose(J[0], tp.affine_.A_, atol=1e-9)  # J -> A out of distribution


def test_std_grows_with_distance_2d():
    rng = np.random.default_rng(7)
    S = rng.uniform(0, 1, (30, 2))
    tp = PolicyTransport(method="gp").fit(S, _deform2(S))
    x = np.c_[np.linspace(1.0, 6.0, 8), np.full(8, 0.5)]
    _, std = tp.predict(x, return_std=True)
    assert np.all(np.diff(std[:, 0]) > 0)
    np.testing.assert_allclose(tp.predict([[100.0, 100.0]]), tp.affine_(np.array([[100.0, 100.0]])), atol=1e-9)


def test_samples_follow_the_posterior(deformed3):
    _, _, tp = deformed3
    x = np.array([[0.5, 0.5, 0.3], [1.3, 0.2, 0.4]])
    samples = tp.sample(x, n=4000, seed=1)
    assert samples.shape == (4000, 2, 3)
    mean, std = tp.predict(x, return_std=True)
    np.testing.assert_allclose(samples.mean(0), mean, atol=4 * std.max() / np.sqrt(4000))
    np.testing.assert_allclose(samples.std(0), std, rtol=0.06)
    np.testing.assert_array_equal(tp.sample(x, n=3, seed=2), tp.sample(x, n=3, seed=2))


def test_gpytorch_backend_reaches_the_same_likelihood(deformed3):
    S, T, tp = deformed3
    other = PolicyTransport(method="gp", backend="gpytorch").fit(S, T)
    assert other.residual_.log_marginal_likelihood_ == pytest.approx(tp.residual_.log_marginal_likelihood_, abs=0.5)
    np.testing.assert_allclose(other.predict(S), tp.predict(S), atol=1e-3)


def test_fixed_hyperparameters_are_kept():
    rng = np.random.default_rng(2)
    S = rng.uniform(0, 1, (20, 3))
    tp = PolicyTransport(method="gp", lengthscale=0.3, signal_std=0.05, noise_std=1e-3, optimize=False).fit(
        S, _deform3(S)
    )
    np.testing.assert_allclose(tp.residual_.lengthscale_, 0.3)
    assert tp.residual_.signal_var_ == pytest.approx(0.05**2)
    assert tp.residual_.noise_var_ == pytest.approx(1e-6)


# --------------------------------------------------------------------- orientation
def test_polar_projection_is_the_closest_rotation(rng):
    J = rng.normal(size=(50, 3, 3))
    R = project_to_so3(J)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-9)
    np.testing.assert_allclose(R @ np.swapaxes(R, 1, 2), np.broadcast_to(np.eye(3), (50, 3, 3)), atol=1e-9)
    # closer than a random rotation, in Frobenius norm
    other = Rotation.random(50, random_state=3).as_matrix()
    assert np.all(np.linalg.norm(J - R, axis=(1, 2)) <= np.linalg.norm(J - other, axis=(1, 2)) + 1e-12)


def test_quaternion_round_trip(rng):
    q = Rotation.random(100, random_state=4).as_quat()
    q[q[:, 3] < 0] *= -1
    np.testing.assert_allclose(matrix_to_quat(quat_to_matrix(q)), q, atol=1e-12)
    np.testing.assert_allclose(quat_to_matrix(q), Rotation.from_quat(q).as_matrix(), atol=1e-12)


def test_orientation_follows_the_local_rotation_of_the_map(deformed3):
    _, _, tp = deformed3
    x = np.array([[0.5, 0.5, 0.02]])
    q = np.array([[0.0, 0.0, 0.0, 1.0]])
    out = tp.transport(x, orientations=q)
    np.testing.assert_allclose(quat_to_matrix(out.orientations)[0], project_to_so3(out.jacobian)[0], atol=1e-12)


# --------------------------------------------------------------------- persistence
@pytest.mark.parametrize("method", ["affine", "gp"])
def test_save_load_is_bit_identical(tmp_path, deformed3, method):
    S, T, _ = deformed3
    tp = PolicyTransport(method=method, scale=True).fit(S, T)
    tp.save(tmp_path / "map")
    loaded = PolicyTransport.load(tmp_path / "map")
    x = np.random.default_rng(0).uniform(-1, 2, (50, 3))
    a, b = tp.transport(x, velocities=x), loaded.transport(x, velocities=x)
    for field in ("positions", "position_std", "velocities", "velocity_var", "jacobian"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    np.testing.assert_array_equal(tp.sample(x[:5], 3, seed=1), loaded.sample(x[:5], 3, seed=1))
    assert loaded.keypoint_rmse == tp.keypoint_rmse
    with pytest.raises(FileExistsError):
        tp.save(tmp_path / "map")
    tp.save(tmp_path / "map", overwrite=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map"]  # no temp dirs left


def test_load_rejects_corrupt_files(tmp_path, deformed3):
    _, _, tp = deformed3
    tp.save(tmp_path / "m")
    (tmp_path / "m" / "arrays.npz").write_bytes(b"not a zip")
    with pytest.raises(ValueError, match="arrays.npz"):
        PolicyTransport.load(tmp_path / "m")
    with pytest.raises(FileNotFoundError):
        PolicyTransport.load(tmp_path / "missing")


# --------------------------------------------------------------------- bad input
@pytest.mark.parametrize(
    "source, target, match",
    [
        (np.zeros((0, 3)), np.zeros((0, 3)), "source: needs at least 1"),
        ([[0, 0, np.nan]], [[0, 0, 0]], "source: contains NaN"),
        ([[0, 0, 0]], [[0, np.inf, 0]], "target: contains NaN or inf"),
        (np.zeros((3, 3)), np.zeros((4, 3)), "target: 4 keypoints .* 3 source"),
        (np.zeros((3, 4)), np.zeros((3, 4)), "source: dimension d must be 2 or 3"),
        (np.zeros((3, 3)), np.zeros((3, 2)), "do not pair"),
        ("abc", [[0, 0, 0]], "source: not a numeric array"),
    ],
)
def test_bad_keypoints(source, target, match):
    with pytest.raises(ValueError, match=match):
        PolicyTransport().fit(source, target)


def test_bad_labels(deformed3):
    _, _, tp = deformed3
    x = np.zeros((2, 3))
    with pytest.raises(ValueError, match="positions: expected 3 columns"):
        tp.transport(np.zeros((2, 2)))
    with pytest.raises(ValueError, match="velocities: expected shape"):
        tp.transport(x, velocities=np.zeros((3, 3)))
    with pytest.raises(ValueError, match="orientations: quaternion 1 has norm"):
        tp.transport(x, orientations=[[0, 0, 0, 1], [0, 0, 0, 1.01]])
    with pytest.raises(ValueError, match="stiffness: matrix 0 is not symmetric"):
        tp.transport(x, stiffness=[[1, 2, 0], [0, 1, 0], [0, 0, 1]])
    with pytest.raises(ValueError, match="damping: matrix 0 is not positive semi-definite"):
        tp.transport(x, damping=np.diag([1.0, -1.0, 1.0]))
    with pytest.raises(ValueError, match="positions: contains NaN"):
        tp.transport([[0, 0, np.nan]])


def test_unknown_method_and_unfitted_use():
    with pytest.raises(ValueError, match="method: unknown transport method 'nope'"):
        PolicyTransport(method="nope")
    with pytest.raises(ValueError, match="not fitted"):
        PolicyTransport().predict([[0, 0, 0]])
    tp = PolicyTransport(method="affine").fit(np.eye(3), np.eye(3))
    with pytest.raises(ValueError, match="orientations: only supported for 3D"):
        PolicyTransport(method="affine").fit(np.eye(2), np.eye(2)).transport(
            np.zeros((1, 2)), orientations=[[0, 0, 0, 1]]
        )
    assert tp.keypoint_rmse == pytest.approx(0.0, abs=1e-12)


# ------------------------------------------------------------- the paper's real data
def test_reference_cleaning_case(reference_dir):
    """Real robot cleaning (400 gridded keypoints, 263 labels): property (i), (ii) and the
    distance to the authors' planned rollout (another implementation: centimetres expected)."""
    src = np.load(reference_dir / "robot/cleaning/source.npz")
    X, Q, S = src["demo_position"], src["demo_quaternion"], src["source_points"]
    from ptcore.bench.robot import quat_angle_deg

    def tool_vs_normal(positions, quats, grid):
        """Angle (deg) of the tool's z axis to the downward normal of the surface under it."""
        z = Rotation.from_quat(quats).as_matrix()[:, :, 2]
        out = []
        for p, zi in zip(positions, z, strict=False):
            near = grid[np.argsort(np.linalg.norm(grid - p, axis=1))[:16]]
            n = np.linalg.svd(near - near.mean(0))[2][-1]
            out.append(np.degrees(np.arccos(min(1.0, abs(zi @ n)))))
        return np.array(out)

    # (mean distance, median angle to the authors' plan in deg) measured 0.8-1.9 cm, 3.4-5.9 deg
    for k, (dist_max, angle_med) in enumerate([(0.025, 4.5), (0.035, 5.5), (0.045, 7.0)]):
        tgt = np.load(reference_dir / f"robot/cleaning/target_{k}.npz")
        T = tgt["target_points"]
        tp = PolicyTransport(method="gp").fit(S, T)
        out = tp.transport(X, velocities=np.gradient(X, axis=0), orientations=Q, stiffness=np.eye(3) * 500)
        assert tp.keypoint_rmse < 1e-3
        assert out.det_positive_fraction == 1.0  # property (ii) on every label
        assert np.mean(np.linalg.norm(out.positions - tgt["rollout_position"], axis=1)) < dist_max
        assert np.median(quat_angle_deg(out.orientations, tgt["rollout_quaternion"])) < angle_med
        # the tool keeps its pose to the surface: 6.4 deg off the normal on the source, 5.4-9.8 on the
        # targets, which are tilted by up to 23 deg (the untransported orientation would be that far off)
        assert np.median(tool_vs_normal(out.positions, out.orientations, T)) < 11.0
        assert np.all(out.position_std >= 0)
    assert np.median(tool_vs_normal(X, Q, S)) == pytest.approx(6.35, abs=0.1)
