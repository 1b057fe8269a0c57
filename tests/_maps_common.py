"""Shared checks for the residual-model tests (tests/test_maps_*.py)."""

from __future__ import annotations

import json

import numpy as np


def wave_problem(n: int = 30, d: int = 2, seed: int = 0):
    """A smooth nonlinear residual on scattered points: inputs (n, d), targets (n, d), queries."""
    rng = np.random.default_rng(seed)
    x = rng.uniform(-1.0, 1.0, size=(n, d)) * 20.0
    y = np.stack([2.0 * np.sin(x[:, (i + 1) % d] / 8.0) + 0.5 * np.cos(x[:, i] / 5.0) for i in range(d)], axis=1)
    queries = np.vstack([rng.uniform(-1.2, 1.2, size=(15, d)) * 20.0, x[:3] + 0.3, [[90.0] * d]])
    return x, y, queries


def fd_jacobian(predict, x: np.ndarray, h: float) -> np.ndarray:
    """Central finite differences of predict (M, d) -> (M, d) at x: (M, d, d), [m, i, j] = d_i / d x_j."""
    d = x.shape[1]
    cols = [(predict(x + h * e) - predict(x - h * e)) / (2.0 * h) for e in np.eye(d)]
    return np.stack(cols, axis=-1)


def roundtrip(model, tmp_path):
    """get_state -> npz + JSON on disk -> from_state."""
    arrays, params = model.get_state()
    np.savez(tmp_path / "state.npz", **arrays)
    (tmp_path / "state.json").write_text(json.dumps(params))
    with np.load(tmp_path / "state.npz", allow_pickle=False) as npz:
        loaded = {k: npz[k] for k in npz.files}
    return type(model).from_state(loaded, json.loads((tmp_path / "state.json").read_text()))


def assert_identical_outputs(a, b, x, rng_seed: int = 3):
    for out_a, out_b in zip(a.predict_with_jacobian(x), b.predict_with_jacobian(x), strict=False):
        np.testing.assert_array_equal(out_a, out_b)
    sa = a.sample(x, 4, np.random.default_rng(rng_seed))
    sb = b.sample(x, 4, np.random.default_rng(rng_seed))
    np.testing.assert_array_equal(sa, sb)
