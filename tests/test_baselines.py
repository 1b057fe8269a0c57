import numpy as np
import pytest

from ptcore.baselines import DMP, TPGMM, LaplacianEditing, ReshapedKMP
from ptcore.baselines.laplacian import graph_laplacian


def _rot(th):
    return np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])


@pytest.fixture
def curve():
    t = np.linspace(0, 1, 120)
    t = t * t * (3 - 2 * t)  # starts and ends at rest, like a demonstration
    return np.column_stack([30 * t, 10 * np.sin(3 * t) + 5 * t**2])


def test_laplacian_graphs():
    chain, ring = graph_laplacian(5, ring=False).toarray(), graph_laplacian(5, ring=True).toarray()
    assert np.allclose(chain.sum(1), 0) and np.allclose(ring.sum(1), 0)
    assert chain[0, 0] == 1 and chain[2, 2] == 2 and ring[0, 0] == 2 and ring[0, 4] == -1 and chain[0, 4] == 0


def test_le_and_kmp_transport_a_rigid_motion_exactly(curve):
    src = curve[[5, 40, 80, 115]] + [[0.0, 0.5], [0.2, -0.3], [0.0, 0.4], [-0.3, 0.0]]
    R, shift = _rot(0.4), np.array([3.0, -2.0])
    tgt = src @ R.T + shift
    for model in (LaplacianEditing(graph="chain"), ReshapedKMP()):
        model.fit(src, tgt, curve)
        np.testing.assert_allclose(model.transport(), curve @ R.T + shift, atol=1e-9)
        assert model.keypoint_rmse_ < 1e-9
        assert len(set(model.nodes_)) == len(src)  # Hungarian: one distinct node per keypoint


def test_le_moves_matched_nodes_and_keeps_shape(curve):
    src = curve[[0, 60, 119]]
    tgt = src + [[0, 0], [0, 8.0], [0, 0]]
    le = LaplacianEditing(graph="chain", weight=100.0).fit(src, tgt, curve)
    out = le.transport()
    np.testing.assert_allclose(out[le.nodes_], tgt[le.keypoints_], atol=0.05)
    assert le.keypoint_rmse_ < 0.05
    # the bump is smooth: second differences stay small compared with the 8-unit displacement
    assert np.abs(np.diff(out - curve, 2, axis=0)).max() < 0.1
    assert not le.ring_ and LaplacianEditing(graph="auto").fit(src, tgt, np.vstack([curve, curve[::-1]])).ring_


def test_kmp_deforms_by_time_with_analytic_uncertainty(curve):
    src = curve[[10, 60, 110]]
    tgt = src + [[0.0, 0.0], [0.0, 5.0], [0.0, 0.0]]
    kmp = ReshapedKMP(lengthscale=0.05).fit(src, tgt, curve)
    disp = kmp.transport() - kmp.affine_(curve)
    np.testing.assert_allclose(disp[[10, 60, 110]], tgt - kmp.affine_(src), atol=1e-2)
    assert np.abs(disp[60, 1]) > 3
    assert np.abs(disp[35]).max() < 0.05 and np.abs(disp[85]).max() < 0.05  # far in time: no deformation
    assert kmp.std_[60].max() < 0.05 * kmp.std_[35].max()  # certain at the via-points, not far from them
    samples = kmp.sample(400, np.random.default_rng(0))
    np.testing.assert_allclose(samples.std(0)[[35, 60]], kmp.std_[[35, 60]], rtol=0.2, atol=1e-3)


def test_tpgmm_generalises_a_motion_defined_in_its_frames():
    rng = np.random.default_rng(0)
    t = np.linspace(0, 1, 60)
    canon = np.column_stack([20 * t, 6 * np.sin(np.pi * t)])  # from the start frame origin to (20, 0)

    def demo(th0, th1, o0):
        A = np.stack([_rot(th0), _rot(th1)])
        b = np.stack([o0, o0 + _rot(th0) @ [20.0, 0.0]])
        x = o0 + canon @ _rot(th0).T
        return x, (A, b)

    demos = [demo(*rng.uniform(-0.6, 0.6, 2), rng.uniform(-10, 10, 2)) for _ in range(5)]
    model = TPGMM(n_components=5).fit([d[0] for d in demos], [d[1] for d in demos])
    assert np.isfinite(model.log_likelihood_) and model.priors_.sum() == pytest.approx(1.0)
    x_new, (A, b) = demo(0.3, 0.3, np.array([5.0, -4.0]))
    mean, cov = model.reproduce(A, b, n_points=60)
    assert np.abs(mean - x_new).max() < 1.5  # 20-unit motion, 5 components
    assert np.linalg.norm(mean[-1] - x_new[-1]) < 0.5
    assert np.all(np.linalg.eigvalsh(cov) > 0)
    # the paper's execution lags the reference: a spring-damper from the start point
    tracked = model.rollout(A, b, x_new[0], n_points=60)
    assert np.linalg.norm(tracked[-1] - x_new[-1]) > np.linalg.norm(mean[-1] - x_new[-1])
    with pytest.raises(ValueError, match="frames"):
        model.reproduce(A[:1], b[:1])


def test_dmp_reproduces_and_adapts_the_goal(curve):
    dmp = DMP().fit(curve)
    np.testing.assert_allclose(dmp.rollout(), curve, atol=0.02 * np.ptp(curve))
    # a rotated and scaled start-goal pair: the rotation scaling rotates the whole shape
    R = 1.5 * _rot(0.7)
    start, goal = curve[0] + [5.0, 5.0], curve[0] + [5.0, 5.0] + R @ (curve[-1] - curve[0])
    out = dmp.rollout(start, goal)
    np.testing.assert_allclose(out[-1], goal, atol=0.05 * np.linalg.norm(goal - start))
    expected = start + (curve - curve[0]) @ R.T
    assert np.abs(out - expected).max() < 0.05 * np.linalg.norm(goal - start)
    classic = DMP(scaling="diagonal").fit(curve).rollout(start, goal)
    assert np.abs(classic - expected).max() > np.abs(out - expected).max()


def test_baselines_bad_input(curve):
    with pytest.raises(ValueError, match="trajectory"):
        LaplacianEditing().fit(curve[:5], curve[:5], curve[:3])
    with pytest.raises(ValueError, match="graph"):
        LaplacianEditing(graph="tree").fit(curve[:2], curve[:2], curve)
    with pytest.raises(ValueError, match="NaN"):
        ReshapedKMP().fit(np.array([[np.nan, 0.0]]), np.zeros((1, 2)), curve)
    with pytest.raises(ValueError, match="demos"):
        TPGMM().fit([curve], [])
    with pytest.raises(ValueError, match="scaling"):
        DMP(scaling="polar").fit(curve)
    with pytest.raises(ValueError, match="not fitted"):
        DMP().rollout()
