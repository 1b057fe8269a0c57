"""The invertibility constraint of the GP residuals: a composition of steps with det J > 0."""

import numpy as np
import pytest

from ptcore import PolicyTransport
from ptcore.maps.invertible import largest_step

# The 2-D surfaces on which the exact GP folded (det J > 0 on 97 %, 99 %, 79 % of the labels) and
# its keypoint RMSE there, unconstrained: the constraint must not fold and must not cost accuracy.
FOLDED = {5: 0.589, 8: 0.374, 9: 0.362}


@pytest.fixture(scope="module")
def cases(reference_dir):
    from ptcore.bench.surfaces import load_cases

    return load_cases(reference_dir / "surfaces2d")


def _fit(case, **options):
    tp = PolicyTransport(**options).fit(case["source"], case["target"])
    return tp, tp.transport(case["demo"], velocities=np.gradient(case["demo"], axis=0))


@pytest.mark.parametrize("k", sorted(FOLDED))
@pytest.mark.parametrize("method", ["gp", "svgp"])
def test_the_surfaces_that_folded_do_not_fold_and_keep_their_accuracy(cases, k, method):
    plain, out_plain = _fit(cases[k], method=method, invertible=False)
    assert out_plain.det_positive_fraction < 1.0  # the fold the constraint removes
    assert plain.keypoint_rmse == pytest.approx(FOLDED[k], rel=0.05)
    tp, out = _fit(cases[k], method=method)
    assert tp.residual_.constrained_ and tp.constraint_.startswith("constrained: ")
    assert out.det_positive_fraction == 1.0 and out.jacobian_det.min() > 0
    assert tp.keypoint_rmse < 0.75 * plain.keypoint_rmse  # measured 0.17-0.27 (0.36-0.60 unconstrained)
    # the uncertainty is the fitted GP's, unchanged
    np.testing.assert_allclose(out.position_std, out_plain.position_std, rtol=1e-12)


def test_a_map_that_does_not_fold_is_left_as_it_was(cases):
    plain, out_plain = _fit(cases[0], method="gp", invertible=False)
    tp, out = _fit(cases[0], method="gp")
    assert not tp.residual_.constrained_ and tp.constraint_.startswith("no fold (min det 0.5")
    np.testing.assert_array_equal(out.positions, out_plain.positions)
    np.testing.assert_array_equal(out.jacobian, out_plain.jacobian)


def test_jacobian_of_the_composition_matches_finite_differences(cases):
    tp, _ = _fit(cases[9], method="gp")
    assert len(tp.residual_.steps_.lam_) >= 3
    x = cases[9]["demo"][::17]
    h = 1e-5
    fd = np.stack([(tp.predict(x + h * e) - tp.predict(x - h * e)) / (2 * h) for e in np.eye(2)], axis=-1)
    np.testing.assert_allclose(tp.jacobian(x), fd, atol=1e-6)


def test_a_constrained_map_saves_and_loads_bit_identically(cases, tmp_path):
    tp, out = _fit(cases[9], method="gp")
    back = PolicyTransport.load(tp.save(tmp_path / "m"))
    again = back.transport(cases[9]["demo"], velocities=np.gradient(cases[9]["demo"], axis=0))
    np.testing.assert_array_equal(again.positions, out.positions)
    np.testing.assert_array_equal(again.jacobian, out.jacobian)
    assert back.constraint_ == tp.constraint_
    np.testing.assert_array_equal(back.sample(cases[9]["demo"][:5], n=2), tp.sample(cases[9]["demo"][:5], n=2))


def test_a_state_saved_before_the_constraint_loads_as_the_gp_alone(cases):
    from ptcore.maps.gp import ExactGPResidual

    tp, _ = _fit(cases[0], method="gp")
    arrays, params = tp.residual_.get_state()
    old = {k: v for k, v in params.items() if k not in ("steps", "constraint")}
    old["options"] = {k: v for k, v in old["options"].items() if k not in ("invertible", "min_det")}
    model = ExactGPResidual.from_state({k: v for k, v in arrays.items() if not k.startswith("steps/")}, old)
    assert not model.constrained_ and model.constraint_ == "off"
    with pytest.raises(ValueError, match="gp state: missing entry 'steps' of the invertibility steps"):
        ExactGPResidual.from_state(arrays, {k: v for k, v in params.items() if k != "steps"})


def test_check_points_are_points_where_the_constraint_must_hold_too(cases):
    case = cases[9]
    tp = PolicyTransport(method="gp").fit(case["source"], case["target"], check_points=case["demo"])
    n_grid = PolicyTransport(method="gp").fit(case["source"], case["target"]).residual_.steps_.n_check_
    assert tp.residual_.steps_.n_check_ == n_grid + len(case["demo"])
    assert tp.transport(case["demo"]).det_positive_fraction == 1.0
    with pytest.raises(ValueError, match="check_points: expected 2 columns"):
        PolicyTransport(method="gp").fit(case["source"], case["target"], check_points=np.zeros((4, 3)))
    PolicyTransport(method="lwt").fit(
        case["source"], case["target"], check_points=case["demo"]
    )  # no constraint: ignored


