"""Moving targets: the push-forward policy (no refit), the warm refit of the map, the online policy."""

from pathlib import Path

import numpy as np
import pytest

from ptcore import OnlinePolicy, PolicyTransport, tasks
from ptcore.pipeline import stages
from ptcore.pipeline.config import PipelineConfig
from ptcore.policy import GPPolicy, TransportedPolicy
from ptcore.rotations import quat_to_matrix

DATA = Path(__file__).resolve().parents[1] / "data"


def rot_z(deg):
    t = np.deg2rad(deg)
    return np.array([[np.cos(t), -np.sin(t), 0.0], [np.sin(t), np.cos(t), 0.0], [0.0, 0.0, 1.0]])


def moved(T, deg=1.0, shift=(0.003, -0.002, 0.001), wobble=0.0, seed=0):
    """Keypoints T turned by ``deg`` about z through their centroid, shifted, plus a non-rigid wobble."""
    c = T.mean(0)
    out = (T - c) @ rot_z(deg).T + c + np.asarray(shift)
    if wobble:
        out = out + np.random.default_rng(seed).normal(0.0, wobble, T.shape)
    return out


def phases(ep):
    return (ep.stamps - ep.stamps[0]) / (ep.stamps[-1] - ep.stamps[0])


def angle_deg(qa, qb):
    Ra, Rb = quat_to_matrix(qa), quat_to_matrix(qb)
    c = (np.trace(np.swapaxes(Ra, 1, 2) @ Rb, axis1=1, axis2=2) - 1) / 2
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))


@pytest.fixture(scope="module")
def reshelving():
    """The sample reshelving pair (scene 1) through the pipeline's stages: demo, keypoints, the task's map,
    the source policy, the transported episode and the policy the pipeline refits on it."""
    config = PipelineConfig()
    demo = stages.ingest(DATA / "reshelving" / "demonstration.mcap", config)
    scene = stages.ingest(DATA / "reshelving" / "scene_1.mcap", config)
    task = tasks.resolve(None, demo.task)
    config = config.for_task(task)
    paired = stages.pair(stages.keypoints(demo, config, task), stages.keypoints(scene, config, task), config)
    tp = stages.fit(paired, config, None, False, task.name).map
    source = GPPolicy(**config.policy_options).fit_episode(demo)
    return dict(config=config, demo=demo, paired=paired, map=tp, source=source)


def refitted(case, tp):
    """(transported episode, its TransportResult, the GPPolicy the pipeline fits on it)."""
    ep, out = stages.transport_episode(tp, case["demo"], case["paired"].source, case["paired"].target)
    return ep, out, GPPolicy(**case["config"].policy_options).fit_episode(ep)


# ------------------------------------------------------------------------------------------ push-forward
def test_push_forward_equals_the_refitted_policy_on_the_transported_labels(reshelving):
    """Both policies approximate the transported labels; by the triangle inequality they differ at a
    label by at most the refit GP's own error there plus the source GP's, pushed through J (|J|_2 of
    it). That is the tolerance, label by label: the refit's own error, no constant."""
    case, tp = reshelving, reshelving["map"]
    demo, src = case["demo"], case["source"]
    ep, out, ref = refitted(case, tp)
    pol = TransportedPolicy(src, tp)
    s = phases(demo)
    a = pol.predict(out.positions, s)  # at the transported labels
    b = ref.predict(out.positions, s)
    f = src.predict(demo.positions, s)  # the source policy at the source labels
    assert a.converged.all()
    np.testing.assert_allclose(a.source_position, demo.positions, atol=1e-9)  # phi^-1 of a label is the label

    J = out.jacobian
    src_err = np.linalg.norm(f.gp_velocity - demo.velocities, axis=1)
    ref_err = np.linalg.norm(b.gp_velocity - out.velocities, axis=1)
    bound = np.linalg.norm(J, ord=2, axis=(1, 2)) * src_err + ref_err + 1e-12
    diff = np.linalg.norm(a.gp_velocity - b.gp_velocity, axis=1)
    assert np.all(diff <= bound)
    # ... and the bound is tight against what the map does: the labels move far more than it
    assert np.sqrt(np.mean((out.velocities - demo.velocities) ** 2)) > 3 * np.sqrt(np.mean(bound**2))
    assert np.sqrt(np.mean(diff**2)) < 0.05 * np.sqrt(np.mean(np.sum(out.velocities**2, 1)))

    # orientation: polar(J) turns both by the same rotation, so the geodesic triangle inequality holds
    ang = angle_deg(a.orientation, b.orientation)
    bound_q = angle_deg(f.orientation, demo.orientations) + angle_deg(b.orientation, out.orientations) + 1e-6
    assert np.all(ang <= bound_q)
    assert angle_deg(out.orientations, demo.orientations).max() > 2.0  # the map does turn them
    # stiffness (not lowered at the labels by either policy): Frobenius norms, polar(J) is orthogonal
    assert np.all(a.stiffness_scale == 1.0) and np.all(b.stiffness_scale == 1.0)
    dk = np.linalg.norm(a.stiffness - b.stiffness, axis=(1, 2))
    bound_k = (
        np.linalg.norm(f.stiffness - demo.stiffness, axis=(1, 2))
        + np.linalg.norm(b.stiffness - out.stiffness, axis=(1, 2))
        + 1e-9
    )
    assert np.all(dk <= bound_k)
    # the map's velocity variance at a label is the transported label's own (with f(y) for the label)
    rel = np.abs(a.label_var.sum(1) - out.velocity_var.sum(1)) / np.maximum(out.velocity_var.sum(1), 1e-300)
    assert np.median(rel) < 0.05
    # the start is the source start pushed forward, as the refit's first label
    np.testing.assert_allclose(pol.start_position_, ref.start_position_, atol=1e-12)
    assert angle_deg(pol.start_orientation_[None], ref.start_orientation_[None])[0] < 1e-6
    assert pol.duration_ == pytest.approx(ref.duration_) and pol.start_gripper_ == pytest.approx(ref.start_gripper_)


