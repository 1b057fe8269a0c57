"""One contract over every registered residual map (as scikit-learn's check_estimator), and over
PolicyTransport with each method ("affine" too).

Parametrised over ``ptcore.maps.METHODS``: a map added to the registry gets the sweep without a
line here. ``FAST`` only shortens training for the maps that have iterations; a new map runs with
its defaults.
"""

from __future__ import annotations

import inspect
import json
import shutil
import warnings

import numpy as np
import pytest
from _maps_common import assert_identical_outputs, fd_jacobian, roundtrip, wave_problem

from ptcore import PolicyTransport
from ptcore._validation import NotFittedError
from ptcore.maps import METHODS, residual_class

FAST = {"svgp": {"n_inducing": 15, "n_iter": 20}, "enn": {"n_models": 2, "hidden": (8,), "n_epochs": 60}}
RESIDUALS = sorted(METHODS)
TRANSPORTS = ["affine", *RESIDUALS]


def make(method: str, seed: int = 0):
    return residual_class(method)(seed=seed, **FAST.get(method, {}))


def transport(method: str, seed: int = 0, **extra):
    options = {} if method == "affine" else {**FAST.get(method, {}), **extra}
    return PolicyTransport(method=method, seed=seed, **options)


def one_line_error(excinfo, starts: str | None = None, contains: str | None = None) -> str:
    """The message of a raised ValueError: one line, starting with / containing what it names."""
    msg = str(excinfo.value)
    assert isinstance(excinfo.value, ValueError)
    assert "\n" not in msg, msg
    if starts is not None:
        assert msg.startswith(starts), msg
    if contains is not None:
        assert contains in msg, msg
    return msg


@pytest.fixture(scope="module")
def problem3():
    return wave_problem(n=25, d=3, seed=5)


@pytest.fixture(scope="module")
def fitted(problem3):
    """method -> residual model fitted on the 3-D wave problem."""
    x, y, _ = problem3
    return {m: make(m).fit(x, y) for m in RESIDUALS}


# ------------------------------------------------------------------- the residual models
@pytest.mark.parametrize("method", RESIDUALS)
def test_init_stores_its_arguments_only(method):
    cls = residual_class(method)
    model = cls()
    params = {k: p for k, p in inspect.signature(cls.__init__).parameters.items() if k != "self"}
    assert "seed" in params  # PolicyTransport passes seed= to every method
    assert set(vars(model)) == set(params)
    for name, p in params.items():
        if p.kind is inspect.Parameter.VAR_KEYWORD:  # options passed on to the models it chooses from
            assert getattr(model, name) == {}, name
            continue
        assert getattr(model, name) == p.default, name


@pytest.mark.parametrize("method", RESIDUALS)
def test_fit_returns_self_and_fitted_state_ends_in_underscore(method, problem3):
    x, y, _ = problem3
    model = make(method)
    before = set(vars(model))
    assert model.fit(x, y) is model
    added = set(vars(model)) - before
    assert any(a.endswith("_") and not a.startswith("_") for a in added)
    assert all(a.endswith("_") or a.startswith("_") for a in added), sorted(added)


@pytest.mark.parametrize("call", ["predict", "jacobian", "predict_with_jacobian", "sample", "get_state"])
@pytest.mark.parametrize("method", RESIDUALS)
def test_unfitted_use_is_a_not_fitted_value_error(method, call):
    model = make(method)
    args = {"sample": (np.zeros((2, 3)), 2, np.random.default_rng(0)), "get_state": ()}.get(call, (np.zeros((2, 3)),))
    with pytest.raises(NotFittedError) as exc:
        getattr(model, call)(*args)
    one_line_error(exc, contains="not fitted")


