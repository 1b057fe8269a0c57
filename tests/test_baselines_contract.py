"""Every trajectory baseline (``ptcore.baselines.BASELINES``) through the one signature
``fit(trajectory, source, target)`` / ``rollout(n_points)``: shapes, a rigid move of the scene,
the older call forms giving the same numbers, and one-line errors."""

import numpy as np
import pytest

from ptcore.baselines import BASELINES, Scene, TrajectoryBaseline

T = 120


def _rot_z(deg):
    t = np.deg2rad(deg)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


R, SHIFT = _rot_z(25.0), np.array([0.08, -0.05, 0.02])


def _move(x):
    return np.asarray(x) @ R.T + SHIFT


@pytest.fixture(scope="module")
def demo():
    """A reach in metres (starts and ends at rest), two objects of three keypoints each near its
    start and its end, and a frame on each of them."""
    s = np.linspace(0.0, 1.0, T)
    s = s * s * (3 - 2 * s)
    x = np.column_stack([0.4 + 0.3 * s, -0.2 + 0.4 * s, 0.1 + 0.15 * np.sin(np.pi * s)])
    rng = np.random.default_rng(0)
    kp = np.vstack([x[0] + rng.normal(0, 0.02, (3, 3)), x[-1] + rng.normal(0, 0.02, (3, 3))])
    groups = ["box"] * 3 + ["slot"] * 3
    frames = (np.stack([np.eye(3), np.eye(3)]), np.stack([x[0], x[-1]]))
    return x, kp, groups, frames


def _problem(name, demo, move=True):
    """(trajectory, source, target) of the new form for baseline ``name``; the target scene is the
    source moved rigidly (or not)."""
    x, kp, groups, (A, b) = demo
    f = _move if move else np.asarray
    Rm = R if move else np.eye(3)
    if name == "tpgmm":
        frames_t = (np.einsum("ij,pjk->pik", Rm, A), f(b))
        return [x], [Scene(frames=(A, b))], Scene(frames=frames_t, start=f(x[0]))
    if name == "dmp":
        return x, Scene(start=x[0], goal=x[-1]), Scene(start=f(x[0]), goal=f(x[-1]))
    return x, Scene(keypoints=kp, groups=groups), Scene(keypoints=f(kp))


# how close each rollout comes to the rigidly moved demonstration (m; the reach spans ~0.5 m):
# LE, KMP and the rigid transport move a rigid scene rigidly (float rounding); the DMP keeps the
# shape up to the rotation about the start-goal axis that a start and a goal cannot fix and its
# Euler integration (1.5 mm here); TP-GMM's execution is a spring-damper tracking the GMR mean,
# which lags it by kv / kp = 0.13 s of motion (the paper's baseline behaves alike): 8 cm mid-way,
# 3 cm at the end here
TOLERANCE = {"laplacian": 1e-8, "kmp": 1e-8, "rigid-per-object": 1e-8, "dmp": 0.005, "tpgmm": 0.12}
END_TOLERANCE = {"laplacian": 1e-8, "kmp": 1e-8, "rigid-per-object": 1e-8, "dmp": 0.001, "tpgmm": 0.04}


def test_every_baseline_has_a_tolerance():
    assert set(BASELINES) == set(TOLERANCE) == set(END_TOLERANCE)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_fit_and_rollout_in_a_moved_scene(name, demo):
    x = demo[0]
    model = BASELINES[name]()
    assert isinstance(model, TrajectoryBaseline)
    assert model.fit(*_problem(name, demo)) is model
    out = model.rollout()
    assert out.shape == (T, 3) and out.dtype == np.float64 and np.all(np.isfinite(out))
    np.testing.assert_array_equal(model.rollout(n_points=40), model.rollout(40))
    assert model.rollout(n_points=40).shape == (40, 3)
    moved = _move(x)
    err = np.linalg.norm(out - moved, axis=1)
    assert err.max() < TOLERANCE[name], (name, err.max())
    assert err[-1] < END_TOLERANCE[name], (name, err[-1])
    # not met by a rollout that ignores the scene: the move is 10 cm or more everywhere
    assert np.linalg.norm(x - moved, axis=1).min() > 0.05


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_an_unmoved_scene_gives_back_the_demonstration(name, demo):
    x = demo[0]
    out = BASELINES[name]().fit(*_problem(name, demo, move=False)).rollout()
    assert np.linalg.norm(out - x, axis=1).max() < TOLERANCE[name]


def test_the_older_call_forms_give_the_same_numbers(demo):
    x, kp, groups, (A, b) = demo
    traj, src, tgt = _problem("laplacian", demo)
    for name in ("laplacian", "kmp"):
        new = BASELINES[name]().fit(traj, src, tgt).rollout()
        old = BASELINES[name]().fit(kp, _move(kp), x).transport()
        np.testing.assert_array_equal(new, old)
    rigid = BASELINES["rigid-per-object"]()
    new = rigid.fit(traj, src, tgt).rollout()
    old = BASELINES["rigid-per-object"]().fit(kp, _move(kp), groups).transport(np.arange(T) * 0.01, x).positions
    np.testing.assert_array_equal(new, old)
    traj, src, tgt = _problem("dmp", demo)
    dmp = BASELINES["dmp"]()
    np.testing.assert_array_equal(dmp.fit(traj, src, tgt).rollout(), dmp.fit(x).rollout(tgt.start, tgt.goal, T))
    np.testing.assert_array_equal(dmp.fit(x).rollout(), dmp.fit(x).rollout(x[0], x[-1]))
    traj, src, tgt = _problem("tpgmm", demo)
    gmm = BASELINES["tpgmm"]().fit(traj, src, tgt)
    np.testing.assert_array_equal(gmm.rollout(), gmm.rollout(*tgt.frames, tgt.start, n_points=T))
    old = BASELINES["tpgmm"]().fit([x], [(A, b)])
    np.testing.assert_array_equal(old.means_, gmm.means_)


@pytest.mark.parametrize("name", sorted(BASELINES))
def test_one_line_errors(name, demo):
    with pytest.raises(ValueError, match="fit"):
        BASELINES[name]().rollout()  # not fitted: says what to call
    traj, src, tgt = _problem(name, demo)
    field = {"tpgmm": "frames", "dmp": None}.get(name, "keypoints")
    if field is None:  # the DMP needs no target: the demonstration's own start and goal
        assert BASELINES[name]().fit(traj, src, None).rollout().shape == (T, 3)
        return
    empty = Scene()
    with pytest.raises(ValueError, match=rf"target\.{field}: "):
        model = BASELINES[name]().fit(traj, src, empty)
        model.rollout()