def test_push_forward_is_exact_for_a_rigid_motion(reshelving):
    """phi = gamma, a rotation and a translation: the GP policy's kernel is isotropic in position and
    every channel's mean linear in its labels, so the refitted policy is the source policy turned:
    the push-forward must equal it at and off the labels to round-off (1e-9 of each output's scale)."""
    case = reshelving
    S, T = case["paired"].source.points, case["paired"].target.points
    tp = PolicyTransport(method="affine", rotation=True).fit(S, T)
    assert np.degrees(np.arccos((np.trace(tp.affine_.A_) - 1) / 2)) > 2.0
    _, out, ref = refitted(case, tp)
    pol = TransportedPolicy(case["source"], tp)
    s = phases(case["demo"])
    X = np.vstack([out.positions, out.positions + [0.02, -0.01, 0.015]])  # on and 2.5 cm off the labels
    P, Q = np.concatenate([s, s]), np.vstack([out.orientations, out.orientations])
    a = pol.predict(X, P, orientation=Q[::-1], gripper=0.03)
    b = ref.predict(X, P, orientation=Q[::-1], gripper=0.03)
    for name in (
        "velocity",
        "gp_velocity",
        "stabilization",
        "attractor_delta",
        "phase_rate",
        "support",
        "stiffness",
        "damping",
        "stiffness_scale",
        "gripper",
        "uncertainty",
    ):
        va, vb = getattr(a, name), getattr(b, name)
        np.testing.assert_allclose(va, vb, rtol=0, atol=1e-9 * max(np.abs(vb).max(), 1e-3), err_msg=name)
    assert np.abs(np.abs(np.sum(a.orientation * b.orientation, axis=1)) - 1).max() < 1e-9
    np.testing.assert_allclose(pol.start_position_, ref.start_position_, atol=1e-12)


@pytest.fixture(scope="module")
def dressing():
    config = PipelineConfig()
    demo = stages.ingest(DATA / "dressing" / "demonstration.mcap", config)
    target = stages.ingest(DATA / "dressing" / "scene_1.mcap", config)
    task = tasks.resolve(None, demo.task)
    config = config.for_task(task)
    paired = stages.pair(stages.keypoints(demo, config, task), stages.keypoints(target, config, task), config)
    tp = stages.fit(paired, config, None, False, task.name).map
    return dict(map=tp, source=GPPolicy(**config.policy_options).fit_episode(demo))