def _bad_training():
    x, y, _ = wave_problem(n=6, d=3)
    nan_x, inf_y = x.copy(), y.copy()
    nan_x[2, 1] = np.nan
    inf_y[4, 0] = np.inf
    return {
        "nan-inputs": (nan_x, y, "inputs: contains NaN or inf"),
        "inf-targets": (x, inf_y, "targets: contains NaN or inf"),
        "1d-inputs": (x[:, 0], y[:, 0], "inputs/targets: expected (N, d)"),
        "row-mismatch": (x, y[:-1], "inputs/targets: shapes differ"),
        "dim-mismatch": (x, y[:, :2], "inputs/targets: shapes differ"),
        "no-points": (x[:0], y[:0], "inputs: no training points"),
        "not-numbers": ([["a", "b", "c"]], y[:1], "inputs: not a numeric array"),
    }


BAD_TRAINING = _bad_training()


@pytest.mark.parametrize("case", sorted(BAD_TRAINING))
@pytest.mark.parametrize("method", RESIDUALS)
def test_bad_training_data_is_a_one_line_error_naming_the_argument(method, case):
    x, y, starts = BAD_TRAINING[case]
    with pytest.raises(ValueError) as exc:
        make(method).fit(x, y)
    one_line_error(exc, starts=starts)


BAD_QUERIES = {
    "wrong-dim": (np.zeros((4, 2)), "x: expected shape (M, 3)"),
    "1d": (np.zeros(3), "x: expected shape (M, 3)"),
    "nan": (np.array([[0.0, np.nan, 1.0]]), "x: contains NaN or inf"),
    "inf": (np.array([[0.0, 1.0, -np.inf]]), "x: contains NaN or inf"),
    "not-numbers": ([["a", "b", "c"]], "x: not a numeric array"),
}


@pytest.mark.parametrize("call", ["predict", "jacobian", "predict_with_jacobian", "sample"])
@pytest.mark.parametrize("case", sorted(BAD_QUERIES))
@pytest.mark.parametrize("method", RESIDUALS)
def test_bad_queries_are_one_line_errors_naming_x(fitted, method, case, call):
    q, starts = BAD_QUERIES[case]
    extra = (2, np.random.default_rng(0)) if call == "sample" else ()
    with pytest.raises(ValueError) as exc:
        getattr(fitted[method], call)(q, *extra)
    one_line_error(exc, starts=starts)


@pytest.mark.parametrize(
    "n, rng, starts",
    [
        (0, np.random.default_rng(0), "n:"),
        (2.5, np.random.default_rng(0), "n:"),
        (True, np.random.default_rng(0), "n:"),
        (2, 7, "rng:"),
    ],
)
@pytest.mark.parametrize("method", RESIDUALS)
def test_bad_sample_arguments(fitted, method, n, rng, starts):
    with pytest.raises(ValueError) as exc:
        fitted[method].sample(np.zeros((2, 3)), n, rng)
    one_line_error(exc, starts=starts)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", RESIDUALS)
def test_jacobian_matches_central_finite_differences(method, dim):
    x, y, q = wave_problem(n=25, d=dim, seed=dim)
    model = make(method).fit(x, y)
    q = q[:-1]  # the far query is checked in PolicyTransport's far-field test (gp) and is flat here
    jac = model.jacobian(q)
    fd = fd_jacobian(model.predict, q, h=1e-3)  # inputs span +-20: h is 2.5e-5 of it
    scale = np.abs(jac).max()
    assert scale > 1e-2  # the residual has a derivative here: not a vacuous comparison
    np.testing.assert_allclose(jac, fd, atol=1e-6 * max(scale, 1.0))


@pytest.mark.parametrize("method", RESIDUALS)
def test_outputs_have_the_documented_shapes_and_agree(fitted, problem3, method):
    _, _, q = problem3
    model = fitted[method]
    m, d = q.shape
    mean, std = model.predict(q, return_std=True)
    jac, jvar = model.jacobian(q, return_var=True)
    assert mean.shape == std.shape == (m, d) and jac.shape == jvar.shape == (m, d, d)
    assert np.all(std >= 0) and np.all(jvar >= 0)
    np.testing.assert_array_equal(model.predict(q), mean)
    for a, b in zip(model.predict_with_jacobian(q), (mean, std, jac, jvar), strict=False):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-15)
    samples = model.sample(q, 3, np.random.default_rng(1))
    assert samples.shape == (3, m, d) and np.all(np.isfinite(samples))


