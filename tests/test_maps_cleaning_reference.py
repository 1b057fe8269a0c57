"""The exact GP map on the real 400-keypoint cleaning case gives today's numbers.

``tests/data/cleaning_gp_reference.npz`` holds the keypoint RMSE, transported labels and det J of
``PolicyTransport(method="gp")`` on every cleaning target, computed with the map before its
likelihood, start and constraint check were made faster (commit 23625b2). The hyperparameters are an
L-BFGS-B optimum (ftol 1e-9 on an NLL of about -1,600), so any change in the rounding of the
gradient or in the start moves them by up to ~1e-4 in log units; the labels move by a fraction of
the bounds below (2.4e-7 m, 7e-5 deg at most here), far below the keypoints' 1e-5 m RMSE and the
data's millimetres. A change in the model (kernel, bounds, constraint) moves them by orders more.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore import PolicyTransport
from ptcore._threads import blas_guard
from ptcore.bench.core import cleaning_cases

REFERENCE_FILE = Path(__file__).parent / "data" / "cleaning_gp_reference.npz"
POSITION_TOL = 1e-6  # m
ANGLE_TOL_DEG = 1e-4


def _angle_deg(q1, q2):
    """Rotation angle between unit quaternions (M, 4), either sign, accurate near 0 (no arccos)."""
    sign = np.where(np.sum(q1 * q2, axis=-1) < 0, -1.0, 1.0)[:, None]
    chord = np.linalg.norm(q1 - sign * q2, axis=-1)
    return np.degrees(4.0 * np.arcsin(np.clip(chord / 2.0, 0.0, 1.0)))


def test_cleaning_map_gives_the_reference_numbers(reference_dir):
    ref = np.load(REFERENCE_FILE)
    cases = list(cleaning_cases(reference_dir))
    assert len(cases) == 3
    with blas_guard(True):
        for name, s, t, labels, _ in cases:
            tp = PolicyTransport(method="gp").fit(s, t)
            out = tp.transport(**labels)
            assert abs(tp.keypoint_rmse - float(ref[f"{name}/keypoint_rmse"])) < 1e-9, name
            np.testing.assert_allclose(out.positions, ref[f"{name}/positions"], rtol=0, atol=POSITION_TOL)
            np.testing.assert_allclose(out.position_std, ref[f"{name}/position_std"], rtol=0, atol=1e-5)
            np.testing.assert_allclose(out.jacobian_det, ref[f"{name}/jacobian_det"], rtol=0, atol=1e-5)
            # a velocity (below 0.3 m/s here) turned by 1e-4 deg and stretched by 1e-5 moves by < 4e-6 m/s
            np.testing.assert_allclose(out.velocities, ref[f"{name}/velocities"], rtol=0, atol=4e-6)
            assert _angle_deg(out.orientations, ref[f"{name}/orientations"]).max() < ANGLE_TOL_DEG, name
            # a stiffness R K R^T with R turned by 1e-4 deg moves by at most 2 |K| x 1e-4 deg (in rad)
            k_tol = 2.0 * np.abs(labels["stiffness"]).max() * np.radians(ANGLE_TOL_DEG)
            np.testing.assert_allclose(out.stiffness, ref[f"{name}/stiffness"], rtol=0, atol=k_tol)
            assert np.all(out.jacobian_det > 0), name


def test_a_warm_started_fit_equals_the_cold_fit(reference_dir):
    """A batch's second pair of one demonstration starts from the first pair's optimum: no more
    L-BFGS-B iterations, the same map within the optimiser's tolerance (the bounds above)."""
    from ptcore.maps._warm_start import WARM_STARTS

    (_, s, t0, _, _), (name, _, t1, labels, _) = list(cleaning_cases(reference_dir))[:2]
    with blas_guard(True):
        WARM_STARTS.clear()
        cold = PolicyTransport(method="gp", warm_start=True).fit(s, t1)
        plain = PolicyTransport(method="gp").fit(s, t1)  # warm starts off (the default): cold
        WARM_STARTS.clear()
        PolicyTransport(method="gp", warm_start=True).fit(s, t0)
        warm = PolicyTransport(method="gp", warm_start=True).fit(s, t1)
        again = PolicyTransport(method="gp", warm_start=True).fit(s, t1)  # same data again: same start, same numbers
        a, b = cold.transport(**labels), warm.transport(**labels)
    assert warm.residual_.warm_started_ and not cold.residual_.warm_started_
    # L-BFGS-B iterations: measured 12 against 21 from the fixed start (sf2 = 1), 12 against 13 since
    # the cold start takes the signal variance from the data (a line search's count moves with rounding)
    assert warm.residual_.n_iter_ <= cold.residual_.n_iter_ + 1
    assert again.residual_.warm_started_ and not plain.residual_.warm_started_
    np.testing.assert_array_equal(plain.residual_.theta_, cold.residual_.theta_)
    np.testing.assert_array_equal(again.residual_.theta_, warm.residual_.theta_)
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=POSITION_TOL)
    assert _angle_deg(b.orientations, a.orientations).max() < ANGLE_TOL_DEG
    np.testing.assert_allclose(b.jacobian_det, a.jacobian_det, rtol=0, atol=1e-5)


def test_a_batch_pair_equals_the_pair_alone(reference_dir):
    """The fits of one demonstration share what depends on its keypoints alone (the frame, the
    distances: :mod:`ptcore.maps._source_inputs`); the last target's map in a batch of all three is
    its map fitted alone, within 1e-9 m (to the bit on one machine)."""
    from ptcore.maps._source_inputs import SOURCE_INPUTS

    cases = list(cleaning_cases(reference_dir))
    name, s, t, labels, _ = cases[-1]
    with blas_guard(True):
        SOURCE_INPUTS.clear()
        alone = PolicyTransport(method="gp").fit(s, t).transport(**labels)
        for _, s0, t0, _, _ in cases[:-1]:
            PolicyTransport(method="gp").fit(s0, t0)
        hits = SOURCE_INPUTS.hits
        batch = PolicyTransport(method="gp").fit(s, t).transport(**labels)
    assert SOURCE_INPUTS.hits == hits + 1, name
    np.testing.assert_allclose(batch.positions, alone.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(batch.velocities, alone.velocities, rtol=0, atol=1e-9)
    np.testing.assert_allclose(batch.jacobian_det, alone.jacobian_det, rtol=0, atol=1e-9)
    assert _angle_deg(batch.orientations, alone.orientations).max() < 1e-7, name
