"""``pt bench rerun``: a batch's Rerun recording (``pt demo``'s by default): its bytes per pair and,
with ``--web``, the time to its first full view in Rerun's web viewer (headless Chromium,
:mod:`ptcore.viz.web_view`).

Sizes: the file, its recordings, the file's bytes per pair recording and the median Arrow data of a
pair (what the recording holds beside the file's per-chunk schemas and footer), for the merged
``run.rrd``, the index alone (``run/index.rrd``) and the pairs' own files (``run/<task>/<scene>.rrd``).
``--web``: the first full view of a one-text recording (the viewer's floor on this machine), of the
index alone, of one pair's own file and of ``run.rrd``, one after the other in each of ``--repeat``
rounds (medians), the load average beside each. The viewer's load time depends on the machine's
load under a software rasteriser: compare numbers of one run only.
"""

from __future__ import annotations

import json
import os
import statistics
import tempfile
from pathlib import Path

import numpy as np

from ptcore.bench._common import machine_info, print_machine
from ptcore.io import OutputGuard
from ptcore.viz.batch_index import split_dir

NAME = "rerun"
HELP = "a batch recording's size per pair and its time to first full view in the web viewer (--web)"


def add_arguments(p):
    p.add_argument(
        "rrd", type=Path, nargs="?", default=Path("out/demo/run.rrd"), help="batch recording (default out/demo/run.rrd)"
    )
    p.add_argument("--web", action="store_true", help="also time the first full view in the web viewer (chromium)")
    p.add_argument("--repeat", type=int, default=1, help="rounds of web views (median reported)")
    p.add_argument("--timeout", type=float, default=240.0, help="seconds a web view may take")
    p.add_argument("--json", type=Path, default=None, help="write the numbers here")
    p.add_argument("--overwrite", action="store_true", help="replace an existing --json")


def sizes(rrd: Path) -> dict:
    """The file's bytes, its recordings, bytes per pair recording and the pairs' median Arrow data."""
    from ptcore.viz.web_view import recording_sizes

    recs = recording_sizes(rrd)
    pairs = [n for _, _, n in recs if n > 10_000]  # the index and blueprints hold a few kB
    size = rrd.stat().st_size
    return {
        "file": str(rrd),
        "bytes": size,
        "recordings": len(recs),
        "pairs": len(pairs),
        "bytes_per_pair": size / len(pairs) if pairs else None,
        "arrow_bytes_per_pair_median": float(np.median(pairs)) if pairs else None,
    }


def run(args) -> int:
    rrd = Path(args.rrd)
    if not rrd.is_file():
        raise FileNotFoundError(f"{rrd}: no recording (run `pt demo` first, or give a batch's run.rrd)")
    if args.json is not None:
        OutputGuard(overwrite=args.overwrite).check(args.json, option="--json")
    print_machine()
    split = split_dir(rrd)
    own = sorted(p for p in split.glob("*/*.rrd")) if split.is_dir() else []
    report = {"machine": machine_info(), "merged": sizes(rrd)}
    if (split / "index.rrd").is_file():
        report["index"] = sizes(split / "index.rrd")
    if own:
        per = [p.stat().st_size for p in own]
        report["own_files"] = {"count": len(own), "bytes_median": float(np.median(per)), "bytes_total": int(sum(per))}
    m = report["merged"]
    print(
        f"{rrd}: {m['bytes'] / 1e6:.2f} MB, {m['recordings']} recordings, {m['pairs']} pairs: "
        f"{(m['bytes_per_pair'] or 0) / 1e3:.0f} kB of the file per pair "
        f"(Arrow data {(m['arrow_bytes_per_pair_median'] or 0) / 1e3:.0f} kB median)"
    )
    if own:
        o = report["own_files"]
        print(
            f"{split}/: {o['count']} pair files, {o['bytes_median'] / 1e3:.0f} kB median, "
            f"{o['bytes_total'] / 1e6:.2f} MB"
        )
    if args.web:
        report["web"] = _web(rrd, split, own, args.repeat, args.timeout)
    if args.json is not None:
        with OutputGuard(overwrite=args.overwrite).file(args.json, suffix=".json") as tmp:
            Path(tmp).write_text(json.dumps(report, indent=2))
        print(f"json: {args.json}")
    return 0


def _web(rrd: Path, split: Path, own: list[Path], repeat: int, timeout: float) -> dict:
    """Seconds to the first full view of each file, per round; the medians and the load beside each."""
    from ptcore.viz.web_view import one_text_recording, web_view

    out: dict[str, dict] = {}
    with tempfile.TemporaryDirectory() as tmp:
        files = {"one_text": one_text_recording(Path(tmp) / "one_text.rrd")}
        if (split / "index.rrd").is_file():
            files["index_alone"] = split / "index.rrd"
        if own:
            files["one_pair_alone"] = own[0]
        files["merged"] = rrd
        for _ in range(max(1, repeat)):
            for key, path in files.items():
                load = os.getloadavg()[0]
                s = web_view(path, None, timeout=timeout)
                e = out.setdefault(key, {"file": str(path), "seconds": [], "load": []})
                e["seconds"].append(s)
                e["load"].append(load)
                print(f"  {key:15s} {s:7.1f} s  (load {load:.1f})  {path}", flush=True)
    for e in out.values():
        done = [s for s in e["seconds"] if s == s]
        e["median_s"] = statistics.median(done) if done else None
    return out
