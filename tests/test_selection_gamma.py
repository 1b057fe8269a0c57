"""Keypoint suggestion with gamma's uncertainty (ptcore.maps.gamma_basis): the expected std after each
greedy step is the posterior std of the GP with gamma's parameters as explicit basis functions
(Rasmussen & Williams 2006, sec. 2.7), computed by the dense formulas on the chosen keypoints."""

import copy

import numpy as np
import pytest
from scipy.linalg import cho_factor, cho_solve, expm, solve_triangular

from ptcore import PolicyTransport
from ptcore.affine import AffineMap
from ptcore.maps.gamma_basis import BasisTerm, GammaBasis
from ptcore.maps.gp import _JITTER
from ptcore.maps.selection import exact_gp, suggest


def _case(rng, d):
    """A curved 3-D surface grid or a 2-D curve, a path over it, a deformed target with 0.5 mm of
    measurement noise (the fitted noise keeps K's condition number near 1e6; noise-free, 1e12, and
    any two solves then agree only to cond x eps)."""
    if d == 3:
        u, v = np.meshgrid(np.linspace(-0.2, 0.2, 20), np.linspace(-0.15, 0.15, 20))
        S = np.column_stack([u.ravel(), v.ravel(), 0.002 * np.sin(8 * u.ravel())])
        T = S + np.column_stack([0.01 * np.sin(6 * S[:, 1]), 0.01 * np.cos(5 * S[:, 0]), 0.3 * S[:, 0] ** 2])
        t = np.linspace(0, 1, 263)
        path = np.column_stack([0.15 * np.sin(2 * np.pi * t), 0.1 * np.cos(6 * np.pi * t), 0.01 + 0.3 * t])
    else:
        a = np.linspace(0, 1, 60)
        S = np.column_stack([a, 0.3 * np.sin(4 * a)])
        T = S + np.column_stack([0.02 * np.cos(3 * a), 0.05 * a**2])
        s = np.linspace(0.05, 0.95, 150)
        path = np.column_stack([s, 0.3 * np.sin(4 * s) + 0.05])
    return S, T + 5e-4 * rng.standard_normal(S.shape), path


def _dense_std(tp, extra, along, precision=None):
    """(M,) posterior std (RMS over the outputs) of psi + G beta at along, the GP conditioned on the
    map's keypoints plus extra (same frame, hyperparameters, gamma0), by R&W eqs. 2.41-2.42 dense."""
    model = exact_gp(tp.residual_)
    d = tp.dim
    g = tp.affine_(np.vstack([tp.source_, extra]))
    u = model.frame_.training_inputs(g)
    Ky = cho_factor(model.kernel_(u) + (np.exp(model.theta_[d + 1]) + _JITTER) * np.eye(len(u)), lower=True)
    gq = tp.affine_(along)
    ks = model.kernel_(u, model.frame_(gq))
    var = np.exp(model.theta_[d]) - np.einsum("nm,nm->m", ks, cho_solve(Ky, ks))
    basis = GammaBasis.from_affine(tp.affine_, model.x_scale_)
    G, Gq = basis(g), basis(gq)
    n, _, p = G.shape
    KiG = cho_solve(Ky, G.reshape(n, d * p)).reshape(n, d, p)
    H = np.einsum("nip,niq->pq", G, KiG) + (0.0 if precision is None else precision)
    R = Gq - np.einsum("nm,nip->mip", ks, KiG)  # R_i = G_i(x*) - G_i^T K_y^-1 k*
    term = np.einsum("mip,pq,miq->m", R, np.linalg.inv(H), R) / d
    return np.sqrt(var + term) * model.y_scale_


