"""Appending and resuming: a run SIGKILLed before each of the renames of its commits (every state the
folder can be left in) leaves the dataset as its last commit left it, in every format and read by each
format's own library; resuming then adds exactly the missing episodes, none twice."""

from __future__ import annotations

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

from ptcore.datasets import existing_episodes, open_writers, recover  # noqa: E402
from ptcore.datasets.synthetic import synthetic_episode  # noqa: E402
from ptcore.io import OutputGuard  # noqa: E402
from ptcore.locks import FolderLockedError, lock_holder  # noqa: E402

REPO = Path(__file__).resolve().parents[1]
FIRST = range(3)  # the first run's attempts
SECOND = range(10, 14)  # the second run's (another seed), committed two at a time


def _episode(i):
    return synthetic_episode(i, seed=1000 + i, length=4 + i % 3, cameras=("scene",), size=(16, 16))


# a run that adds SECOND with commit_every=2 and kills itself before the N-th os.replace
_RUN = """
import os, signal, sys
sys.path.insert(0, {repo!r})
from tests.test_datasets_resume import _episode
from ptcore.datasets import open_writers, existing_episodes
kill_at, calls = int(sys.argv[2]), [0]
real = os.replace
def replace(*a, **k):
    calls[0] += 1
    if calls[0] == kill_at:
        os.kill(os.getpid(), signal.SIGKILL)
    return real(*a, **k)
os.replace = replace
done = {{e.index for e in existing_episodes(sys.argv[1])}}
with open_writers(sys.argv[1], commit_every=2) as w:
    for i in {second!r}:
        if i not in done:
            w.add_episode(_episode(i))
print(calls[0])
"""


def _run(root: Path, kill_at: int) -> subprocess.CompletedProcess:
    code = _RUN.format(repo=str(REPO), second=list(SECOND))
    env = dict(os.environ, PYTHONPATH=str(REPO))
    return subprocess.run(
        [sys.executable, "-c", code, str(root), str(kill_at)], env=env, capture_output=True, text=True, timeout=120
    )


def _check(root: Path, attempts: list[int]) -> None:
    """Every format holds exactly ``attempts`` (in this order), read by its own library; nothing half-written."""
    n = len(attempts)
    lengths = [_episode(i).length for i in attempts]
    lr = root / "lerobot"
    info = json.loads((lr / "meta/info.json").read_text())
    assert info["total_episodes"] == n and info["total_frames"] == sum(lengths)
    meta = [r for p in sorted((lr / "meta/episodes").rglob("file-*.parquet")) for r in pq.read_table(p).to_pylist()]
    assert [r["attempt_index"] for r in meta] == attempts and [r["episode_index"] for r in meta] == list(range(n))
    frames = [pq.read_table(p) for p in sorted((lr / "data").rglob("file-*.parquet"))]
    index = np.concatenate([np.asarray(t.column("index")) for t in frames])
    assert index.tolist() == list(range(sum(lengths)))
    videos = sorted((lr / "videos/observation.images.scene").rglob("file-*.mp4"))
    n_video = 0
    for p in videos:
        with av.open(str(p)) as f:
            n_video += sum(1 for _ in f.decode(video=0))
    assert n_video == sum(lengths)
    stats = json.loads((lr / "meta/stats.json").read_text())
    assert stats["index"]["count"] == [sum(lengths)]
    with h5py.File(root / "robomimic/dataset.hdf5", "r") as f:
        assert [f[f"data/demo_{k}"].attrs["attempt_index"] for k in range(n)] == attempts
        assert len(f["data"]) == n and f["data"].attrs["total"] == sum(lengths)
        for k in range(n):
            assert f[f"data/demo_{k}/obs/scene_image"].shape[0] == lengths[k]
    mcaps = sorted((root / "mcap").glob("*.mcap"))
    assert [p.name for p in mcaps] == [f"episode_{k}.mcap" for k in range(n)]
    leftovers = [str(p.relative_to(root)) for p in root.rglob(".*")]
    assert leftovers == [], leftovers
    assert [e.index for e in existing_episodes(root)] == attempts


@pytest.fixture(scope="module")
def first_run(tmp_path_factory) -> Path:
    root = tmp_path_factory.mktemp("first")
    with open_writers(root, commit_every=2) as w:
        for i in FIRST:
            w.add_episode(_episode(i))
    _check(root, list(FIRST))
    return root


def _copy(src: Path, dst: Path) -> Path:
    import shutil

    shutil.copytree(src, dst, symlinks=True)
    return dst


