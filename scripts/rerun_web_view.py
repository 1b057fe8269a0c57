#!/usr/bin/env python
"""Look at a Rerun recording as a user does, in Rerun's web viewer: screenshots and the time to the
first full view.

    .venv/bin/python scripts/rerun_web_view.py out/demo/run.rrd --png docs/img/rerun_demo.png
    .venv/bin/python scripts/rerun_web_view.py --docs            # regenerate docs/img (see below)

How (``ptcore.viz.web_view``): ``rerun --serve-web FILE.rrd`` on 127.0.0.1 and headless Chromium
(SwiftShader) on the viewer's page; the viewer's welcome picture first, then a screenshot every
``--every`` seconds. The *first full view* is the time from opening the page to the first
screenshot after which the picture stays the same (``--settle`` seconds and ``--shots``
screenshots with fewer than 0.5 % of pixels different) and differs from the welcome picture by
more than 1 % of the pixels. Prints that time and writes the final picture to ``--png``. Several
recordings are measured one after the other in the same run, the load beside each; ``--floor``
measures a recording of one text document first (the viewer's floor on this machine).
``--inventory`` prints where a recording's bytes are (chunks, component columns, Arrow bytes per
entity; ``rerun rrd stats FILE`` gives the chunk counts too).

    .venv/bin/python scripts/rerun_web_view.py --floor OLD.rrd NEW.rrd --png-dir out/views

``--docs`` makes the pictures in docs/img: it runs one pair (reshelving, scene 0, with its
replay) into a recording of its own, then shows it twice, once with the transport tab active
(``rerun_demo.png``, the README's) and once with the replay tab (``rerun_replay_reshelving.png``,
the whole arm); given ``pt demo``'s recording, that as it opens (``rerun_batch.png``), the same pair
in it alone with the replay tab (``rerun_replay_batch.png``: a batch pair's layout) and the index
alone (``rerun_batch_index.png``).

    MUJOCO_GL=egl .venv/bin/python scripts/rerun_web_view.py --docs out/demo/run.rrd

Needs ``chromium`` (Debian: ``apt-get install chromium``). Only loopback addresses are used.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO))
os.environ.setdefault("MUJOCO_GL", "egl")

from ptcore.viz.web_view import one_text_recording, recording_sizes, web_view  # noqa: E402  (the repo's ptcore, from sys.path above)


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


def _tabs(app_id: str, name: str, has: dict, tab: int, path: Path) -> Path:
    """A blueprint of pair ``name``'s transport and replay tabs, ``tab`` active, panels collapsed."""
    import rerun.blueprint as rrb

    from ptcore.viz.mujoco_scene import replay_blueprint
    from ptcore.viz.rerun_log import pair_blueprint

    rrb.Blueprint(
        rrb.Tabs(pair_blueprint(name, has), replay_blueprint(name, has=has), active_tab=tab),
        rrb.SelectionPanel(state="collapsed"),
        rrb.BlueprintPanel(state="collapsed"),
        rrb.TimePanel(state="collapsed", timeline="time"),
    ).save(app_id, str(path))
    return path


def docs(out: Path, demo_rrd: Path | None, **kw) -> None:
    from ptcore.viz.batch_index import pair_file, split_dir
    from ptcore.viz.rerun_log import APP_ID, pair_application_id

    data = REPO / "data" / "reshelving"
    with tempfile.TemporaryDirectory() as d:
        rrd = Path(d) / "pair.rrd"
        has, name = _pair_recording(data / "demonstration.mcap", data / "scene_0.mcap", rrd)
        for tab, png in ((0, "rerun_demo.png"), (1, "rerun_replay_reshelving.png")):
            s = web_view(rrd, out / png, extra=[_tabs(APP_ID, name, has, tab, Path(d) / f"tab{tab}.rbl")], **kw)
            print(f"{out / png}: first full view {s:.1f} s", flush=True)
        if demo_rrd is None:
            return
        s = web_view(demo_rrd, out / "rerun_batch.png", **kw)
        print(
            f"{out / 'rerun_batch.png'} ({demo_rrd}, {demo_rrd.stat().st_size / 1e6:.1f} MB): first full view {s:.1f} s"
        )
        # the same pair in pt demo's recording, alone (its batch layout: the robot as two entities), replay tab
        alone = pair_file(demo_rrd, name)
        if alone.is_file():
            bp = _tabs(pair_application_id(name), "reshelving", has, 1, Path(d) / "batch_tab1.rbl")
            s = web_view(alone, out / "rerun_replay_batch.png", extra=[bp], **kw)
            print(f"{out / 'rerun_replay_batch.png'} ({alone}): first full view {s:.1f} s", flush=True)
        index = split_dir(demo_rrd) / "index.rrd"
        if index.is_file():
            s = web_view(index, out / "rerun_batch_index.png", **kw)
            print(f"{out / 'rerun_batch_index.png'} ({index}): first full view {s:.1f} s", flush=True)


