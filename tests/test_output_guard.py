"""The one output guard (ptcore.io.OutputGuard): refusals, atomic writes, SIGKILL mid-write."""

import os
import signal
import subprocess
import sys
import textwrap
import time

import numpy as np
import pytest

from ptcore.io import OutputError, OutputExistsError, OutputGuard, atomic_folder, atomic_output


def _temps(folder):
    return sorted(p.name for p in folder.iterdir() if p.name.startswith("."))


def test_file_appears_complete_and_leaves_no_temp(tmp_path):
    out = tmp_path / "sub" / "a.txt"
    with OutputGuard().file(out) as tmp:
        assert tmp.parent == out.parent and not out.exists()
        tmp.write_text("hello")
    assert out.read_text() == "hello"
    assert _temps(out.parent) == []


def test_suffix_stays_last_for_numpy_and_matplotlib(tmp_path):
    out = tmp_path / "arrays.npz"
    with atomic_output(out, suffix=".npz") as tmp:
        assert tmp.name.endswith(".npz")
        np.savez(tmp, a=np.arange(3))
    with np.load(out) as z:
        assert z["a"].tolist() == [0, 1, 2]
    assert _temps(tmp_path) == []


def test_existing_file_is_refused_without_overwrite_and_untouched(tmp_path):
    out = tmp_path / "a.txt"
    out.write_text("old")
    with pytest.raises(OutputExistsError, match=r"a\.txt: already exists \(pass --overwrite"):
        OutputGuard().check(out)
    with pytest.raises(FileExistsError):  # still a FileExistsError for callers that catch that
        with atomic_output(out, overwrite=False) as tmp:
            tmp.write_text("new")
    assert out.read_text() == "old"
    with OutputGuard(overwrite=True).file(out) as tmp:
        tmp.write_text("new")
    assert out.read_text() == "new"


@pytest.mark.parametrize("how", ["same path", "relative path", "hard link", "symbolic link"])
def test_an_input_is_never_an_output(tmp_path, how, monkeypatch):
    src = tmp_path / "demo.mcap"
    src.write_bytes(b"precious")
    target = {
        "same path": src,
        "relative path": None,
        "hard link": tmp_path / "link.mcap",
        "symbolic link": tmp_path / "sym.mcap",
    }[how]
    if how == "relative path":
        monkeypatch.chdir(tmp_path)
        target = type(src)("demo.mcap")
    elif how == "hard link":
        os.link(src, target)
    elif how == "symbolic link":
        target.symlink_to(src)
    guard = OutputGuard(inputs=[src], overwrite=True)
    with pytest.raises(OutputError, match="is an input of this run"):
        guard.check(target, option="--json")
    with pytest.raises(OutputError, match="is an input of this run"):
        with OutputGuard(inputs=[src], overwrite=True).file(target) as tmp:
            tmp.write_bytes(b"overwritten")
    assert src.read_bytes() == b"precious"


def test_two_outputs_of_one_run_may_not_share_a_path(tmp_path):
    guard = OutputGuard()
    guard.check(tmp_path / "o.mcap", option="-o")
    with pytest.raises(OutputError, match="--json .*o.mcap: is also the output -o"):
        guard.check(tmp_path / "o.mcap", option="--json")


def test_folder_where_a_file_is_expected_and_the_reverse(tmp_path):
    (tmp_path / "d").mkdir()
    (tmp_path / "f").write_text("x")
    with pytest.raises(OutputError, match="d: is a folder, expected a file"):
        OutputGuard(overwrite=True).check(tmp_path / "d")
    with pytest.raises(OutputError, match="f: is a file, expected a folder"):
        OutputGuard(overwrite=True).check(tmp_path / "f", kind="folder")
    with pytest.raises(OutputError, match="f: is a file, expected a folder"):
        OutputGuard().check_folder(tmp_path / "f", option="-o")
    with pytest.raises(OutputError, match="is a file, not a folder"):
        OutputGuard().check(tmp_path / "f" / "inside.txt")


def test_unwritable_folder_is_one_line(tmp_path, monkeypatch):
    ro = tmp_path / "ro"
    ro.mkdir()
    monkeypatch.setattr(os, "access", lambda p, mode: os.fspath(p) != os.fspath(ro))
    with pytest.raises(OutputError, match=r"ro/x.txt: folder .*ro is not writable") as info:
        OutputGuard().check(ro / "x.txt", option="--json")
    assert "\n" not in str(info.value)


