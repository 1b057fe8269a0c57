"""The data of ``pt bench frames``: the 2-D reaching demonstrations with their start and goal frames
(``frames2d/reach_target.npz``), the keypoints a frame shows, the random frames of the
out-of-distribution part, and the paper's own per-trial results (``frames2d/published_results``),
read without running pickled code."""

from __future__ import annotations

import io
import pickle
import zipfile
from pathlib import Path

import numpy as np

# published file -> our method keys
_PUBLISHED_NAMES = {"GPT": "gp", "LA": "le", "DMP": "dmp"}
_PUBLISHED_METRICS = {
    "results_df": "frechet",
    "results_area": "area",
    "results_dtw": "dtw",
    "results_fde": "final_position",
    "results_fad": "final_angle",
}


def load_reach_target(path: Path) -> list[dict]:
    """-> one dict per demonstration: x (T, 2), A (2, 2, 2) start/goal axes, b (2, 2) origins."""
    if not path.is_file():
        raise FileNotFoundError(f"{path}: frames2d data not found (set --data or PT_REFERENCE_DATA)")
    with np.load(path, allow_pickle=False) as d:
        try:
            n = int(d["n_demos"])
            demos = [
                {
                    "x": d[f"x_{i}"].astype(np.float64),
                    "A": d[f"A_{i}"][0].astype(np.float64),
                    "b": d[f"b_{i}"][0].astype(np.float64),
                }
                for i in range(n)
            ]
        except KeyError as exc:
            raise ValueError(f"{path}: missing array {exc.args[0]!r}") from None
    for _i, demo in enumerate(demos):
        demo["final_local"] = np.linalg.solve(demo["A"][1], demo["x"][-1] - demo["b"][1])
        v = np.linalg.solve(demo["A"][1], demo["x"][-1] - demo["x"][-2])
        demo["final_angle"] = float(np.arctan2(v[1], v[0]))
    return demos


def frame_keypoints(A: np.ndarray, b: np.ndarray, per_frame: int = 5, size: float = 5.0) -> np.ndarray:
    """Keypoints of P frames (A (P, 2, 2), b (P, 2)) -> (P * per_frame, 2).

    1: the origin; 2: origin and one axis point (+y for the start frame, -y for the goal, as the
    paper's LE set); 3: origin, +x, +y; 5: origin and +-size along both axes."""
    offsets = {
        1: [[0, 0]],
        3: [[0, 0], [size, 0], [0, size]],
        5: [[0, 0], [0, size], [0, -size], [size, 0], [-size, 0]],
    }
    pts = []
    for j, (a, o) in enumerate(zip(A, b, strict=False)):
        if per_frame == 2:
            off = np.array([[0, 0], [0, size if j == 0 else -size]], dtype=np.float64)
        elif per_frame in offsets:
            off = np.array(offsets[per_frame], dtype=np.float64)
        else:
            raise ValueError(f"keypoints: per-frame count must be 1, 2, 3 or 5, got {per_frame}")
        pts.append(o + off @ a.T)
    return np.vstack(pts)


def random_frames(demos: list[dict], rng: np.random.Generator, offset: float = 20.0, magnitude: float = 0.5):
    """New (A, b) per demonstration: each frame rotated by U(-magnitude pi, magnitude pi) and moved
    by offset * N(0, 1) - offset / 2 per axis (the authors' generator)."""
    out = []
    for demo in demos:
        A, b = demo["A"].copy(), demo["b"].copy()
        for j in range(len(A)):
            shift = offset * rng.standard_normal(2) - offset / 2
            th = rng.uniform(-magnitude * np.pi, magnitude * np.pi)
            R = np.array([[np.cos(th), -np.sin(th)], [np.sin(th), np.cos(th)]])
            A[j] = R @ A[j]
            b[j] = b[j] + shift
        out.append((A, b))
    return out


# --------------------------------------------------------------------- published results
class _NumpyOnlyUnpickler(pickle.Unpickler):
    """The published per-trial results of variable length are numpy object arrays (pickled lists of
    floats). Load them without running arbitrary code: only numpy's array rebuild is allowed."""

    _ALLOWED = {
        ("numpy._core.multiarray", "_reconstruct"),
        ("numpy.core.multiarray", "_reconstruct"),
        ("numpy._core.multiarray", "scalar"),
        ("numpy.core.multiarray", "scalar"),
        ("numpy", "ndarray"),
        ("numpy", "dtype"),
    }

    def find_class(self, module, name):
        if (module, name) in self._ALLOWED:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(f"refusing to load {module}.{name}")


def _read_npz_safely(path: Path) -> dict[str, np.ndarray]:
    out = {}
    with zipfile.ZipFile(path) as z:
        for member in z.namelist():
            raw = io.BytesIO(z.read(member))
            version = np.lib.format.read_magic(raw)
            read_header = (
                np.lib.format.read_array_header_1_0 if version == (1, 0) else np.lib.format.read_array_header_2_0
            )
            shape, fortran, dtype = read_header(raw)
            key = member[:-4] if member.endswith(".npy") else member
            if dtype.hasobject:
                arr = _NumpyOnlyUnpickler(raw).load()
            else:
                raw.seek(0)
                arr = np.lib.format.read_array(raw, allow_pickle=False)
            out[key] = np.asarray(arr) if not isinstance(arr, np.ndarray) else arr
    return out


def load_published(folder: Path) -> dict[str, dict[str, np.ndarray]]:
    """The paper's per-trial results -> results[method][metric] with our keys (gp = their GPT)."""
    results: dict[str, dict[str, np.ndarray]] = {}
    if not folder.is_dir():
        return results
    for path in sorted(folder.glob("*.npz")):
        ood = path.stem.endswith("_out_distribution")
        data = _read_npz_safely(path)
        names = [str(n) for n in np.atleast_1d(data.get("name", np.array([path.stem.split("_")[0].upper()])))]
        for key, metric in _PUBLISHED_METRICS.items():
            if key not in data:
                continue
            rows = data[key]
            rows = [
                np.asarray(r, dtype=np.float64).ravel() for r in (rows if rows.dtype == object else np.atleast_2d(rows))
            ]
            for name, row in zip(names, rows, strict=False):
                method = _published_key(name)
                results.setdefault(method, {})[("ood_" if ood else "") + metric] = row
    return results


def _published_key(name: str) -> str:
    if name in _PUBLISHED_NAMES:
        return _PUBLISHED_NAMES[name]
    for prefix, key in (("TP-GMM", "tpgmm"), ("HMM", "hmm")):
        if name.startswith(prefix):
            return f"{key}_{name[len(prefix) :].lstrip('_')}"
    return name.lower()
