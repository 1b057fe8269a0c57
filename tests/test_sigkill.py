"""SIGKILL at a random moment of `pt generalize` (map-cache write included) and of `pt batch`, 20 times
each: the next run succeeds, and every file left under its final name is complete (it reads back)."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from ptcore.episodes import read_episode
from ptcore.transport import PolicyTransport

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data" / "reshelving"


def _env(**extra) -> dict:
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]), MUJOCO_GL="egl", **extra
    )
    return env


def _kill_at(cmd: list[str], seconds: float, env: dict) -> int | None:
    p = subprocess.Popen(cmd, env=env, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        return p.wait(timeout=seconds)
    except subprocess.TimeoutExpired:
        os.killpg(p.pid, signal.SIGKILL)
        p.wait()
        return None


def _check_complete(out: Path, cache: Path) -> dict:
    """Every visible file reads back: episodes as episodes, cache maps as maps (an entry whose marker
    ``map.json`` is absent is not an entry). Returns counts."""
    seen = {"episodes": 0, "maps": 0, "temps": 0}
    for f in sorted(out.rglob("*")):
        if f.name.startswith("."):
            seen["temps"] += 1
        elif f.suffix == ".mcap":
            read_episode(f)
            seen["episodes"] += 1
        elif f.suffix == ".csv":
            assert f.read_text().splitlines()[0].startswith("pair,")
    for entry in sorted((cache / "maps").glob("*")) if (cache / "maps").is_dir() else []:
        if entry.name.startswith("."):
            seen["temps"] += 1
            continue
        if (entry / "map.json").is_file():
            PolicyTransport.load(entry)
            seen["maps"] += 1
    return seen


@pytest.mark.slow
def test_sigkill_during_generalize_leaves_complete_files_or_none(tmp_path):
    rng = np.random.default_rng(1)
    out, cache = tmp_path / "out", tmp_path / "cache"
    target = out / "o.mcap"
    cmd = [
        sys.executable,
        "-m",
        "ptcore.cli",
        "generalize",
        str(DATA / "demonstration.mcap"),
        str(DATA / "scene_0.mcap"),
        "-o",
        str(target),
        "--no-prefect",
        "--cache",
        str(cache),
        "--no-cache",
        "--overwrite",
    ]
    env = _env()
    t0 = time.perf_counter()
    assert _kill_at(cmd, 120, env) == 0  # how long a whole run takes here
    whole = time.perf_counter() - t0
    outcomes = []
    for _ in range(20):
        rc = _kill_at(cmd, float(rng.uniform(0.2, 1.1)) * whole, env)
        outcomes.append(rc)
        _check_complete(out, cache)
    assert _kill_at(cmd, 120, env) == 0
    seen = _check_complete(out, cache)
    assert seen["episodes"] == 1 and seen["maps"] >= 1
    assert seen["temps"] == 0, "temporary files of killed runs were not cleared by the next run"
    assert outcomes.count(None) >= 10, f"too few runs were killed mid-way: {outcomes}"


@pytest.mark.slow
def test_sigkill_during_batch_leaves_complete_files_or_none(prefect_server, tmp_path):
    rng = np.random.default_rng(2)
    out, cache = tmp_path / "out", tmp_path / "cache"
    cmd = [
        sys.executable,
        "-m",
        "ptcore.cli",
        "batch",
        str(DATA / "demonstration.mcap"),
        "--scenes",
        str(DATA / "scene_0.mcap"),
        str(DATA / "scene_1.mcap"),
        "-o",
        str(out),
        "--cache",
        str(cache),
        "--no-cache",
        "--overwrite",
        "--keypoints",
        "given",
    ]
    env = _env(PREFECT_API_URL=os.environ["PREFECT_API_URL"])
    t0 = time.perf_counter()
    assert _kill_at(cmd, 300, env) == 0
    whole = time.perf_counter() - t0
    outcomes = []
    for _ in range(20):
        outcomes.append(_kill_at(cmd, float(rng.uniform(0.2, 1.1)) * whole, env))
        _check_complete(out, cache)
    assert _kill_at(cmd, 300, env) == 0
    seen = _check_complete(out, cache)
    assert seen["episodes"] == 2 and (out / "summary.csv").is_file()
    assert outcomes.count(None) >= 10, f"too few runs were killed mid-way: {outcomes}"
