"""Input and state checks shared by the residual models: one-line ValueErrors naming the argument."""

from __future__ import annotations

import functools

import numpy as np

from ptcore._validation import NotFittedError, as_count, check_finite

__all__ = [
    "NotFittedError",
    "check_training",
    "check_query",
    "check_fitted",
    "check_sample_args",
    "no_spread",
    "state_loader",
]


def _as_float(name: str, a) -> np.ndarray:
    try:
        return np.array(a, dtype=np.float64, copy=True)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({' '.join(str(exc).split())})") from None


def check_training(inputs, targets) -> tuple[np.ndarray, np.ndarray]:
    """Validate ``inputs`` (N, d) and ``targets`` (N, d); return float64 copies."""
    x = _as_float("inputs", inputs)
    y = _as_float("targets", targets)
    if x.ndim != 2 or y.ndim != 2:
        raise ValueError(f"inputs/targets: expected (N, d) arrays, got shapes {x.shape} and {y.shape}")
    if x.shape != y.shape:
        raise ValueError(f"inputs/targets: shapes differ, {x.shape} vs {y.shape}")
    if x.shape[0] == 0:
        raise ValueError("inputs: no training points (N = 0)")
    if x.shape[1] == 0:
        raise ValueError("inputs: zero-dimensional points (d = 0)")
    check_finite("inputs", x)
    check_finite("targets", y)
    return x, y


def check_query(x, dim: int, name: str = "x") -> np.ndarray:
    """Validate a query array (M, dim); return it as float64."""
    try:
        q = np.asarray(x, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: not a numeric array ({' '.join(str(exc).split())})") from None
    if q.ndim != 2 or q.shape[1] != dim:
        raise ValueError(f"{name}: expected shape (M, {dim}), got {q.shape}")
    check_finite(name, q)
    return q


def check_fitted(model, attr: str) -> None:
    if not hasattr(model, attr):
        raise NotFittedError(f"{type(model).__name__}: not fitted; call fit() first")


def check_sample_args(n, rng) -> int:
    """``n`` an integer >= 1 and ``rng`` a numpy Generator; returns int(n)."""
    n = as_count("n", n)
    if not isinstance(rng, np.random.Generator):
        raise ValueError(f"rng: expected a numpy.random.Generator, got {type(rng).__name__}")
    return n


def no_spread(spread: float, x: np.ndarray, rtol: float = 1e-9) -> bool:
    """True when a spread of the points ``x`` is zero up to round-off of their coordinates: identical
    keypoints carried through gamma differ by ~1e-16 relative, which a scale must not be taken from."""
    return not spread > rtol * float(np.max(np.abs(x), initial=0.0))


def state_loader(what: str):
    """Decorate a ``from_state(cls, arrays, params)``: a missing or ill-typed entry is a ValueError
    ``"<what> state: ..."`` instead of a KeyError or TypeError from deep inside."""

    def decorate(from_state):
        @functools.wraps(from_state)
        def wrapper(cls, arrays, params):
            if not isinstance(arrays, dict) or not isinstance(params, dict):
                raise ValueError(f"{what} state: expected dicts of arrays and parameters")
            try:
                return from_state(cls, arrays, params)
            except KeyError as exc:
                raise ValueError(f"{what} state: missing entry {exc.args[0]!r}") from None
            except (TypeError, AttributeError, IndexError) as exc:
                raise ValueError(
                    f"{what} state: invalid entry ({type(exc).__name__}: {' '.join(str(exc).split())})"
                ) from None

        return wrapper

    return decorate
