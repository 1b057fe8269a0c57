"""GPPolicy.predict at one query (the replay's path, 100 times a simulated second) gives the batch
path's numbers: every output field, with and without orientation and gripper channels and
arguments, near and far from the labels, with transported-label variance, with the SPD
projection clipping, and with the stiffness lowered."""

import copy
import pickle

import numpy as np
import pytest

from ptcore.policy import GPPolicy
from ptcore.sim.scripted import reshelving_demo

FIELDS = (
    "velocity",
    "gp_velocity",
    "stabilization",
    "attractor_delta",
    "phase_rate",
    "support",
    "orientation",
    "stiffness",
    "damping",
    "stiffness_scale",
    "gripper",
    "epistemic_var",
    "label_var",
    "total_var",
    "uncertainty",
)


def _queries(policy, n=240, seed=0):
    """Queries on the labels, 3 mm, 3 cm, 20 cm and 1 m off them, phases around the labels' and
    beyond [0, 1]; random current orientations (xyzw) and gripper openings."""
    rng = np.random.default_rng(seed)
    j = rng.integers(len(policy.X_), size=n)
    spread = np.array([0.0, 0.003, 0.03, 0.2, 1.0])[np.arange(n) % 5]
    X = policy.X_[j] + rng.normal(0.0, 1.0, (n, 3)) * spread[:, None]
    S = np.clip(policy.phases_[j] + rng.normal(0.0, 0.05, n), -0.1, 1.1)
    Q = rng.normal(size=(n, 4))
    Q /= np.linalg.norm(Q, axis=1, keepdims=True)
    G = rng.uniform(0.0, 0.08, n)
    return X, S, Q, G


def _assert_one_query_is_batch(policy, orientation: bool, gripper: bool, seed=0):
    X, S, Q, G = _queries(policy, seed=seed)
    one, batch = [], []
    for i in range(len(X)):
        kw = {}
        if orientation:
            kw["orientation"] = Q[i]
        if gripper:
            kw["gripper"] = G[i]
        one.append(policy.predict(X[i], S[i], **kw))
        batch.append(
            policy._predict_batch(
                X[i][None],
                np.array([S[i]]),
                **{k: np.atleast_1d(v)[None] if k == "orientation" else np.atleast_1d(v) for k, v in kw.items()},
            )
        )
    for f in FIELDS:
        a, b = [getattr(o, f) for o in one], [getattr(o, f) for o in batch]
        if b[0] is None:
            assert all(v is None for v in a + b), f
            continue
        a, b = np.concatenate(a), np.concatenate(b)
        assert a.shape == b.shape, f
        # relative to the field's size over the queries (a field far from the labels is ~0); the
        # one-query path multiplies by the explicit (K + noise)^-1 where the batch path solves with
        # the Cholesky factor: rounding ~ cond eps (cond ~2e4 here; measured <= 5e-12, the
        # uncertainty's square root amplifying it near the labels)
        scale = np.abs(b).max()
        assert np.abs(a - b).max() <= 1e-10 * max(scale, 1e-300), f"{f}: {np.abs(a - b).max() / scale:.3g} relative"
    return one, batch


@pytest.fixture(scope="module")
def demo():
    return reshelving_demo()


@pytest.fixture(scope="module")
def full_policy(demo):
    """Every channel (velocity, phase rate, support, orientation, stiffness, damping, gripper) and a
    transported-label variance that varies along the demonstration."""
    n = len(demo["positions"])
    var = 1e-4 * (1.0 + np.sin(np.linspace(0.0, 6.0, n)))[:, None] * np.array([1.0, 2.0, 0.5])
    return GPPolicy().fit(**demo, velocity_var=var)


@pytest.mark.parametrize("orientation,gripper", [(True, True), (False, False), (True, False), (False, True)])
def test_one_query_equals_batch_every_channel(full_policy, orientation, gripper):
    one, _ = _assert_one_query_is_batch(full_policy, orientation, gripper)
    scale = np.concatenate([o.stiffness_scale for o in one])
    assert (scale < 1.0).any() and (scale == 1.0).any()  # the lowering rule acted on some queries only
    assert np.concatenate([o.label_var for o in one]).min() > 0


