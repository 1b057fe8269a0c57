"""The exact GP's noise floor in output units (``min_noise_std``): a near-rigid fit takes its
micrometre residual as noise instead of interpolating it, so a warm refit to noisy keypoints stays
smooth."""

import numpy as np
import pytest

from ptcore import PolicyTransport
from ptcore.maps.gp import ExactGPResidual


def _chain(rng):
    """A bent chain of 48 keypoints in 3-D (metres) and a rigid motion of it with a smooth 5 um
    deformation (what a fit to a rigid scene leaves, e.g. dressing's scene_1)."""
    t = np.linspace(0.0, 1.0, 48)
    S = np.c_[0.4 * t, 0.1 * np.sin(3 * t), 0.05 * rng.standard_normal(48)]
    c, s = np.cos(0.1), np.sin(0.1)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return S, S @ R.T + [0.03, -0.02, 0.01] + 5e-6 * np.sin(20 * S[:, [1, 2, 0]])


def test_a_near_rigid_fit_takes_its_micrometres_as_noise(rng):
    S, T = _chain(rng)
    plain = PolicyTransport(method="gp", isotropic=True).fit(S, T)
    floored = PolicyTransport(method="gp", isotropic=True, min_noise_std=1e-4).fit(S, T)
    assert np.sqrt(plain.residual_.noise_var_) < 1e-8  # the micrometres interpolated (measured 2e-10)
    assert np.sqrt(floored.residual_.noise_var_) == pytest.approx(1e-4, rel=1e-6)
    # refitted to keypoints wobbled by 1 mm, the hyperparameters kept (the online path): without
    # the floor the map folds between the keypoints (measured det J -329, 0.5 m off); with it the
    # map stays within 1 mm of the first fit (measured 0.5 mm) and det J near 1
    wobbled = T + 1e-3 * rng.standard_normal(T.shape)
    grid = S.min(0) + (S.max(0) - S.min(0)) * rng.uniform(size=(2000, 3))
    assert plain.copy().refit(wobbled).transport(grid).jacobian_det.min() < 0
    out = floored.copy().refit(wobbled).transport(grid)
    assert out.jacobian_det.min() > 0.9
    np.testing.assert_allclose(out.positions, floored.transport(grid).positions, atol=2e-3)


def test_the_floor_is_an_option_that_saves_and_loads(rng, tmp_path):
    S, T = _chain(rng)
    tp = PolicyTransport(method="gp", min_noise_std=1e-4).fit(S, T)
    back = PolicyTransport.load(tp.save(tmp_path / "m"))
    assert back.residual_.min_noise_std == 1e-4
    np.testing.assert_array_equal(back.predict(S), tp.predict(S))
    with pytest.raises(ValueError, match="min_noise_std"):
        ExactGPResidual(min_noise_std=-1.0).fit(S, T - S)
