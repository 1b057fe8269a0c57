"""Faults around a running batch: a worker-side exception, a worker that dies, a killed batch run again, two
batches at once. Real processes and signals (os.kill SIGKILL), the session's Prefect test server; every test
checks the files on disk afterwards (tests/_faults_workers_common.py), not only the exit code."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
from _episodes_common import rewrite_mcap
from _faults_workers_common import (
    check_disk,
    env,
    inodes,
    kill_group,
    manifest_pairs,
    pt,
    slow_dataset,
    start,
    wait_for,
    worker_processes,
)
from _flows_common import write_dataset

from flows import pool
from ptcore.locks import FolderLockedError, folder_lock, lock_holder

# ----------------------------------------------------------------------------- worker-side faults, one call each


class NeedsThreeArguments(ValueError):
    """Like ptcore's EpisodeError: pickles, but does not unpickle (its __init__ takes three arguments)."""

    def __init__(self, path, topic, what):
        super().__init__(f"{path}: {topic}: {what}")


class HoldsALock(RuntimeError):
    def __init__(self):
        super().__init__("cannot be pickled")
        self.lock = threading.Lock()


def _value(x):
    time.sleep(0.3)
    return x


def _raise_unpicklable_input_error():
    raise NeedsThreeArguments("scene.mcap", "/ee/pose", "NaN or inf in pose")


def _raise_unpicklable_error():
    raise HoldsALock()


def _return_unpicklable():
    return threading.Lock()


def _sigkill_self():
    os.kill(os.getpid(), signal.SIGKILL)


def _exit_now():
    os._exit(7)


def _sys_exit():
    sys.exit(2)


@pytest.fixture
def fresh_pools():
    pool.shutdown()
    yield
    pool.shutdown()


def test_every_worker_side_fault_fails_only_its_own_call(fresh_pools):
    faults = {
        _raise_unpicklable_input_error: (ValueError, "scene.mcap: /ee/pose: NaN or inf in pose"),
        _raise_unpicklable_error: (pool.WorkerError, "HoldsALock: cannot be pickled"),
        _return_unpicklable: (pool.WorkerError, "could not be sent back"),
        _sigkill_self: (pool.WorkerDied, r"killed by SIGKILL\) while running _sigkill_self"),
        _exit_now: (pool.WorkerDied, r"exit code 7\) while running _exit_now"),
        _sys_exit: (pool.WorkerError, "SystemExit: 2"),
    }
    p = pool.get_pool(2)
    good = [p.submit(_value, k) for k in range(4)]
    bad = {fn: p.submit(fn) for fn in faults}
    good += [p.submit(_value, k) for k in range(4, 8)]
    assert [f.result(timeout=120) for f in good] == list(range(8))  # every other call stands
    for fn, (kind, message) in faults.items():
        with pytest.raises(kind, match=message):
            bad[fn].result(timeout=120)
    assert isinstance(bad[_raise_unpicklable_input_error].exception(), ValueError)  # still an input error: not retried
    assert pool.get_pool(2) is p and p.submit(_value, 9).result(timeout=60) == 9  # and the pool still works


def _nan_pose(path: Path, index: int = 3) -> None:
    """Rewrite an episode with one /ee/pose message's position made NaN (the writer refuses to write one)."""

    def edit(k, payload):
        if k != index:
            return payload
        msg = json.loads(payload)
        msg["pose"]["position"]["y"] = float("nan")
        return json.dumps(msg).encode()

    rewrite_mcap(path, path, "/ee/pose", edit)