@pytest.mark.parametrize("case", ["reshelving", "dressing"])
def test_newton_inverse_round_trip(case, request):
    """Also where the residual GP is ill conditioned (dressing, cond 1e10: |h| stalls at 1e-11 m)."""
    tp, src = request.getfixturevalue(case)["map"], request.getfixturevalue(case)["source"]
    pol = TransportedPolicy(src, tp)
    rng = np.random.default_rng(1)
    c = tp.target_.mean(0)
    X = np.vstack([tp.predict(src.X_), c + rng.uniform(-0.3, 0.3, (300, 3)), tp.target_])
    y, converged = pol.inverse(X)
    assert converged.all()
    assert np.abs(tp.predict(y) - X).max() < 1e-9
    # refitted to noisy keypoints the dressing GP's alpha reaches 2e5: phi itself then evaluates to
    # +-5e-10 m (1e-13 m changes in its input move it by that), which bounds any inverse
    moved_map = tp.copy().refit(moved(tp.target_, 1.0, wobble=0.001))
    y, converged = TransportedPolicy(src, moved_map).inverse(X)
    assert converged.all()
    assert np.abs(moved_map.predict(y) - X).max() < 1e-7
    y1, c1 = pol.inverse(X[0])  # a single (3,) point
    assert y1.shape == (1, 3) and c1.shape == (1,)
    # residual is not zero: the inverse is not gamma^-1
    g_inv = (X - tp.affine_.target_mean_) @ np.linalg.inv(tp.affine_.A_).T + tp.affine_.source_mean_
    assert np.abs(g_inv - y).max() > 1e-4


def test_newton_failure_falls_back_to_gamma_inverse(reshelving):
    tp, src = reshelving["map"], reshelving["source"]
    pol = TransportedPolicy(src, tp, newton_max_iter=1)  # one step cannot reach 1e-10 m near the keypoints
    X = tp.target_ + 0.003
    y, converged = pol.inverse(X)
    assert not converged.all()
    g_inv = (X - tp.affine_.target_mean_) @ np.linalg.inv(tp.affine_.A_).T + tp.affine_.source_mean_
    np.testing.assert_allclose(y[~converged], g_inv[~converged], atol=1e-12)
    out = pol.predict(X, 0.5)
    assert np.array_equal(out.converged, converged) and np.all(np.isfinite(out.velocity))


def test_push_forward_needs_3d_fitted_inputs(reshelving):
    with pytest.raises(ValueError, match="not fitted"):
        TransportedPolicy(reshelving["source"], PolicyTransport())
    flat = PolicyTransport(method="affine").fit(np.eye(3)[:, :2] + 0.1, np.eye(3)[:, :2])
    with pytest.raises(ValueError, match="3-D map"):
        TransportedPolicy(reshelving["source"], flat)
    pol = TransportedPolicy(reshelving["source"], reshelving["map"])
    with pytest.raises(ValueError, match="^x: contains NaN"):
        pol.predict([np.nan, 0, 0], 0.1)


# ------------------------------------------------------------------------------------------ warm refit
def _reference_gp_mean(model, train_u, targets, query):
    """The exact GP posterior mean from scratch: normalised training inputs (N, d), targets, queries
    (M, d) in base coordinates, with the model's hyperparameters and input frame."""
    d = train_u.shape[1]
    ls, sf2, sn2 = np.exp(model.theta_[:d]), np.exp(model.theta_[d]), np.exp(model.theta_[d + 1])
    U, Uq = train_u / ls, model.frame_(query) / ls
    K = sf2 * np.exp(-0.5 * ((U[:, None] - U[None]) ** 2).sum(-1)) + (sn2 + 1e-10) * np.eye(len(U))
    Ks = sf2 * np.exp(-0.5 * ((Uq[:, None] - U[None]) ** 2).sum(-1))
    return Ks @ np.linalg.solve(K, targets / model.y_scale_) * model.y_scale_


