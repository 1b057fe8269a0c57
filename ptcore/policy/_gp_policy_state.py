"""A fitted :class:`ptcore.policy.gp_policy.GPPolicy` on disk: ``policy.npz`` (arrays, no pickle)
and ``policy.json`` (parameters, channels, the arrays' checksum), written atomically as one folder
and read back with every key, shape and value checked (a one-line error naming the file)."""

from __future__ import annotations

import json
import zipfile
import zlib
from pathlib import Path

import numpy as np

from ptcore.io import atomic_directory, check_state_keys, file_sha256, jsonable, read_state_json
from ptcore.policy._gp import SharedKernelGP, lower_factor

FORMAT = "ptcore.GPPolicy/1"


def save_policy(policy, directory, overwrite: bool = False) -> Path:
    """:meth:`GPPolicy.save` of a fitted policy."""
    arrays = dict(
        U=policy.gp_.U_,
        L=lower_factor(policy.gp_),
        alpha=policy.gp_.alpha_,
        length_scales=policy.length_scales_,
        channel_scale=policy.channel_scale_,
        channel_mean=policy.channel_mean_,
        X=policy.X_,
        phases=policy.phases_,
        velocities=policy.velocities_,
        velocity_var=policy.velocity_var_,
        default_stiffness=policy.default_stiffness_,
        default_damping=policy.default_damping_,
        start_position=policy.start_position_,
        end_position=policy.end_position_,
    )
    if policy.start_orientation_ is not None:
        arrays["start_orientation"] = policy.start_orientation_
    meta = {
        "format": FORMAT,
        "params": jsonable({k: getattr(policy, k) for k in policy._PARAMS}),
        "channels": {k: list(v) for k, v in policy.channels_.items()},
        "noise_": policy.gp_.noise_,
        "duration_": policy.duration_,
        "n_labels_": policy.n_labels_,
        "stiffness_min_eig_": policy.stiffness_min_eig_,
        "damping_min_eig_": policy.damping_min_eig_,
        "start_gripper_": policy.start_gripper_,
    }
    with atomic_directory(directory, overwrite=overwrite, owned=(_POLICY_JSON, _POLICY_NPZ)) as tmp:
        np.savez(tmp / _POLICY_NPZ, **arrays)
        meta["arrays_sha256"] = file_sha256(tmp / _POLICY_NPZ)
        (tmp / _POLICY_JSON).write_text(json.dumps(meta, indent=2))
    return Path(directory)


def load_policy(cls, directory):
    """:meth:`GPPolicy.load`: a ``cls`` instance read from ``directory``."""
    d = Path(directory)
    meta_file, array_file = d / _POLICY_JSON, d / _POLICY_NPZ
    for f in (meta_file, array_file):
        if not f.is_file():
            raise FileNotFoundError(f"{d}: not a saved GPPolicy ({f.name} missing)")
    meta = _read_policy_meta(meta_file)
    if "arrays_sha256" in meta and file_sha256(array_file) != meta["arrays_sha256"]:
        raise ValueError(f"{array_file}: contents differ from the checksum in {_POLICY_JSON} (truncated or modified)")
    arrays = _read_policy_arrays(array_file, meta)
    try:
        policy = cls(**meta["params"])
    except TypeError as exc:
        raise ValueError(f"{meta_file}: params: {' '.join(str(exc).split())}") from None
    policy.gp_ = SharedKernelGP.from_arrays(arrays["U"], arrays["L"], arrays["alpha"], meta["noise_"])
    policy.length_scales_ = arrays["length_scales"]
    policy.channels_ = {k: tuple(v) for k, v in meta["channels"].items()}
    policy.channel_scale_ = arrays["channel_scale"]
    policy.channel_mean_ = arrays["channel_mean"]
    policy.X_, policy.phases_, policy.velocities_ = arrays["X"], arrays["phases"], arrays["velocities"]
    policy.velocity_var_ = arrays["velocity_var"]
    policy.default_stiffness_, policy.default_damping_ = arrays["default_stiffness"], arrays["default_damping"]
    policy.start_position_, policy.end_position_ = arrays["start_position"], arrays["end_position"]
    policy.start_orientation_ = arrays.get("start_orientation")
    policy.start_gripper_ = meta.get("start_gripper_")
    policy.duration_ = meta["duration_"]
    policy.n_labels_ = meta["n_labels_"]
    policy.stiffness_min_eig_ = meta["stiffness_min_eig_"]
    policy.damping_min_eig_ = meta["damping_min_eig_"]
    try:  # the policy must answer at its own labels
        out = policy.predict(policy.X_[:3], policy.phases_[:3])
        if not (np.all(np.isfinite(out.velocity)) and np.all(np.isfinite(out.total_var))):
            raise ValueError("non-finite velocity or variance")
    except (ValueError, IndexError, TypeError, KeyError, np.linalg.LinAlgError) as exc:
        raise ValueError(
            f"{d}: the saved policy does not evaluate at its own labels "
            f"({type(exc).__name__}: {' '.join(str(exc).split())})"
        ) from None
    return policy


