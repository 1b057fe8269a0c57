"""Rerun's web viewer as a user sees it, headless: the time to the first full view of a recording
and its picture (:func:`web_view`), and the bytes of each recording in a file (:func:`recording_sizes`).

Starts ``rerun --serve-web FILE.rrd`` bound to 127.0.0.1 (the recording is loaded into its gRPC
server, the web viewer is served over HTTP) and headless Chromium with its software rasterizer
(SwiftShader) on the viewer's page, driven over the DevTools protocol on a loopback port. The
viewer's welcome picture (the page pointed at a gRPC address where nothing listens) is taken first;
then the page is opened on the recording and a screenshot taken every ``every`` seconds. The *first
full view* is the time from opening the page to the first screenshot after which the picture no
longer changes (``settle`` seconds and at least ``shots`` screenshots with fewer than 0.5 % of pixels
different: on a loaded machine one frame of the viewer can take longer than ``settle``, and one
unchanged frame is not a finished load) and that differs from the welcome picture by more than 1 %
of the pixels. A load that stalls that long passes too (the viewer's page says nothing about its
progress; at load 24 on 2 cores the viewer held a half-loaded batch still for more than 10 s, hence
the 30 s default): look at the picture.

Needs ``chromium`` (Debian: ``apt-get install chromium``). Only loopback addresses are used.
"""

from __future__ import annotations

import asyncio
import base64
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import tempfile
import time
import urllib.parse
import urllib.request
import warnings
from pathlib import Path

import numpy as np

from ptcore.io import atomic_output
from ptcore.viz.sinks import rerun_executable

HOST = "127.0.0.1"
# a full view differs from the viewer's page without data by more than this fraction of its pixels (a
# one-text recording by ~3 %: the sources panel, the text and the selection panel)
WELCOME_CHANGE = 0.01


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
    from PIL import Image

    x = np.asarray(Image.open(io.BytesIO(a)).convert("RGB"), np.int16)
    y = np.asarray(Image.open(io.BytesIO(b)).convert("RGB"), np.int16)
    if x.shape != y.shape:
        return 1.0
    return float(np.mean(np.abs(x - y).max(axis=2) > 12))


def _looks_loading(png: bytes) -> bool:
    """The viewer's empty/loading page: nearly one colour."""
    from PIL import Image

    x = np.asarray(Image.open(io.BytesIO(png)).convert("L"), float)
    return float(x.std()) < 6.0


async def _screenshot(call) -> bytes:
    return base64.b64decode((await call("Page.captureScreenshot", format="png"))["data"])


async def _welcome(call, url: str, every: float, timeout: float) -> bytes | None:
    """The viewer's welcome picture: the page at ``url`` (a gRPC address where nothing listens) once
    two screenshots in a row agree, else its last drawn picture after ``timeout`` s (a "connecting"
    animation may never hold still); None: nothing drawn."""
    await call("Page.navigate", url=url)
    t0, drawn = time.monotonic(), None
    while time.monotonic() - t0 < timeout:
        await asyncio.sleep(every)
        png = await _screenshot(call)
        if not _looks_loading(png):
            if drawn is not None and _changed_fraction(drawn, png) < 0.005:
                return png
            drawn = png
    return drawn


async def _watch(
    ws_url: str,
    page_url: str,
    welcome_url: str,
    every: float,
    settle: float,
    timeout: float,
    size,
    frames: Path | None = None,
    shots_needed: int = 3,
) -> tuple[float, bytes]:
    import websockets  # the DevTools protocol's socket: only where the viewer is driven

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
        # taken first: on a loaded machine the first screenshot of the recording's page can already show its data
        t_welcome = time.monotonic()
        welcome = await _welcome(call, welcome_url, every, min(timeout, 45.0))
        if frames is not None and welcome is not None:
            (frames / "welcome.png").write_bytes(welcome)
        print(
            f"  (welcome picture {'taken' if welcome else 'not drawn'} in {time.monotonic() - t_welcome:.0f} s)",
            file=sys.stderr,
            flush=True,
        )
        t0 = time.monotonic()
        await call("Page.navigate", url=page_url)
        shots: list[tuple[float, bytes]] = []
        first_stable = None
        unchanged = 0  # screenshots since first_stable
        while time.monotonic() - t0 < timeout:
            await asyncio.sleep(every)
            png = await _screenshot(call)
            now = time.monotonic() - t0
            if welcome is None and not _looks_loading(png):
                welcome = png  # no welcome picture taken: the page's first picture stands for it
            if (
                shots
                and welcome is not None
                and _changed_fraction(shots[-1][1], png) < 0.005
                and _changed_fraction(welcome, png) > WELCOME_CHANGE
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
    settle: float = 30.0,
    timeout: float = 240.0,
    size=(1600, 1000),
    extra: list[Path] = (),
    frames: Path | None = None,
    shots: int = 3,
) -> float:
    """Seconds to the first full view of ``rrd`` (+ ``extra`` files, e.g. a ``.rbl`` blueprint) in
    the web viewer; the final picture goes to ``png``."""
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

            def page_url(port: int) -> str:
                return f"http://{HOST}:{web}/?url=" + urllib.parse.quote(f"rerun+http://{HOST}:{port}/proxy", safe="")

            seconds, picture = asyncio.run(
                _watch(
                    page["webSocketDebuggerUrl"],
                    page_url(grpc),
                    page_url(_free_port()),  # nothing listens there: the viewer's welcome picture
                    every,
                    settle,
                    timeout,
                    size,
                    frames,
                    shots,
                )
            )
        finally:
            for p in (browser, viewer):  # each started in a session of its own: end it and its children
                if p is not None:
                    _end(p)
    if png is not None:
        with atomic_output(png, suffix=".png") as tmp:
            Path(tmp).write_bytes(picture)
    return seconds


def recording_sizes(rrd: Path) -> list[tuple[str, str, int]]:
    """(application id, recording name or id, Arrow bytes of its chunks) per recording in ``rrd``."""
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


def one_text_recording(path: Path) -> Path:
    """A recording of one markdown text document at ``path``: what the web viewer takes at least to
    draw fully on this machine (its floor), to measure beside a real recording."""
    import rerun as rr

    rec = rr.RecordingStream("policy-transport", recording_id="one-text")
    rec.save(str(path))
    rec.log(
        "run/summary",
        rr.TextDocument("# one text\n\nthe viewer's floor", media_type=rr.MediaType.MARKDOWN),
        static=True,
    )
    rec.flush()
    rec.disconnect()
    return Path(path)
