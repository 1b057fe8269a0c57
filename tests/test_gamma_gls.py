"""gamma_fit="gls" (ptcore.maps.gamma_gls): the map's gamma is the generalised least-squares estimate
of gamma's parameters given the GP's kernel and noise, beta = (H K_y^-1 H^T)^-1 H K_y^-1 y (Rasmussen &
Williams 2006, sec. 2.7, vague prior), checked against that formula computed densely here."""

import numpy as np
import pytest
from scipy.linalg import expm

from ptcore import PolicyTransport
from ptcore.affine import AffineMap
from ptcore.maps.gamma_basis import GammaBasis
from ptcore.maps.gamma_gls import gls_step, stationary_gls_affine
from ptcore.maps.gp import _JITTER
from ptcore.maps.selection import exact_gp


def _case(d, seed=0):
    """A curved 3-D grid or a 2-D curve, moved by a similarity and deformed smoothly, with 0.5 mm of
    measurement noise (K_y's condition number stays near 1e6, so solves agree to ~1e-10)."""
    rng = np.random.default_rng(seed)
    if d == 3:
        u, v = np.meshgrid(np.linspace(-0.2, 0.2, 8), np.linspace(-0.15, 0.15, 8))
        S = np.column_stack([u.ravel(), v.ravel(), 0.03 * np.sin(8 * u.ravel())])
        a = 0.2
        R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
        bend = np.column_stack([0.01 * np.sin(6 * S[:, 1]), 0.01 * np.cos(5 * S[:, 0]), 0.3 * S[:, 0] ** 2])
    else:
        t = np.linspace(0, 1, 40)
        S = np.column_stack([t, 0.3 * np.sin(4 * t)])
        a = 0.2
        R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
        bend = np.column_stack([0.02 * np.cos(3 * t), 0.05 * t**2])
    T = 1.05 * S @ R.T + 0.1 + bend + 5e-4 * rng.standard_normal(S.shape)
    return S, T


def _dense(tp, S, T, affine):
    """(beta, basis) of R&W's formula linearised about ``affine``, K_y built from the map's kernel."""
    model = exact_gp(tp.residual_)
    d = S.shape[1]
    Ky = model.kernel_(model.train_u_) + (np.exp(model.theta_[d + 1]) + _JITTER) * np.eye(len(S))
    basis = GammaBasis.from_affine(affine, model.x_scale_)
    H = basis(affine(S)).reshape(len(S) * d, -1)  # H^T: (N d, p), rows per keypoint then output
    Kinv = np.kron(np.linalg.inv(Ky), np.eye(d))  # the outputs share K_y
    y = (T - affine(S)).reshape(-1)
    return np.linalg.solve(H.T @ Kinv @ H, H.T @ Kinv @ y), basis, Ky


def _fit(S, T, rotation, scale, gamma_fit, **options):
    return PolicyTransport(
        method="gp", rotation=rotation, scale=scale, invertible=False, gamma_fit=gamma_fit, **options
    ).fit(S, T)