def test_append_keeps_every_earlier_episode(first_run, tmp_path):
    root = _copy(first_run, tmp_path / "ds")
    r = _run(root, kill_at=10**9)  # never killed
    assert r.returncode == 0, r.stderr
    _check(root, list(FIRST) + list(SECOND))
    # a third run through a run's guard without --overwrite still appends (the index files are the writers')
    with open_writers(root, guard=OutputGuard(overwrite=False)) as w:
        assert w.add_episode(_episode(20)) == 7
    _check(root, list(FIRST) + list(SECOND) + [20])


def test_one_writer_at_a_time(tmp_path):
    w = open_writers(tmp_path)
    with pytest.raises(FolderLockedError, match=rf"^{tmp_path}: already being written by this process"):
        open_writers(tmp_path)
    with pytest.raises(ValueError):  # what the writers raised before they took the folder lock
        open_writers(tmp_path)
    w.close()
    open_writers(tmp_path).close()


# opens the writers of a folder, says so, and waits to be killed
_HOLD = """
import sys, time
sys.path.insert(0, {repo!r})
from ptcore.datasets import open_writers
w = open_writers(sys.argv[1])
print("open", flush=True)
time.sleep(120)
"""


def test_a_second_writer_process_is_refused_and_a_killed_ones_lock_is_no_obstacle(tmp_path):
    root = tmp_path / "ds"
    env = dict(os.environ, PYTHONPATH=str(REPO))
    code = _HOLD.format(repo=str(REPO))
    holder = subprocess.Popen(
        [sys.executable, "-c", code, str(root)], env=env, stdout=subprocess.PIPE, text=True, start_new_session=True
    )
    try:
        assert holder.stdout.readline().strip() == "open"
        with pytest.raises(FolderLockedError) as err:
            open_writers(root)
        message = str(err.value)
        assert message.startswith(f"{root}: in use by ") and f"pid {holder.pid}" in message, message
        assert "\n" not in message
        assert err.value.holder["pid"] == holder.pid
        holder.kill()  # SIGKILL: the lock file stays behind with the dead holder's pid, the flock goes with it
        holder.wait(timeout=30)
        assert lock_holder(root)["pid"] == holder.pid
        with open_writers(root) as w:
            assert w.add_episode(_episode(0)) == 0
        _check(root, [0])  # the stale lock file is gone with the new holder's release
    finally:
        if holder.poll() is None:
            holder.kill()
            holder.wait(timeout=30)


def test_input_folder_is_refused(tmp_path):
    with pytest.raises(ValueError, match="input of this run"):
        open_writers(tmp_path, guard=OutputGuard(inputs=[tmp_path]))


def test_kill_before_each_rename_then_resume(first_run, tmp_path):
    root = _copy(first_run, tmp_path / "full")
    r = _run(root, kill_at=10**9)
    assert r.returncode == 0, r.stderr
    renames = int(r.stdout.split()[-1])
    assert renames >= 20  # two commits of journal, parts and index files
    seen = set()
    for kill_at in range(1, renames + 1):
        root = _copy(first_run, tmp_path / f"kill{kill_at}")
        r = _run(root, kill_at)
        assert r.returncode == -9, (kill_at, r.stderr[-2000:])
        # what an earlier commit wrote is there, whole commits only, nothing of the interrupted one
        got = [e.index for e in existing_episodes(root)]
        assert got in (list(FIRST), list(FIRST) + [10, 11]), (kill_at, got)
        seen.add(len(got))
        assert [e.index for e in recover(root)] == got
        _check(root, got)
        # resuming adds the missing ones, none twice
        r = _run(root, kill_at=10**9)
        assert r.returncode == 0, r.stderr
        _check(root, list(FIRST) + list(SECOND))
    assert seen == {3, 5}


def test_a_run_with_fewer_formats_still_rolls_back_every_format(first_run, tmp_path):
    root = _copy(first_run, tmp_path / "ds")
    r = _run(root, kill_at=4)  # after the journal and the LeRobot video and data files, before its episodes file
    assert r.returncode == -9
    assert (root / ".commit.json").is_file()
    with open_writers(root, formats=("mcap",)) as w:
        assert w.add_episode(_episode(10)) == 3
    assert not (root / ".commit.json").exists()
    assert [e.index for e in existing_episodes(root, formats=("lerobot", "robomimic"))] == list(FIRST)
    assert [e.index for e in existing_episodes(root, formats=("mcap",))] == list(FIRST) + [10]
    leftovers = [str(p.relative_to(root)) for p in root.rglob("*") if p.name.startswith(".")]
    assert leftovers == [], leftovers
    assert sorted(p.name for p in (root / "lerobot/videos/observation.images.scene/chunk-000").iterdir()) == [
        "file-000.mp4",
        "file-001.mp4",
    ]