@pytest.mark.parametrize(
    "d, rotation, scale",
    [(3, True, False), (3, True, True), (3, False, False), (2, True, False), (2, True, True), (2, False, True)],
)
def test_expected_std_equals_the_basis_function_gps_std(rng, d, rotation, scale):
    S, T, path = _case(rng, d)
    start = rng.choice(len(S), size=16, replace=False)
    tp = PolicyTransport(method="gp", rotation=rotation, scale=scale).fit(S[start], T[start])
    rest = np.setdiff1d(np.arange(len(S)), start)
    k = 12
    out = tp.suggest_keypoints(S[rest], k, along=path, gamma_uncertainty=True)
    plain = tp.suggest_keypoints(S[rest], k, along=path)
    assert len(set(out.order.tolist())) == k and out.gamma_uncertainty and not plain.gamma_uncertainty
    model = exact_gp(tp.residual_)
    scale_ = np.sqrt(np.exp(model.theta_[d])) * model.y_scale_  # the prior std: the round-off's scale
    for t in range(k + 1):
        ref = _dense_std(tp, S[rest][out.order[:t]], path)
        np.testing.assert_allclose(out.query_std[t], ref, rtol=0, atol=1e-9 * scale_)
        np.testing.assert_allclose(out.std[t], np.sqrt(np.mean(ref**2)), rtol=0, atol=1e-9 * scale_)
    # gamma's term adds to psi's variance before anything is chosen, and each step lowers the total
    assert np.all(out.query_std[0] >= plain.query_std[0] - 1e-12) and out.std[0] > plain.std[0]
    assert np.all(np.diff(out.std) <= 1e-15)
    np.testing.assert_allclose(out.std[0] - out.std[1], out.gain.max(), rtol=1e-9)


def test_the_greedy_step_takes_the_best_candidate(rng):
    """Brute force with the dense formulas: at every step no other candidate lowers the criterion more."""
    S, T, path = _case(rng, 3)
    start = np.arange(0, 400, 37)
    tp = PolicyTransport(method="gp").fit(S[start], T[start])
    cand = S[rng.choice(400, size=40, replace=False)]
    out = tp.suggest_keypoints(cand, 4, along=path, gamma_uncertainty=True)
    for t in range(4):
        chosen = cand[out.order[:t]]
        best = min(
            np.mean(_dense_std(tp, np.vstack([chosen, c[None]]), path) ** 2)
            for j, c in enumerate(cand)
            if j not in out.order[:t]
        )
        assert out.std[t + 1] ** 2 <= best * (1 + 1e-9)


def test_a_finite_prior_on_gammas_parameters(rng):
    """B^-1 > 0 (the low-level suggest's gamma_precision): still the dense posterior, and below the vague one."""
    S, T, path = _case(rng, 3)
    start = rng.choice(len(S), size=16, replace=False)
    tp = PolicyTransport(method="gp").fit(S[start], T[start])
    model = exact_gp(tp.residual_)
    basis = GammaBasis.from_affine(tp.affine_, model.x_scale_)
    precision = np.diag(np.full(basis.n_params, 50.0))
    rest = np.setdiff1d(np.arange(len(S)), start)
    g = tp.affine_
    out = suggest(model, g(S[rest]), g(path), 8, gamma_basis=basis, keypoints=g(tp.source_), gamma_precision=precision)
    vague = tp.suggest_keypoints(S[rest], 8, along=path, gamma_uncertainty=True)
    scale_ = np.sqrt(np.exp(model.theta_[3])) * model.y_scale_
    for t in (0, 1, 8):
        ref = _dense_std(tp, S[rest][out.order[:t]], path, precision)
        np.testing.assert_allclose(out.query_std[t] * 1.0, ref, rtol=0, atol=1e-9 * scale_)
    assert out.std[0] < vague.std[0]


