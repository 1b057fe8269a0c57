import time

import numpy as np
import pytest

from _maps_common import assert_identical_outputs, fd_jacobian, roundtrip, wave_problem
from ptcore.maps.svgp import SVGPResidual


@pytest.fixture(scope="module")
def fitted():
    x, y, q = wave_problem(n=60, seed=2)
    # fewer inducing points than data so the approximation is really sparse
    model = SVGPResidual(n_inducing=25, n_iter=60, seed=0).fit(x, y)
    return model, x, y, q


def test_svgp_jacobian_mean_matches_finite_differences(fitted):
    model, x, y, q = fitted
    jac = model.jacobian(q)
    assert np.abs(jac).max() > 1e-2  # a real deformation, not zeros
    np.testing.assert_allclose(jac, fd_jacobian(model.predict, q, 1e-4), atol=1e-8)


def test_svgp_jacobian_variance_is_the_derivative_process_variance(fitted):
    model, _, _, q = fitted
    _, jvar = model.jacobian(q, return_var=True)
    assert jvar.min() >= 0 and jvar.max() > 0
    h = 1e-3
    for j, e in enumerate(np.eye(2)):
        # Var((f(x+h e) - f(x-h e)) / 2h) from the joint posterior covariance -> Var(d f / d x_j)
        for m in range(len(q)):
            pts = np.array([q[m] + h * e, q[m] - h * e])
            cov = model.posterior_cov(pts)  # (d, 2, 2)
            fd_var = (cov[:, 0, 0] + cov[:, 1, 1] - 2 * cov[:, 0, 1]) / (4 * h * h)
            np.testing.assert_allclose(jvar[m, :, j], fd_var, rtol=2e-3, atol=1e-10)


def test_svgp_closed_form_matches_gpytorch_predictive(fitted):
    import torch

    model, x, _, q = fitted
    gp, _ = model._torch_model
    xs = torch.from_numpy(model.frame_(q))
    with torch.no_grad():
        f = gp(xs)
        mean = f.mean.numpy().T * model.y_scale_
        var = (f.variance.numpy().T - model.jitter) * model.y_scale_**2  # gpytorch adds jitter to var
    m2, s2 = model.predict(q, return_std=True)
    np.testing.assert_allclose(m2, mean, rtol=1e-9, atol=1e-9)
    np.testing.assert_allclose(s2**2, np.maximum(var, 0), rtol=1e-6, atol=1e-9)


def test_svgp_uncertainty_grows_away_from_data_and_psi_vanishes(fitted):
    model, x, _, _ = fitted
    near = model.predict(x[:5], return_std=True)[1]
    far_mean, far = model.predict(np.array([[500.0, 500.0]]), return_std=True)
    assert far.min() > 10 * near.max()
    assert np.abs(far_mean).max() < 1e-8


def test_svgp_is_deterministic_and_reloads_bit_identically(fitted, tmp_path):
    model, x, y, q = fitted
    again = SVGPResidual(n_inducing=25, n_iter=60, seed=0).fit(x, y)
    np.testing.assert_array_equal(again.predict(q), model.predict(q))
    assert_identical_outputs(model, roundtrip(model, tmp_path), q)
    samples = model.sample(q[:4], 3000, np.random.default_rng(0))
    np.testing.assert_allclose(samples.std(axis=0), model.predict(q[:4], return_std=True)[1], rtol=0.08)


def test_svgp_minibatch_and_adam_paths_run():
    x, y, q = wave_problem(n=80, seed=3)
    a = SVGPResidual(n_inducing=20, n_iter=40, batch_size=32, optimizer="adam", init="subset").fit(x, y)
    b = SVGPResidual(n_inducing=20, n_iter=40, batch_size=32).fit(x, y)
    for model in (a, b):
        assert model.n_iter_ == 40
        assert np.all(np.isfinite(model.predict_with_jacobian(q)[2]))
    # a rigid motion leaves no residual: psi = 0, std 0
    rigid = SVGPResidual(n_iter=5).fit(x, np.zeros_like(x))
    mean, std = rigid.predict(q, return_std=True)
    assert np.abs(mean).max() == 0 and std.max() < 1e-5


def test_svgp_bad_input():
    with pytest.raises(ValueError, match="optimizer"):
        SVGPResidual(optimizer="sgd").fit(np.zeros((3, 2)), np.ones((3, 2)))
    with pytest.raises(ValueError, match="shapes differ"):
        SVGPResidual().fit(np.zeros((3, 2)), np.ones((3, 3)))
    with pytest.raises(ValueError, match="svgp state"):
        SVGPResidual.from_state({}, {})


@pytest.mark.reference
def test_svgp_on_the_cleaning_grid_is_within_2x_of_the_exact_gp(reference_dir):
    from ptcore import PolicyTransport

    src = np.load(reference_dir / "robot" / "cleaning" / "source.npz")["source_points"]
    tgt = np.load(reference_dir / "robot" / "cleaning" / "target_0.npz")["target_points"]
    exact = PolicyTransport(method="gp").fit(src, tgt)
    t0 = time.perf_counter()
    svgp = PolicyTransport(method="svgp").fit(src, tgt)  # 400 keypoints, 100 inducing
    assert svgp.residual_.inducing_.shape == (100, 3)
    assert svgp.keypoint_rmse <= 2.0 * exact.keypoint_rmse, (svgp.keypoint_rmse, exact.keypoint_rmse)
    assert time.perf_counter() - t0 < 60  # generous; timings belong to `pt bench svgp-scaling`
    demo = np.load(reference_dir / "robot" / "cleaning" / "source.npz")["demo_position"]
    out = svgp.transport(demo, velocities=np.gradient(demo, axis=0))
    ref = exact.transport(demo)
    # same input frame and (nearly) the same hyperparameters: they agree along the whole demo,
    # off the surface too (measured: median 0.01 mm, max 0.3 mm)
    gap = np.linalg.norm(out.positions - ref.positions, axis=1)
    assert np.median(gap) < 1e-4 and gap.max() < 2e-3
    assert out.det_positive_fraction == 1.0
    assert np.all(out.velocity_var >= 0) and out.velocity_var.max() > 0
