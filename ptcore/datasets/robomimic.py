"""robomimic HDF5 writer (h5py), the layout of robomimic's docs/datasets/overview.md as MimicGen writes it.

``dataset.hdf5``::

    data/                      attrs total (sum of num_samples), env_args (JSON string: env_name, type, env_kwargs)
      demo_<k>/                attrs num_samples; ours: attempt_index, seed, source, success, failure_reason, metrics
        obs/<key>              low-dimensional (T, k) float32 (joint_pos, eef_pos, eef_quat x y z w, ...)
        obs/<camera>_image     (T, H, W, 3) uint8 RGB; obs/<camera>_depth (T, H, W, 1) float32 m
        next_obs/<key>         obs shifted by one step, the last repeated (HDF5 virtual datasets onto obs: no copy)
        actions                (T, A) float32, the action keys concatenated (columns: data.attrs["action_names"])
        action_dict/<key>      (T, k) float32 each action key on its own (robomimic's action_dict)
        states                 (T, nq + nv) float64 MuJoCo qpos then qvel
        rewards                (T,) float64: 1 at the last step of a successful episode, else 0 (sparse)
        dones                  (T,) int64: 1 at the last step
        label_std, timestamps  (T,) the transported labels' position std (m) and the frame times (s)
    mask/train, mask/valid     filter keys (arrays of demo names, dtype S): every round(1/f)-th demo is valid, so that
                               appending never moves a demo between them
    mask/success | mask/failed every demo of the file; mask/failed_<reason> the failures by reason

MimicGen keeps failures in a file of their own (demo_failed.hdf5); here they are DATASET/failed/robomimic/dataset.hdf5.

Appending. Each commit writes its demos to a new file ``parts/part-<n>.hdf5`` (never opened for writing again)
and then replaces ``dataset.hdf5`` atomically: a small file whose ``data/demo_<k>`` are HDF5 external links
into the parts (h5py resolves them relative to dataset.hdf5's folder, from any working directory), with the
attrs and masks. Readers see one file; copy the whole ``robomimic/`` folder, or ``consolidate`` it into one
self-contained file.
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np

from ptcore.datasets.episode import RecordedEpisode
from ptcore.datasets.format import FormatWriter
from ptcore.datasets.parts import PartFile, remove
from ptcore.io import atomic_output

DATASET = "dataset.hdf5"
PARTS = "parts"
_PART = re.compile(r"^part-(\d{6})\.hdf5$")


def present(folder: Path) -> bool:
    return (Path(folder) / DATASET).is_file()


def _part_name(n: int) -> str:
    return f"part-{n:06d}.hdf5"


def _read_index(folder: Path) -> list[dict]:
    """The demos of dataset.hdf5 in order: k, part (file name), num_samples, attempt_index, seed, success, reason."""
    # heavy, imported on first use: h5py
    import h5py

    path = Path(folder) / DATASET
    if not path.is_file():
        return []
    out = []
    try:
        with h5py.File(path, "r") as f:
            data = f["data"]
            for name in data:
                link = data.get(name, getlink=True)
                if not isinstance(link, h5py.ExternalLink) or not name.startswith("demo_"):
                    raise ValueError(f"{path}: data/{name} is not a demo written by ptcore.datasets")
                a = data[name].attrs
                out.append(
                    {
                        "k": int(name[len("demo_") :]),
                        "part": Path(link.filename).name,
                        "num_samples": int(a["num_samples"]),
                        "attempt_index": int(a["attempt_index"]),
                        "seed": int(a["seed"]),
                        "success": bool(a["success"]),
                        "failure_reason": str(a.get("failure_reason", "")),
                    }
                )
    except (OSError, KeyError) as exc:
        raise ValueError(f"{path}: not a readable robomimic dataset ({exc})") from None
    return sorted(out, key=lambda r: r["k"])


def committed(folder: Path, plan: dict | None) -> list[tuple[int, int, int]]:
    skip = plan["part"] if plan else None
    return [(r["k"], r["attempt_index"], r["seed"]) for r in _read_index(folder) if r["part"] != skip]


class Writer(FormatWriter):
    """A robomimic dataset.hdf5 appended commit by commit (see the module docstring)."""

    name = "robomimic"
    present = staticmethod(present)
    committed = staticmethod(committed)

    def _open(self) -> None:
        self._part = None
        self._load()

    def _load(self) -> None:
        # heavy, imported on first use: h5py
        import h5py

        self.demos = _read_index(self.folder)
        self.held = {r["attempt_index"]: r["k"] for r in self.demos}
        if [r["k"] for r in self.demos] != list(range(len(self.demos))):
            raise ValueError(f"{self.folder / DATASET}: demos are not demo_0..demo_{len(self.demos) - 1}")
        self.env_args = None
        self.action_names = None
        if self.demos:
            with h5py.File(self.folder / DATASET, "r") as f:
                self.env_args = f["data"].attrs["env_args"]
                self.action_names = [str(n) for n in json.loads(f["data"].attrs["action_names"])]
        parts = (
            [int(m[1]) for p in (self.folder / PARTS).glob("part-*.hdf5") if (m := _PART.match(p.name))]
            if (self.folder / PARTS).is_dir()
            else []
        )
        used = [int(_PART.match(r["part"])[1]) for r in self.demos]
        self.next_part = max(parts + used, default=-1) + 1

    def plan(self) -> dict:
        return {"part": _part_name(self.next_part)}

    def rollback(self, plan: dict | None) -> None:
        if plan:
            self.demos = [r for r in _read_index(self.folder) if r["part"] != plan["part"]]
            if self.demos or (self.folder / DATASET).exists():
                self.held = {r["attempt_index"]: r["k"] for r in self.demos}
                self.write_index()
            remove(self.folder / PARTS / plan["part"])
        self._load()

    def add(self, ep: RecordedEpisode) -> int | None:
        # heavy, imported on first use: h5py
        import h5py

        if ep.index in self.held:
            return None
        actions, names = ep.action_vector()
        if self.action_names is None:
            self.action_names = names
            self.env_args = json.dumps(
                ep.env_args or {"env_name": ep.task, "type": None, "env_kwargs": {}}, indent=4, sort_keys=True
            )
        elif names != self.action_names:
            raise ValueError(
                f"episode {ep.index}: action columns differ from the dataset's "
                f"({self.folder / DATASET}: data.attrs['action_names'])"
            )
        if self._part is None:
            name = _part_name(self.next_part)
            file = PartFile(self.guard, self.folder / PARTS / name, suffix=".hdf5")
            self._part = {"name": name, "file": file, "h5": h5py.File(file.tmp, "w"), "rows": []}
        part = self._part
        k = len(self.demos) + len(part["rows"])
        g = part["h5"].require_group("data").create_group(f"demo_{k}")
        n = ep.length
        obs = {key: np.asarray(v, np.float32) for key, v in ep.low_dim.items()}
        for cam, frames in ep.images.items():
            obs[f"{cam}_image"] = np.asarray(frames, np.uint8)
        for cam, d in ep.depth.items():
            obs[f"{cam}_depth"] = np.asarray(d, np.float32)[..., None]
        for key, value in obs.items():
            big = value.ndim >= 3
            ds = g.create_dataset(
                f"obs/{key}",
                data=value,
                compression="gzip" if big else None,
                chunks=(1,) + value.shape[1:] if big else None,
            )
            layout = h5py.VirtualLayout(shape=value.shape, dtype=value.dtype)
            src = h5py.VirtualSource(".", ds.name, shape=value.shape)
            if n > 1:
                layout[: n - 1] = src[1:]
            layout[n - 1] = src[n - 1]
            g.create_virtual_dataset(f"next_obs/{key}", layout)
        g.create_dataset("actions", data=actions)
        for key, a in ep.actions.items():
            g.create_dataset(f"action_dict/{key}", data=np.asarray(a, np.float32))
        states = np.zeros((n, 0)) if ep.states is None else np.asarray(ep.states, np.float64)
        g.create_dataset("states", data=states)
        rewards = np.zeros(n, np.float64)
        dones = np.zeros(n, np.int64)
        if n:
            rewards[-1] = 1.0 if ep.success else 0.0
            dones[-1] = 1
        g.create_dataset("rewards", data=rewards)
        g.create_dataset("dones", data=dones)
        g.create_dataset("timestamps", data=np.asarray(ep.timestamps, np.float64))
        if ep.label_std is not None:
            g.create_dataset("label_std", data=np.asarray(ep.label_std, np.float32))
        row = {
            "k": k,
            "part": part["name"],
            "num_samples": n,
            "attempt_index": int(ep.index),
            "seed": int(ep.seed),
            "success": bool(ep.success),
            "failure_reason": ep.failure_reason or "",
            "source": str(ep.source),
            "metrics": json.dumps({a: float(b) for a, b in ep.metrics.items()}, sort_keys=True),
        }
        for key in ("num_samples", "attempt_index", "seed", "success", "failure_reason", "source", "metrics"):
            g.attrs[key] = row[key]
        part["rows"].append(row)
        self.held[int(ep.index)] = k
        return k

    def finish_parts(self) -> None:
        part = self._part
        if part is None:
            return
        data = part["h5"]["data"]
        data.attrs["total"] = sum(r["num_samples"] for r in part["rows"])
        data.attrs["env_args"] = self.env_args
        part["h5"].close()
        part["file"].finish()
        self.demos += part["rows"]
        self._part = None
        self.next_part += 1

    def write_index(self) -> None:
        """Replace dataset.hdf5: external links to every committed demo, attrs and filter keys."""
        # heavy, imported on first use: h5py
        import h5py

        self.folder.mkdir(parents=True, exist_ok=True)
        with self.guard.file(self.folder / DATASET, suffix=".hdf5") as tmp:
            with h5py.File(tmp, "w") as f:
                data = f.create_group("data")
                data.attrs["total"] = int(sum(r["num_samples"] for r in self.demos))
                data.attrs["env_args"] = self.env_args or json.dumps({})
                data.attrs["action_names"] = json.dumps(self.action_names or [])
                for r in self.demos:
                    data[f"demo_{r['k']}"] = h5py.ExternalLink(f"{PARTS}/{r['part']}", f"/data/demo_{r['k']}")
                masks = {"train": [], "valid": []}
                f_ = self.valid_fraction
                for r in self.demos:
                    k = r["k"]
                    masks["valid" if np.floor((k + 1) * f_) > np.floor(k * f_) else "train"].append(f"demo_{k}")
                    if r["success"]:
                        masks.setdefault("success", []).append(f"demo_{k}")
                    else:
                        masks.setdefault("failed", []).append(f"demo_{k}")
                        reason = re.sub(r"[^A-Za-z0-9_.-]+", "_", r["failure_reason"] or "unknown")
                        masks.setdefault(f"failed_{reason}", []).append(f"demo_{k}")
                mask = f.create_group("mask")
                for key, demos in masks.items():
                    mask.create_dataset(key, data=np.array(demos, dtype="S"))

    def abort(self) -> None:
        part, self._part = self._part, None
        if part is None:
            return
        try:
            part["h5"].close()
        except Exception:
            pass
        part["file"].abort()


def consolidate(dataset: Path, out: Path, overwrite: bool = False) -> Path:
    """Copy a dataset.hdf5 and the parts it links to into ONE self-contained HDF5 file ``out``."""
    # heavy, imported on first use: h5py
    import h5py

    with atomic_output(out, overwrite=overwrite, suffix=".hdf5", inputs=[dataset]) as tmp:
        with h5py.File(dataset, "r") as src, h5py.File(tmp, "w") as dst:
            dst.create_group("data")
            for key, value in src["data"].attrs.items():
                dst["data"].attrs[key] = value
            for name in src["data"]:
                src.copy(src["data"][name], dst["data"], name=name, expand_external=True)
            if "mask" in src:
                src.copy(src["mask"], dst, name="mask")
    return Path(out)
