import numpy as np
import pytest
from _maps_common import assert_identical_outputs, fd_jacobian, roundtrip, wave_problem

from ptcore.maps.enn import EnsembleResidual


@pytest.fixture(scope="module")
def fitted():
    x, y, q = wave_problem(n=30, seed=4)
    model = EnsembleResidual(n_models=4, hidden=(16, 16), n_epochs=300, lr=1e-2, seed=0).fit(x, y)
    return model, x, y, q


def test_enn_fits_and_jacobian_matches_finite_differences(fitted):
    model, x, y, q = fitted
    rmse = np.sqrt(np.mean((model.predict(x) - y) ** 2))
    assert rmse < 0.5 * np.sqrt(np.mean(y**2))  # it learned something (300 epochs only)
    np.testing.assert_allclose(model.jacobian(q), fd_jacobian(model.predict, q, 1e-5), atol=1e-8)


def test_enn_mean_variance_and_jacobian_variance_come_from_the_members(fitted):
    model, _, _, q = fitted
    members, member_jac = model._members(q, with_jacobian=True)
    assert members.shape == (4, len(q), 2)
    # each member's Jacobian is its own derivative
    for k in range(4):

        def member_k(z, k=k):
            return model._members(z, with_jacobian=False)[0][k]

        np.testing.assert_allclose(member_jac[k], fd_jacobian(member_k, q, 1e-5), atol=1e-8)
    mean, std, jac, jvar = model.predict_with_jacobian(q)
    np.testing.assert_allclose(mean, members.mean(0), rtol=1e-12)
    np.testing.assert_allclose(std, members.std(0), rtol=1e-12)
    np.testing.assert_allclose(jvar, member_jac.var(0), rtol=1e-12)
    assert jvar.max() > 0 and std.min() > 0  # members differ (different seeds)
    samples = model.sample(q, 10, np.random.default_rng(0))
    assert all(any(np.array_equal(s, m) for m in members) for s in samples)  # a sample is a member


def test_enn_is_deterministic_and_reloads_bit_identically(fitted, tmp_path):
    model, x, y, q = fitted
    again = EnsembleResidual(n_models=4, hidden=(16, 16), n_epochs=300, lr=1e-2, seed=0).fit(x, y)
    np.testing.assert_array_equal(again.predict(q), model.predict(q))
    other = EnsembleResidual(n_models=4, hidden=(16, 16), n_epochs=300, lr=1e-2, seed=1).fit(x, y)
    assert not np.array_equal(other.predict(q), model.predict(q))
    assert_identical_outputs(model, roundtrip(model, tmp_path), q)


def test_enn_bad_input():
    with pytest.raises(ValueError, match="activation"):
        EnsembleResidual(activation="relu").fit(np.zeros((3, 2)), np.ones((3, 2)))
    with pytest.raises(ValueError, match="enn state"):
        EnsembleResidual.from_state({}, {})
    with pytest.raises(ValueError, match="expected shape"):
        EnsembleResidual(n_models=1, n_epochs=1).fit(np.zeros((3, 2)), np.ones((3, 2))).predict(np.zeros((2, 3)))