@pytest.mark.parametrize("d, rotation, scale", [(3, True, True), (2, True, True), (3, False, True)])
def test_the_basis_is_gammas_derivative_in_its_parameters(rng, d, rotation, scale):
    """G(x) beta is the first-order change of the fitted gamma: translation, small-angle rotation on
    the target side, relative scale (finite differences of gamma itself)."""
    S = rng.standard_normal((30, d))
    T = S @ expm(np.cross(np.eye(3), [0.1, -0.2, 0.3]))[:d, :d].T * 1.1 + 0.5 if d == 3 else S * 1.1 + 0.5
    affine = AffineMap(rotation=rotation, scale=scale).fit(S, T)
    unit = 0.7
    basis = GammaBasis.from_affine(affine, unit)
    x = rng.standard_normal((5, d))
    G = basis(affine(x))
    assert G.shape == (5, d, basis.n_params) and basis.n_params == d + rotation * (3 if d == 3 else 1) + scale
    eps = 1e-6
    beta = rng.standard_normal(basis.n_params)
    shift, j = beta[:d], d
    turn = np.zeros((d, d))
    if rotation:
        w = beta[j : j + (3 if d == 3 else 1)] / unit
        turn = np.cross(np.eye(3), w) if d == 3 else np.array([[0.0, -w[0]], [w[0], 0.0]])
        j += len(w)
    rel = beta[j] / unit if scale else 0.0

    def moved(h):  # gamma with the parameters moved by h beta: R = exp(h [w]_x) R0, c = c0 (1 + h rel)
        A = (1 + h * rel) * expm(h * turn) @ affine.A_
        return (x - affine.source_mean_) @ A.T + affine.target_mean_ + h * shift

    # central differences: second-order terms cancel, the error is eps^2 |beta|^3 |x| ~ 1e-11
    np.testing.assert_allclose((moved(eps) - moved(-eps)) / (2 * eps), G @ beta, rtol=0, atol=1e-7)


def test_gamma_uncertainty_on_the_real_cleaning_grid(cleaning_grid_start):
    """The real 400-point grid, 16 well-spread nodes to start, 30 added, the 263 labels; and it goes
    elsewhere than psi's criterion alone (where the gamma term pins the rotation)."""
    S, X, tp = cleaning_grid_start
    out = tp.suggest_keypoints(S, 30, along=X, gamma_uncertainty=True)
    model = exact_gp(tp.residual_)
    scale_ = np.sqrt(np.exp(model.theta_[3])) * model.y_scale_
    for t in (1, 10, 30):
        np.testing.assert_allclose(out.query_std[t], _dense_std(tp, S[out.order[:t]], X), rtol=0, atol=1e-9 * scale_)
    assert np.all(np.diff(out.std) <= 1e-15)


def test_bad_input_is_a_one_line_error(rng):
    S, T, path = _case(rng, 3)
    tp = PolicyTransport(method="gp").fit(S[::25], T[::25])
    cases = [
        ({"criterion": "jacobian", "gamma_uncertainty": True}, "^gamma_uncertainty: only with criterion 'position'"),
        ({"gamma_uncertainty": "yes"}, "^gamma_uncertainty: expected True or False"),
    ]
    for kwargs, match in cases:
        with pytest.raises(ValueError, match=match) as err:
            tp.suggest_keypoints(S, 3, along=path, **kwargs)
        assert "\n" not in str(err.value)
    # 3 collinear keypoints do not determine a 3-D rotation (AffineMap falls back to the identity, but
    # its basis still has the rotation's 3 parameters)
    line = np.column_stack([np.linspace(0, 0.3, 3), np.zeros(3), np.zeros(3)])
    with pytest.warns(RuntimeWarning):
        tp = PolicyTransport(method="gp").fit(line, line + 0.01 * np.sin(line * 9))
    with pytest.raises(ValueError, match="^gamma_uncertainty: the observed keypoints do not determine") as err:
        tp.suggest_keypoints(S, 3, along=path, gamma_uncertainty=True)
    assert "\n" not in str(err.value)