_POLICY_JSON, _POLICY_NPZ = "policy.json", "policy.npz"
_NUMBER = (int, float)


def _read_policy_meta(meta_file: Path) -> dict:
    meta = read_state_json(meta_file, FORMAT)
    kinds = {
        "params": dict,
        "channels": dict,
        "noise_": _NUMBER,
        "duration_": _NUMBER,
        "n_labels_": int,
        "stiffness_min_eig_": _NUMBER,
        "damping_min_eig_": _NUMBER,
    }
    check_state_keys(meta_file, meta, kinds)
    for key, kind in kinds.items():
        if kind is _NUMBER and not (np.isfinite(meta[key]) and meta[key] > 0):
            raise ValueError(f"{meta_file}: {key!r} is {meta[key]!r}, expected a finite number > 0")
    gripper = meta.get("start_gripper_")
    if gripper is not None and (
        not isinstance(gripper, _NUMBER) or isinstance(gripper, bool) or not np.isfinite(gripper)
    ):
        raise ValueError(f"{meta_file}: 'start_gripper_' is {gripper!r}, expected a number or null")
    for name in ("velocity", "phase_rate", "support"):
        if name not in meta["channels"]:
            raise ValueError(f"{meta_file}: channels: missing channel {name!r}")
    for name, span in meta["channels"].items():
        if not (
            isinstance(span, list)
            and len(span) == 2
            and all(isinstance(i, int) and not isinstance(i, bool) for i in span)
            and 0 <= span[0] < span[1]
        ):
            raise ValueError(f"{meta_file}: channels: {name!r} is {span!r}, expected [start, end) column indices")
    return meta


def _read_policy_arrays(array_file: Path, meta: dict) -> dict[str, np.ndarray]:
    try:
        with np.load(array_file, allow_pickle=False) as npz:
            arrays = {k: npz[k] for k in npz.files}
    except (OSError, ValueError, EOFError, KeyError, zipfile.BadZipFile, zlib.error) as exc:
        raise ValueError(
            f"{array_file}: corrupt array file ({type(exc).__name__}: {' '.join(str(exc).split())})"
        ) from None
    n = arrays["X"].shape[0] if "X" in arrays and arrays["X"].ndim == 2 else meta["n_labels_"]
    c = max(span[1] for span in meta["channels"].values())
    shapes = {
        "U": (n, 4),
        "L": (n, n),
        "alpha": (n, c),
        "length_scales": (4,),
        "channel_scale": (c,),
        "channel_mean": (c,),
        "X": (n, 3),
        "phases": (n,),
        "velocities": (n, 3),
        "velocity_var": (n, 3),
        "default_stiffness": (3, 3),
        "default_damping": (3, 3),
        "start_position": (3,),
        "end_position": (3,),
    }
    if "orientation" in meta["channels"]:
        shapes["start_orientation"] = (4,)
    for key, shape in shapes.items():
        if key not in arrays:
            raise ValueError(f"{array_file}: missing array {key!r}")
        a = arrays[key]
        if a.dtype.kind != "f":
            raise ValueError(f"{array_file}: array {key!r} has dtype {a.dtype}, expected floating point")
        if a.shape != shape:
            raise ValueError(f"{array_file}: array {key!r} has shape {a.shape}, expected {shape}")
        if not np.all(np.isfinite(a)):
            raise ValueError(f"{array_file}: array {key!r} contains NaN or inf")
    if n != meta["n_labels_"]:
        raise ValueError(f"{array_file}: {n} labels, {_POLICY_JSON} says {meta['n_labels_']}")
    if not np.all(arrays["length_scales"] > 0) or not np.all(np.diag(arrays["L"]) > 0):
        raise ValueError(f"{array_file}: length scales or Cholesky diagonal not positive")
    return arrays