@pytest.mark.parametrize("case", ["reshelving", "dressing"])
def test_refit_is_a_fit_with_the_hyperparameters_kept(case, request):
    tp = request.getfixturevalue(case)["map"]
    S, T0 = tp.source_, tp.target_
    old = tp.residual_.model_
    theta, frame = old.theta_.copy(), old.frame_
    T1 = moved(T0, deg=2.0, wobble=0.002)
    new = tp.copy().refit(T1)
    model = new.residual_.model_
    assert model.refit_kept_factor_ and model.chol_ is old.chol_  # one solve, no factorisation
    np.testing.assert_array_equal(model.theta_, theta)
    # its frame is the old one carried by gamma's change (so the kernel matrix is the same)
    M = new.affine_.A_ @ np.linalg.inv(tp.affine_.A_)
    np.testing.assert_allclose(
        model.frame_.center_, M @ (frame.center_ - tp.affine_.target_mean_) + new.affine_.target_mean_, atol=1e-12
    )
    np.testing.assert_allclose(model.frame_.axes_, M @ frame.axes_, atol=1e-12)
    gS = new.affine_(S)
    u = model.frame_.training_inputs(gS)
    assert np.abs(u - old.train_u_).max() < 1e-12  # ... so are gamma(S)'s normalised coordinates
    # the posterior mean with the kept hyperparameters on the new targets, from scratch: to 1e-10 m, or
    # where the kernel matrix is ill conditioned (dressing: 1e10) to what any two solves agree, cond x eps
    rng = np.random.default_rng(2)
    q = np.vstack([gS, gS.mean(0) + rng.uniform(-0.2, 0.2, (50, 3))])
    ref = _reference_gp_mean(model, old.train_u_, T1 - gS, q)
    cond = np.linalg.cond(model.chol_) ** 2
    assert np.abs(model.predict(q) - ref).max() < max(1e-10, cond * 1e-16 * np.abs(ref).max())
    assert new.keypoint_rmse_ < 0.005 and tp.target_ is T0  # (the 2 mm wobble is partly noise to the kept kernel)
    # back to the fitted target: the fitted map exactly; and after a round trip to round-off
    x = np.vstack([S, S.mean(0) + rng.uniform(-0.2, 0.2, (50, 3))])
    back = tp.copy().refit(T0)
    for a, b in zip(
        (*tp.predict(x, return_std=True), tp.jacobian(x)),
        (*back.predict(x, return_std=True), back.jacobian(x)),
        strict=False,
    ):
        np.testing.assert_array_equal(a, b)
    trip = new.copy().refit(T0)
    assert np.abs(trip.predict(x) - tp.predict(x)).max() < 1e-12
    assert np.abs(trip.jacobian(x) - tp.jacobian(x)).max() < 1e-10


def test_svgp_refit_moves_the_map_as_the_elbo_optimum_moves(tmp_path):
    rng = np.random.default_rng(3)
    g = np.stack(np.meshgrid(np.linspace(0, 0.4, 8), np.linspace(0, 0.4, 8), indexing="ij"), -1).reshape(-1, 2)
    S = np.column_stack([g, 0.05 * np.sin(6 * g[:, 0])])
    T0 = S + [0.1, 0.0, 0.02] + 0.01 * np.column_stack([np.sin(5 * S[:, 1]), np.cos(4 * S[:, 0]), S[:, 0]])
    tp = PolicyTransport(method="svgp", n_inducing=20, n_iter=30).fit(S, T0)
    T1, T2 = moved(T0, 3.0, wobble=0.003, seed=4), moved(T0, -2.0, (0.0, 0.01, 0.0), wobble=0.003, seed=5)
    a, b = tp.copy().refit(T1), tp.copy().refit(T2)
    model, ma, mb = tp.residual_, a.residual_, b.residual_
    np.testing.assert_array_equal(ma.inducing_, model.inducing_)
    np.testing.assert_array_equal(ma.q_cov_, model.q_cov_)
    np.testing.assert_array_equal(ma.lengthscale_, model.lengthscale_)

    # the ELBO-optimal whitened mean for fixed kernel, noise and Z, from scratch, and what it predicts
    # (compared as predictions, at the keypoints and around them: with the noise at its floor the
    # whitened means are ill conditioned, the function they give is not)
    xs = ma.frame_.training_inputs(a.affine_(S))
    np.testing.assert_allclose(xs, mb.frame_.training_inputs(b.affine_(S)), atol=1e-12)
    L = np.linalg.cholesky(ma._k(ma.inducing_, ma.inducing_) + ma.jitter * np.eye(len(ma.inducing_)))
    A = np.linalg.solve(L, ma._k(ma.inducing_, xs))
    q = np.vstack([xs, xs + rng.normal(0.0, 0.3, xs.shape)])
    Aq = np.linalg.solve(L, ma._k(ma.inducing_, q))

    def optimum(tpx, T):
        y = (T - tpx.affine_(S)) / ma.y_scale_
        return np.linalg.solve(A @ A.T + ma.noise_ * np.eye(len(A)), A @ y)

    want = Aq.T @ (optimum(b, T2) - optimum(a, T1))
    got = Aq.T @ (mb.q_mean_ - ma.q_mean_).T
    cond = np.linalg.cond(A @ A.T + ma.noise_ * np.eye(len(A)))  # two solves agree to cond x eps
    assert np.abs(got - want).max() < max(1e-10, cond * 1e-15) * np.abs(want).max()
    assert np.abs(want).max() > 0.1  # the targets did move the optimum
    back = tp.copy().refit(T0)
    np.testing.assert_array_equal(back.residual_.q_mean_, model.q_mean_)
    # a saved map keeps what a refit needs
    tp.save(tmp_path / "m")
    loaded = PolicyTransport.load(tmp_path / "m").refit(T1)
    assert np.abs(loaded.predict(S) - a.predict(S)).max() < 1e-12