def main(argv=None) -> int:
    import signal

    # a killed run still ends its viewer and browser (web_view's finally)
    signal.signal(signal.SIGTERM, lambda *_: sys.exit(143))

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("rrd", type=Path, nargs="*", help="recordings to open, in turn (with --docs: pt demo's)")
    parser.add_argument("--png", type=Path, default=None, help="write the first full view here")
    parser.add_argument("--docs", action="store_true", help="regenerate docs/img's Rerun pictures")
    parser.add_argument("--out", type=Path, default=REPO / "docs" / "img", help="folder of --docs's pictures")
    parser.add_argument("--every", type=float, default=1.0, help="seconds between screenshots")
    parser.add_argument(
        "--settle",
        type=float,
        default=30.0,
        help="seconds without change that make a view full (a loaded machine stalls the viewer for 10 s and more)",
    )
    parser.add_argument(
        "--shots", type=int, default=3, help="unchanged screenshots (besides --settle) that make a view full"
    )
    parser.add_argument("--timeout", type=float, default=240.0)
    parser.add_argument("--frames", type=Path, default=None, help="keep every screenshot in this folder")
    parser.add_argument("--sizes-only", action="store_true", help="print the recordings' sizes, open no viewer")
    parser.add_argument(
        "--png-dir", type=Path, default=None, help="each recording's first full view: DIR/<k>_<name>.png"
    )
    parser.add_argument("--floor", action="store_true", help="first measure a recording of one text document")
    parser.add_argument(
        "--inventory", action="store_true", help="print where each recording's bytes are, open no viewer"
    )
    args = parser.parse_args(argv)
    kw = dict(every=args.every, settle=args.settle, timeout=args.timeout, frames=args.frames, shots=args.shots)
    if args.docs:
        docs(args.out, args.rrd[0] if args.rrd else None, **kw)
        return 0
    if not args.rrd and not args.floor:
        parser.error("give a recording (or --docs)")
    if args.inventory:
        for rrd in args.rrd:
            inventory(rrd)
        return 0
    with tempfile.TemporaryDirectory() as tmp:
        files = ([one_text_recording(Path(tmp) / "one_text.rrd")] if args.floor else []) + list(args.rrd)
        failed = 0
        for k, rrd in enumerate(files):
            png = args.png if args.png is not None and len(files) == 1 else None
            if args.png_dir is not None:
                png = args.png_dir / f"{k}_{rrd.parent.name}_{rrd.stem}.png"
            failed += _measure(rrd, png, args.sizes_only, kw)
    return 1 if failed else 0


def inventory(rrd: Path, top: int = 40) -> None:
    """Where a recording's bytes are: per entity (a batch pair's ``pairs/<group>`` prefix as ``P``,
    body names as ``*``) its chunks, component columns and Arrow bytes, most columns first (each chunk
    costs ~1.5 kB of the file and each column ~0.7 kB beside the data: schema and footer)."""
    import re
    import warnings
    from collections import Counter

    from rerun.chunk import RrdReader

    reader = RrdReader(rrd)
    chunks, cols, data = Counter(), Counter(), Counter()
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        for store in reader.recordings():
            for chunk in reader.stream(store=store).to_chunks():
                b = chunk.to_record_batch()
                e = re.sub(r"^/?pairs/[^/]+", "P", chunk.entity_path)
                e = re.sub(r"/bodies/.*?(/geoms/.*)?$", lambda m: "/bodies/*" + ("/geoms/*" if m.group(1) else ""), e)
                chunks[e] += 1
                cols[e] += sum(":" in n for n in b.schema.names)
                data[e] += b.nbytes
    print(
        f"{rrd}: {sum(chunks.values())} chunks, {sum(cols.values())} component columns, "
        f"{sum(data.values()) / 1e6:.2f} MB Arrow"
    )
    for e, n in cols.most_common(top):
        print(f"  {n:6d} columns {chunks[e]:5d} chunks {data[e] / 1e3:9.1f} kB  {e}")


def _measure(rrd: Path, png: Path | None, sizes_only: bool, kw: dict) -> int:
    """Print ``rrd``'s recordings' sizes and (unless ``sizes_only``) its first full view; 1 where none came."""
    import numpy as np

    sizes = recording_sizes(rrd)
    pairs = [x for x in sizes if x[2] > 10_000]
    for app, name, n in sizes:
        print(f"  {n / 1e3:8.1f} kB  {app}  {name}")
    if pairs:
        print(
            f"{rrd}: {rrd.stat().st_size / 1e6:.2f} MB, {len(sizes)} recordings; "
            f"{rrd.stat().st_size / len(pairs) / 1e3:.0f} kB of the file per pair recording "
            f"(Arrow data {np.median([x[2] for x in pairs]) / 1e3:.0f} kB median)",
            flush=True,
        )
    if sizes_only:
        return 0
    before = os.getloadavg()[0]
    s = web_view(rrd, png, **kw)
    print(
        f"{rrd} ({rrd.stat().st_size / 1e6:.2f} MB): first full view in the web viewer {s:.1f} s "
        f"(load {before:.1f} -> {os.getloadavg()[0]:.1f}, {os.cpu_count()} CPUs)",
        flush=True,
    )
    return 0 if s == s else 1


if __name__ == "__main__":
    raise SystemExit(main())