@pytest.mark.slow
def test_a_nan_pose_in_one_task_folder_fails_only_that_tasks_pairs(prefect_server, tmp_path):
    data, out = tmp_path / "data", tmp_path / "out"
    bad_demo, _ = write_dataset(data, 3, task="alpha")
    write_dataset(data, 3, task="beta")
    _nan_pose(bad_demo)
    proc = subprocess.run(
        pt("batch", data, "-o", out, "--cache", tmp_path / "cache", "--no-rerun", "--workers", "2"),
        env=env(PREFECT_API_URL=prefect_server),
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 1, proc.stdout[-3000:] + proc.stderr[-3000:]
    rows = {r["pair"]: r for r in check_disk(out, tmp_path / "cache", 6)}
    for k in range(3):
        assert rows[f"beta/scene_{k}"]["status"] == "ok" and (out / "beta" / f"scene_{k}.mcap").is_file()
        alpha = rows[f"alpha/scene_{k}"]
        assert alpha["status"] == "failed" and not (out / "alpha" / f"scene_{k}.mcap").exists()
        assert alpha["error"].startswith(f"{bad_demo}: /ee/pose: NaN"), alpha[
            "error"
        ]  # the cause, not BrokenProcessPool
    assert "BrokenProcessPool" not in proc.stdout + proc.stderr


# ----------------------------------------------------------------------------- a dying worker


def _run_and_kill_a_worker(tmp_path, prefect_server, runner_args: list[str], n_scenes: int = 8):
    """`pt batch` over a slow dataset; one worker process SIGKILLed once a pair is complete. Returns
    (exit code, log text, the outputs' inodes when the worker was killed, the killed pid)."""
    data, out, cache, log = tmp_path / "data" / "synthetic", tmp_path / "out", tmp_path / "cache", tmp_path / "log"
    slow_dataset(data, n_scenes)
    proc = start(
        pt(
            "batch",
            data.parent,
            "-o",
            out,
            "--cache",
            cache,
            "--keypoints",
            "given",
            "--no-rerun",
            "--workers",
            "2",
            *runner_args,
        ),
        env(PREFECT_API_URL=prefect_server),
        log,
    )
    try:
        wait_for(
            lambda: len(manifest_pairs(out)) >= 1 and len(worker_processes(proc.pid)) >= 2,
            proc,
            300,
            "a completed pair with two workers up",
            log,
        )
        done = {e["output"] for e in manifest_pairs(out)}
        assert len(done) < n_scenes, "the batch finished before a worker could be killed"
        before = {k: v for k, v in inodes(out).items() if k in done}
        victim = worker_processes(proc.pid)[0]
        victim.send_signal(signal.SIGKILL)
        rc = proc.wait(timeout=600)
    finally:
        if proc.poll() is None:
            kill_group(proc)
    return rc, log.read_text(), before, victim.pid, out, cache


@pytest.mark.slow
def test_a_sigkilled_pool_worker_loses_no_pair_and_rewrites_none(prefect_server, tmp_path):
    rc, text, before, victim, out, cache = _run_and_kill_a_worker(tmp_path, prefect_server, [])
    assert rc == 0, text[-3000:]
    rows = check_disk(out, cache, 8)
    assert all(r["status"] == "ok" for r in rows)
    after = inodes(out)
    assert all(after[k] == v for k, v in before.items()), "an output completed before the kill was written again"
    assert len(manifest_pairs(out)) == 8 and len(manifest_pairs(out, completed=False)) == 8  # compacted


@pytest.mark.slow
def test_a_sigkilled_dask_worker_loses_no_pair_and_rewrites_none(prefect_server, tmp_path):
    pytest.importorskip("prefect_dask")
    rc, text, before, victim, out, cache = _run_and_kill_a_worker(tmp_path, prefect_server, ["--task-runner", "dask"])
    rows = check_disk(out, cache, 8)  # every pair exactly once in the summary, whatever Dask ran twice
    assert rc == 0 or all(r["status"] == "ok" or "died" in r["error"] or "KilledWorker" in r["error"] for r in rows)
    assert sum(r["status"] == "ok" for r in rows) >= 7, [r.get("error") for r in rows]
    after = inodes(out)
    assert all(after[k] == v for k, v in before.items()), (
        "an output completed before the kill was written again (Dask recomputed a finished task)"
    )


# ----------------------------------------------------------------------------- resume


@pytest.mark.slow
def test_a_batch_killed_and_run_again_finishes_what_is_missing_and_keeps_what_it_made(prefect_server, tmp_path):
    data, out, cache, log = tmp_path / "data" / "synthetic", tmp_path / "out", tmp_path / "cache", tmp_path / "log"
    slow_dataset(data, 8)
    cmd = pt("batch", data.parent, "-o", out, "--cache", cache, "--keypoints", "given", "--workers", "1")
    environ = env(PREFECT_API_URL=prefect_server)
    proc = start(cmd, environ, log)
    try:
        wait_for(lambda: len(manifest_pairs(out)) >= 2, proc, 300, "two completed pairs", log)
    finally:
        kill_group(proc)
    done = {e["output"] for e in manifest_pairs(out)}
    assert 2 <= len(done) < 8
    before = {k: v for k, v in inodes(out).items() if k in done}

    again = subprocess.run(cmd, env=environ, capture_output=True, text=True, timeout=600)
    assert again.returncode == 0, again.stdout[-3000:] + again.stderr[-3000:]
    assert f"({len(done)} kept from an earlier run)" in again.stdout
    rows = check_disk(out, cache, 8)
    assert all(r["status"] == "ok" for r in rows)
    assert sum("kept" in r.get("notes", "") for r in rows) == len(done)
    assert all(inodes(out)[k] == v for k, v in before.items()), "a kept output was written again"
    assert (out / "run.rrd").is_file()

    # a file that is not a completed output of this batch is still refused: one edited since, one put there
    edited = out / sorted(done)[0]
    edited.write_bytes(edited.read_bytes() + b"\0")
    refused = subprocess.run(cmd, env=environ, capture_output=True, text=True, timeout=600)
    assert refused.returncode == 1 and f"{edited}: already exists (pass --overwrite" in refused.stderr
    assert refused.stderr.count("\n") == 1, refused.stderr


# ----------------------------------------------------------------------------- two batches at once


def _hold(folder: str, ready) -> None:
    with folder_lock(folder, command="pt batch"):
        ready.set()
        time.sleep(120)  # until killed


def test_the_folder_lock_refuses_waits_and_is_freed_by_a_killed_holder(tmp_path):
    import multiprocessing

    ctx = multiprocessing.get_context("spawn")
    ready = ctx.Event()
    holder = ctx.Process(target=_hold, args=(str(tmp_path), ready))
    holder.start()
    try:
        assert ready.wait(60)
        with pytest.raises(FolderLockedError, match=rf"^{tmp_path}: in use by pt batch \(pid {holder.pid}, since "):
            with folder_lock(tmp_path):
                pass
        assert lock_holder(tmp_path)["pid"] == holder.pid
        t0 = time.monotonic()
        with pytest.raises(FolderLockedError, match="waited 0.5 s"):
            with folder_lock(tmp_path, timeout=0.5, poll=0.05):
                pass
        assert time.monotonic() - t0 >= 0.5
        os.kill(holder.pid, signal.SIGKILL)  # a killed holder leaves nothing stuck
        holder.join(30)
        with folder_lock(tmp_path, timeout=5):
            with folder_lock(tmp_path):  # re-entrant in the process that holds it
                assert lock_holder(tmp_path)["pid"] == os.getpid()
        assert lock_holder(tmp_path) == {}
    finally:
        if holder.is_alive():
            holder.kill()
        holder.join(30)


@pytest.mark.slow
def test_two_batches_into_one_folder_the_second_is_refused_and_the_first_is_whole(prefect_server, tmp_path):
    data, out, cache, log = tmp_path / "data" / "synthetic", tmp_path / "out", tmp_path / "cache", tmp_path / "log"
    slow_dataset(data, 6)
    cmd = pt("batch", data.parent, "-o", out, "--cache", cache, "--keypoints", "given", "--workers", "1")
    environ = env(PREFECT_API_URL=prefect_server)
    first = start(cmd, environ, log)
    try:
        wait_for(lambda: lock_holder(out).get("pid") == first.pid, first, 120, "the first batch's lock", log)
        second = subprocess.run(cmd, env=environ, capture_output=True, text=True, timeout=300)
        assert first.poll() is None, "the first batch ended before the second started"
        assert second.returncode == 1
        assert second.stderr == (
            f"pt batch: error: {out}: in use by pt batch (pid {first.pid}, since "
            f"{lock_holder(out)['since']}); wait for it to finish or write elsewhere\n"
        )
        assert first.wait(timeout=600) == 0, log.read_text()[-3000:]
    finally:
        if first.poll() is None:
            kill_group(first)
    rows = check_disk(out, cache, 6)
    assert all(r["status"] == "ok" for r in rows) and (out / "run.rrd").is_file()


# ----------------------------------------------------------------------------- unit checks of the pool's pieces


def test_an_exception_that_round_trips_is_sent_as_it_was_and_others_keep_their_kind():
    import pickle

    exc = FileNotFoundError(2, "No such file", "x.mcap")
    assert pool.portable_exception(exc) is exc
    # as it was where it round trips (tblib, once Dask is imported, makes more of them do), else a ValueError
    kept = pickle.loads(pickle.dumps(pool.portable_exception(NeedsThreeArguments("a.mcap", "/t", "bad"))))
    assert isinstance(kept, ValueError) and str(kept) == "a.mcap: /t: bad"
    other = pool.portable_exception(HoldsALock())
    assert type(other) is pool.WorkerError and str(other) == "HoldsALock: cannot be pickled"


def test_calls_in_threads_share_the_workers_and_each_gets_its_own_answer(fresh_pools):
    with ThreadPoolExecutor(4) as threads:
        got = list(threads.map(lambda k: pool.run_in_pool(2, _value, k), range(8)))
    assert got == list(range(8))