def test_refit_refuses_what_it_cannot_do(reshelving):
    S = reshelving["map"].source_
    lwt = PolicyTransport(method="lwt").fit(S, S + 0.01)
    with pytest.raises(ValueError, match="^refit: transport method 'lwt' has no warm refit") as exc:
        lwt.refit(S + 0.02)
    assert "\n" not in str(exc.value)
    tp = reshelving["map"].copy()
    with pytest.raises(ValueError, match="^target: 17 keypoints"):
        tp.refit(S[:-1])
    with pytest.raises(ValueError, match="^target: contains NaN"):
        tp.refit(np.where(np.arange(S.size).reshape(S.shape) == 4, np.nan, S))
    affine = PolicyTransport(method="affine").fit(S, S + 0.01).refit(S + 0.02)
    np.testing.assert_allclose(affine.predict(S), S + 0.02, atol=1e-12)


# ------------------------------------------------------------------------------------------ online policy
@pytest.fixture(scope="module")
def probe(reshelving):
    tp, src = reshelving["map"], reshelving["source"]
    i = len(src.X_) // 3
    return tp.predict(src.X_[i : i + 1])[0], float(src.phases_[i])


def test_switch_bound_per_tick(reshelving, probe):
    """Within a switch, the commanded velocity at a fixed state moves by at most dt / blend_time of
    the jump a hard switch would make, per tick; with blend_time = 0 it makes that jump."""
    tp, src = reshelving["map"], reshelving["source"]
    x, s = probe
    T1 = moved(tp.target_, deg=2.0, shift=(0.01, 0.0, 0.0))
    v_from = TransportedPolicy(src, tp).predict(x, s).velocity[0]
    v_to = TransportedPolicy(src, tp.copy().refit(T1)).predict(x, s).velocity[0]
    jump = np.linalg.norm(v_to - v_from)
    assert jump > 1e-3
    dt, blend = 0.01, 0.2
    op = OnlinePolicy(src, tp.source_, tp, blend_time=blend, map_velocity=False)
    vs = []
    for k in range(40):
        op.observe(k * dt, T1 if k == 5 else None)
        vs.append(op.predict(x, s).velocity[0])
    steps = np.linalg.norm(np.diff(vs, axis=0), axis=1)
    assert steps.max() <= dt / blend * jump * (1 + 1e-9) + 1e-12
    assert steps.max() >= 0.9 * dt / blend * jump  # the switch happens, at that rate
    np.testing.assert_allclose(vs[-1], v_to, atol=1e-12)
    np.testing.assert_allclose(vs[0], v_from, atol=1e-12)
    hard = OnlinePolicy(src, tp.source_, tp, blend_time=0.0)
    hard.observe(0.0)
    v0 = hard.predict(x, s).velocity[0]
    hard.observe(dt, T1)
    assert np.linalg.norm(hard.predict(x, s).velocity[0] - v0) == pytest.approx(jump, rel=1e-9)
    assert len(op.updates_) == 1 and op.updates_[0][0] == pytest.approx(5 * dt) and op.updates_[0][2] < 1e-3


