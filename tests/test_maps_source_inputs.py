"""What the exact GP map computes from the source keypoints alone is shared by the fits of one
demonstration (:mod:`ptcore.maps._source_inputs`), and changes no result: a batch's pair gives
the map of that pair fitted alone."""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from ptcore import PolicyTransport
from ptcore._threads import blas_guard
from ptcore.maps._source_inputs import SOURCE_INPUTS, SourceInputs


def _scene(source, seed):
    """A target: the source turned, shifted and bent a little, plus 1 mm noise."""
    rng = np.random.default_rng(seed)
    R = Rotation.from_euler("zyx", rng.uniform(-30, 30, 3), degrees=True)
    bent = source + 0.02 * np.sin(3.0 * source[:, [1, 2, 0]] + seed)
    return R.apply(bent) + rng.uniform(-0.1, 0.1, 3) + rng.normal(0.0, 0.001, source.shape)


def _source(n=120, seed=0):
    rng = np.random.default_rng(seed)
    return rng.uniform(-0.3, 0.3, (n, 3)) * [1.0, 0.7, 0.4]


def test_a_batch_pair_equals_the_pair_fitted_alone():
    S = _source()
    targets = [_scene(S, k) for k in (1, 2, 3)]
    queries = S[::7] + 0.01
    with blas_guard(True):
        SOURCE_INPUTS.clear()
        alone = PolicyTransport(method="gp").fit(S, targets[2])
        SOURCE_INPUTS.clear()
        for t in targets[:2]:  # the batch's earlier pairs fill the shared state
            PolicyTransport(method="gp").fit(S, t)
        hits = SOURCE_INPUTS.hits
        batch = PolicyTransport(method="gp").fit(S, targets[2])
    assert SOURCE_INPUTS.hits == hits + 1  # the third fit took the shared source inputs
    a, b = alone.transport(queries), batch.transport(queries)
    np.testing.assert_allclose(b.positions, a.positions, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.position_std, a.position_std, rtol=0, atol=1e-9)
    np.testing.assert_allclose(b.jacobian_det, a.jacobian_det, rtol=0, atol=1e-9)
    np.testing.assert_array_equal(batch.residual_.theta_, alone.residual_.theta_)


def test_the_shared_frame_gives_the_frame_of_the_moved_keypoints():
    """The frame of gamma(S) from the frame of S: the same normalised inputs (up to rounding) as a
    frame fitted on gamma(S) itself (up to the sign of each axis), and None for other inputs."""
    from ptcore.maps._frame import PrincipalFrame

    S = _source(60, seed=4)
    R = Rotation.from_euler("z", 40, degrees=True).as_matrix()
    motion = (1.3 * R, S.mean(0), np.array([0.5, -0.2, 0.1]))
    gS = (S - motion[1]) @ motion[0].T + motion[2]
    shared = SourceInputs(S, 0.25, True)
    frame = shared.frame_for(gS, motion)
    assert frame is not None
    own = PrincipalFrame().fit(gS).training_inputs(gS)
    signs = np.sign(np.sum(own * shared.u, axis=0))
    np.testing.assert_allclose(own * signs, shared.u, rtol=0, atol=1e-12)
    np.testing.assert_allclose(frame.scale_, 1.3 * shared.frame.scale_, rtol=1e-14)
    assert shared.frame_for(gS + 1e-3 * np.random.default_rng(0).normal(size=gS.shape), motion) is None
    assert not shared.u.flags.writeable and not shared.sq_axes.flags.writeable


def test_inputs_that_are_not_the_motion_of_the_source_are_fitted_as_given():
    S = _source(80, seed=5)
    T = _scene(S, 6)
    tp = PolicyTransport(method="gp").fit(S, T)
    gS = tp.affine_(S)
    other = gS + np.random.default_rng(1).normal(0.0, 0.01, gS.shape)
    motion = (tp.affine_.A_, tp.affine_.source_mean_, tp.affine_.target_mean_)
    r = type(tp.residual_)().fit(other, T - other, source=(S, motion))
    plain = type(tp.residual_)().fit(other, T - other)
    np.testing.assert_array_equal(r.train_u_, plain.train_u_)
    np.testing.assert_array_equal(r.theta_, plain.theta_)