@pytest.mark.parametrize("method", RESIDUALS)
def test_state_round_trip_through_npz_and_json_is_bit_identical(fitted, problem3, method, tmp_path):
    _, _, q = problem3
    assert_identical_outputs(fitted[method], roundtrip(fitted[method], tmp_path), q)


@pytest.mark.parametrize("method", RESIDUALS)
def test_state_with_an_entry_missing_is_a_value_error(fitted, method):
    arrays, params = fitted[method].get_state()
    cls = type(fitted[method])
    for key in arrays:
        with pytest.raises(ValueError) as exc:
            cls.from_state({k: v for k, v in arrays.items() if k != key}, params)
        one_line_error(exc)
    x = np.random.default_rng(0).uniform(-20, 20, (5, 3))
    for key in params:
        try:  # a parameter the model recomputes (e.g. the GP's lengthscale_ from theta) may be absent
            model = cls.from_state(arrays, {k: v for k, v in params.items() if k != key})
        except ValueError as exc:
            assert "\n" not in str(exc)
        else:
            assert_identical_outputs(fitted[method], model, x)


@pytest.mark.parametrize("method", RESIDUALS)
def test_same_seed_same_result(fitted, problem3, method):
    x, y, q = problem3
    assert_identical_outputs(fitted[method], make(method).fit(x, y), q)


# ----------------------------------------------------------------- through PolicyTransport
def _deform(x):
    out = x.copy()
    out[:, 2] += 0.05 * np.exp(-np.sum((x[:, :2] - 0.5) ** 2, axis=1) / 0.05)
    out[:, 0] += 0.03 * np.sin(2 * x[:, 1])
    return out


@pytest.fixture(scope="module")
def keypoints():
    rng = np.random.default_rng(11)
    S = rng.uniform(0, 1, (30, 3))
    return S, _deform(S) + [0.1, -0.05, 0.02]


@pytest.fixture(scope="module")
def saved(keypoints, tmp_path_factory):
    """method -> (fitted PolicyTransport, directory it was saved to)."""
    S, T = keypoints
    root = tmp_path_factory.mktemp("maps")
    out = {}
    for m in TRANSPORTS:
        tp = transport(m).fit(S, T)
        out[m] = (tp, tp.save(root / m))
    return out


@pytest.mark.parametrize("method", TRANSPORTS)
def test_transport_fit_returns_self_and_unfitted_use_is_refused(keypoints, method, tmp_path):
    S, T = keypoints
    tp = transport(method)
    x = np.zeros((2, 3))
    calls = {
        "predict": lambda: tp.predict(x),
        "jacobian": lambda: tp.jacobian(x),
        "sample": lambda: tp.sample(x),
        "transport": lambda: tp.transport(x),
        "save": lambda: tp.save(tmp_path / "m"),
        "keypoint_rmse": lambda: tp.keypoint_rmse,
        "dim": lambda: tp.dim,
    }
    for _name, call in calls.items():
        with pytest.raises(NotFittedError) as exc:
            call()
        one_line_error(exc, starts="PolicyTransport: not fitted")
    assert not (tmp_path / "m").exists()
    assert tp.fit(S, T) is tp


@pytest.mark.parametrize("method", TRANSPORTS)
def test_transport_jacobian_matches_central_finite_differences(saved, method):
    tp, _ = saved[method]
    x = np.random.default_rng(2).uniform(-0.2, 1.2, (12, 3))
    fd = fd_jacobian(tp.predict, x, h=1e-4)
    np.testing.assert_allclose(tp.jacobian(x), fd, atol=1e-6)
    if method != "affine":
        assert np.abs(tp.jacobian(x) - tp.affine_.A_).max() > 1e-3  # the residual contributes


