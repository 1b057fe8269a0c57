"""The batch summary: one row per pair, as a CSV written atomically."""

from __future__ import annotations

import csv
import io
from pathlib import Path

from ptcore.io import atomic_write_text

__all__ = ["SUMMARY_COLUMNS", "failure_row", "write_summary", "read_summary", "replay_row"]


SUMMARY_COLUMNS = [
    "pair",
    "task",
    "status",
    "keypoints",
    "method",
    "n_keypoints",
    "keypoint_rmse",
    "det_positive_fraction",
    "jacobian_det_min",
    "position_std_mean",
    "position_std_max",
    "velocity_var_mean",
    "cache_hit",
    "fit_seconds",
    "seconds",
]


def failure_row(name: str, demo, scene, error: str, task: str = "") -> dict:
    return {
        "pair": name,
        "task": task,
        "demo": str(demo) if demo else "",
        "scene": str(scene) if scene else "",
        "status": "failed",
        "error": " ".join(str(error).split()),
    }


def write_summary(rows: list[dict], path) -> Path:
    """CSV of the summary rows (columns: :data:`SUMMARY_COLUMNS`, replay_*, output, error), atomically."""
    cols = list(SUMMARY_COLUMNS)
    extra = sorted(
        {k for r in rows for k in r}
        - set(cols)
        - {"output", "error", "demo", "scene", "cache_key", "rerun_has", "notes"}
    )
    cols += [k for k in extra if k.startswith("replay_")] + [k for k in extra if not k.startswith("replay_")]
    cols += ["cache_key", "demo", "scene", "output", "error"] + (["notes"] if any("notes" in r for r in rows) else [])
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=cols, extrasaction="ignore", lineterminator="\n")
    w.writeheader()
    for r in rows:
        w.writerow({k: _fmt(r.get(k)) for k in cols})
    return atomic_write_text(path, buf.getvalue())


def _fmt(v):
    if v is None:
        return ""
    if isinstance(v, float):
        return f"{v:.6g}"
    return v


def read_summary(path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def replay_row(res) -> dict:
    """The replay's metrics as ``pt replay`` prints them: the task metrics unprefixed, plus the transport's."""
    m = res.metrics
    out = {"task": m.get("task"), "success": bool(m["replay_success"])}
    out.update(
        {k.removeprefix("replay_"): v for k, v in m.items() if k.startswith("replay_") and k != "replay_success"}
    )
    out["transport"] = res.map is not None
    if res.map is not None:
        out["keypoint_rmse"] = m["keypoint_rmse"]
        out["det_positive_fraction"] = m["det_positive_fraction"]
    out["keypoints"] = f"{res.demo.method}/{res.scene.method}" if res.map is not None else "none"
    return out