def test_restart_mid_switch(reshelving, probe):
    """With gamma a translation, phi is linear in its targets: the map refitted to the keypoints being
    commanded equals the blend of the two maps. A restart then adds only what the push-forward is
    nonlinear in the map: second order in the keypoints' motion."""
    case = reshelving
    S, T = case["paired"].source.points, case["paired"].target.points
    tp = PolicyTransport(method="gp", rotation=False, lengthscale=0.1).fit(S, T)
    Ta, Tb = moved(T, 0.0, (0.004, 0.0, 0.0), wobble=0.001), moved(T, 0.0, (0.008, 0.002, 0.0), wobble=0.001, seed=1)
    a, b = tp.copy().refit(Ta), tp.copy().refit(Tb)
    w = 0.3
    mid = tp.copy().refit((1 - w) * Ta + w * Tb)
    x = S.mean(0) + np.random.default_rng(0).uniform(-0.2, 0.2, (100, 3))
    np.testing.assert_allclose(mid.predict(x), (1 - w) * a.predict(x) + w * b.predict(x), atol=1e-12)
    # through the online policy, a stream of observations every 3 ticks (a 33 Hz camera, the policy at
    # 100 Hz, keypoints moving at `speed`): between observations each tick moves the command by at most
    # dt / blend_time of the switch under way; a restart (same t, new keypoints) by a second-order term
    src = case["source"]
    xp, s = probe
    dt, blend = 0.01, 0.1

    def stream(speed):
        op = OnlinePolicy(src, S, tp, blend_time=blend, map_velocity=False)
        v = op.predict(xp, s).velocity[0]
        restarts, excess, steps = [], [], []
        for k in range(1, 45):
            bound = 0.0
            if op.transport_from_ is not None:
                ends = [
                    TransportedPolicy(src, m).predict(xp, s).velocity[0] for m in (op.transport_from_, op.transport_)
                ]
                bound = dt / blend * np.linalg.norm(ends[1] - ends[0])
            op.observe(k * dt)
            v_tick = op.predict(xp, s).velocity[0]
            steps.append(np.linalg.norm(v_tick - v))
            excess.append(steps[-1] - bound)
            v = v_tick
            if k % 3 == 0:
                op.observe(k * dt, moved(T, 0.0, (speed * dt * k, 0.0, 0.0)))
                v = op.predict(xp, s).velocity[0]
                restarts.append(np.linalg.norm(v - v_tick))
        assert len(op.updates_) == 14
        return max(excess), max(restarts), max(steps)

    excess, jump, step = stream(0.05)
    assert excess <= 1e-12
    assert jump < 0.1 * step  # measured: 5 % (a few 1e-5 m/s)
    _, jump_half, step_half = stream(0.025)
    assert jump_half < 0.35 * jump and step_half == pytest.approx(step / 2, rel=0.2)  # quadratic vs linear


def test_the_command_carries_the_velocity_of_the_moving_map(reshelving, probe):
    """During a switch the commanded velocity is the switch's blend plus the velocity of the commanded
    map at the robot's source point, (phi_to(y) - phi_from(y)) / blend_time: for keypoints translated
    by d (the residual unchanged) d / blend_time, to first order in d; the attractor offset
    follows (K^-1 D v); after the switch, and with map_velocity=False, nothing is added."""
    tp, src = reshelving["map"], reshelving["source"]
    x, s = probe
    d = np.array([0.0025, -0.001, 0.0005])  # a 5 cm/s conveyor's step between two 20 Hz frames
    blend, dt = 0.05, 0.01
    on = OnlinePolicy(src, tp.source_, tp, blend_time=blend)
    off = OnlinePolicy(src, tp.source_, tp, blend_time=blend, map_velocity=False)
    for op in (on, off):
        op.observe(0.0)
        op.observe(dt, tp.target_ + d)
        op.observe(2 * dt)
    a, b = on.predict(x, s), off.predict(x, s)
    # to first order in the 2.7 mm step: J varies between the two source points (measured 6.5e-4 of it)
    np.testing.assert_allclose(
        a.velocity - b.velocity, (d / blend)[None], rtol=0, atol=2e-3 * np.linalg.norm(d) / blend
    )
    # (each push-forward's K^-1 D v, then blended: to the two maps' difference of K and D, 1e-5 here)
    ff = np.linalg.solve(a.stiffness, a.damping @ (a.velocity - b.velocity)[:, :, None])[:, :, 0]
    assert np.abs(a.attractor_delta).max() < src.attractor_limit  # not clipped here
    np.testing.assert_allclose(a.attractor_delta - b.attractor_delta, ff, rtol=1e-3, atol=1e-3 * np.abs(ff).max())
    on.observe(dt + blend + 1e-9)
    off.observe(dt + blend + 1e-9)
    np.testing.assert_array_equal(on.predict(x, s).velocity, off.predict(x, s).velocity)