@pytest.mark.parametrize("method", TRANSPORTS)
def test_transport_save_load_is_bit_identical(saved, method, tmp_path):
    tp, path = saved[method]
    loaded = PolicyTransport.load(path)
    x = np.random.default_rng(0).uniform(-1, 2, (20, 3))
    a, b = tp.transport(x, velocities=x), loaded.transport(x, velocities=x)
    for field in ("positions", "position_std", "velocities", "velocity_var", "jacobian"):
        np.testing.assert_array_equal(getattr(a, field), getattr(b, field))
    np.testing.assert_array_equal(tp.sample(x[:4], 3, seed=1), loaded.sample(x[:4], 3, seed=1))
    assert loaded.keypoint_rmse == tp.keypoint_rmse
    with pytest.raises(FileExistsError):
        tp.save(path)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "notes.txt").write_text("a user's file")
    with pytest.raises(FileExistsError, match="holds other files"):
        tp.save(tmp_path / "mine", overwrite=True)
    assert (tmp_path / "mine" / "notes.txt").read_text() == "a user's file"


@pytest.mark.parametrize("method", TRANSPORTS)
def test_transport_same_seed_same_result(saved, keypoints, method):
    S, T = keypoints
    tp, _ = saved[method]
    again = transport(method).fit(S, T)
    x = np.random.default_rng(4).uniform(0, 1, (10, 3))
    np.testing.assert_array_equal(tp.transport(x).positions, again.transport(x).positions)
    np.testing.assert_array_equal(tp.sample(x, 2, seed=3), again.sample(x, 2, seed=3))


PT_BAD_QUERIES = {
    "wrong-dim": (np.zeros((4, 2)), "expected 3 columns"),
    "nan": (np.array([[0.0, np.nan, 1.0]]), "contains NaN or inf"),
    "inf": (np.array([[0.0, 1.0, np.inf]]), "contains NaN or inf"),
    "3d-array": (np.zeros((2, 3, 3)), "expected shape (M, d)"),
}


@pytest.mark.parametrize(
    "call, name", [("predict", "x"), ("jacobian", "x"), ("sample", "x"), ("transport", "positions")]
)
@pytest.mark.parametrize("case", sorted(PT_BAD_QUERIES))
@pytest.mark.parametrize("method", TRANSPORTS)
def test_transport_bad_queries_name_the_argument(saved, method, case, call, name):
    q, what = PT_BAD_QUERIES[case]
    with pytest.raises(ValueError) as exc:
        getattr(saved[method][0], call)(q)
    one_line_error(exc, starts=f"{name}: ", contains=what)


@pytest.mark.parametrize("method", TRANSPORTS)
def test_unknown_option_is_refused_naming_it(method):
    with pytest.raises(ValueError) as exc:
        PolicyTransport(method=method, not_an_option=1)
    one_line_error(exc, starts="not_an_option: unknown option")


def _degenerate():
    rng = np.random.default_rng(3)
    p = np.array([[0.3, 0.1, 0.2]])
    S = rng.uniform(0, 1, (10, 3))
    line = np.c_[np.linspace(0, 1, 8), np.zeros(8), np.zeros(8)]
    return {
        "identical": (np.tile(p, (6, 1)), np.tile(p + [0.2, -0.1, 0.05], (6, 1))),
        "identical-source-scattered-target": (np.tile(p, (6, 1)), p + 0.05 * rng.normal(size=(6, 3))),
        "identical-source-and-target": (np.tile(p, (6, 1)), np.tile(p, (6, 1))),
        "identical-target": (S[:6], np.tile(p, (6, 1))),
        "collinear-3d": (line, line + np.c_[np.zeros(8), 0.05 * np.sin(3 * line[:, 0]), np.full(8, 0.1)]),
        "one-point": (p, p + [0.1, 0.2, -0.1]),
        "duplicated": (np.vstack([S, S[:3]]), np.vstack([_deform(S), _deform(S[:3])])),
        "duplicated-disagreeing": (np.vstack([S, S[:3]]), np.vstack([_deform(S), _deform(S[:3]) + 0.01])),
    }


DEGENERATE = _degenerate()


