"""The saved form of a fitted :class:`ptcore.transport.PolicyTransport`: a folder with ``map.json``
(the configuration, the residual's parameters, checksums) and ``arrays.npz`` (keypoints, gamma,
the residual's arrays; numbers only, no pickle). A map read back answers every query exactly as
the one saved; anything missing, truncated, modified or inconsistent is a one-line ValueError
naming the file."""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ptcore import __version__
from ptcore.affine import AffineMap
from ptcore.io import atomic_directory, check_state_keys, file_sha256, jsonable, read_state_json
from ptcore.maps import residual_class

__all__ = ["FORMAT", "FORMAT_VERSION", "save", "load", "verify_loaded"]

FORMAT = "ptcore.PolicyTransport"
FORMAT_VERSION = 1
_META, _ARRAYS = "map.json", "arrays.npz"

# map.json keys and their types; "residual" is required for every method but "affine"
_META_TYPES = {
    "method": str,
    "scale": bool,
    "rotation": (bool, str),
    "seed": int,
    "options": dict,
    "dim": int,
    "n_keypoints": int,
    "keypoint_rmse": (int, float),
}


def _read_meta(meta_file: Path) -> dict:
    meta = read_state_json(meta_file, FORMAT)
    if meta.get("format_version", FORMAT_VERSION) != FORMAT_VERSION:
        raise ValueError(
            f"{meta_file}: format_version {meta.get('format_version')!r}, this ptcore reads {FORMAT_VERSION}"
        )
    required = dict(_META_TYPES)
    if meta.get("method") != "affine":
        required["residual"] = dict
    check_state_keys(meta_file, meta, required)
    if isinstance(meta["rotation"], str) and meta["rotation"] != "auto":
        raise ValueError(f"{meta_file}: 'rotation' is {meta['rotation']!r}, expected true, false or \"auto\"")
    if meta["dim"] not in (2, 3) or meta["n_keypoints"] < 1:
        raise ValueError(f"{meta_file}: dim {meta['dim']} / n_keypoints {meta['n_keypoints']} out of range")
    if not (np.isfinite(meta["keypoint_rmse"]) and meta["keypoint_rmse"] >= 0):
        raise ValueError(f"{meta_file}: keypoint_rmse {meta['keypoint_rmse']!r} is not a finite number >= 0")
    return meta