def test_one_query_equals_batch_without_orientation_and_gripper_channels(demo):
    policy = GPPolicy(lower_stiffness=False).fit(demo["positions"], demo["velocities"], stamps=demo["stamps"])
    assert set(policy.channels_) == {"velocity", "phase_rate", "support"}
    one, _ = _assert_one_query_is_batch(policy, orientation=True, gripper=True)
    assert all(o.orientation is None and o.gripper is None for o in one)
    np.testing.assert_array_equal(one[0].stiffness[0], policy.default_stiffness_)


def test_one_query_equals_batch_with_default_gains_lowered(demo):
    """No stiffness or damping channels: the default gains, scaled by the lowering rule where the
    uncertainty is high (the batch path scales the same defaults)."""
    policy = GPPolicy().fit(demo["positions"], demo["velocities"], stamps=demo["stamps"])
    assert "stiffness" not in policy.channels_ and "damping" not in policy.channels_
    one, _ = _assert_one_query_is_batch(policy, orientation=True, gripper=False)
    scale = np.concatenate([o.stiffness_scale for o in one])
    assert (scale < 1.0).any() and (scale == 1.0).any()
    lowered = int(np.argmin(scale))
    np.testing.assert_allclose(one[lowered].stiffness[0], scale[lowered] * policy.default_stiffness_, rtol=1e-15)


def test_one_query_equals_batch_where_the_spd_projection_clips(demo):
    # varying stiffness labels, and a floor above some of the GP mean's eigenvalues: both branches
    rng = np.random.default_rng(3)
    n = len(demo["positions"])
    R = np.linalg.qr(rng.normal(size=(n, 3, 3)))[0]
    K = R @ (rng.uniform(200.0, 1000.0, (n, 3))[:, :, None] * np.swapaxes(R, 1, 2))
    policy = GPPolicy().fit(**dict(demo, stiffness=K))
    policy.stiffness_min_eig_ = 450.0
    X, S, _, _ = _queries(policy)
    out = policy._predict_batch(X, S)
    lowest = np.linalg.eigvalsh(out.stiffness / out.stiffness_scale[:, None, None])[:, 0]
    assert (np.abs(lowest - 450.0) < 1e-9).sum() > 10 and (lowest > 450.0 + 1e-6).sum() > 10  # clipped, and not
    _assert_one_query_is_batch(policy, orientation=True, gripper=True)


def test_one_query_shapes_and_argument_forms(full_policy):
    x, s = full_policy.X_[40], full_policy.phases_[40]
    q = full_policy.start_orientation_
    a = full_policy.predict(x, s, orientation=q, gripper=0.03)
    b = full_policy.predict(x[None], np.array([s]), orientation=q[None], gripper=np.array([0.03]))
    for f in FIELDS:
        np.testing.assert_array_equal(getattr(a, f), getattr(b, f))
    assert a.velocity.shape == (1, 3) and a.stiffness.shape == (1, 3, 3) and a.orientation.shape == (1, 4)
    assert a.phase_rate.shape == a.gripper.shape == a.uncertainty.shape == (1,)
    # several queries still take the batch path, and agree with one query at a time to rounding
    m = full_policy.predict(full_policy.X_[:5], full_policy.phases_[:5])
    for i in range(5):
        np.testing.assert_allclose(
            full_policy.predict(full_policy.X_[i], full_policy.phases_[i]).velocity[0],
            m.velocity[i],
            rtol=1e-9,
            atol=1e-12,
        )


def test_one_query_follows_a_refit_and_pickles(demo, full_policy):
    policy = copy.deepcopy(full_policy)
    x, s = policy.X_[10] + 0.01, policy.phases_[10]
    before = policy.predict(x, s).velocity
    clone = pickle.loads(pickle.dumps(policy))  # the per-query cache is not part of the state
    assert "_one_query" not in clone.__dict__
    np.testing.assert_array_equal(clone.predict(x, s).velocity, before)
    policy.fit(demo["positions"][::-1], -demo["velocities"][::-1], stamps=demo["stamps"])
    np.testing.assert_allclose(
        policy.predict(x, s).velocity, policy._predict_batch(x[None], [s]).velocity, rtol=1e-12, atol=1e-15
    )
    assert not np.allclose(policy.predict(x, s).velocity, before)