@pytest.mark.parametrize("case", sorted(DEGENERATE))
@pytest.mark.parametrize("method", TRANSPORTS)
def test_degenerate_keypoints_give_a_finite_jacobian_or_a_clear_error(method, case):
    S, T = DEGENERATE[case]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", RuntimeWarning)  # gamma warns that its rotation is not unique
        try:
            tp = transport(method).fit(S, T)
        except ValueError as err:
            assert "\n" not in str(err) and str(err).split(":")[0] in ("source", "target", "inputs", "targets"), str(
                err
            )
            return
    x = np.vstack([S, S + 0.01, S.mean(0) + [[0.2, 0.1, -0.1], [2.0, 2.0, 2.0]]])
    out = tp.transport(x, velocities=np.ones_like(x))
    for name in ("positions", "position_std", "jacobian", "velocities", "velocity_var"):
        value = getattr(out, name)
        assert np.all(np.isfinite(value)), name
    # the keypoints span at most 1 m and move by centimetres: a Jacobian entry of 100 is a blow-up
    assert np.abs(out.jacobian).max() < 100.0, np.abs(out.jacobian).max()
    assert np.all(np.isfinite(tp.sample(x[:3], 2, seed=0)))


# ------------------------------------------------------------------ tampered saved maps
def _rewrite_arrays(path, change, keep_checksum=False):
    with np.load(path / "arrays.npz", allow_pickle=False) as npz:
        arrays = {k: npz[k] for k in npz.files}
    change(arrays)
    np.savez(path / "arrays.npz", **arrays)
    meta = json.loads((path / "map.json").read_text())
    if not keep_checksum:  # as an older ptcore (or another tool) wrote it: the structure is checked
        meta.pop("arrays_sha256", None)
    (path / "map.json").write_text(json.dumps(meta))


def _edit_meta(path, change):
    meta = json.loads((path / "map.json").read_text())
    meta = change(meta)
    (path / "map.json").write_text(json.dumps(meta))


def _drop(key):
    return lambda m: {k: v for k, v in m.items() if k != key}


def _first_residual(arrays, kind="f"):
    return next(
        k for k in sorted(arrays) if k.startswith("residual/") and arrays[k].dtype.kind == kind and arrays[k].size > 1
    )


def _scale_first_float(arrays):
    key = _first_residual(arrays) if any(k.startswith("residual/") for k in arrays) else "affine/target_mean"
    arrays[key] = arrays[key] * 1.01 + 1e-3