def _read_arrays(array_file: Path) -> dict[str, np.ndarray]:
    try:
        with np.load(array_file, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        raise ValueError(
            f"{array_file}: corrupt array file ({type(exc).__name__}: {' '.join(str(exc).split())})"
        ) from None
    for key, a in arrays.items():
        if a.dtype.kind not in "fiub":
            raise ValueError(f"{array_file}: array {key!r} has dtype {a.dtype}, expected numbers")
        if a.dtype.kind == "f" and not np.all(np.isfinite(a)):
            raise ValueError(f"{array_file}: array {key!r} contains NaN or inf")
    return arrays


def save(tp, path, overwrite: bool = False) -> Path:
    """Write the fitted map to directory ``path`` (``map.json`` + ``arrays.npz``), atomically.

    An existing ``path`` is replaced only with ``overwrite`` and only if it holds a saved map."""
    arrays = {"source": tp.source_, "target": tp.target_}
    arrays.update({f"affine/{k}": v for k, v in tp.affine_.get_state().items()})
    meta = {
        "format": FORMAT,
        "format_version": FORMAT_VERSION,
        "ptcore_version": __version__,
        "method": tp.method,
        "scale": tp.scale,
        "rotation": tp.rotation,
        "rotation_used": tp.rotation_used_,
        "rotation_reason": tp.rotation_reason_,
        "keypoint_radius": tp.keypoint_radius_,
        "seed": tp.seed,
        "options": _jsonable(tp.options),
        "dim": tp.dim,
        "n_keypoints": len(tp.source_),
        "keypoint_rmse": tp.keypoint_rmse_,
    }
    if tp.residual_ is not None:
        res_arrays, res_params = tp.residual_.get_state()
        arrays.update({f"residual/{k}": v for k, v in res_arrays.items()})
        meta["residual"] = res_params
    with atomic_directory(path, overwrite=overwrite, owned=(_META, _ARRAYS)) as tmp:
        np.savez(tmp / _ARRAYS, **arrays)
        meta["arrays_sha256"] = file_sha256(tmp / _ARRAYS)
        (tmp / _META).write_text(json.dumps(meta, indent=2))
    return Path(path)


def load(cls, path):
    """Read a map written by :meth:`save`; its predictions are bit-identical.

    A missing, truncated, modified or inconsistent file is a one-line ValueError naming it."""
    path = Path(path)
    meta_file, array_file = path / _META, path / _ARRAYS
    if not meta_file.is_file() or not array_file.is_file():
        raise FileNotFoundError(f"{path}: not a saved PolicyTransport (needs map.json and arrays.npz)")
    meta = _read_meta(meta_file)
    if "arrays_sha256" in meta and file_sha256(array_file) != meta["arrays_sha256"]:
        raise ValueError(f"{array_file}: contents differ from the checksum in map.json (truncated or modified)")
    arrays = _read_arrays(array_file)
    d, n = meta["dim"], meta["n_keypoints"]
    expect = {
        "source": (n, d),
        "target": (n, d),
        "affine/A": (d, d),
        "affine/rotation": (d, d),
        "affine/scale": (),
        "affine/source_mean": (d,),
        "affine/target_mean": (d,),
        "affine/rank": (),
    }
    for key, shape in expect.items():
        if key not in arrays:
            raise ValueError(f"{array_file}: missing array {key!r}")
        if arrays[key].shape != shape:
            raise ValueError(
                f"{array_file}: array {key!r} has shape {arrays[key].shape}, expected {shape} "
                f"(map.json says {n} keypoints in {d} dimensions)"
            )
    try:
        tp = cls(
            method=meta["method"],
            scale=meta["scale"],
            rotation=meta["rotation"],
            seed=meta["seed"],
            **meta["options"],
        )
    except ValueError as exc:
        raise ValueError(f"{meta_file}: {' '.join(str(exc).split())}") from None
    tp.source_, tp.target_ = arrays["source"], arrays["target"]
    tp.affine_ = AffineMap.from_state(
        {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("affine/")},
        rotation=bool(meta.get("rotation_used", tp.rotation is True)),
        scale=tp.scale,
    )
    tp.residual_ = None
    if tp.method != "affine":
        res_arrays = {k.split("/", 1)[1]: v for k, v in arrays.items() if k.startswith("residual/")}
        try:
            tp.residual_ = residual_class(tp.method).from_state(res_arrays, meta["residual"])
        except (KeyError, IndexError, TypeError, ValueError, AttributeError, np.linalg.LinAlgError) as exc:
            raise ValueError(
                f"{path}: the {tp.method!r} residual state in map.json / arrays.npz is invalid "
                f"({type(exc).__name__}: {' '.join(str(exc).split())})"
            ) from None
    tp.keypoint_rmse_ = float(meta["keypoint_rmse"])
    tp.rotation_used_ = bool(meta.get("rotation_used", tp.rotation is True))
    tp.rotation_reason_ = meta.get("rotation_reason", "")
    S = tp.source_
    tp.keypoint_radius_ = float(meta.get("keypoint_radius", np.sqrt(np.mean(np.sum((S - S.mean(0)) ** 2, axis=1)))))
    verify_loaded(tp, path)
    return tp


def verify_loaded(tp, path: Path) -> None:
    """The loaded map must answer every query on its own keypoints with the right shapes and
    finite values, and reproduce the keypoint RMSE it was saved with."""
    n, d = tp.source_.shape
    head = tp.source_[: min(n, 16)]
    try:
        out = tp.transport(head, velocities=np.ones_like(head))
        samples = tp.sample(head[:3], n=1, seed=0)
        parts = {
            "positions": (out.positions, (len(head), d)),
            "position_std": (out.position_std, (len(head), d)),
            "jacobian": (out.jacobian, (len(head), d, d)),
            "velocity_var": (out.velocity_var, (len(head), d)),
            "samples": (samples, (1, min(n, 3), d)),
        }
        for name, (value, shape) in parts.items():
            if value.shape != shape or not np.all(np.isfinite(value)):
                raise ValueError(f"{name} of shape {value.shape} (expected {shape}) or not finite")
        sq = sum(
            float(np.sum((tp.predict(tp.source_[i : i + 512]) - tp.target_[i : i + 512]) ** 2))
            for i in range(0, n, 512)
        )
    except (ValueError, IndexError, TypeError, np.linalg.LinAlgError) as exc:
        raise ValueError(
            f"{path}: the saved map does not evaluate on its own keypoints "
            f"({type(exc).__name__}: {' '.join(str(exc).split())})"
        ) from None
    rmse = float(np.sqrt(sq / n))
    tol = 1e-6 * tp.keypoint_rmse_ + 1e-9 * (1.0 + float(np.abs(tp.target_).max()))
    if not abs(rmse - tp.keypoint_rmse_) <= tol:
        raise ValueError(
            f"{path}: the saved map gives a keypoint RMSE of {rmse:.6g}, map.json records "
            f"{tp.keypoint_rmse_:.6g}: arrays.npz and map.json do not belong together or were modified"
        )


def _jsonable(options: dict) -> dict:
    out = {}
    for k, v in options.items():
        v = jsonable(v)
        try:
            json.dumps(v)
        except TypeError:
            raise ValueError(f"{k}: option value {v!r} cannot be saved as JSON") from None
        out[k] = v
    return out
