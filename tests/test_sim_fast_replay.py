"""The replay's fast paths keep its trajectory: the policy's one-query path and the controller's
direct LAPACK calls against the batch policy path and numpy's eigh/svd (the previous replay), and
the cleaning surface's replay grid (``replay_surface_resolution``: 20 mm on a plane) against the
scene's own (5 mm) on the task metrics.

Pairs are test_sim_native.py's (scripted demonstrations on the task scenes)."""

import mujoco
import numpy as np
import pytest
from test_sim_native import pairs  # noqa: F401  (the module-scoped fixture)

from ptcore.policy import GPPolicy
from ptcore.sim import robot as sim_robot
from ptcore.sim.replay import (
    REPLAY_SURFACE_RESOLUTION,
    REPLAY_SURFACE_TOLERANCE,
    replay,
    replay_surface_resolution,
    surface_grid_error,
    task_model,
)
from ptcore.sim.scenes import resolve_scene_params


def _previous_replay(monkeypatch):
    """Route the replay through what it called before: GPPolicy's batch path for every query (through
    ``predict``, not the tick's query), and numpy's eigh / svd in the native controller's tick."""

    def one_as_batch(self, x, s, orientation=None, gripper=None):
        return self._predict_batch(
            x[None],
            np.array([s]),
            None if orientation is None else np.reshape(orientation, (1, 4)),
            None if gripper is None else np.atleast_1d(gripper),
        )

    def eig3(M, w, vec, quat):  # numpy's eigh, made a rotation, and its quaternion
        vals, V = np.linalg.eigh(M)
        if np.linalg.det(V) < 0:
            V[:, 2] *= -1.0
        w[:], vec[:] = vals, V.ravel()
        mujoco.mju_mat2Quat(quat, V.ravel())

    def gesdd(J, compute_uv=1, full_matrices=1):
        U, s, Vt = np.linalg.svd(J)
        return U, s, Vt, 0

    monkeypatch.setattr(GPPolicy, "_predict_one", one_as_batch)
    monkeypatch.setattr(GPPolicy, "predict_tick", None)  # the tick asks through predict then
    monkeypatch.setattr(sim_robot, "_sym_eig3", eig3)
    monkeypatch.setattr(sim_robot, "_gesdd", gesdd)


@pytest.mark.parametrize("task", ["reshelving", "dressing"])
def test_fast_replay_keeps_the_trajectory(task, pairs, monkeypatch):  # noqa: F811
    policy, params = pairs[task]
    fast = replay(policy, task, params)
    with monkeypatch.context() as mp:
        _previous_replay(mp)
        before = replay(policy, task, params)
    assert fast.success and before.success
    assert fast.positions.shape == before.positions.shape
    # the bound is 1 mm; the paths differ only by rounding (measured ~1e-12 m)
    dist = np.linalg.norm(fast.positions - before.positions, axis=1).max()
    assert dist < 1e-6, dist
    np.testing.assert_allclose(fast.stiffness, before.stiffness, rtol=1e-9, atol=1e-9)
    for k, v in before.metrics.items():
        if isinstance(v, bool):
            assert fast.metrics[k] == v, k
        else:
            assert fast.metrics[k] == pytest.approx(v, rel=1e-6, abs=1e-6), k


def test_cleaning_replay_grid_keeps_the_task_metrics(pairs):  # noqa: F811
    """The replay's grid (20 mm on this tilted plane) against the scene's own 5 mm, three replays
    each (10 um start perturbations but the first). On a height field the pad's path is sensitive
    (that perturbation alone moves it by millimetres and the coverage after 6 s by up to 0.04), so
    the metrics' means are compared, not the path. Over six replays each a 10 mm grid swept 0.570
    of the patch in those 6 s against the 5 mm grid's 0.536 (spreads 0.05 and 0.04), hence 0.05 on
    coverage; full replays of the six sample scenes agree within their spread on every grid."""
    policy, params = pairs["cleaning"]
    kw = dict(duration=6.0)
    model, _, _ = task_model("cleaning", params)
    fine_model = task_model("cleaning", params, surface_resolution=None)
    h = model.hfield_ncol[0], fine_model[0].hfield_ncol[0]
    assert REPLAY_SURFACE_RESOLUTION == "auto" and h == (11, 41)  # 0.2 m at 20 mm and at the scene's 5 mm
    runs = {}
    for name, res in (("coarse", REPLAY_SURFACE_RESOLUTION), ("fine", None)):
        runs[name] = [
            replay(
                policy,
                "cleaning",
                params,
                model_data=task_model("cleaning", params, surface_resolution=res),
                start_noise=1e-5 if seed else 0.0,
                seed=seed,
                **kw,
            )
            for seed in range(3)
        ]
    mean = lambda name, k: float(np.mean([r.metrics[k] for r in runs[name]]))
    coarse, fine = runs["coarse"][0], runs["fine"][0]
    assert mean("coarse", "contact_fraction") > 0.3 and mean("fine", "coverage") > 0.2
    for k, tol in {"coverage": 0.05, "contact_fraction": 0.03}.items():
        assert abs(mean("coarse", k) - mean("fine", k)) <= tol, (k, mean("coarse", k), mean("fine", k))
    # what the sponge presses with: within 5 % (the contact solver's summed force is not compared:
    # it grows with the contact points, up to two per grid cell under the pad)
    assert coarse.metrics["sponge_force_mean"] == pytest.approx(fine.metrics["sponge_force_mean"], rel=0.05)
    assert coarse.metrics["alignment_deg_mean"] < 1.0 and fine.metrics["alignment_deg_mean"] < 1.0


def test_replay_surface_resolution_follows_the_surface():
    """Planes (flat or tilted, any yaw) and a gentle curvature take a third of the pad's diameter;
    a bump takes the coarsest grid within the tolerance (and one step coarser is not); a tolerance
    nothing meets falls back to the scene's own grid; bad values are refused by name."""
    plane = resolve_scene_params("cleaning", {"surface": {"slope_deg": [25.0, 8.0], "yaw_deg": 30.0}})["surface"]
    assert replay_surface_resolution(plane) == pytest.approx(0.02)
    assert replay_surface_resolution(plane, pad_radius=0.045) == pytest.approx(0.03)
    assert surface_grid_error(plane, 0.02) < 1e-12
    curved = resolve_scene_params("cleaning", {"surface": {"curvature": 0.05}})["surface"]
    assert (
        replay_surface_resolution(curved) == pytest.approx(0.02)
        and surface_grid_error(curved, 0.02) < REPLAY_SURFACE_TOLERANCE
    )
    bump = resolve_scene_params("cleaning", {"surface": {"bumps": [[0.0, 0.0, 0.02, 0.025]]}})["surface"]
    g = replay_surface_resolution(bump)
    assert 0.007 < g < 0.0125
    assert surface_grid_error(bump, g) <= REPLAY_SURFACE_TOLERANCE < surface_grid_error(bump, g / 0.8)
    assert replay_surface_resolution(bump, tolerance=1e-9) == bump["resolution"]
    model = task_model("cleaning", {"surface": bump}, surface_resolution=0.015)[0]
    assert model.hfield_ncol[0] == round(bump["size"][0] / 0.015) + 1
    with pytest.raises(ValueError, match="surface_resolution"):
        task_model("cleaning", None, surface_resolution="fine")