TAMPER = {
    "json-list": lambda p: (p / "map.json").write_text("[1, 2, 3]"),
    "json-corrupt": lambda p: (p / "map.json").write_text('{"format": "ptcore.PolicyTransport", '),
    "json-not-utf8": lambda p: (p / "map.json").write_bytes(b"\xff\xfe\x00{"),
    "json-wrong-format": lambda p: _edit_meta(p, lambda m: {**m, "format": "something.else"}),
    "json-method-unknown": lambda p: _edit_meta(p, lambda m: {**m, "method": "nope"}),
    "json-dim-string": lambda p: _edit_meta(p, lambda m: {**m, "dim": "3"}),
    "json-n-keypoints-wrong": lambda p: _edit_meta(p, lambda m: {**m, "n_keypoints": m["n_keypoints"] + 1}),
    "json-rmse-nan": lambda p: (p / "map.json").write_text(
        (p / "map.json").read_text().replace('"keypoint_rmse": ', '"keypoint_rmse": NaN, "x": ')
    ),
    "json-option-unknown": lambda p: _edit_meta(p, lambda m: {**m, "options": {**m["options"], "bogus": 1}}),
    **{
        f"json-missing-{k}": (lambda key: lambda p: _edit_meta(p, _drop(key)))(k)
        for k in ("format", "method", "scale", "rotation", "seed", "options", "dim", "n_keypoints", "keypoint_rmse")
    },
    "npz-truncated": lambda p: (p / "arrays.npz").write_bytes((p / "arrays.npz").read_bytes()[:200]),
    "npz-not-a-zip": lambda p: (p / "arrays.npz").write_bytes(b"not a zip file at all"),
    "npz-truncated-no-checksum": lambda p: (
        _edit_meta(p, _drop("arrays_sha256")),
        (p / "arrays.npz").write_bytes((p / "arrays.npz").read_bytes()[:-300]),
    ),
    "npz-not-a-zip-no-checksum": lambda p: (
        _edit_meta(p, _drop("arrays_sha256")),
        (p / "arrays.npz").write_bytes(b"PK\x03\x04"),
    ),
    "npz-value-changed": lambda p: _rewrite_arrays(p, _scale_first_float, keep_checksum=True),
    "npz-value-changed-no-checksum": lambda p: _rewrite_arrays(p, _scale_first_float),
    "npz-missing-source": lambda p: _rewrite_arrays(p, lambda a: a.pop("source")),
    "npz-missing-affine": lambda p: _rewrite_arrays(p, lambda a: a.pop("affine/A")),
    "npz-source-wrong-shape": lambda p: _rewrite_arrays(p, lambda a: a.update(source=a["source"][:-1])),
    "npz-source-strings": lambda p: _rewrite_arrays(p, lambda a: a.update(source=a["source"].astype(str))),
    "npz-target-nan": lambda p: _rewrite_arrays(p, lambda a: a["target"].__setitem__((0, 0), np.nan)),
}
RESIDUAL_TAMPER = {
    "json-missing-residual": lambda p: _edit_meta(p, _drop("residual")),
    "json-residual-a-list": lambda p: _edit_meta(p, lambda m: {**m, "residual": [1, 2]}),
    "json-residual-emptied": lambda p: _edit_meta(p, lambda m: {**m, "residual": {}}),
    "npz-missing-residual-array": lambda p: _rewrite_arrays(p, lambda a: a.pop(_first_residual(a))),
    "npz-residual-wrong-shape": lambda p: _rewrite_arrays(
        p, lambda a: a.update({_first_residual(a): a[_first_residual(a)].ravel()[:-1]})
    ),
    "npz-residual-extra-axis": lambda p: _rewrite_arrays(
        p, lambda a: a.update({_first_residual(a): a[_first_residual(a)][..., None]})
    ),
    "npz-residual-int": lambda p: _rewrite_arrays(
        p, lambda a: a.update({_first_residual(a): np.zeros(3, dtype=np.int64)})
    ),
}
TAMPER_CASES = [(m, c) for m in TRANSPORTS for c in sorted(TAMPER)] + [
    (m, c) for m in RESIDUALS for c in sorted(RESIDUAL_TAMPER)
]


@pytest.mark.parametrize("method, case", TAMPER_CASES)
def test_load_of_a_tampered_map_is_one_line_naming_the_file(saved, method, case, tmp_path):
    _, original = saved[method]
    path = tmp_path / "map"
    shutil.copytree(original, path)
    {**TAMPER, **RESIDUAL_TAMPER}[case](path)
    with pytest.raises(ValueError) as exc:
        PolicyTransport.load(path)
    one_line_error(exc, contains=str(path))


# ------------------------------------------- the policy's saved state: the same format and guard
@pytest.fixture(scope="module")
def saved_policy(tmp_path_factory):
    from ptcore.policy import GPPolicy

    t = np.linspace(0.0, 5.0, 60)
    P = np.c_[0.4 + 0.02 * t, -0.2 + 0.08 * t, np.full_like(t, 0.3)]
    V = np.gradient(P, t, axis=0)
    policy = GPPolicy(max_labels=40).fit(P, V, stamps=t, orientations=np.tile([0.0, 0.0, 0.0, 1.0], (60, 1)))
    return policy, policy.save(tmp_path_factory.mktemp("policy") / "p")


