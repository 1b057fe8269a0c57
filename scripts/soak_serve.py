"""Soak of `pt serve`: a writer fills a watched folder with recordings while the deployment runs every minute.

    .venv/bin/python scripts/soak_serve.py [--recordings 200] [--minutes 10] [--root /tmp/pt-soak] [--json F]

A writer process adds ``--recordings`` scene episodes over ``--minutes`` (evenly spaced): most written at
once; every 10th written slowly (its bytes in ten parts over about 40 s: an MCAP without its footer until
the last part), every 20th deliberately truncated (60 % of its bytes, never finished). `pt serve` (its own
local Prefect server, `--settle 45`) runs `pt batch` over the folder on `* * * * *`. After the writer is
done the script waits for two more scheduled runs, stops `pt serve` (SIGTERM) and checks:

- every complete recording has an `ok` row in the last run's summary.csv and was made once (its output's
  inode never changed after it first appeared; one map fit per scene in the cache's events);
- every truncated recording is a `failed` row naming its file;
- memory: the resident set of the whole `pt serve` process tree (its Prefect server, each run's process and
  its worker processes), sampled every 2 s, per scheduled run: flat if the last runs peak no higher than
  the first ones by more than 25 %.

Prints the figures (and writes them to ``--json``); exit status 1 when a check fails.
"""

from __future__ import annotations

import argparse
import json
import multiprocessing
import os
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]


def _keypoints(rng, n=8):
    c = np.array([0.5, 0.0, 0.1])
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return c + 0.1 * signs + rng.normal(0.0, 0.01, (n, 3))


def _episode_bytes(k: int) -> bytes:
    """Scene ``k`` as MCAP bytes (8 given keypoints, task 'soak')."""
    import tempfile

    from ptcore.episodes import Episode, write_episode
    from ptcore.types import Keypoints

    kp = Keypoints(ids=[f"k{i}" for i in range(8)], points=_keypoints(np.random.default_rng(1000 + k)), source="given")
    ep = Episode(role="scene", task="soak", metadata={"variant": k}, keypoints=[kp])
    with tempfile.TemporaryDirectory() as d:
        return write_episode(Path(d) / "s.mcap", ep).read_bytes()


def write_demo(folder: Path) -> None:
    from ptcore.episodes import Episode, write_episode
    from ptcore.types import Keypoints

    m = 60
    s = np.linspace(0.0, 1.0, m)
    pos = np.column_stack([0.4 + 0.2 * s, 0.1 * np.sin(2 * np.pi * s), 0.15 - 0.1 * s])
    quat = np.column_stack([np.zeros(m), np.zeros(m), np.sin(0.25 * s), np.cos(0.25 * s)])
    kp = Keypoints(ids=[f"k{i}" for i in range(8)], points=_keypoints(np.random.default_rng(0)), source="given")
    ep = Episode(
        role="demonstration",
        task="soak",
        stamps=3.0 * s,
        positions=pos,
        orientations=quat,
        stiffness=np.tile(np.diag([600.0, 400.0, 300.0]), (m, 1, 1)),
        damping=np.tile(np.diag([40.0, 35.0, 30.0]), (m, 1, 1)),
        gripper=np.full(m, 0.04),
        keypoints=[kp],
    )
    write_episode(folder / "demonstration.mcap", ep)


def kind_of(k: int) -> str:
    return "truncated" if k % 20 == 7 else "slow" if k % 10 == 3 else "whole"