def test_folding_refit_is_rejected(reshelving, probe):
    tp, src = reshelving["map"], reshelving["source"]
    op = OnlinePolicy(src, tp.source_, tp)
    x, s = probe
    before = op.predict(x, s).velocity
    T = tp.target_
    op.observe(0.1, (T - T.mean(0)) * [-1, 1, 1] + T.mean(0))  # mirrored: no proper map does it
    assert op.n_rejected_ == 1 and not op.updates_
    assert op.target_ is tp.target_ or np.array_equal(op.target_, tp.target_)
    np.testing.assert_array_equal(op.predict(x, s).velocity, before)


def test_online_policy_inputs(reshelving):
    tp, src = reshelving["map"], reshelving["source"]
    S = tp.source_
    op = OnlinePolicy(src, S, tp)
    first = TransportedPolicy(src, tp)
    np.testing.assert_array_equal(op.start_position_, first.start_position_)
    np.testing.assert_array_equal(op.start_orientation_, first.start_orientation_)
    assert op.duration_ == src.duration_ and op.start_gripper_ == src.start_gripper_
    bad = tp.target_.copy()
    bad[3, 1] = np.nan
    for arg, msg in (
        (bad, "^target_keypoints: keypoint 3 is NaN"),
        (tp.target_[:-1], r"^target_keypoints: shape \(17, 3\)"),
    ):
        with pytest.raises(ValueError, match=msg) as exc:
            op.observe(0.1, arg)
        assert "\n" not in str(exc.value)
    op.observe(0.2)
    with pytest.raises(ValueError, match="^t: "):
        op.observe(0.1)
    with pytest.raises(ValueError, match="^source_keypoints: "):
        OnlinePolicy(src, S + 0.01, tp)
    lwt = PolicyTransport(method="lwt").fit(S, tp.target_)
    with pytest.raises(ValueError, match="^refit: "):
        OnlinePolicy(src, S, lwt)


def test_bench_online_reports_every_field(tmp_path, capsys):
    """pt bench online on the sample reshelving pair, a few updates: the table and the JSON rows."""
    import argparse
    import json

    from ptcore.bench import online as bench

    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    out = tmp_path / "online.json"
    args = p.parse_args(
        ["--data", str(DATA), "--tasks", "reshelving", "--updates", "4", "--queries", "5", "--json", str(out)]
    )
    assert bench.run(args) == 0
    row = json.loads(out.read_text())["rows"][0]
    assert row["n_keypoints"] == 18 and row["update"]["n"] == 4 and row["query"]["n"] == 5
    assert 0 < row["update"]["min_ms"] <= row["update"]["median_ms"] <= row["update"]["max_ms"]
    assert row["n_rejected"] == 0 and row["keypoint_rmse_median_mm"] < 1.0
    assert "| reshelving | 18 | gp |" in capsys.readouterr().out
    with pytest.raises(FileExistsError):  # the output guard: no --overwrite, no replacing
        bench.run(args)


@pytest.fixture(scope="module")
def constrained():
    """The sample dressing pair whose GP folds at the fit (scene 4): the map is a composition of
    invertibility steps (``constrained_``)."""
    config = PipelineConfig()
    demo = stages.ingest(DATA / "dressing" / "demonstration.mcap", config)
    target = stages.ingest(DATA / "dressing" / "scene_4.mcap", config)
    task = tasks.resolve(None, demo.task)
    config = config.for_task(task)
    paired = stages.pair(stages.keypoints(demo, config, task), stages.keypoints(target, config, task), config)
    tp = stages.fit(paired, config, None, False, task.name).map
    assert tp.residual_.model_.constrained_
    return dict(map=tp, source=GPPolicy(**config.policy_options).fit_episode(demo))


def _check_dets(tp):
    """det(I + J_psi) of a map's residual on its own check points (the keypoints' grid, the labels)."""
    from ptcore.maps.invertible import check_points

    model = tp.residual_.model_
    d = model.train_u_.shape[1]
    points = check_points(model.frame_, model.train_u_, np.exp(model.theta_[:d]))
    if model.steps_.extra_points_ is not None:
        points = np.vstack([points, model.steps_.extra_points_])
    return np.linalg.det(np.eye(d) + model.jacobian(points))