def _policy_arrays(change, keep_checksum=False):
    def tamper(p):
        with np.load(p / "policy.npz", allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
        change(arrays)
        np.savez(p / "policy.npz", **arrays)
        meta = json.loads((p / "policy.json").read_text())
        if not keep_checksum:
            meta.pop("arrays_sha256", None)
        (p / "policy.json").write_text(json.dumps(meta))

    return tamper


def _policy_meta(change):
    def tamper(p):
        meta = json.loads((p / "policy.json").read_text())
        (p / "policy.json").write_text(json.dumps(change(meta)))

    return tamper


POLICY_ARRAYS = (
    "U",
    "L",
    "alpha",
    "length_scales",
    "channel_scale",
    "channel_mean",
    "X",
    "phases",
    "velocities",
    "velocity_var",
    "default_stiffness",
    "default_damping",
    "start_position",
    "end_position",
    "start_orientation",
)
POLICY_TAMPER = {
    "json-list": lambda p: (p / "policy.json").write_text("[]"),
    "json-corrupt": lambda p: (p / "policy.json").write_text("{not json"),
    "json-wrong-format": _policy_meta(lambda m: {**m, "format": "ptcore.GPPolicy/0"}),
    "json-unknown-param": _policy_meta(lambda m: {**m, "params": {**m["params"], "bogus": 1}}),
    "json-param-a-string": _policy_meta(lambda m: {**m, "params": {**m["params"], "stabilization": "abc"}}),
    "json-channel-bad": _policy_meta(lambda m: {**m, "channels": {**m["channels"], "velocity": [0]}}),
    "json-channel-missing": _policy_meta(
        lambda m: {**m, "channels": {k: v for k, v in m["channels"].items() if k != "support"}}
    ),
    "json-noise-negative": _policy_meta(lambda m: {**m, "noise_": -1.0}),
    "json-labels-wrong": _policy_meta(lambda m: {**m, "n_labels_": m["n_labels_"] + 1}),
    **{
        f"json-missing-{k}": _policy_meta((lambda key: lambda m: {a: b for a, b in m.items() if a != key})(k))
        for k in (
            "format",
            "params",
            "channels",
            "noise_",
            "duration_",
            "n_labels_",
            "stiffness_min_eig_",
            "damping_min_eig_",
        )
    },
    "npz-truncated": lambda p: (p / "policy.npz").write_bytes((p / "policy.npz").read_bytes()[:100]),
    "npz-truncated-no-checksum": lambda p: (
        _policy_meta(lambda m: {k: v for k, v in m.items() if k != "arrays_sha256"})(p),
        (p / "policy.npz").write_bytes((p / "policy.npz").read_bytes()[:-200]),
    ),
    "npz-value-changed": _policy_arrays(lambda a: a.update(alpha=a["alpha"] * 1.5), keep_checksum=True),
    "npz-alpha-nan": _policy_arrays(lambda a: a["alpha"].__setitem__((0, 0), np.nan)),
    "npz-U-wrong-shape": _policy_arrays(lambda a: a.update(U=a["U"][:, :3])),
    "npz-L-strings": _policy_arrays(lambda a: a.update(L=a["L"].astype(str))),
    "npz-L-not-positive": _policy_arrays(lambda a: a.update(L=-a["L"])),
    **{f"npz-missing-{k}": _policy_arrays((lambda key: lambda a: a.pop(key))(k)) for k in POLICY_ARRAYS},
}


@pytest.mark.parametrize("case", sorted(POLICY_TAMPER))
def test_policy_load_of_tampered_files_is_one_line_naming_the_file(saved_policy, case, tmp_path):
    from ptcore.policy import GPPolicy

    _, original = saved_policy
    path = tmp_path / "p"
    shutil.copytree(original, path)
    POLICY_TAMPER[case](path)
    with pytest.raises(ValueError) as exc:
        GPPolicy.load(path)
    one_line_error(exc, contains=str(path))


def test_policy_save_is_atomic_and_never_replaces_a_users_folder(saved_policy, tmp_path, monkeypatch):
    from ptcore.policy import GPPolicy

    policy, original = saved_policy
    loaded = GPPolicy.load(original)
    x = np.array([[0.42, -0.1, 0.3], [1.0, 1.0, 1.0]])
    np.testing.assert_array_equal(policy.predict(x, [0.3, 0.9]).velocity, loaded.predict(x, [0.3, 0.9]).velocity)
    path = policy.save(tmp_path / "p")
    with pytest.raises(FileExistsError):
        policy.save(path)
    policy.save(path, overwrite=True)
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "data.mcap").write_bytes(b"a recording")
    with pytest.raises(FileExistsError, match="holds other files"):
        policy.save(tmp_path / "mine", overwrite=True)
    assert (tmp_path / "mine" / "data.mcap").read_bytes() == b"a recording"

    def fail(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", fail)
    with pytest.raises(OSError, match="disk full"):
        policy.save(tmp_path / "q")
    with pytest.raises(OSError, match="disk full"):
        policy.save(path, overwrite=True)
    monkeypatch.undo()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine", "p"]  # nothing half-written, no temp folders
    np.testing.assert_array_equal(
        GPPolicy.load(path).predict(x, [0.3, 0.9]).velocity, loaded.predict(x, [0.3, 0.9]).velocity
    )
    with pytest.raises(NotFittedError):
        GPPolicy().save(tmp_path / "r")


# -------------------- the exact GP against the paper's equations, on its own (residual level)
# (tests/test_transport.py checks the K^10 Jacobian by finite differences, the K^11 variance by the
# limit of the posterior covariance, and phi -> gamma far away, through PolicyTransport)
@pytest.fixture(scope="module")
def noisy_gp():
    from ptcore.maps.gp import ExactGPResidual

    rng = np.random.default_rng(8)
    x = rng.uniform(-1.0, 1.0, (40, 3)) * [0.3, 0.2, 0.25]  # a full-rank cloud: no flat axis
    y = np.c_[0.02 * np.sin(6 * x[:, 1]), 0.015 * np.cos(5 * x[:, 0]), 0.01 * x[:, 2]] + 0.002 * rng.normal(
        size=(40, 3)
    )
    return x, y, ExactGPResidual().fit(x, y)


def _kernel(model, a, b):
    """The fitted ARD kernel in base coordinates: sf2 exp(-0.5 sum_k (P^T (a - b))_k^2 / l_k^2)."""
    P, ls = model.frame_.axes_, model.lengthscale_
    diff = ((a[:, None, :] - b[None, :, :]) @ P) / ls
    return model.signal_var_ * np.exp(-0.5 * np.sum(diff**2, axis=-1))


def test_gp_mean_and_variance_are_the_papers_equations(noisy_gp):
    x, y, model = noisy_gp
    assert not model.frame_.flat_.any() and model.noise_var_ > 1e-7  # the closed form below applies as written
    q = np.random.default_rng(9).uniform(-0.4, 0.4, (12, 3))
    K = _kernel(model, x, x) + model.noise_var_ * np.eye(len(x))
    Ks = _kernel(model, q, x)
    mean = Ks @ np.linalg.solve(K, y)  # eq. mean_gp
    var = model.signal_var_ - np.einsum("mn,nm->m", Ks, np.linalg.solve(K, Ks.T))  # eq. variance_gp
    got_mean, got_std = model.predict(q, return_std=True)
    np.testing.assert_allclose(got_mean, mean, rtol=1e-6, atol=1e-9)
    np.testing.assert_allclose(got_std, np.repeat(np.sqrt(var)[:, None], 3, axis=1), rtol=1e-5, atol=1e-9)


def test_gp_far_field_is_the_prior_psi_zero_and_k11_prior_variance(noisy_gp):
    _, _, model = noisy_gp
    far = np.array([[30.0, -20.0, 25.0], [-50.0, 40.0, 10.0]])
    mean, std = model.predict(far, return_std=True)
    jac, jvar = model.jacobian(far, return_var=True)
    np.testing.assert_allclose(mean, 0.0, atol=1e-12)
    np.testing.assert_allclose(std, np.sqrt(model.signal_var_), rtol=1e-9)
    np.testing.assert_allclose(jac, 0.0, atol=1e-12)
    # k**^11 of the ARD kernel along base axis j: sf2 sum_k P_jk^2 / l_k^2, the same for every output
    prior = model.signal_var_ * (model.frame_.axes_**2 / model.lengthscale_**2).sum(axis=1)
    np.testing.assert_allclose(jvar, np.broadcast_to(prior, (2, 3, 3)), rtol=1e-9)
