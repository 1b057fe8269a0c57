"""The end of a batch's recording: the index recording with the summary table, one blueprint per
group of pairs, and the parts merged into one file."""

from __future__ import annotations

from pathlib import Path

from ptcore.io import OutputGuard
from ptcore.viz.blueprints import group_has, index_blueprint, run_blueprint
from ptcore.viz.drawing import _cell
from ptcore.viz.sinks import merge_recordings, pair_application_id, recording


def finish_batch(sink: dict, rows: list[dict], columns: list[str], parts_dir=None, run_rec=None) -> Path | None:
    """End a batch's recording: the index recording (the summary table), one blueprint per group of
    pairs (:func:`pair_application_id`; each pair is its own recording, listed in the viewer's
    sources panel) and, for a file sink, every part merged into ``sink["path"]`` (returned): the
    index, the blueprints, then the pairs from the last to the first."""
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
    head = parts_dir / "index.rrd"
    with recording(sink, path=head, blueprint=index_blueprint(), name="pt batch: summary") as rec:
        log_summary(rec, rows, columns)
    layouts = []
    for k, (g, has) in enumerate(groups.items()):
        part = parts_dir / f"layout_{k:04d}.rbl"
        with OutputGuard(overwrite=True).file(part, suffix=".rbl") as tmp:
            run_blueprint([(g, has)], summary=False).save(pair_application_id(g), str(tmp))
        layouts.append(part)
    # the viewer shows each recording as it arrives: the batch's first pair comes last, so that it is
    # the one on screen once everything is in
    pairs = sorted((p for p in parts_dir.glob("*.rrd") if p != head), reverse=True)
    return merge_recordings([head, *layouts, *pairs], sink["path"])


def log_summary(rec, rows: list[dict], columns: list[str], title: str = "policy transport run") -> None:
    import rerun as rr

    head = "| " + " | ".join(columns) + " |\n|" + "---|" * len(columns) + "\n"
    body = "".join("| " + " | ".join(_cell(r.get(c, "")) for c in columns) + " |\n" for r in rows)
    errors = "".join(f"- **{r['pair']}**: {r.get('error', '')}\n" for r in rows if r.get("status") != "ok")
    text = f"# {title}\n\n{head}{body}" + (f"\n## failed\n\n{errors}" if errors else "")
    rec.log("run/summary", rr.TextDocument(text, media_type=rr.MediaType.MARKDOWN), static=True)
