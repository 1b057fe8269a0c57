"""Every format's writer under one contract (ptcore.datasets.format.FormatWriter): the same constructor, and
the same life: two episodes written and read back by the format's own library (pyarrow + PyAV, h5py, mcap),
then a run SIGKILLed in the middle of its commit, and a resume that adds exactly the missing episode."""

from __future__ import annotations

import inspect
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

h5py = pytest.importorskip("h5py")
pq = pytest.importorskip("pyarrow.parquet")
av = pytest.importorskip("av")
mcap_reader = pytest.importorskip("mcap.reader")

from ptcore.datasets import FORMATS, existing_episodes, lerobot, mcap_episodes, open_writers, robomimic  # noqa: E402
from ptcore.datasets.format import WRITER_OPTIONS, FormatWriter  # noqa: E402
from ptcore.datasets.synthetic import synthetic_episode  # noqa: E402
from ptcore.io import OutputGuard  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
WRITERS = {cls.name: cls for cls in (lerobot.Writer, robomimic.Writer, mcap_episodes.Writer)}
LENGTHS = {0: 5, 1: 7, 2: 6}


def _episode(i):
    return synthetic_episode(i, seed=500 + i, length=LENGTHS[i], cameras=("scene",), size=(16, 16))


def test_every_format_has_one_writer_under_the_contract():
    assert sorted(WRITERS) == sorted(FORMATS)
    base = inspect.signature(FormatWriter.__init__)
    assert list(base.parameters)[1:] == ["folder", "success", "guard", *WRITER_OPTIONS]
    for name, cls in WRITERS.items():
        assert issubclass(cls, FormatWriter) and not inspect.isabstract(cls), name
        assert inspect.signature(cls.__init__) == base, name  # no format changes the constructor


@pytest.mark.parametrize("name", FORMATS)
def test_the_constructor_stores_its_options_unchanged(tmp_path, name):
    guard = OutputGuard(overwrite=True)
    params = dict(
        success=False,
        guard=guard,
        fps=10,
        tasks={"t": "do t"},
        robot_type="arm",
        valid_fraction=0.25,
        image_format="jpeg",
        video_codec=None,
        image_encoding="protobuf",
    )
    w = WRITERS[name](tmp_path / name, **params)
    assert w.get_params() == {"folder": tmp_path / name, **params}
    assert not WRITERS[name].present(tmp_path / name) and WRITERS[name].committed(tmp_path / name, None) == []


def _read_back(root: Path, name: str) -> list[int]:
    """The attempt indices of the committed episodes, read by the format's own library, every frame counted."""
    folder = root / name
    if name == "lerobot":
        info = json.loads((folder / "meta/info.json").read_text())
        rows = [r for p in sorted((folder / "meta/episodes").rglob("*.parquet")) for r in pq.read_table(p).to_pylist()]
        frames = sum(pq.read_table(p).num_rows for p in sorted((folder / "data").rglob("*.parquet")))
        video = 0
        for p in sorted((folder / "videos").rglob("*.mp4")):
            with av.open(str(p)) as f:
                video += sum(1 for _ in f.decode(video=0))
        assert [r["episode_index"] for r in rows] == list(range(len(rows)))
        assert info["total_episodes"] == len(rows) and info["fps"] == 20
        assert frames == video == info["total_frames"] == sum(r["length"] for r in rows)
        return [r["attempt_index"] for r in rows]
    if name == "robomimic":
        with h5py.File(folder / "dataset.hdf5", "r") as f:
            demos = [f[f"data/demo_{k}"] for k in range(len(f["data"]))]
            for d in demos:
                n = d.attrs["num_samples"]
                assert d["actions"].shape[0] == d["obs/scene_image"].shape[0] == n
                assert d["obs/scene_image"].dtype == np.uint8 and d["obs/scene_image"].shape[1:] == (16, 16, 3)
            assert f["data"].attrs["total"] == sum(d.attrs["num_samples"] for d in demos)
            return [int(d.attrs["attempt_index"]) for d in demos]
    files = sorted(folder.glob("episode_*.mcap"), key=lambda p: int(p.stem.split("_")[1]))
    out = []
    for p in files:
        with open(p, "rb") as f:
            reader = mcap_reader.make_reader(f)
            schemas = {sc.name: sc.data.decode() for sc in reader.get_summary().schemas.values()}
            for schema in ("ptcore.RobotState", "ptcore.RobotAction"):  # as schemas/ holds them
                assert schemas[schema] == (REPO / "schemas" / f"{schema}.json").read_text(), schema
            meta = {r.name: dict(r.metadata) for r in reader.iter_metadata()}
            images = sum(1 for _, ch, _ in reader.iter_messages() if ch.topic == "/camera/scene/color")
        attempt = int(meta["episode"]["attempt_index"])
        assert images == LENGTHS[attempt]
        out.append(attempt)
    return out


# adds episode 2 to one format and SIGKILLs itself at the commit's first rename of a part (the journal's is
# the rename before it)
_CRASH = """
import os, signal, sys
sys.path.insert(0, {repo!r})
from tests.test_datasets_writers import _episode
from ptcore.datasets import open_writers
real, calls = os.replace, [0]
def replace(*a, **k):
    calls[0] += 1
    if calls[0] == 2:
        os.kill(os.getpid(), signal.SIGKILL)
    return real(*a, **k)
os.replace = replace
with open_writers(sys.argv[1], formats=(sys.argv[2],)) as w:
    w.add_episode(_episode(2))
"""


@pytest.mark.parametrize("name", FORMATS)
def test_two_episodes_read_back_then_a_crash_and_a_resume(tmp_path, name):
    root = tmp_path / "ds"
    with open_writers(root, formats=(name,)) as w:
        assert [w.add_episode(_episode(i)) for i in (0, 1)] == [0, 1]
    assert _read_back(root, name) == [0, 1]
    env = dict(os.environ, PYTHONPATH=str(REPO))
    r = subprocess.run(
        [sys.executable, "-c", _CRASH.format(repo=str(REPO)), str(root), name],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert r.returncode == -9, r.stderr[-2000:]
    assert (root / ".commit.json").is_file()  # the crash left an open commit
    assert [e.index for e in existing_episodes(root, formats=(name,))] == [0, 1]
    with open_writers(root, formats=(name,)) as w:  # the resume: the interrupted commit's parts go first
        assert w.add_episode(_episode(1)) == -1  # held already: not added twice
        assert w.add_episode(_episode(2)) == 2
    assert _read_back(root, name) == [0, 1, 2]
    leftovers = [str(p.relative_to(root)) for p in root.rglob(".*")]
    assert leftovers == [], leftovers  # no journal, temporary part or lock file
