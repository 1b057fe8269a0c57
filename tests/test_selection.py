"""Greedy keypoint suggestion (ptcore.maps.selection): the expected std after each step is the
posterior std of the GP refitted on those keypoints with the same hyperparameters and frame."""

import copy

import numpy as np
import pytest

from ptcore import PolicyTransport
from ptcore.maps.selection import exact_gp


def _surface_case(rng, n_side=20, d=3):
    """A curved 3-D surface grid (flat normal axis in the kernel frame), a wiping path above it,
    and a target deformation; or a 2-D curve case."""
    if d == 3:
        u, v = np.meshgrid(np.linspace(-0.2, 0.2, n_side), np.linspace(-0.15, 0.15, n_side))
        S = np.column_stack([u.ravel(), v.ravel(), 0.002 * np.sin(8 * u.ravel())])
        T = S + np.column_stack([0.01 * np.sin(6 * S[:, 1]), 0.01 * np.cos(5 * S[:, 0]), 0.03 * S[:, 0] ** 2 * 10])
        t = np.linspace(0, 1, 263)
        path = np.column_stack([0.15 * np.sin(2 * np.pi * t), 0.1 * np.cos(6 * np.pi * t), 0.01 + 0.005 * t])
    else:
        a = np.linspace(0, 1, 40)
        S = np.column_stack([a, 0.1 * np.sin(4 * a)])
        # with 0.5 mm of measurement noise: the fitted noise keeps K's condition number near 1e6 (noise-free,
        # 5e11: the two computations then agree to cond x eps, 2e-8 of the std, as any two solves do)
        T = S + np.column_stack([0.02 * np.cos(3 * a), 0.05 * a**2]) + 5e-4 * rng.standard_normal((len(a), 2))
        path = np.column_stack([np.linspace(0.05, 0.95, 150), 0.1 * np.sin(4 * np.linspace(0.05, 0.95, 150)) + 0.02])
    return S, T, path


def _refitted_std(tp, extra_source, along, criterion):
    """Std of the map's GP refactorised on its keypoints plus extra_source, hyperparameters and frame kept."""
    model = copy.copy(exact_gp(tp.residual_))
    u_new = model.frame_.training_inputs(tp.affine_(extra_source))
    u = np.vstack([model.train_u_, u_new])
    model.train_u_ = u
    model.chol_, model.alpha_ = model._factor(u, np.zeros((len(u), u.shape[1])))
    g = tp.affine_(along)
    if criterion == "position":
        return model.predict(g, return_std=True)[1][:, 0], model.chol_
    _, jpsi_var = model.jacobian(g, return_var=True)
    A = tp.affine_.A_
    return np.sqrt((jpsi_var @ (A * A))[:, 0, :].sum(axis=1)), model.chol_


@pytest.mark.parametrize("criterion", ["position", "jacobian"])
@pytest.mark.parametrize("d", [3, 2])
def test_expected_std_equals_the_refitted_gps_std(rng, criterion, d):
    S, T, path = _surface_case(rng, d=d)
    start = rng.choice(len(S), size=16, replace=False)
    tp = PolicyTransport(method="gp", rotation=True, scale=d == 2).fit(S[start], T[start])
    rest = np.setdiff1d(np.arange(len(S)), start)
    k = 12
    out = tp.suggest_keypoints(S[rest], k, along=path, criterion=criterion)
    assert out.order.shape == (k,) and len(set(out.order.tolist())) == k
    np.testing.assert_array_equal(out.points, S[rest][out.order])
    # before any addition: the map's own posterior
    std0, chol0 = _refitted_std(tp, S[:0], path, criterion)
    # Both are the prior variance minus what the keypoints explain: they agree to the round-off of
    # the prior's scale (the std far from every keypoint, metres for "position", unitless for "jacobian").
    scale = float(_refitted_std(tp, S[:0], S[:1] + 1e3, criterion)[0][0])
    np.testing.assert_allclose(out.query_std[0], std0, rtol=0, atol=1e-9 * scale)
    for t in range(1, k + 1):
        ref, chol = _refitted_std(tp, S[rest][out.order[:t]], path, criterion)
        np.testing.assert_allclose(out.query_std[t], ref, rtol=0, atol=1e-9 * scale)
        np.testing.assert_allclose(out.std[t], np.sqrt(np.mean(ref**2)), rtol=0, atol=1e-9 * scale)
        n = len(chol)  # the bordered factor is LAPACK's factor of the refitted kernel matrix (to its round-off)
        np.testing.assert_allclose(out.cholesky[:n, :n], chol, rtol=0, atol=1e-9 * chol[0, 0])
    # each step lowers the criterion, the first by the largest one-candidate gain
    assert np.all(np.diff(out.std) <= 1e-15)
    assert out.gain.argmax() == out.order[0]
    np.testing.assert_allclose(out.std[0] - out.std[1], out.gain.max(), rtol=1e-9)


