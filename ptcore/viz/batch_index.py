"""The end of a batch's recording: the index recording with the summary table, one blueprint per
group of pairs, the parts merged into one file and, beside it, one file per pair and the index alone.

A file sink at ``OUT/run.rrd`` gives:

    OUT/run.rrd                      the index, the blueprints and every pair (one file, as before)
    OUT/run/index.rrd                the index alone: the summary and where each pair's file is
    OUT/run/<demo label>/<scene>.rrd each pair alone, with its group's blueprint

The viewer draws what a file holds as it loads it, one recording after the other (a new recording
is shown as it arrives): ``run.rrd`` is fully drawn once all its pairs are in, ``run/index.rrd`` or
one pair's file as soon as that one recording is.
"""

from __future__ import annotations

import re
from pathlib import Path

from ptcore.io import OutputGuard
from ptcore.viz.blueprints import group_has, index_blueprint, run_blueprint
from ptcore.viz.drawing import _cell
from ptcore.viz.sinks import merge_recordings, pair_application_id, pair_group, pair_recording_id, recording


def split_dir(rrd: str | Path) -> Path:
    """The folder of a batch recording's per-pair files and index: ``OUT/run.rrd`` -> ``OUT/run``."""
    return Path(rrd).with_suffix("")


def pair_file(rrd: str | Path, name: str) -> Path:
    """Where pair ``name`` (``<demo label>/<scene>``) of the batch recording ``rrd`` is on its own."""
    parts = [re.sub(r"[^A-Za-z0-9._-]+", "_", p) for p in str(name).split("/") if p]
    return split_dir(rrd).joinpath(*parts).with_suffix(".rrd")


def finish_batch(sink: dict, rows: list[dict], columns: list[str], parts_dir=None, run_rec=None) -> Path | None:
    """End a batch's recording: the index recording (the summary table), one blueprint per group of
    pairs (:func:`pair_application_id`; each pair is its own recording, listed in the viewer's
    sources panel) and, for a file sink, every part merged into ``sink["path"]`` (returned): the
    index, the blueprints, then the pairs from the last to the first; beside it each pair's own
    file and the index alone (:func:`split_dir`)."""
    import rerun as rr

    groups = group_has(rows)
    if sink.get("mode", "save") != "save":
        log_summary(run_rec, rows, columns)
        run_rec.send_blueprint(index_blueprint())
        for g, has in groups.items():
            rec = rr.RecordingStream(pair_application_id(g), recording_id=sink.get("recording_id"))
            rec.connect_grpc(sink.get("url") or None)
            rec.send_blueprint(run_blueprint([(g, has)], summary=False))
            rec.flush()
            rec.disconnect()
        return None

    parts_dir = Path(parts_dir)
    layouts = {}
    for k, (g, has) in enumerate(groups.items()):
        part = parts_dir / f"layout_{k:04d}.rbl"
        with OutputGuard(overwrite=True).file(part, suffix=".rbl") as tmp:
            run_blueprint([(g, has)], summary=False).save(pair_application_id(g), str(tmp))
        layouts[g] = part
    head = parts_dir / "index.rrd"
    pairs = sorted(p for p in parts_dir.glob("*.rrd") if p != head)
    files = _split_pairs(sink, rows, pairs, layouts)
    with recording(sink, path=head, blueprint=index_blueprint(), name="pt batch: summary") as rec:
        log_summary(rec, rows, columns, files=files)
    with recording(
        sink, path=split_dir(sink["path"]) / "index.rrd", blueprint=index_blueprint(), name="pt batch: summary"
    ) as rec:
        log_summary(rec, rows, columns, files=files)
    # the viewer shows each recording as it arrives: the batch's first pair comes last, so that it is
    # the one on screen once everything is in
    return merge_recordings([head, *layouts.values(), *reversed(pairs)], sink["path"])


def _split_pairs(sink: dict, rows: list[dict], parts: list[Path], layouts: dict) -> dict[str, Path]:
    """Each pair's part with its group's blueprint in a file of its own (:func:`pair_file`): {pair: file}."""
    from rerun.chunk import RrdReader

    by_id = {pair_recording_id(sink.get("recording_id"), r["pair"]): r["pair"] for r in rows if r.get("pair")}
    files = {}
    for part in parts:
        ids = [s.recording_id for s in RrdReader(part).recordings()]
        name = next((by_id[i] for i in ids if i in by_id), None)
        if name is None:
            continue
        layout = layouts.get(pair_group(name))
        files[name] = merge_recordings([*([layout] if layout else []), part], pair_file(sink["path"], name))
    return files


def log_summary(
    rec, rows: list[dict], columns: list[str], title: str = "policy transport run", files: dict | None = None
) -> None:
    """The summary table (``run/summary``); with ``files`` ({pair: .rrd}) where each pair is on its own."""
    import rerun as rr

    head = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    body = "".join("| " + " | ".join(_cell(r.get(c, "")) for c in columns) + " |\n" for r in rows)
    errors = "".join(f"- **{r['pair']}**: {r.get('error', '')}\n" for r in rows if r.get("status") != "ok")
    text = f"# {title}\n\n{head}{body}" + (f"\n## failed\n\n{errors}" if errors else "")
    if files:
        listed = "".join(f"- **{name}**: `{path}`\n" for name, path in sorted(files.items()))
        text += (
            "\n## each pair on its own\n\nThe batch's merged recording lists every pair in the sources panel "
            f"(left); each is also a file of its own, quick to open (`pt view FILE`):\n\n{listed}"
        )
    rec.log("run/summary", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
