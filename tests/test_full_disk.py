"""A full disk, on a real size-limited file system (a 4 MiB tmpfs): every writer of `pt generalize`
(transported MCAP, rosbag2 folder, map cache, Rerun recording, metrics JSON) and of `pt batch`
(per-pair episodes, summary.csv) ends in one line `pt CMD: error: FILE: no space left on device`,
leaves no temporary file and keeps the earlier output; a batch fails the pairs it could not write
while the others stand. Skips, with the reason, where the test cannot mount (not root, no tmpfs)."""

from __future__ import annotations

import csv
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "reshelving"
DEMO, SCENE = DATA / "demonstration.mcap", DATA / "scene_0.mcap"


@pytest.fixture
def small_fs(tmp_path):
    mnt = tmp_path / "fs"
    mnt.mkdir()
    res = subprocess.run(["mount", "-t", "tmpfs", "-o", "size=4m", "tmpfs", str(mnt)], capture_output=True, text=True)
    if res.returncode != 0:
        pytest.skip(
            f"cannot mount a 4 MiB tmpfs at {mnt} ({' '.join(res.stderr.split()) or 'mount failed'}): "
            "needs root (or CAP_SYS_ADMIN)"
        )
    try:
        yield mnt
    finally:
        subprocess.run(["umount", "-l", str(mnt)], capture_output=True)


def fill(mnt: Path, leave: int = 0) -> None:
    """Leave ``leave`` bytes free on the file system of ``mnt`` (a filler file)."""
    st = os.statvfs(mnt)
    size = st.f_bfree * st.f_frsize - leave
    fd = os.open(mnt / "filler", os.O_WRONLY | os.O_CREAT)
    try:
        os.posix_fallocate(fd, 0, max(size, 1))
    finally:
        os.close(fd)
    assert os.statvfs(mnt).f_bfree * os.statvfs(mnt).f_frsize <= leave + 4096


def temp_files(root: Path) -> list[str]:
    return sorted(str(p) for p in root.rglob(".*") if re.search(r"\.(tmp|tmpdir|old)", p.name))