def test_one_query_label_variance_where_every_kernel_weight_underflows(full_policy):
    """Far from the labels (kernel weights below 1e-200, here exactly 0) the normalised weights of
    the label variance come from the log-space form: the nearest labels' variance, as the batch
    path gives, not 0/0."""
    c = full_policy._one_query_cache()
    x = full_policy.X_[0] + np.array([30.0, 0.0, 0.0])
    s = float(full_policy.phases_[0])
    u = np.r_[x, s] / c.length_scales
    assert np.exp(-0.5 * ((u - c.U) ** 2).sum(1)).max() < 1e-200
    one = full_policy.predict(x, s)
    batch = full_policy._predict_batch(x[None], np.array([s]))
    assert np.all(np.isfinite(one.label_var)) and one.label_var.min() > 0
    np.testing.assert_allclose(one.label_var, batch.label_var, rtol=1e-12)
    np.testing.assert_allclose(one.total_var, batch.total_var, rtol=1e-12)


TICK_FIELDS = ("velocity", "attractor_delta", "phase_rate", "orientation", "stiffness", "damping")
TICK_FIELDS += ("stiffness_scale", "gripper", "uncertainty")


@pytest.mark.parametrize("orientation,gripper", [(True, True), (False, False)])
def test_predict_tick_is_predict_bit_for_bit(full_policy, demo, orientation, gripper):
    """The replay's tick query gives predict's row 0 to the last bit (the replay's trajectory
    depends on every bit), on the queries of the batch comparison (the stiffness lowered on some,
    whose float rule is GPPolicy.stiffness_scale's), with the current orientation as the array
    predict takes and as the list the replay's tick passes."""
    default_gains = GPPolicy().fit(demo["positions"], demo["velocities"], stamps=demo["stamps"])
    for policy in (full_policy, default_gains):
        X, S, Q, G = _queries(policy, n=120, seed=4)
        lowered = 0
        for i in range(len(X)):
            q, g = (Q[i] if orientation else None), (float(G[i]) if gripper else None)
            out = policy.predict(X[i], float(S[i]), orientation=q, gripper=g)
            for current in (q, None if q is None else q.tolist()):
                tick = policy.predict_tick(X[i], float(S[i]), orientation=current, gripper=g)
                for f in TICK_FIELDS:
                    a, b = getattr(tick, f), getattr(out, f)
                    if b is None:
                        assert a is None, f
                        continue
                    a = np.asarray(a, dtype=np.float64)
                    assert a.shape == b.shape[1:], f
                    assert a.tobytes() == b[0].tobytes(), f"{f} at query {i}"
            lowered += out.stiffness_scale[0] < 1.0
            assert out.stiffness_scale[0] == policy.stiffness_scale(out.uncertainty)[0]
        assert lowered > 0  # the float rule was exercised


def test_one_query_band_leaves_out_only_negligible_labels(full_policy):
    """The labels a query reads are those within PHASE_BAND phase length scales: every label left
    out has a kernel value below 2^-64 at that query, and the labels read are a contiguous range
    of the phase-sorted rows (about half of them at the default phase length scale)."""
    from ptcore.policy._one_query import PHASE_BAND

    c = full_policy._one_query_cache()
    X, S, _, _ = _queries(full_policy, n=200, seed=5)
    u = np.hstack([X, S[:, None]]) / c.length_scales
    sizes = []
    for ui in u:
        b = c.band(float(ui[3]))
        lo = b.w.start - (c.n_channels + 4)
        hi = lo + len(b.k)
        d2 = ((c.U - ui) ** 2).sum(1)
        k = np.exp(-0.5 * d2)
        out = np.ones(c.n_labels, dtype=bool)
        out[lo:hi] = False
        assert np.all(np.abs(c.U[out, 3] - ui[3]) > PHASE_BAND)
        assert k[out].max(initial=0.0) < 2.0**-64
        sizes.append(hi - lo)
    assert 0.3 * c.n_labels < np.median(sizes) < 0.7 * c.n_labels


def test_one_query_equals_batch_on_labels_out_of_phase_order(demo):
    """Two demonstrations: the labels come in two phase sweeps, which the one-query path sorts
    into one (its band is a contiguous range of sorted rows)."""
    shifted = {k: v for k, v in demo.items()}
    shifted["positions"] = demo["positions"] + np.array([0.0, 0.03, 0.01])
    policy = GPPolicy().fit(**{k: [demo[k], shifted[k]] for k in demo})
    assert np.any(np.diff(policy.gp_.U_[:, 3]) < 0)
    c = policy._one_query_cache()
    assert np.all(np.diff(c.U[:, 3]) >= 0)
    _assert_one_query_is_batch(policy, orientation=True, gripper=True)
