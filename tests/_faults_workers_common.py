"""Shared by the tests of faults around a running batch (tests/test_faults_workers*.py): datasets whose pairs
take long enough to be interrupted, the `pt batch` command as a subprocess, and checks of what is on disk."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
from _flows_common import demo_episode

from ptcore.episodes import Episode, write_episode
from ptcore.types import Keypoints

REPO = Path(__file__).resolve().parents[1]


def slow_dataset(folder: Path, n_scenes: int = 8, n_kp: int = 300, task: str = "synthetic") -> tuple[Path, list[Path]]:
    """A demonstration and ``n_scenes`` scenes with ``n_kp`` given keypoints each: every pair fits a GP map
    of its own (about 0.3 to 1 s here), so a batch of them can be interrupted while it runs."""
    src = np.random.default_rng(7).uniform([0.3, -0.2, 0.0], [0.7, 0.2, 0.3], (n_kp, 3))
    demo = demo_episode(task)
    demo.keypoints = [Keypoints(ids=list(range(n_kp)), points=src, source="given")]
    d = write_episode(Path(folder) / "demonstration.mcap", demo, overwrite=True)
    scenes = []
    for k in range(n_scenes):
        rng = np.random.default_rng(300 + k)
        pts = src + 0.02 * np.sin(4 * src + k) + rng.normal(0, 1e-3, src.shape)
        ep = Episode(role="scene", task=task, keypoints=[Keypoints(ids=list(range(n_kp)), points=pts, source="given")])
        scenes.append(write_episode(Path(folder) / f"scene_{k}.mcap", ep, overwrite=True))
    return d, scenes


def env(**extra) -> dict:
    e = dict(os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]))
    e.update({k: v for k, v in extra.items() if v is not None})
    for k in [k for k, v in extra.items() if v is None]:
        e.pop(k, None)
    return e


def pt(*args) -> list[str]:
    return [sys.executable, "-m", "ptcore.cli", *map(str, args)]


def start(cmd: list[str], environ: dict, log: Path | None = None) -> subprocess.Popen:
    out = open(log, "wb") if log else subprocess.DEVNULL
    return subprocess.Popen(cmd, env=environ, stdout=out, stderr=subprocess.STDOUT, start_new_session=True)


def kill_group(proc: subprocess.Popen) -> None:
    try:
        os.killpg(proc.pid, signal.SIGKILL)
    except ProcessLookupError:
        pass
    proc.wait()


def manifest_pairs(out: Path, completed: bool = True) -> list[dict]:
    """The manifest's lines for pair outputs (the batch files left out): those saying an output is
    complete, or (``completed=False``) every line, the ones saying a pair was started too."""
    p = out / ".pt-batch" / "manifest.jsonl"
    lines = []
    for line in p.read_text().splitlines() if p.is_file() else []:
        try:
            e = json.loads(line)
        except ValueError:
            continue
        if e.get("key") != "batch-file" and (not completed or "output_sha256" in e):
            lines.append(e)
    return lines


def wait_for(predicate, proc: subprocess.Popen | None, timeout: float, what: str, log: Path | None = None):
    deadline = time.monotonic() + timeout
    while True:
        value = predicate()
        if value:
            return value
        if proc is not None and proc.poll() is not None:
            raise AssertionError(
                f"the command ended ({proc.returncode}) before {what}:\n"
                + (log.read_text()[-3000:] if log and log.exists() else "")
            )
        if time.monotonic() > deadline:
            raise AssertionError(
                f"no {what} within {timeout:.0f} s:\n" + (log.read_text()[-3000:] if log and log.exists() else "")
            )
        time.sleep(0.05)


def worker_processes(pid: int, marker: str = "spawn_main") -> list:
    """The spawned worker processes under ``pid`` (the default runner's pool, a LocalCluster's Dask workers)."""
    import psutil

    try:
        children = psutil.Process(pid).children(recursive=True)
    except psutil.NoSuchProcess:
        return []
    found = []
    for c in children:
        try:
            if any(marker in part for part in c.cmdline()):
                found.append(c)
        except psutil.Error:
            pass
    return found


def inodes(out: Path) -> dict[str, int]:
    return {str(p.relative_to(out)): p.stat().st_ino for p in out.rglob("*.mcap") if not p.name.startswith(".")}


def check_disk(out: Path, cache: Path | None, n_pairs: int, allow_temps: bool = False) -> list[dict]:
    """Every pair once in summary.csv, each output a complete MCAP (read by the mcap library), every map
    cache entry complete, no temporary file left (``allow_temps``: a process killed mid-write may have left
    hidden ones, which the next write of the same target removes). Returns the summary rows."""
    from mcap.reader import make_reader

    from ptcore.pipeline import read_summary
    from ptcore.transport import PolicyTransport

    rows = read_summary(out / "summary.csv")
    names = [r["pair"] for r in rows]
    assert len(names) == n_pairs and len(set(names)) == n_pairs, names
    for r in rows:
        if r["status"] == "ok":
            with open(r["output"], "rb") as f:
                reader = make_reader(f)
                assert reader.get_summary() is not None and sum(1 for _ in reader.iter_messages()) > 0
    temps = [p for p in out.rglob(".*") if p.name not in (".pt-lock", ".pt-batch", "manifest.jsonl")]
    assert allow_temps or temps == [], temps
    if cache is not None and (cache / "maps").is_dir():
        for entry in (cache / "maps").iterdir():
            assert not entry.name.startswith("."), f"temporary cache entry left: {entry}"
            PolicyTransport.load(entry)
    return rows
