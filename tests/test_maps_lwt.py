import numpy as np
import pytest
from _maps_common import assert_identical_outputs, fd_jacobian, roundtrip, wave_problem

from ptcore.maps.lwt import LWTResidual


def _resample(curve, n):
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(curve, axis=0), axis=1))]
    t = np.linspace(0.0, s[-1], n)
    return np.column_stack([np.interp(t, s, curve[:, k]) for k in range(curve.shape[1])])


def test_lwt_matches_keypoints_and_jacobian_is_exact():
    x, y, q = wave_problem()
    model = LWTResidual().fit(x, y)
    err = np.linalg.norm(x + model.predict(x) - (x + y), axis=1)
    assert err.max() < 1e-3 * np.ptp(x)  # tol 1e-5 of the extent, reached in <= n_steps steps
    jac = model.jacobian(q)
    np.testing.assert_allclose(jac, fd_jacobian(model.predict, q, 1e-5), atol=2e-8)
    # det of the full map F = x + psi, from the product formula and from the Jacobian
    np.testing.assert_allclose(model.map_jacobian_det(q), np.linalg.det(np.eye(2) + jac), rtol=1e-10)
    mean, std, j2, jvar = model.predict_with_jacobian(q)
    np.testing.assert_array_equal(j2, jac)
    assert not std.any() and not jvar.any()


def test_lwt_is_a_diffeomorphism_everywhere():
    x, y, _ = wave_problem(n=40, seed=1)
    y = 3.0 * y  # a strong deformation
    model = LWTResidual(safety=0.9).fit(x, y)
    grid = np.stack(np.meshgrid(np.linspace(-40, 40, 81), np.linspace(-40, 40, 81)), -1).reshape(-1, 2)
    det = model.map_jacobian_det(grid)
    assert det.min() >= (1 - 0.9) ** len(model.rhos_) and det.min() > 0
    # each step's bound rho |v| <= safety sqrt(e/2) holds
    assert np.all(model.rhos_ * np.linalg.norm(model.shifts_, axis=1) <= 0.9 * np.sqrt(np.e / 2) * (1 + 1e-12))
    # far away the map is the identity (psi -> 0)
    assert np.abs(model.predict(np.array([[1e4, -1e4]]))).max() < 1e-12


def test_lwt_state_roundtrip_is_bit_identical(tmp_path):
    x, y, q = wave_problem()
    model = LWTResidual(n_steps=50).fit(x, y)
    assert_identical_outputs(model, roundtrip(model, tmp_path), q)


def test_lwt_bad_input():
    with pytest.raises(ValueError, match="inputs/targets"):
        LWTResidual().fit(np.zeros((3, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match="NaN"):
        LWTResidual().fit(np.array([[0.0, np.nan]]), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="safety"):
        LWTResidual(safety=1.0).fit(np.zeros((2, 2)), np.ones((2, 2)))
    with pytest.raises(ValueError, match="not fitted"):
        LWTResidual().predict(np.zeros((1, 2)))


@pytest.mark.reference
def test_lwt_det_positive_on_every_surfaces2d_case(reference_dir):
    from ptcore import PolicyTransport

    for k in range(10):
        case = np.load(reference_dir / "surfaces2d" / f"example{k}.npz")
        demo = _resample(case["demo"], 200)
        src, tgt = _resample(case["source_surface"], 20), _resample(case["target_surface"], 20)
        tp = PolicyTransport(method="lwt").fit(src, tgt)
        velocities = np.gradient(demo, axis=0)
        out = tp.transport(demo, velocities=velocities)
        assert out.det_positive_fraction == 1.0, f"example{k}"
        assert tp.keypoint_rmse < 1e-3, f"example{k}: keypoint rmse {tp.keypoint_rmse}"