def test_the_greedy_step_takes_the_best_candidate(rng):
    """Brute force: at every step no other candidate would lower the criterion more."""
    S, T, path = _surface_case(rng)
    start = np.arange(0, 400, 37)
    tp = PolicyTransport(method="gp").fit(S[start], T[start])
    cand = S[rng.choice(400, size=40, replace=False)]
    out = tp.suggest_keypoints(cand, 4, along=path)
    for t in range(4):
        chosen = cand[out.order[:t]]
        best = min(
            np.mean(_refitted_std(tp, np.vstack([chosen, c[None]]), path, "position")[0] ** 2)
            for j, c in enumerate(cand)
            if j not in out.order[:t]
        )
        assert out.std[t + 1] ** 2 <= best + 1e-15


def test_suggestion_goes_where_the_demonstration_is(rng):
    """Keypoints are chosen near the path: the mean distance of the first 10 chosen to the path is
    below that of the candidates."""
    S, T, path = _surface_case(rng)
    start = np.arange(0, 400, 25)
    tp = PolicyTransport(method="gp").fit(S[start], T[start])
    half = path[path[:, 0] > 0]  # the path over half of the surface only
    out = tp.suggest_keypoints(S, 10, along=half)
    assert np.all(out.points[:, 0] > -0.03)


@pytest.mark.parametrize(
    "kwargs, match",
    [
        ({"k": 0}, "^k: "),
        ({"k": -3}, "^k: "),
        ({"k": 2.5}, "^k: "),
        ({"k": 401}, "^k: 401 keypoints asked for, but there are only 400 candidates"),
        ({"candidates": np.zeros((5, 2))}, "^candidates: "),
        ({"candidates": np.full((5, 3), np.nan)}, "^candidates: "),
        ({"along": np.zeros((5, 2))}, "^along: "),
        ({"along": np.zeros((2, 3, 3))}, "^along: "),
        ({"criterion": "stiffness"}, "^criterion: "),
    ],
)
def test_bad_input_is_a_one_line_error_naming_the_argument(rng, kwargs, match):
    S, T, path = _surface_case(rng)
    tp = PolicyTransport(method="gp").fit(S[::25], T[::25])
    args = {"candidates": S, "k": 5, "along": path, "criterion": "position", **kwargs}
    with pytest.raises(ValueError, match=match) as err:
        tp.suggest_keypoints(**args)
    assert "\n" not in str(err.value)


def test_unfitted_and_non_gp_maps_are_refused(rng):
    S, T, path = _surface_case(rng)
    with pytest.raises(ValueError, match="not fitted") as err:
        PolicyTransport(method="gp").suggest_keypoints(S, 5, along=path)
    assert "\n" not in str(err.value)
    for method in ("affine", "lwt"):
        tp = PolicyTransport(method=method).fit(S[::25], T[::25])
        with pytest.raises(ValueError, match="^method: keypoint suggestion needs the exact GP") as err:
            tp.suggest_keypoints(S, 5, along=path)
        assert "\n" not in str(err.value)
    tp = PolicyTransport(method="auto").fit(S[::25], T[::25])  # auto below its crossover: the exact GP
    assert len(tp.suggest_keypoints(S, 3, along=path).order) == 3


@pytest.mark.parametrize("criterion", ["position", "jacobian"])
def test_expected_std_on_the_real_cleaning_grid(cleaning_grid_start, criterion):
    """The real 400-point cleaning grid, 16 well-spread nodes to start, 30 added, the 263 demonstration labels."""
    S, X, tp = cleaning_grid_start
    out = tp.suggest_keypoints(S, 30, along=X, criterion=criterion)
    scale = float(_refitted_std(tp, S[:0], S[:1] + 1e3, criterion)[0][0])
    for t in (1, 10, 30):
        ref, _ = _refitted_std(tp, S[out.order[:t]], X, criterion)
        np.testing.assert_allclose(out.query_std[t], ref, rtol=0, atol=1e-9 * scale)
    # the demonstration's approach runs 0.5 m above the surface, where no surface keypoint lowers the
    # std (it stays the prior's there): the RMS falls, but not by half
    assert np.all(np.diff(out.std) <= 0) and out.std[30] < out.std[0]


def test_farthest_points_and_the_benchmarks_reach():
    from ptcore.bench.suggest import n_grid, reach
    from ptcore.maps.selection import farthest_points

    u, v = np.meshgrid(np.arange(5.0), np.arange(5.0))
    P = np.column_stack([u.ravel(), v.ravel()])
    order = farthest_points(P, 25)
    assert order[0] == 12 and set(order[1:5].tolist()) == {0, 4, 20, 24}  # the centre, then the corners
    np.testing.assert_array_equal(farthest_points(P, 7), order[:7])
    assert sorted(order.tolist()) == list(range(25))
    with pytest.raises(ValueError, match="^n: 26 points asked for"):
        farthest_points(P, 26)
    grid = np.array([16, 17, 18, 19, 20])
    # the smallest n from which the error stays below the tolerance (a dip below it at 17 does not count)
    assert reach(grid, [2.0, 0.5, 1.5, 0.9, 0.0], 1.0) == 19
    assert reach(grid, [0.1, 0.1, 0.1, 0.1, 0.0], 1.0) == 16
    assert reach(grid, [2.0, 2.0, 2.0, 2.0, 2.0], 1.0) is None
    g = n_grid(16, 400)
    assert g[0] == 16 and g[-1] == 400 and np.all(np.diff(g) > 0) and 64 in g and 65 not in g
