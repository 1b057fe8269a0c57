"""``pt view FILE.rrd``: open a recording in the Rerun viewer (native, web, or a headless screenshot)."""

from __future__ import annotations

import os
import subprocess
from pathlib import Path

NAME = "view"


def add_parser(subparsers):
    p = subparsers.add_parser(
        NAME,
        help="open a Rerun recording (.rrd) in the viewer",
        description="Opens FILE.rrd in the native Rerun viewer; --web serves the web viewer; "
        "--screenshot renders it headless to a PNG (needs a Vulkan driver: "
        "Mesa's lavapipe, apt-get install mesa-vulkan-drivers).",
    )
    p.add_argument("file", type=Path, metavar="FILE.rrd")
    g = p.add_mutually_exclusive_group()
    g.add_argument("--web", action="store_true", help="serve the web viewer (http://localhost:9090) instead")
    g.add_argument("--screenshot", type=Path, metavar="PNG", help="render headless to this PNG and exit")
    p.add_argument(
        "--wait", type=float, default=8.0, help="seconds to let the headless viewer load and draw (default 8)"
    )
    p.add_argument("--port", type=int, default=9877, help="gRPC port of the headless viewer (default 9877)")
    p.set_defaults(func=run)
    return p


def run(args) -> int:
    from ptcore.viz.rerun_log import rerun_executable

    if not args.file.is_file():
        raise FileNotFoundError(f"{args.file}: no such recording")
    if args.file.suffix not in (".rrd", ".rbl"):
        raise ValueError(f"{args.file}: not a Rerun recording (.rrd)")
    if args.screenshot:
        from ptcore.viz.rerun_log import screenshot

        png = screenshot(args.file, args.screenshot, wait=args.wait, port=args.port)
        print(f"screenshot: {png}")
        return 0
    if args.web:
        print("web viewer on http://localhost:9090 (Ctrl-C to stop)", flush=True)
        return subprocess.call([*rerun_executable(), "--web-viewer", str(args.file)])
    if not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
        print("pt view: no display here; use --web to open it in a browser, or --screenshot PNG", flush=True)
    return subprocess.call([*rerun_executable(), str(args.file)])