@pytest.mark.parametrize("d", [2, 3])
def test_translation_is_rw_formula_and_posterior_mean(d):
    # gamma a translation: linear in beta, one GLS step is the estimate; the map's mean is R&W eq. 2.41's
    S, T = _case(d)
    kabsch = _fit(S, T, False, False, "kabsch")
    gls = _fit(S, T, False, False, "gls")
    beta, _, Ky = _dense(kabsch, S, T, kabsch.affine_)
    assert np.max(np.abs(beta)) > 1e-4  # the weighting moves it: the test can tell the two apart
    np.testing.assert_allclose(gls.affine_.target_mean_ - kabsch.affine_.target_mean_, beta, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(gls.affine_.A_, kabsch.affine_.A_)
    # posterior mean: H*^T beta + k*^T K_y^-1 (y - H^T beta), about Kabsch's gamma
    model = exact_gp(kabsch.residual_)
    x = S[::3] + 0.01
    ks = model.kernel_(model.frame_(kabsch.affine_(x)), model.train_u_)
    y = T - kabsch.affine_(S)
    mean = kabsch.affine_(x) + beta + ks @ np.linalg.solve(Ky, y - beta)
    np.testing.assert_allclose(gls.predict(x), mean, rtol=0, atol=1e-9)


@pytest.mark.parametrize("d, scale", [(3, False), (3, True), (2, False), (2, True)])
def test_rotation_is_rw_formula_about_kabsch(d, scale):
    # rotation is not linear in its angles: the map's gamma is R&W's formula linearised about the
    # Kabsch fit (GammaBasis's parameters), applied exactly; the residual is then refitted on it
    S, T = _case(d)
    kabsch = _fit(S, T, True, scale, "kabsch")
    gls = _fit(S, T, True, scale, "gls")
    beta, basis, Ky = _dense(kabsch, S, T, kabsch.affine_)
    spread = np.sqrt(np.mean(np.sum((S - S.mean(0)) ** 2, axis=1)))
    assert np.max(np.abs(np.einsum("nip,p->ni", basis(kabsch.affine_(S)), beta))) > 1e-4 * spread
    unit, p = basis.unit, len(beta)
    angle = beta[d : d + (3 if d == 3 else 1)] / unit
    W = np.array([[0, -angle[2], angle[1]], [angle[2], 0, -angle[0]], [-angle[1], angle[0], 0]]) if d == 3 else None
    R = expm(W) if d == 3 else np.array([[np.cos(angle[0]), -np.sin(angle[0])], [np.sin(angle[0]), np.cos(angle[0])]])
    c = 1.0 + beta[p - 1] / unit if scale else 1.0
    np.testing.assert_allclose(gls.affine_.A_, c * R @ kabsch.affine_.A_, rtol=0, atol=1e-9)
    np.testing.assert_allclose(gls.affine_.target_mean_, kabsch.affine_.target_mean_ + beta[:d], rtol=0, atol=1e-9)
    np.testing.assert_allclose(np.linalg.det(gls.affine_.rotation_), 1.0, atol=1e-12)
    # the residual is refitted on the GLS gamma with the same kernel (R&W eq. 2.41's mean about it)
    model = exact_gp(gls.residual_)
    x = S[::3] + 0.01
    ks = model.kernel_(model.frame_(gls.affine_(x)), model.train_u_)
    mean = gls.affine_(x) + ks @ np.linalg.solve(Ky, T - gls.affine_(S))
    np.testing.assert_allclose(gls.predict(x), mean, rtol=0, atol=1e-9)


@pytest.mark.parametrize("d, scale", [(3, False), (2, True)])
def test_stationary_gls_is_a_fixed_point_of_rw_formula(d, scale):
    # iterated, the step stops where R&W's formula linearised about the result moves it no more
    S, T = _case(d)
    kabsch = _fit(S, T, True, scale, "kabsch")
    model = exact_gp(kabsch.residual_)
    affine, steps = stationary_gls_affine(kabsch.affine_, model.chol_, model.x_scale_, S, T)
    step, basis = gls_step(affine, model.chol_, model.x_scale_, S, T)
    beta, _, _ = _dense(kabsch, S, T, affine)
    np.testing.assert_allclose(step, beta, rtol=0, atol=1e-9 * (1 + np.max(np.abs(beta))))
    spread = np.sqrt(np.mean(np.sum((S - S.mean(0)) ** 2, axis=1)))
    assert steps > 2
    assert np.max(np.abs(np.einsum("nip,p->ni", basis(affine(S)), beta))) < 1e-9 * spread


def test_noise_dominating_tends_to_least_squares():
    # K_y -> sn2 I: the GLS estimate tends to ordinary least squares (Kabsch), the gap as sf2 / sn2
    S, T = _case(3)
    kabsch = AffineMap(rotation=True).fit(S, T)
    gaps = []
    for noise in (1e-1, 1.0, 10.0):
        gls = _fit(S, T, True, False, "gls", optimize=False, lengthscale=0.1, signal_std=1e-2, noise_std=noise)
        gaps.append(np.max(np.abs(gls.affine_(S) - kabsch(S))))
    assert gaps[0] > 1e-5
    # once sn2 dominates (noise std 10x the signal's and more), each tenfold noise std divides the gap by
    # 100 (sf2 / sn2, the first term of K_y^-1 = (I - K / sn2 + ...) / sn2): measured 94.3, then 99.9
    assert 80 < gaps[0] / gaps[1] < 120 and 90 < gaps[1] / gaps[2] < 110
    assert gaps[2] < 1e-7


def test_default_is_kabsch_and_options_checked():
    S, T = _case(3)
    tp = PolicyTransport(method="gp", invertible=False).fit(S, T)
    affine = AffineMap(rotation=True).fit(S, T)
    for name in ("A_", "source_mean_", "target_mean_"):
        np.testing.assert_array_equal(getattr(tp.affine_, name), getattr(affine, name))
    with pytest.raises(ValueError, match="gamma_fit"):
        PolicyTransport(method="gp", gamma_fit="ols")
    with pytest.raises(ValueError, match="gamma_fit"):
        PolicyTransport(method="svgp", gamma_fit="gls")


def test_save_load_and_warm_refit(tmp_path):
    S, T = _case(3)
    tp = PolicyTransport(method="gp", gamma_fit="gls").fit(S, T)
    x = S[::5] + 0.005
    back = PolicyTransport.load(tp.save(tmp_path / "map"))
    np.testing.assert_array_equal(back.predict(x), tp.predict(x))
    # a warm refit re-estimates gamma by GLS too: to the fitted targets it gives the map back
    refit = back.refit(T)
    np.testing.assert_allclose(refit.affine_(x), tp.affine_(x), rtol=0, atol=1e-10)
    np.testing.assert_allclose(refit.predict(x), tp.predict(x), rtol=0, atol=1e-9)
    # and to moved targets it is the GLS estimate of a fresh fit with the same hyperparameters
    T2 = T + np.array([0.01, -0.02, 0.005])
    moved = back.refit(T2)
    np.testing.assert_allclose(moved.affine_(x), tp.affine_(x) + np.array([0.01, -0.02, 0.005]), atol=1e-9)


def test_auto_below_its_crossover_is_the_gp_map():
    S, T = _case(3)
    gp = PolicyTransport(method="gp", gamma_fit="gls", invertible=False).fit(S, T)
    auto = PolicyTransport(method="auto", gamma_fit="gls", invertible=False).fit(S, T)
    assert auto.residual_.method_used_ == "gp"
    # auto's GP is fitted without the shared source inputs: its optimum agrees to the search's
    # tolerance, not the bit (measured 1e-9 in A); the GLS step (~1e-2 here) is far above that
    np.testing.assert_allclose(auto.affine_.A_, gp.affine_.A_, rtol=0, atol=1e-6)
    assert np.max(np.abs(auto.affine_.A_ - AffineMap(rotation=True).fit(S, T).A_)) > 1e-3
