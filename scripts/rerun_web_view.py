#!/usr/bin/env python
"""Look at a Rerun recording as a user does, in Rerun's web viewer: screenshots and the time to the
first full view.

    .venv/bin/python scripts/rerun_web_view.py out/demo/run.rrd --png docs/img/rerun_demo.png
    .venv/bin/python scripts/rerun_web_view.py --docs            # regenerate docs/img (see below)

Starts ``rerun --serve-web FILE.rrd`` bound to 127.0.0.1 (the recording is loaded into its gRPC
server, the web viewer is served over HTTP) and headless Chromium with its software rasterizer
(SwiftShader) on the viewer's page, driven over the DevTools protocol on a loopback port. It takes
a screenshot every ``--every`` seconds; the *first full view* is the time from opening the page to
the first screenshot after which the picture no longer changes (``--settle`` seconds and at least
``--shots`` screenshots with fewer than 0.5 % of pixels different: on a loaded machine one frame of
the viewer can take longer than ``--settle``, and one unchanged frame is not a finished load) and
that differs from the viewer's first picture (its welcome screen, before any data) by more than 10 % of
the pixels. A load that stalls that long passes too (the viewer's page says nothing about its
progress): look at the picture. Prints that time and writes the final picture to ``--png``.

``--docs`` makes the pictures in docs/img: it runs one pair (reshelving, scene 0, with its
replay) into a recording of its own, then shows it twice, once with the transport tab active
(``rerun_demo.png``, the README's) and once with the replay tab (``rerun_replay_reshelving.png``,
the whole arm), and, given ``pt demo``'s recording, that as it opens (``rerun_batch.png``).

Needs ``chromium`` (Debian: ``apt-get install chromium``). Only loopback addresses are used.
"""

from __future__ import annotations

import argparse
import asyncio
import base64
import io
import json
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("MUJOCO_GL", "egl")
HOST = "127.0.0.1"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return s.getsockname()[1]