def pt(*args, timeout=400) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k != "MUJOCO_GL"}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    return subprocess.run(
        [sys.executable, "-m", "ptcore.cli", *map(str, args)],
        env=env,
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def _one_line_error(res, command: str, file_pattern: str) -> None:
    assert res.returncode == 1, res.stderr[-2000:]
    lines = res.stderr.strip().splitlines()
    assert len(lines) == 1, res.stderr[-2000:]  # nothing else: no traceback, no Rerun log lines
    assert re.fullmatch(rf"pt {command}: error: {file_pattern}: no space left on device", lines[0]), lines[0]


# (writer, the arguments that put it on the small file system, the file the error must name)
WRITERS = {
    "mcap": (
        lambda fs, tmp: ["-o", fs / "out.mcap", "--cache", tmp / "cache"],
        lambda fs: re.escape(str(fs / "out.mcap")),
    ),
    "ros2": (
        lambda fs, tmp: ["-o", fs / "outbag", "--output-format", "ros2", "--cache", tmp / "cache"],
        lambda fs: re.escape(str(fs / "outbag")),
    ),
    "cache": (
        lambda fs, tmp: ["-o", tmp / "o.mcap", "--cache", fs / "cache"],
        lambda fs: re.escape(str(fs / "cache" / "maps")) + r"/[0-9a-f]{64}/(arrays\.npz|map\.json)",
    ),
    "rrd": (
        lambda fs, tmp: ["-o", tmp / "o.mcap", "--cache", tmp / "cache", "--rerun", fs / "run.rrd"],
        lambda fs: re.escape(str(fs / "run.rrd")),
    ),
    "json": (
        lambda fs, tmp: ["-o", tmp / "o.mcap", "--cache", tmp / "cache", "--json", fs / "m.json"],
        lambda fs: re.escape(str(fs / "m.json")),
    ),
}


@pytest.mark.parametrize("writer", sorted(WRITERS))
def test_generalize_full_disk(small_fs, tmp_path, writer):
    args, named = WRITERS[writer]
    work = tmp_path / "work"
    work.mkdir()
    first = pt("generalize", DEMO, SCENE, "--no-prefect", *args(small_fs, work))
    assert first.returncode == 0, first.stderr[-2000:]
    before = {p: (p.read_bytes() if p.is_file() else None) for p in (*small_fs.rglob("*"), *work.glob("*.mcap"))}
    assert before  # the earlier outputs are on the small file system
    if writer == "cache":  # a cache entry is written only when the map is not cached yet
        args_again = ["-o", work / "o.mcap", "--cache", small_fs / "cache2"]
    else:
        args_again = args(small_fs, work)
    fill(small_fs, 0)
    res = pt("generalize", DEMO, SCENE, "--no-prefect", "--overwrite", *args_again)
    _one_line_error(
        res,
        "generalize",
        named(small_fs)
        if writer != "cache"
        else re.escape(str(small_fs / "cache2" / "maps")) + r"/[0-9a-f]{64}/(arrays\.npz|map\.json)",
    )
    assert temp_files(small_fs) == [] and temp_files(work) == []
    if writer == "cache":  # no empty entry folder left by the failed write
        assert not (small_fs / "cache2" / "maps").exists() or not list((small_fs / "cache2" / "maps").iterdir())
    for p, data in before.items():  # every earlier output is still there, unchanged (o.mcap too: the failing
        # run's other output is put back as it was, OutputGuard.all_or_nothing)
        assert p.exists(), p
        if data is not None:
            assert p.read_bytes() == data, p


def test_batch_full_disk_fails_the_pairs_it_cannot_write(small_fs, tmp_path):
    """A batch into a file system with room for about two transported episodes: the pairs written stand
    and read back with the mcap library, the others are failed rows naming their file, summary.csv
    is complete, no temporary file is left."""
    from mcap.reader import make_reader

    fill(small_fs, 300 * 1024)
    out = small_fs / "batch"
    res = pt("batch", DATA, "-o", out, "--no-rerun", "--cache", tmp_path / "cache", "--workers", "1")
    assert res.returncode == 1, res.stderr[-2000:]
    with open(out / "summary.csv", newline="") as f:
        rows = list(csv.DictReader(f))
    assert len(rows) == 5
    ok = [r for r in rows if r["status"] == "ok"]
    failed = [r for r in rows if r["status"] == "failed"]
    assert ok and failed and len(ok) + len(failed) == 5
    for r in failed:
        assert re.fullmatch(rf"{re.escape(str(out))}/reshelving/scene_\d\.mcap: no space left on device", r["error"])
        assert not Path(r["error"].split(": ")[0]).exists()
    for r in ok:
        with open(r["output"], "rb") as f:
            topics = {ch.topic for ch in make_reader(f).get_summary().channels.values()}
        assert "/ee/pose" in topics
    assert temp_files(small_fs) == []
    assert sorted(p.name for p in (out / "reshelving").iterdir()) == sorted(Path(r["output"]).name for r in ok)


@pytest.mark.parametrize("video", ["v.mp4", "frames"])
def test_replay_video_full_disk(small_fs, tmp_path, video):
    """`pt replay --video` onto a full disk (OpenCV reports failed writes only by a return value or a
    warning): one line naming the video, no partial video or temporary file, the --json elsewhere not
    written either (a failing run leaves nothing)."""
    fill(small_fs, 200 * 1024)
    js = tmp_path / "r.json"
    res = pt("replay", DEMO, SCENE, "--video", small_fs / video, "--json", js, "--cache", "none")
    assert res.returncode == 1, res.stderr[-2000:]
    last = res.stderr.strip().splitlines()[-1]
    assert last == f"pt replay: error: {small_fs / video}: no space left on device", res.stderr[-2000:]
    assert "Traceback" not in res.stderr
    assert sorted(p.name for p in small_fs.iterdir()) == ["filler"] and not js.exists()


def test_guard_turns_a_writer_failure_on_a_full_disk_into_one_line(tmp_path, monkeypatch):
    """Without a mount: ENOSPC from a writer, and a writer's own error while the file system is full
    (Rerun's RuntimeError), become OutputSpaceError naming the target; another error passes unchanged."""
    import errno

    from ptcore import io

    target = tmp_path / "out.bin"
    target.write_bytes(b"earlier")
    g = io.OutputGuard(overwrite=True)
    with pytest.raises(io.OutputSpaceError, match=rf"^{re.escape(str(target))}: no space left on device$") as info:
        with g.file(target) as tmp:
            tmp.write_bytes(b"partial")
            raise OSError(errno.ENOSPC, "No space left on device")
    assert isinstance(info.value, OSError) and isinstance(info.value, ValueError) and info.value.errno == errno.ENOSPC
    with pytest.raises(RuntimeError, match="not about the disk"):
        with g.file(target):
            raise RuntimeError("not about the disk")
    monkeypatch.setattr(io, "free_bytes", lambda path: 0)
    with pytest.raises(io.OutputSpaceError):
        with g.file(target):
            raise RuntimeError("File-writer thread shut down prematurely")
    with pytest.raises(io.OutputSpaceError):
        with g.folder(tmp_path / "bag"):
            raise RuntimeError("a writer's own words")
    assert target.read_bytes() == b"earlier" and sorted(p.name for p in tmp_path.iterdir()) == ["out.bin"]


def test_a_data_error_on_a_full_disk_stays_itself(tmp_path, monkeypatch):
    """A ValueError of the writer (bad data) is not put down to a full disk."""
    from ptcore import io

    monkeypatch.setattr(io, "free_bytes", lambda path: 0)
    with pytest.raises(ValueError, match="bad labels") as info:
        with io.OutputGuard().file(tmp_path / "x.mcap"):
            raise ValueError("bad labels")
    assert not isinstance(info.value, io.OutputSpaceError) and list(tmp_path.iterdir()) == []
