"""match(): known permutation + smooth deformation recovered exactly; outliers; residual; bad input."""

import numpy as np
import pytest

from ptcore.keypoints import match


def grid_surface(n=20):
    u = np.linspace(0, 1, n)
    U, V = np.meshgrid(u, u)
    return np.column_stack([0.3 * U.ravel(), 0.25 * V.ravel(), 0.02 * np.sin(3 * U.ravel())])


def deform(P):
    x, y, z = P.T
    Q = np.column_stack([x + 0.02 * np.sin(6 * y), y + 0.015 * np.cos(5 * x), z + 0.03 * np.sin(4 * x) * np.cos(3 * y)])
    A = np.array([[0.95, 0.1, 0.0], [-0.08, 1.05, 0.02], [0.0, 0.05, 1.0]])
    return Q @ A.T + [0.1, -0.05, 0.2]


@pytest.mark.parametrize("kind", ["grid", "random"])
def test_permutation_and_smooth_deformation_exact(kind):
    rng = np.random.default_rng(1)
    S = grid_surface() if kind == "grid" else rng.uniform(size=(400, 3)) * [0.3, 0.25, 0.05]
    perm = rng.permutation(400)
    T = deform(S)[perm]  # T[k] is the image of S[perm[k]]
    res = match(S, T)
    source, target = res  # unpacks as a pair
    assert len(res) == 400 and np.all(perm[res.target_index] == res.source_index)
    np.testing.assert_array_equal(source, S[res.source_index])
    np.testing.assert_array_equal(target, T[res.target_index])
    np.testing.assert_array_equal(res.source_index, np.arange(400))  # in source order
    assert res.residual < 1e-4 and res.rejected.size == 0
    np.testing.assert_allclose(res.registered, deform(S), atol=1e-4)


def test_assignment_method_on_affine_plus_noise():
    rng = np.random.default_rng(2)
    S = grid_surface()
    perm = rng.permutation(400)
    A = np.array([[0.9, 0.2, 0.0], [-0.15, 1.1, 0.0], [0.0, 0.0, 1.2]])
    T = (S @ A.T + [0.3, 0.1, -0.1] + 0.0005 * rng.normal(size=S.shape))[perm]
    res = match(S, T, method="assignment")
    assert np.all(perm[res.target_index] == res.source_index) and len(res) == 400
    assert 3e-4 < res.residual < 2e-3  # the noise, seen through the residual


@pytest.mark.parametrize("kind", ["replace", "add", "source"])
def test_five_percent_outliers(kind):
    rng = np.random.default_rng(3)
    S = grid_surface()
    perm = rng.permutation(400)
    T = deform(S)[perm]
    truth = perm.copy()  # truth[k] = source row of target row k, -1 for outliers
    lo, hi = T.min(0), T.max(0)
    if kind == "replace":
        out = rng.choice(400, 20, replace=False)
        T[out] = rng.uniform(lo, hi, size=(20, 3))
        truth[out] = -1
    elif kind == "add":
        T = np.vstack([T, rng.uniform(lo, hi, size=(20, 3))])
        truth = np.concatenate([truth, -np.ones(20, int)])
    else:  # outliers among the source points
        out = rng.choice(400, 20, replace=False)
        S = S.copy()
        S[out] = rng.uniform(S.min(0), S.max(0), size=(20, 3))
        truth[np.isin(truth, out)] = -1
    res = match(S, T)
    correct = truth[res.target_index] == res.source_index
    inliers = int((truth >= 0).sum())
    assert correct.mean() >= 0.95  # of the pairs returned
    assert correct.sum() >= 0.95 * inliers  # of the true pairs there were


def test_residual_grows_with_mismatch():
    S = grid_surface(10)
    T = S.copy()
    assert match(S, T).residual < 1e-6
    rng = np.random.default_rng(0)
    noisy = match(S, T + 0.005 * rng.normal(size=T.shape), reject=False)
    assert noisy.residual > 1e-3


def test_bad_input():
    S = grid_surface(5)
    with pytest.raises(ValueError, match="NaN"):
        match(S, np.vstack([S[:-1], [np.nan, 0, 0]]))
    with pytest.raises(ValueError, match="2-D and target 3-D"):
        match(S[:, :2], S)
    with pytest.raises(ValueError, match="method must be one of"):
        match(S, S, method="icp")
    with pytest.raises(ValueError, match="n >= 3"):
        match(S[:2], S)
