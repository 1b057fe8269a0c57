"""robomimic HDF5 writer: a 3-episode dataset read back with h5py as robomimic's SequenceDataset reads it."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")

from ptcore.datasets import LOW_DIM_KEYS, existing_episodes, open_writers  # noqa: E402
from ptcore.datasets.robomimic import consolidate  # noqa: E402
from ptcore.datasets.synthetic import synthetic_episode  # noqa: E402

LENGTHS = (12, 7, 9)


def _write(root, episodes, **kw):
    with open_writers(root, formats=("robomimic",), **kw) as w:
        return [w.add_episode(ep) for ep in episodes]


@pytest.fixture(scope="module")
def dataset(tmp_path_factory):
    root = tmp_path_factory.mktemp("ds")
    eps = [synthetic_episode(i, seed=100 + i, length=n) for i, n in enumerate(LENGTHS)]
    eps.append(synthetic_episode(3, seed=103, length=5, success=False))
    ks = _write(root, eps, valid_fraction=0.34)
    return root, eps, ks


def _check_demo(g, ep):
    n = ep.length
    assert g.attrs["num_samples"] == n
    assert g.attrs["attempt_index"] == ep.index and g.attrs["seed"] == ep.seed
    assert bool(g.attrs["success"]) == ep.success
    for key in LOW_DIM_KEYS:
        o = g[f"obs/{key}"]
        assert o.dtype == np.float32 and o.shape == (n, LOW_DIM_KEYS[key])
        np.testing.assert_array_equal(o[()], ep.low_dim[key])
        nxt = g[f"next_obs/{key}"][()]
        np.testing.assert_array_equal(nxt[:-1], ep.low_dim[key][1:])
        np.testing.assert_array_equal(nxt[-1], ep.low_dim[key][-1])
    for cam in ("scene", "hand"):
        img = g[f"obs/{cam}_image"]
        assert img.dtype == np.uint8 and img.shape == (n, 32, 48, 3)
        np.testing.assert_array_equal(img[()], ep.images[cam])
        np.testing.assert_array_equal(g[f"next_obs/{cam}_image"][0], ep.images[cam][1])
        depth = g[f"obs/{cam}_depth"]
        assert depth.dtype == np.float32 and depth.shape == (n, 32, 48, 1)
        np.testing.assert_array_equal(depth[()][..., 0], ep.depth[cam])
    a, _ = ep.action_vector()
    assert g["actions"].dtype == np.float32 and g["actions"].shape == a.shape
    np.testing.assert_array_equal(g["actions"][()], a)
    for key, value in ep.actions.items():
        np.testing.assert_array_equal(g[f"action_dict/{key}"][()], value)
    assert g["states"].dtype == np.float64 and g["states"].shape == ep.states.shape
    np.testing.assert_array_equal(g["states"][()], ep.states)
    assert g["rewards"].shape == (n,) and g["dones"].shape == (n,)
    assert g["rewards"][()].tolist() == [0.0] * (n - 1) + [1.0 if ep.success else 0.0]
    assert g["dones"][()].tolist() == [0] * (n - 1) + [1]


def test_every_key(dataset, tmp_path):
    root, eps, ks = dataset
    assert ks == [0, 1, 2, 0]
    cwd = os.getcwd()
    os.chdir(tmp_path)  # the external links resolve from the file's folder, not the working directory
    try:
        with h5py.File(root / "robomimic" / "dataset.hdf5", "r") as f:
            assert sorted(f["data"].keys()) == ["demo_0", "demo_1", "demo_2"]
            assert f["data"].attrs["total"] == sum(LENGTHS)
            env = json.loads(f["data"].attrs["env_args"])
            assert env["env_name"] == "PandaSynthetic" and env["type"] == 1 and "env_kwargs" in env
            for k, ep in enumerate(eps[:3]):
                _check_demo(f[f"data/demo_{k}"], ep)
            masks = {k: sorted(v.decode() for v in f[f"mask/{k}"][()]) for k in f["mask"]}
            assert f["mask/train"].dtype.kind == "S"
            # valid_fraction 0.34: demo k is valid when floor((k+1) f) > floor(k f) -> demo_2 only
            assert masks == {
                "train": ["demo_0", "demo_1"],
                "valid": ["demo_2"],
                "success": ["demo_0", "demo_1", "demo_2"],
            }
        with h5py.File(root / "failed" / "robomimic" / "dataset.hdf5", "r") as f:
            assert list(f["data"].keys()) == ["demo_0"]
            _check_demo(f["data/demo_0"], eps[3])
            assert f["data/demo_0"].attrs["failure_reason"] == "object_dropped"
            assert sorted(f["mask"].keys()) == ["failed", "failed_object_dropped", "train", "valid"]
            assert len(f["mask/valid"]) == 0 and [v.decode() for v in f["mask/failed"][()]] == ["demo_0"]
    finally:
        os.chdir(cwd)


def test_consolidate(dataset, tmp_path):
    root, eps, _ = dataset
    out = consolidate(root / "robomimic" / "dataset.hdf5", tmp_path / "one.hdf5")
    with h5py.File(out, "r") as f:
        assert not isinstance(f["data"].get("demo_0", getlink=True), h5py.ExternalLink)
        for k, ep in enumerate(eps[:3]):
            _check_demo(f[f"data/demo_{k}"], ep)
        assert f["data"].attrs["total"] == sum(LENGTHS)


def test_existing_and_append(tmp_path):
    _write(tmp_path, [synthetic_episode(i, length=5) for i in range(2)])
    ks = _write(tmp_path, [synthetic_episode(0, length=5), synthetic_episode(9, seed=90, length=6)])
    assert ks == [-1, 2]
    done = existing_episodes(tmp_path, formats=("robomimic",))
    assert [(e.index, e.seed, e.dataset_index) for e in done] == [(0, 0, 0), (1, 1, 1), (9, 90, 2)]
    with h5py.File(tmp_path / "robomimic" / "dataset.hdf5", "r") as f:
        assert f["data"].attrs["total"] == 16
        assert f["data/demo_2"].attrs["seed"] == 90 and f["data/demo_0"].attrs["num_samples"] == 5
        links = {n: f["data"].get(n, getlink=True).filename for n in f["data"]}
    assert links == {
        "demo_0": "parts/part-000000.hdf5",
        "demo_1": "parts/part-000000.hdf5",
        "demo_2": "parts/part-000001.hdf5",
    }
