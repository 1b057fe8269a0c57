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


def _difference_variance(model, q, h, e):
    """Var(f(q + h e) - f(q - h e)) per query and output, formed from the kernel differences.

    The same posterior as ``posterior_cov``, but the difference is taken before the quadratic forms:
    ``Var = dk_prior - |L^-1 dk|^2 + dk^T L^-T S L^-1 dk`` with ``dk = k(Z, x+) - k(Z, x-)`` and
    ``dk_prior = 2 s (1 - exp(-|x+ - x-|^2 / 2 l^2))`` (expm1). Adding the four entries of the joint
    covariance instead cancels two O(s) numbers down to O(h^2 Var(f')), which multiplies their rounding
    (eps * cond(K_ZZ + jitter) * s, 3e6 here) by s / (4 h^2 Var(f')) ~ 1e9: a 1e-3 relative error that
    moves with the BLAS kernel (Haswell vs SkylakeX) and the last bits of the fit.
    """
    from scipy.linalg import solve_triangular

    xp, xm = model._standardise(q + h * e), model._standardise(q - h * e)
    a = solve_triangular(model.chol_, model._k(model.inducing_, xp) - model._k(model.inducing_, xm), lower=True)
    r2 = np.sum(((xp - xm) / model.lengthscale_) ** 2, axis=1)
    var = (
        (-2.0 * model.outputscale_ * np.expm1(-0.5 * r2))[None]
        - np.sum(a * a, axis=0)[None]
        + np.einsum("im,cij,jm->cm", a, model.q_cov_, a)
    )
    return (var * model.y_scale_**2).T  # (M, d)


def test_svgp_jacobian_variance_is_the_derivative_process_variance(fitted):
    model, _, _, q = fitted
    _, jvar = model.jacobian(q, return_var=True)
    assert jvar.min() >= 0 and jvar.max() > 0
    # Var((f(x+h e) - f(x-h e)) / 2h) -> Var(d f / d x_j) as h -> 0. Error budget, per entry:
    # - truncation O(h^2): estimated from the same difference at 2h (Richardson: fd(2h) - fd(h) = 3 c h^2);
    # - rounding: eps * cond(K_ZZ + jitter) * (prior derivative variance, jvar at the far query), times 16
    #   for the terms and solves; both bounds together are < 1e-3 of the smallest entry here.
    eps, kappa = np.finfo(float).eps, np.linalg.cond(model.chol_) ** 2
    prior = jvar[-1].max()  # q[-1] is 90 m from the data: the prior's derivative variance
    assert np.linalg.norm(q[-1]) > 100
    h = 1e-3
    for j, e in enumerate(np.eye(2)):
        fd = _difference_variance(model, q, h, e) / (4 * h * h)
        fd2 = _difference_variance(model, q, 2 * h, e) / (16 * h * h)
        bound = np.abs(fd2 - fd) + 16 * eps * kappa * prior  # 3x the truncation estimate |fd2 - fd| / 3
        assert np.all(bound < 1e-3 * jvar[:, :, j].min()), "the check would be too loose to fail"
        err = np.abs(jvar[:, :, j] - fd)
        assert np.all(err <= bound), f"axis {j}: worst error / bound {np.max(err / bound):.2f}"
    # the public joint covariance gives the same difference variance (its own cancellation bounded
    # by the rounding of its entries: eps * cond * prior variance of f, times 4 entries / 4 h^2)
    h = 1e-2
    for e in np.eye(2):
        for m in range(len(q) - 1):
            cov = model.posterior_cov(np.array([q[m] + h * e, q[m] - h * e]))  # (d, 2, 2)
            pair = cov[:, 0, 0] + cov[:, 1, 1] - 2 * cov[:, 0, 1]
            tol = 16 * eps * kappa * model.outputscale_ * model.y_scale_**2
            np.testing.assert_allclose(pair, _difference_variance(model, q[m : m + 1], h, e)[0], rtol=0, atol=tol)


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
    svgp = PolicyTransport(method="svgp").fit(
        src, tgt
    )  # 400 keypoints, 100 inducing (timed by `pt bench svgp-scaling`)
    assert svgp.residual_.inducing_.shape == (100, 3)
    assert svgp.keypoint_rmse <= 2.0 * exact.keypoint_rmse, (svgp.keypoint_rmse, exact.keypoint_rmse)
    demo = np.load(reference_dir / "robot" / "cleaning" / "source.npz")["demo_position"]
    out = svgp.transport(demo, velocities=np.gradient(demo, axis=0))
    ref = exact.transport(demo)
    # same input frame and (nearly) the same hyperparameters: they agree along the whole demo,
    # off the surface too (measured: median 0.01 mm, max 0.3 mm)
    gap = np.linalg.norm(out.positions - ref.positions, axis=1)
    assert np.median(gap) < 1e-4 and gap.max() < 2e-3
    assert out.det_positive_fraction == 1.0
    assert np.all(out.velocity_var >= 0) and out.velocity_var.max() > 0