def writer(folder: str, n: int, seconds: float, log: str) -> None:
    """Add ``n`` recordings to ``folder`` over ``seconds``; one JSON line per finished write in ``log``."""
    folder = Path(folder)
    t0 = time.monotonic()
    slow: list = []  # [path, data, parts written, next time]
    with open(log, "a") as out:
        k = 0
        while k < n or slow:
            now = time.monotonic()
            if k < n and now >= t0 + k * seconds / n:
                data, path = _episode_bytes(k), folder / f"scene_{k:03d}.mcap"
                kind = kind_of(k)
                if kind == "whole":
                    path.write_bytes(data)
                elif kind == "truncated":
                    path.write_bytes(data[: int(0.6 * len(data))])
                else:
                    path.write_bytes(data[: len(data) // 10])
                    slow.append([path, data, 1, now + 4.0])
                if kind != "slow":
                    out.write(json.dumps({"name": path.name, "kind": kind, "t": time.time()}) + "\n")
                    out.flush()
                k += 1
            for item in list(slow):
                path, data, parts, due = item
                if now >= due:
                    parts += 1
                    with open(path, "r+b") as f:
                        f.seek(0, os.SEEK_END)
                        f.write(data[f.tell() : len(data) * parts // 10])
                    item[2], item[3] = parts, now + 4.0
                    if parts == 10:
                        slow.remove(item)
                        out.write(json.dumps({"name": path.name, "kind": "slow", "t": time.time()}) + "\n")
                        out.flush()
            time.sleep(0.05)


def tree_rss(pid: int) -> int:
    import psutil

    try:
        p = psutil.Process(pid)
        procs = [p, *p.children(recursive=True)]
    except psutil.Error:
        return 0
    total = 0
    for q in procs:
        try:
            total += q.memory_info().rss
        except psutil.Error:
            pass
    return total


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--recordings", type=int, default=200)
    ap.add_argument("--minutes", type=float, default=10.0)
    ap.add_argument("--root", type=Path, default=Path("/tmp/pt-soak"))
    ap.add_argument("--port", type=int, default=4477)
    ap.add_argument("--json", type=Path)
    args = ap.parse_args(argv)

    root = args.root
    shutil.rmtree(root, ignore_errors=True)
    watch, out, cache = root / "watch", root / "out", root / "cache"
    watch.mkdir(parents=True)
    write_demo(watch)
    env = dict(os.environ, PREFECT_HOME=str(root / "prefect-home"))
    env.pop("PREFECT_API_URL", None)
    serve = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "ptcore.cli",
            "serve",
            str(watch),
            "--cron",
            "* * * * *",
            "-o",
            str(out),
            "--cache",
            str(cache),
            "--keypoints",
            "given",
            "--no-rerun",
            "--settle",
            "45",
            "--workers",
            "2",
            "--port",
            str(args.port),
        ],
        env=env,
        stdout=open(root / "serve.log", "wb"),
        stderr=subprocess.STDOUT,
        start_new_session=True,
        cwd=REPO,
    )
    wlog = root / "written.jsonl"
    w = multiprocessing.get_context("spawn").Process(
        target=writer, args=(str(watch), args.recordings, args.minutes * 60, str(wlog)), daemon=True
    )
    t_start = time.time()
    w.start()
    try:
        return _watch_and_check(args, root, serve, w, wlog, out, cache, t_start)
    finally:
        if w.is_alive():
            w.kill()
        if serve.poll() is None:
            os.killpg(serve.pid, signal.SIGKILL)


def _watch_and_check(args, root, serve, w, wlog, out, cache, t_start) -> int:
    samples, first_seen = [], {}
    summary = out / "summary.csv"

    def sample():
        samples.append((time.time() - t_start, tree_rss(serve.pid)))
        for p in out.glob("watch/*.mcap") if out.is_dir() else []:
            first_seen.setdefault(p.name, p.stat().st_ino)

    runs_after = None
    while True:
        sample()
        if serve.poll() is not None:
            print("pt serve ended early; see", root / "serve.log")
            return 1
        if not w.is_alive() and runs_after is None:
            runs_after = summary.stat().st_mtime if summary.exists() else 0.0
            t_writer_done = time.time()
            n_runs_after = 0
        if runs_after is not None and summary.exists() and summary.stat().st_mtime > runs_after:
            runs_after = summary.stat().st_mtime
            n_runs_after += 1
            if n_runs_after >= 2 and time.time() - t_writer_done > 50:
                break
        if runs_after is not None and time.time() - t_writer_done > 600:
            print("no two scheduled runs within 10 minutes after the writer finished")
            break
        time.sleep(2.0)
    os.killpg(serve.pid, signal.SIGTERM)
    try:
        serve.wait(60)
    except subprocess.TimeoutExpired:
        os.killpg(serve.pid, signal.SIGKILL)
    sample()

    from ptcore.pipeline import MapCache, read_summary

    written = [json.loads(line) for line in wlog.read_text().splitlines()]
    rows = {Path(r["scene"]).name: r for r in read_summary(summary)}
    complete = [x["name"] for x in written if x["kind"] != "truncated"]
    truncated = [x["name"] for x in written if x["kind"] == "truncated"]
    missing = [n for n in complete if rows.get(n, {}).get("status") != "ok"]
    unnamed = [n for n in truncated if rows.get(n, {}).get("status") != "failed" or n not in rows[n].get("error", "")]
    rewritten = [
        n for n, ino in first_seen.items() if (out / "watch" / n).exists() and (out / "watch" / n).stat().st_ino != ino
    ]
    fits = MapCache(cache).events("fit")
    keys = [e["key"] for e in fits]
    refits = len(keys) - len(set(keys))
    log_text = (root / "serve.log").read_text(errors="replace")
    minute = {}
    for t, rss in samples:
        minute.setdefault(int(t // 60), []).append(rss)
    per_minute = [max(v) / 1e9 for _, v in sorted(minute.items())]
    early, late = max(per_minute[1:4] or per_minute), max(per_minute[-3:])
    figures = {
        "recordings": len(written),
        "complete": len(complete),
        "truncated": len(truncated),
        "ok_rows": sum(r["status"] == "ok" for r in rows.values()),
        "failed_rows": sum(r["status"] != "ok" for r in rows.values()),
        "complete_not_ok": missing,
        "truncated_not_named": unnamed,
        "outputs_rewritten": rewritten,
        "map_fits": len(keys),
        "maps_fitted_twice": refits,
        "incomplete_lines_in_log": log_text.count("incomplete, will retry"),
        "wall_minutes": round((time.time() - t_start) / 60, 1),
        "peak_rss_gb_per_minute": [round(x, 2) for x in per_minute],
        "memory_flat": late <= 1.25 * early,
    }
    print(json.dumps(figures, indent=2))
    if args.json:
        args.json.write_text(json.dumps(figures, indent=2))
    ok = not missing and not unnamed and not rewritten and refits == 0 and figures["memory_flat"]
    print("soak:", "PASS" if ok else "FAIL")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
