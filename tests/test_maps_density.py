"""Bounds that do not depend on keypoint density, method="auto", the exact GP's memory bound."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore import PolicyTransport
from ptcore.maps import gp as gp_module
from ptcore.maps._frame import PrincipalFrame, pairwise_sq, spacing
from ptcore.maps.auto import CROSSOVER, AutoResidual
from ptcore.maps.gp import ExactGPResidual, fit_memory_bytes, tie_flat_lengthscales


def _tilted_plane(n, rng):
    g = np.linspace(-0.15, 0.15, n)
    uv = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    pts = np.c_[uv, 0.0005 * rng.standard_normal(len(uv))]  # 0.5 mm of measurement noise
    return Rotation.from_euler("xy", [20, -10], degrees=True).apply(pts)


@pytest.mark.parametrize("n", [20, 45, 100])
def test_a_denser_grid_of_a_flat_surface_stays_flat(n, rng):
    """The normal of a 30 cm plate with 0.5 mm noise is flat at 400 and at 10,000 keypoints
    (the spacing rule alone stops flattening it from about 2,000 on)."""
    frame = PrincipalFrame().fit(_tilted_plane(n, rng))
    assert frame.flat_.tolist() == [False, False, True]
    normal = Rotation.from_euler("xy", [20, -10], degrees=True).apply([0, 0, 1.0])
    assert abs(frame.axes_[:, 2] @ normal) > 0.999


def test_spacing_by_kd_tree_equals_the_brute_force_one(rng):
    x = rng.uniform(0, 1, (300, 3))
    sq = pairwise_sq(x, x)
    np.fill_diagonal(sq, np.inf)
    assert spacing(x) == pytest.approx(float(np.median(np.sqrt(sq.min(1)))), rel=1e-9)
    assert spacing(x[:1]) == 0.0


def test_flat_axes_take_the_surface_lengthscale():
    out = tie_flat_lengthscales(np.log([0.1, 0.4, 3.0]), np.array([False, False, True]))
    np.testing.assert_allclose(np.exp(out), [0.1, 0.4, 0.2], rtol=1e-12)
    np.testing.assert_allclose(tie_flat_lengthscales(np.log([0.1, 0.4]), np.array([True, True])), np.log([0.1, 0.4]))


def test_cleaning_target_resampled_to_4096_keypoints_does_not_fold(reference_dir):
    """Was det J > 0 on 92 % of the labels with the SVGP (13 % folded with the exact GP at this N)."""
    from ptcore.bench.svgp_scaling import dense_grid

    src = np.load(reference_dir / "robot/cleaning/source.npz")
    tgt = np.load(reference_dir / "robot/cleaning/target_1.npz")["target_points"]
    S, T = dense_grid(src["source_points"], 20, 64), dense_grid(tgt, 20, 64)
    tp = PolicyTransport(method="auto").fit(S, T)
    assert tp.residual_.method_used_ == "svgp" and tp.residual_.model_.frame_.flat_[2]
    out = tp.transport(src["demo_position"])
    assert out.det_positive_fraction == 1.0 and out.jacobian_det.min() > 0.5
    assert tp.keypoint_rmse < 3e-5


def test_no_lengthscale_longer_than_along_the_widest_axis(reference_dir):
    """Reshelving target 3, tag centre + cube corners, no rotation in gamma: the likelihood put
    2.9 m and 1.3 m across the two tags (0.25 m along them) and the map folded 30 cm away."""
    from ptcore.bench.robot import load_case

    S, T, X, *_ = load_case(reference_dir, "reshelving", 3, "default")
    tp = PolicyTransport(method="gp", rotation=False, lengthscale=0.1).fit(S, T)
    ls = tp.residual_.lengthscale_
    assert ls.max() < 0.3  # capped at the first fit's 0.25 m along the widest axis, which then moves a little
    out = tp.transport(X)
    assert out.det_positive_fraction == 1.0
    assert tp.keypoint_rmse < 1e-4


def test_auto_chooses_by_size_and_memory(rng):
    auto = AutoResidual()
    assert auto.choose(CROSSOVER, 3)[0] == "gp" and auto.choose(CROSSOVER + 1, 3)[0] == "svgp"
    method, reason = AutoResidual(max_memory_gb=1e-4).choose(400, 3)
    assert method == "svgp" and "max_memory_gb" in reason
    S = rng.uniform(0, 1, (60, 3))
    T = S + 0.02 * np.sin(3 * S)
    small = PolicyTransport(method="auto", lengthscale=0.3).fit(S, T)
    assert small.residual_.method_used_ == "gp" and isinstance(small.residual_.model_, ExactGPResidual)
    large = PolicyTransport(method="auto", crossover=50, n_iter=20).fit(S, T)
    assert large.residual_.method_used_ == "svgp" and "crossover 50" in large.residual_.reason_
    assert large.keypoint_rmse < 5e-3


def test_auto_saves_and_loads_bit_identically(tmp_path, rng):
    S = rng.uniform(0, 1, (40, 3))
    T = S + 0.02 * np.sin(3 * S)
    x = rng.uniform(0, 1, (10, 3))
    for crossover in (100, 10):
        tp = PolicyTransport(method="auto", crossover=crossover, n_iter=10).fit(S, T)
        path = tp.save(tmp_path / f"map{crossover}")
        back = PolicyTransport.load(path)
        assert back.residual_.method_used_ == tp.residual_.method_used_
        np.testing.assert_array_equal(back.transport(x).jacobian, tp.transport(x).jacobian)


def test_exact_gp_states_and_keeps_its_memory_bound(rng):
    assert fit_memory_bytes(10_000, 3) == 8 * 10_000**2 * 11
    S = rng.uniform(0, 1, (400, 3))
    with pytest.raises(
        ValueError, match=r"inputs: an exact GP on 400 keypoints needs about 0.01 GiB \(max_memory_gb=0.01\)"
    ):
        ExactGPResidual(max_memory_gb=0.01).fit(S, 0.01 * S)


def test_queries_in_blocks_give_the_same_answer(monkeypatch, rng):
    S = rng.uniform(0, 1, (50, 3))
    model = ExactGPResidual(lengthscale=0.4).fit(S, 0.05 * np.sin(3 * S))
    x = rng.uniform(0, 1, (37, 3))
    whole = model.predict_with_jacobian(x)
    monkeypatch.setattr(gp_module, "_QUERY_BLOCK_BYTES", 8 * 50 * 3 * 3 * 4)  # 4 queries per block
    for a, b in zip(whole, model.predict_with_jacobian(x), strict=False):
        np.testing.assert_allclose(a, b, rtol=1e-10, atol=1e-13)


def test_flat_axis_lengthscale_floor_unfolds_the_2d_surfaces(reference_dir):
    """Off a straight source curve psi's normal part decays over the flat axis's lengthscale; below
    0.61 max|psi_n| the map folds there. With the floor at max|psi_n|: 100 % on example3, 4, 6
    (were 93.5 / 96.5 / 92 %); example9 still folds near the curve's end (along-curve compression)."""
    from ptcore.bench.core import surface_cases

    det = {}
    for name, s, t, labels, _ in surface_cases(reference_dir):
        tp = PolicyTransport(method="gp").fit(s, t)
        det[name] = tp.transport(**labels).det_positive_fraction
        if name in ("example3", "example4", "example6"):
            r = tp.residual_
            normal = np.abs((t - tp.affine_(s)) @ r.frame_.axes_[:, r.frame_.flat_]).max()
            assert r.lengthscale_[r.frame_.flat_][0] >= normal * (1 - 1e-9)
    assert [det[f"example{k}"] for k in (0, 1, 2, 3, 4, 6, 7)] == [1.0] * 7
    assert det["example5"] > 0.96 and det["example8"] > 0.98 and det["example9"] > 0.75