def test_a_constrained_map_is_warm_refitted_with_its_constraint(constrained):
    """A residual made a composition of invertibility steps at the fit keeps the constraint through
    warm refits: the steps are fitted again on the new keypoints (kernel kept), the map does not fold
    on the check points moved with them; back to the fitted keypoints it is the fitted map; a
    translation of every keypoint translates the map; the online policy accepts the refits."""
    tp, src = constrained["map"], constrained["source"]
    model = tp.residual_.model_
    assert _check_dets(tp).min() > 0
    rng = np.random.default_rng(3)
    x = np.vstack([src.X_[::25], tp.source_ + rng.normal(0.0, 0.02, tp.source_.shape)])
    back = tp.copy().refit(tp.target_)
    np.testing.assert_array_equal(back.predict(x), tp.predict(x))
    np.testing.assert_array_equal(back.jacobian(x), tp.jacobian(x))
    shift = np.array([0.03, -0.01, 0.005])
    moved_map = tp.copy().refit(tp.target_ + shift)
    np.testing.assert_allclose(moved_map.predict(x), tp.predict(x) + shift, rtol=0, atol=1e-9)
    np.testing.assert_allclose(moved_map.jacobian(x), tp.jacobian(x), rtol=0, atol=1e-8)
    new = tp.copy().refit(moved(tp.target_, deg=3.0, wobble=0.003))
    m = new.residual_.model_
    assert m.refit_kept_factor_ and m.refit_constrained_ and m.steps_ is not model.steps_
    dets = _check_dets(new)
    assert dets.min() > 0 and new.constraint_.startswith(("constrained: ", "no fold"))
    assert model.steps_.lam_[0] < 1.0 and tp.residual_.model_ is model  # the original map is left alone
    op = OnlinePolicy(src, tp.source_, tp, blend_time=0.05)
    for k in range(1, 4):
        op.observe(0.05 * k, moved(tp.target_, deg=k, shift=(0.01 * k, 0.0, 0.0)))
    assert len(op.updates_) == 3 and op.n_rejected_ == 0


# ------------------------------------------------------------------------------------------ recorded stream
def test_a_recordings_keypoint_stream_moves_the_online_map(reshelving, tmp_path):
    """A scene recording whose /scene/keypoints move (the box 1 cm along x per frame, one frame
    without the shelf's tag), written as MCAP and read back, drives the online policy frame by frame."""
    from ptcore.episodes import Episode, read_episode, write_episode
    from ptcore.online import keypoint_stream
    from ptcore.types import Keypoints

    paired, tp = reshelving["paired"], reshelving["map"]
    ids, T0 = [str(i) for i in paired.target.ids], paired.target.points
    box = np.array([i == "0" or i.startswith("0/") for i in ids])
    assert 0 < box.sum() < len(ids)
    frames = []
    for k in range(6):
        T = T0.copy()
        T[box, 0] += 0.01 * k
        keep = slice(None) if k != 3 else box  # frame 3 lacks the shelf tag
        frames.append(Keypoints(ids=list(np.array(ids)[keep]), points=T[keep], stamp=100.0 + 0.05 * k, source="given"))
    path = write_episode(
        tmp_path / "moving_scene.mcap", Episode(role="scene", task="reshelving", keypoints=frames[::-1])
    )
    stream, skipped = keypoint_stream(read_episode(path).keypoints, paired.source.ids)
    assert skipped == 1 and [round(t, 6) for t, _ in stream] == [0.0, 0.05, 0.1, 0.2, 0.25]
    np.testing.assert_allclose(stream[-1][1], frames[-1].points, atol=1e-12)

    policy = OnlinePolicy(reshelving["source"], paired.source.points, tp, blend_time=0.0)
    for t, points in stream:
        policy.observe(t, points)
    assert len(policy.updates_) == 5 and policy.n_rejected_ == 0
    np.testing.assert_allclose(policy.target_, frames[-1].points, atol=1e-12)
    # the map follows the box: the keypoints it now interpolates moved 5 cm, the shelf's stayed
    np.testing.assert_allclose(policy.transport_.predict(paired.source.points), frames[-1].points, atol=1e-3)
    # the demonstration's grasp (its first closed-gripper label, at the box) moved with the box along x;
    # the replay's start stays the first map's (start_position_)
    src = reshelving["demo"].episode if hasattr(reshelving["demo"], "episode") else reshelving["demo"]
    grasp = src.positions[int(np.argmax(src.gripper < 0.5 * src.gripper.max()))]
    shift = policy.transport_.predict(grasp[None])[0] - tp.predict(grasp[None])[0]
    assert abs(shift[0] - 0.05) < 0.005 and abs(shift[1]) < 0.002 and abs(shift[2]) < 0.002
    with pytest.raises(ValueError, match="no keypoint frames"):
        keypoint_stream([], paired.source.ids)