def _refactorised(tp, extra):
    """The map's GP refactorised on its keypoints plus extra (hyperparameters, frame and gamma0 kept)
    and those keypoints in gamma's image."""
    model = copy.copy(exact_gp(tp.residual_))
    g = tp.affine_(np.vstack([tp.source_, extra]))
    model.train_u_ = model.frame_.training_inputs(g)
    model.chol_, model.alpha_ = model._factor(model.train_u_, np.zeros_like(g))
    return model, g


@pytest.mark.parametrize("d", [3, 2])
def test_the_updated_scores_are_those_of_a_fresh_start(rng, d):
    """The running greedy order (rank-one updates of the (p x p) term, of its candidates' and rows'
    arrays) is the order of choosing one keypoint at a time, the map refactorised on those chosen so
    far; and the first step's gains are the dense posterior's reductions."""
    S, T, path = _case(rng, d)
    start = rng.choice(len(S), size=16, replace=False)
    tp = PolicyTransport(method="gp").fit(S[start], T[start])
    cand = S[np.setdiff1d(np.arange(len(S)), start)]
    k = 10
    out = tp.suggest_keypoints(cand, k, along=path, gamma_uncertainty=True)
    basis = GammaBasis.from_affine(tp.affine_, exact_gp(tp.residual_).x_scale_)
    g = tp.affine_
    for t in range(k):
        model, keypoints = _refactorised(tp, cand[out.order[:t]])
        free = np.setdiff1d(np.arange(len(cand)), out.order[:t])
        one = suggest(model, g(cand[free]), g(path), 1, gamma_basis=basis, keypoints=keypoints)
        assert free[one.order[0]] == out.order[t]
    dense0 = np.mean(_dense_std(tp, cand[:0], path) ** 2)
    for j in rng.choice(len(cand), size=5, replace=False):
        drop = np.sqrt(dense0) - np.sqrt(np.mean(_dense_std(tp, cand[j : j + 1], path) ** 2))
        np.testing.assert_allclose(out.gain[j], drop, rtol=1e-6, atol=1e-12)


def test_the_updated_state_is_that_of_a_fresh_start(rng):
    """After k steps the (p x p) term's state (M, the rows' R, the candidates' D and T, S) equals the
    state built from scratch on the GP refactorised on the keypoints plus the k chosen."""
    S, T, path = _case(rng, 3)
    start = rng.choice(len(S), size=16, replace=False)
    tp = PolicyTransport(method="gp").fit(S[start], T[start])
    cand = S[np.setdiff1d(np.arange(len(S)), start)]
    out = tp.suggest_keypoints(cand, 9, along=path, gamma_uncertainty=True)
    model, keypoints = _refactorised(tp, cand[out.order])
    basis = GammaBasis.from_affine(tp.affine_, model.x_scale_)
    L, kern = model.chol_, model.kernel_
    uc, uq = model.frame_.training_inputs(tp.affine_(cand)), model.frame_(tp.affine_(path))
    W = solve_triangular(L, kern(model.train_u_, uc), lower=True)
    V = solve_triangular(L, kern(model.train_u_, uq), lower=True)
    fresh = BasisTerm(
        basis(keypoints), basis(tp.affine_(cand)), basis(tp.affine_(path)), L, W, V, kern(uq, uc) - V.T @ W
    )
    run = out.gamma_term
    for name in ("M", "R", "D", "T", "S"):
        a, b = getattr(run, name), getattr(fresh, name)
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-8 * np.abs(b).max(), err_msg=name)


def test_the_keypoints_must_be_the_maps(rng):
    S, T, path = _case(rng, 3)
    tp = PolicyTransport(method="gp").fit(S[::25], T[::25])
    model = exact_gp(tp.residual_)
    basis = GammaBasis.from_affine(tp.affine_, model.x_scale_)
    with pytest.raises(ValueError, match="^keypoints: 15 points for the map's 16 keypoints"):
        suggest(model, tp.affine_(S), tp.affine_(path), 2, gamma_basis=basis, keypoints=tp.affine_(S[::25][:15]))