@pytest.mark.skipif(os.geteuid() == 0, reason="root writes into read-only folders")
def test_read_only_folder_for_real(tmp_path):
    ro = tmp_path / "ro"
    ro.mkdir()
    ro.chmod(0o500)
    try:
        with pytest.raises(OutputError, match="not writable"):
            OutputGuard().check(ro / "x.txt")
    finally:
        ro.chmod(0o700)


def test_an_error_inside_the_block_leaves_the_old_file_and_no_temp(tmp_path):
    out = tmp_path / "a.txt"
    out.write_text("old")
    with pytest.raises(RuntimeError):
        with OutputGuard(overwrite=True).file(out) as tmp:
            tmp.write_text("half")
            raise RuntimeError("boom")
    assert out.read_text() == "old"
    assert _temps(tmp_path) == []


def test_folder_output_replaces_whole_and_refuses_to_swallow_an_input(tmp_path):
    out = tmp_path / "map"
    with atomic_folder(out) as tmp:
        (tmp / "a.json").write_text("1")
    with atomic_folder(out, overwrite=True) as tmp:
        (tmp / "b.json").write_text("2")
    assert sorted(p.name for p in out.iterdir()) == ["b.json"]
    (out / "demo.mcap").write_text("precious")
    with pytest.raises(OutputError, match="contains an input of this run"):
        OutputGuard(inputs=[out / "demo.mcap"], overwrite=True).check(out, kind="folder")
    assert _temps(tmp_path) == []


def test_temps_of_a_killed_writer_are_removed_on_the_next_write(tmp_path):
    out = tmp_path / "a.txt"
    dead = subprocess.run([sys.executable, "-c", "import os; print(os.getpid())"], capture_output=True, text=True)
    stale = tmp_path / f".a.txt.{int(dead.stdout)}.0123abcd.tmp"
    stale.write_text("partial")
    alive = tmp_path / f".a.txt.{os.getppid()}.0123abcd.tmp"  # a running process: kept
    alive.write_text("partial")
    with OutputGuard().file(out) as tmp:
        tmp.write_text("whole")
    assert not stale.exists() and alive.exists()


_WRITER = textwrap.dedent("""
    import sys, time
    from ptcore.io import OutputGuard
    out = sys.argv[1]
    block = bytes(range(256)) * 4096           # 1 MiB
    with OutputGuard(overwrite=True).file(out) as tmp:
        with open(tmp, "wb") as f:
            for _ in range(16):
                f.write(block)
                f.flush()
                time.sleep(0.005)
""")


def test_sigkill_at_a_random_moment_leaves_the_file_complete_or_absent(tmp_path):
    rng = np.random.default_rng(0)
    out = tmp_path / "big.bin"
    expected = bytes(range(256)) * 4096 * 16
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([os.getcwd(), os.environ.get("PYTHONPATH", "")]))
    seen_complete = seen_absent = 0
    for _ in range(20):
        if out.exists():
            out.unlink()
        p = subprocess.Popen([sys.executable, "-c", _WRITER, str(out)], env=env)
        time.sleep(float(rng.uniform(0.05, 0.6)))
        p.send_signal(signal.SIGKILL)
        p.wait()
        if out.exists():
            assert out.read_bytes() == expected
            seen_complete += 1
        else:
            seen_absent += 1
    assert seen_complete + seen_absent == 20
    # the next write succeeds and clears what the killed writers left
    subprocess.run([sys.executable, "-c", _WRITER, str(out)], env=env, check=True)
    assert out.read_bytes() == expected
    assert _temps(tmp_path) == []


def test_a_saved_state_folder_never_replaces_a_users_folder(tmp_path):
    from ptcore.io import atomic_directory

    out = tmp_path / "map"
    with atomic_directory(out, owned=("map.json", "arrays.npz")) as tmp:
        (tmp / "map.json").write_text("{}")
    with atomic_directory(out, overwrite=True, owned=("map.json", "arrays.npz")) as tmp:
        (tmp / "map.json").write_text('{"v": 2}')
    assert (out / "map.json").read_text() == '{"v": 2}'
    (out / "notes.txt").write_text("mine")
    with pytest.raises(OutputExistsError, match="holds other files \\(notes.txt\\)"):
        with atomic_directory(out, overwrite=True, owned=("map.json", "arrays.npz")) as tmp:
            (tmp / "map.json").write_text("{}")
    assert (out / "notes.txt").read_text() == "mine"