def _wait_port(port: int, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        try:
            socket.create_connection((HOST, port), timeout=1.0).close()
            return
        except OSError:
            time.sleep(0.2)
    raise RuntimeError(f"nothing listening on {HOST}:{port} after {timeout:.0f} s")


def _end(proc: subprocess.Popen) -> None:
    """Stop ``proc``'s process group (it was started with a session of its own), then wait for it."""
    import signal

    for sig in (signal.SIGTERM, signal.SIGKILL):
        try:
            os.killpg(proc.pid, sig)
        except ProcessLookupError:
            return
        try:
            proc.wait(10)
            return
        except subprocess.TimeoutExpired:
            continue


def _changed_fraction(a: bytes, b: bytes) -> float:
    import numpy as np
    from PIL import Image

    x = np.asarray(Image.open(io.BytesIO(a)).convert("RGB"), np.int16)
    y = np.asarray(Image.open(io.BytesIO(b)).convert("RGB"), np.int16)
    if x.shape != y.shape:
        return 1.0
    return float(np.mean(np.abs(x - y).max(axis=2) > 12))


def _looks_loading(png: bytes) -> bool:
    """The viewer's empty/loading page: nearly one colour."""
    import numpy as np
    from PIL import Image

    x = np.asarray(Image.open(io.BytesIO(png)).convert("L"), float)
    return float(x.std()) < 6.0


async def _watch(
    ws_url: str,
    page_url: str,
    every: float,
    settle: float,
    timeout: float,
    size,
    frames: Path | None = None,
    shots_needed: int = 3,
) -> tuple[float, bytes]:
    import websockets

    async with websockets.connect(ws_url, max_size=1 << 28) as ws:
        ids = iter(range(1, 1 << 30))

        async def call(method, **params):
            k = next(ids)
            await ws.send(json.dumps({"id": k, "method": method, "params": params}))
            while True:
                msg = json.loads(await ws.recv())
                if msg.get("id") == k:
                    if "error" in msg:
                        raise RuntimeError(f"{method}: {msg['error']}")
                    return msg.get("result", {})

        await call(
            "Emulation.setDeviceMetricsOverride", width=size[0], height=size[1], deviceScaleFactor=1, mobile=False
        )
        t0 = time.monotonic()
        await call("Page.navigate", url=page_url)
        shots: list[tuple[float, bytes]] = []
        first_stable = welcome = None
        unchanged = 0  # screenshots since first_stable
        while time.monotonic() - t0 < timeout:
            await asyncio.sleep(every)
            png = base64.b64decode((await call("Page.captureScreenshot", format="png"))["data"])
            now = time.monotonic() - t0
            if welcome is None and not _looks_loading(png):
                welcome = png  # the viewer's first picture: its welcome screen, before any data
            if (
                shots
                and welcome is not None
                and _changed_fraction(shots[-1][1], png) < 0.005
                and _changed_fraction(welcome, png) > 0.1
            ):
                first_stable = first_stable if first_stable is not None else shots[-1][0]
                unchanged += 1
                if now - first_stable >= settle and unchanged >= shots_needed:
                    return first_stable, png
            else:
                first_stable, unchanged = None, 0
            shots.append((now, png))
            if frames is not None:
                (frames / f"{now:06.1f}.png").write_bytes(png)
        return float("nan"), shots[-1][1]


def web_view(
    rrd: Path,
    png: Path | None,
    every: float = 1.0,
    settle: float = 10.0,
    timeout: float = 240.0,
    size=(1600, 1000),
    extra: list[Path] = (),
    frames: Path | None = None,
    shots: int = 3,
) -> float:
    """Seconds to the first full view of ``rrd`` (+ ``extra`` files, e.g. a ``.rbl`` blueprint) in
    the web viewer; the final picture goes to ``png``."""
    from ptcore.viz.rerun_log import rerun_executable

    chromium = shutil.which("chromium") or shutil.which("chromium-browser")
    if chromium is None:
        raise SystemExit("chromium: not found (Debian: apt-get install chromium)")
    grpc, web, devtools = _free_port(), _free_port(), _free_port()
    with tempfile.TemporaryDirectory() as profile:
        viewer = subprocess.Popen(
            [
                *rerun_executable(),
                "--serve-web",
                "--bind",
                HOST,
                "--port",
                str(grpc),
                "--web-viewer-port",
                str(web),
                str(rrd),
                *map(str, extra),
            ],
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
        browser = None
        try:
            _wait_port(web, 60)
            _wait_port(grpc, 60)
            browser = subprocess.Popen(
                [
                    chromium,
                    "--headless",
                    "--no-sandbox",
                    "--use-angle=swiftshader",
                    "--enable-unsafe-swiftshader",
                    f"--window-size={size[0]},{size[1]}",
                    f"--remote-debugging-address={HOST}",
                    f"--remote-debugging-port={devtools}",
                    f"--user-data-dir={profile}",
                    "--no-first-run",
                    "about:blank",
                ],
                stdout=subprocess.DEVNULL,
                stderr=subprocess.DEVNULL,
                start_new_session=True,
            )
            _wait_port(devtools, 60)
            with urllib.request.urlopen(f"http://{HOST}:{devtools}/json/list", timeout=10) as r:
                page = next(p for p in json.load(r) if p.get("type") == "page")
            proxy = urllib.parse.quote(f"rerun+http://{HOST}:{grpc}/proxy", safe="")
            url = f"http://{HOST}:{web}/?url={proxy}"
            seconds, picture = asyncio.run(
                _watch(page["webSocketDebuggerUrl"], url, every, settle, timeout, size, frames, shots)
            )
        finally:
            for p in (browser, viewer):  # each started in a session of its own: end it and its children
                if p is not None:
                    _end(p)
    if png is not None:
        from ptcore.io import atomic_output

        with atomic_output(png, suffix=".png") as tmp:
            Path(tmp).write_bytes(picture)
    return seconds


def recording_sizes(rrd: Path) -> list[tuple[str, str, int]]:
    """(application id, recording name or id, Arrow bytes of its chunks) per recording in ``rrd``."""
    import warnings

    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    out = []
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for store in reader.recordings():
            n, name = 0, store.recording_id
            for chunk in reader.stream(store=store).to_chunks():
                n += chunk.to_record_batch().nbytes
                if chunk.entity_path.endswith("__properties") and chunk.is_static:
                    b = chunk.to_record_batch()
                    for col in b.schema.names:
                        if col.endswith(":name"):
                            v = b.column(col).to_pylist()[0]
                            name = str(v[0] if isinstance(v, list) and v else v)
            out.append((store.application_id, name, n))
    return out


def _pair_recording(demo: Path, scene: Path, rrd: Path) -> tuple[dict, str]:
    """One pair with its replay into ``rrd``; returns
    what its logger recorded (for the blueprints) and the pair's name (as ``pt generalize --replay
    --rerun`` records it, less the blueprint)."""
    from ptcore.pipeline import MapCache, PairSpec, PipelineConfig, run
    from ptcore.pipeline.runner import ingest_cached
    from ptcore.viz.rerun_log import RerunHooks, RerunSink

    config = PipelineConfig(replay=True)
    d = ingest_cached(demo, config.keypoints, config.keypoint_options)
    with tempfile.TemporaryDirectory() as cache:
        # no blueprint in the recording: the one given beside it (which tab is active) is the only one
        with RerunHooks(RerunSink.from_args(path=rrd), path=rrd, blueprint=False) as hooks:
            run(PairSpec(d, scene, None, config, MapCache(cache), True), [hooks])
    return hooks.logger.has, hooks.name


def docs(out: Path, demo_rrd: Path | None, **kw) -> None:
    import rerun.blueprint as rrb

    from ptcore.viz.mujoco_scene import replay_blueprint
    from ptcore.viz.rerun_log import APP_ID, pair_blueprint

    data = REPO / "data" / "reshelving"
    with tempfile.TemporaryDirectory() as d:
        rrd = Path(d) / "pair.rrd"
        has, name = _pair_recording(data / "demonstration.mcap", data / "scene_0.mcap", rrd)
        for tab, png in ((0, "rerun_demo.png"), (1, "rerun_replay_reshelving.png")):
            bp = Path(d) / f"tab{tab}.rbl"
            rrb.Blueprint(
                rrb.Tabs(pair_blueprint(name, has), replay_blueprint(name, has=has), active_tab=tab),
                rrb.SelectionPanel(state="collapsed"),
                rrb.BlueprintPanel(state="collapsed"),
                rrb.TimePanel(state="collapsed", timeline="time"),
            ).save(APP_ID, str(bp))
            s = web_view(rrd, out / png, extra=[bp], **kw)
            print(f"{out / png}: first full view {s:.1f} s", flush=True)
    if demo_rrd is not None:
        s = web_view(demo_rrd, out / "rerun_batch.png", **kw)
        print(
            f"{out / 'rerun_batch.png'} ({demo_rrd}, {demo_rrd.stat().st_size / 1e6:.1f} MB): first full view {s:.1f} s"
        )


def main(argv=None) -> int:
    import numpy as np

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd", type=Path, nargs="?", default=None, help="recording to open (with --docs: pt demo's)")
    parser.add_argument("--png", type=Path, default=None, help="write the first full view here")
    parser.add_argument("--docs", action="store_true", help="regenerate docs/img's Rerun pictures")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "img", help="folder of --docs's pictures")
    parser.add_argument("--every", type=float, default=1.0, help="seconds between screenshots")
    parser.add_argument("--settle", type=float, default=10.0, help="seconds without change that make a view full")
    parser.add_argument(
        "--shots", type=int, default=3, help="unchanged screenshots (besides --settle) that make a view full"
    )
    parser.add_argument("--timeout", type=float, default=240.0)
    parser.add_argument("--frames", type=Path, default=None, help="keep every screenshot in this folder")
    parser.add_argument("--sizes-only", action="store_true", help="print the recordings' sizes, open no viewer")
    args = parser.parse_args(argv)
    kw = dict(every=args.every, settle=args.settle, timeout=args.timeout, frames=args.frames, shots=args.shots)
    if args.docs:
        docs(args.out, args.rrd, **kw)
        return 0
    if args.rrd is None:
        parser.error("give a recording (or --docs)")
    sizes = recording_sizes(args.rrd)
    pairs = [x for x in sizes if x[2] > 10_000]
    for app, name, n in sizes:
        print(f"  {n / 1e3:8.1f} kB  {app}  {name}")
    if pairs:
        print(
            f"{args.rrd}: {args.rrd.stat().st_size / 1e6:.2f} MB, {len(sizes)} recordings; "
            f"{args.rrd.stat().st_size / len(pairs) / 1e3:.0f} kB of the file per pair recording "
            f"(Arrow data {np.median([x[2] for x in pairs]) / 1e3:.0f} kB median)",
            flush=True,
        )
    if args.sizes_only:
        return 0
    s = web_view(args.rrd, args.png, **kw)
    load = os.getloadavg()
    print(
        f"{args.rrd} ({args.rrd.stat().st_size / 1e6:.1f} MB): first full view in the web viewer {s:.1f} s "
        f"(load {load[0]:.1f}, {os.cpu_count()} CPUs)"
    )
    return 0 if s == s else 1


if __name__ == "__main__":
    raise SystemExit(main())