@pytest.mark.parametrize("method", ["gp", "svgp"])
def test_a_warm_refit_keeps_the_constraint_and_carries_the_check_points(cases, method, tmp_path):
    """A map constrained at the fit stays constrained through a warm refit: the steps are fitted again
    (the kernel kept) and the check points given with the fit move with gamma; a rigid motion of the
    targets moves the map rigidly; saved and loaded, the refit is the same."""
    case = cases[9]
    tp = PolicyTransport(method=method).fit(case["source"], case["target"], check_points=case["demo"])
    assert tp.residual_.constrained_
    a = np.deg2rad(20.0)
    R = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    t = np.array([3.0, -2.0])
    new = tp.copy().refit(case["target"] @ R.T + t)
    steps = new.residual_.steps_
    assert steps is not tp.residual_.steps_ and new.residual_.constrained_
    np.testing.assert_allclose(steps.extra_points_, new.affine_(case["demo"]), atol=1e-9)
    # to round-off through the steps' solves (the SVGP's ELBO-optimum response: 2e-6 of a 30-unit scene)
    np.testing.assert_allclose(
        new.predict(case["demo"]), tp.predict(case["demo"]) @ R.T + t, rtol=0, atol=1e-7 if method == "gp" else 1e-5
    )
    out = new.transport(case["demo"], velocities=np.gradient(case["demo"], axis=0))
    assert out.det_positive_fraction == 1.0 and out.jacobian_det.min() > 0
    wobbled = new.copy().refit(case["target"] + np.random.default_rng(0).normal(0.0, 0.3, case["target"].shape))
    assert wobbled.transport(case["demo"]).jacobian_det.min() > 0  # each step's det >= min_det, the product > 0
    back = PolicyTransport.load(tp.save(tmp_path / "m"))
    np.testing.assert_allclose(
        back.refit(case["target"] @ R.T + t).predict(case["demo"]), new.predict(case["demo"]), rtol=0, atol=1e-12
    )


def test_largest_step_keeps_the_det_above_its_bound():
    jac = np.array([[[-2.0, 0.0], [0.0, 0.0]], [[0.5, 0.0], [0.0, 0.5]]])
    lam, det = largest_step(jac, 0.1)  # det(I + lam J) = 1 - 2 lam on the first point: >= 0.1 up to 0.45
    assert lam == pytest.approx(0.45, abs=1 / 128) and lam <= 0.45
    np.testing.assert_allclose(det, [1 - 2 * lam, (1 + 0.5 * lam) ** 2])
    assert largest_step(np.zeros((3, 2, 2)))[0] == 1.0
    assert largest_step(np.array([[[-200.0, 0.0], [0.0, 0.0]]]))[0] == 0.0


def test_exact_gp_searches_its_hyperparameters_on_a_subsample_of_many_keypoints(rng, tmp_path):
    from ptcore.maps.gp import ExactGPResidual, factor_memory_bytes, fit_memory_bytes

    x = rng.uniform(-1, 1, (600, 2))
    y = 0.1 * np.c_[np.sin(2 * x[:, 0]), np.cos(3 * x[:, 1])]
    model = ExactGPResidual(hyper_subsample=150).fit(x, y)
    assert model.hyper_points_ == 150 and model.train_u_.shape == (600, 2)
    assert np.sqrt(np.mean((model.predict(x) - y) ** 2)) < 1e-3
    full = ExactGPResidual(hyper_subsample=None).fit(x, y)
    assert full.hyper_points_ == 600
    np.testing.assert_allclose(model.lengthscale_, full.lengthscale_, rtol=0.5)
    back = PolicyTransport(method="gp", hyper_subsample=150).fit(x, x + y)
    assert PolicyTransport.load(back.save(tmp_path / "m")).residual_.hyper_points_ == 150
    # the bound: the search on the subsample and the one factorisation on all keypoints
    assert factor_memory_bytes(10_000) / 2**30 == pytest.approx(2.235, abs=1e-3)
    assert fit_memory_bytes(10_000, 3) / 2**30 > 8
    with pytest.raises(
        ValueError, match=r"inputs: an exact GP on 3000 keypoints needs about 0.33 GiB \(max_memory_gb=0.1\)"
    ):
        ExactGPResidual(max_memory_gb=0.1).fit(rng.uniform(size=(3000, 3)), rng.uniform(size=(3000, 3)))


@pytest.mark.parametrize("d", [1, 2, 3, 4])
def test_det_polynomial_is_det_of_i_plus_lambda_j(rng, d):
    from ptcore.maps.invertible import det_polynomial

    jac = rng.normal(size=(20, d, d))
    c = det_polynomial(jac)
    for lam in (0.0, 0.37, 1.0):
        np.testing.assert_allclose(c @ lam ** np.arange(d + 1), np.linalg.det(np.eye(d) + lam * jac), atol=1e-12)


def test_the_summary_row_says_whether_the_constraint_acted(cases):
    from ptcore.pipeline.stages import transport_metrics

    tp, out = _fit(cases[9], method="gp")
    assert transport_metrics(tp, out)["map_constraint"].startswith("constrained: 5 steps (first 0.39)")
    tp, out = _fit(cases[9], method="lwt")
    assert transport_metrics(tp, out)["map_constraint"] == "off"
