"""What a batch tells Prefect: the failure message of its final state, a log line per pair, the summary artifact.

Plain functions on summary rows (no Prefect import), so they are tested without a server.
"""

from __future__ import annotations

import math
from pathlib import Path

ARTIFACT_KEY = "pt-batch-summary"
ARTIFACT_COLUMNS = [
    "pair",
    "status",
    "keypoints",
    "n_keypoints",
    "keypoint_rmse",
    "det_positive_fraction",
    "position_std_max",
    "cache_hit",
    "replay_success",
    "replay_cache_hit",
    "seconds",
    "error",
]
_NAMED = 20  # failed pairs named in a state message (the artifact and the summary hold all of them)


class BatchFailed(ValueError):
    """Some pairs of a batch failed; ``result`` is the batch's return value (summary, rows, failed, ...).

    Calling the ``pt-batch`` flow directly raises it (its flow run ends ``Failed`` with the same message).
    """

    def __init__(self, message: str, result: dict | None = None):
        super().__init__(message)
        self.result = result

    def __reduce__(self):
        return type(self), (str(self), self.result)


def failure_message(failed: list[str], n_pairs: int) -> str:
    """``2 of 16 pair(s) failed: cleaning/scene_3, dressing/scene_1`` (the first 20 named)."""
    named = ", ".join(failed[:_NAMED]) + (f" and {len(failed) - _NAMED} more" if len(failed) > _NAMED else "")
    return f"{len(failed)} of {n_pairs} pair(s) failed: {named}"


def pair_line(row: dict) -> str:
    """One log line for a finished pair: its status, the transport metrics, both cache hits, the replay."""
    if row.get("status") != "ok":
        return f"{row['pair']}: FAILED: {row.get('error', '')}"
    parts = [
        f"{row['pair']}: ok",
        f"{row.get('keypoints')} x{row.get('n_keypoints')}",
        f"rmse {_num(row.get('keypoint_rmse'))} m",
        f"det J>0 {_pct(row.get('det_positive_fraction'))}",
        f"std max {_num(row.get('position_std_max'))} m",
        "map cache hit" if row.get("cache_hit") else f"map fitted in {_num(row.get('fit_seconds'))} s",
    ]
    if "replay_success" in row:
        parts.append(
            f"replay {'success' if row['replay_success'] else 'FAIL'}"
            + (" (cache hit)" if row.get("replay_cache_hit") else "")
        )
    parts.append(f"{_num(row.get('seconds'))} s")
    return ", ".join(parts)


def summary_markdown(rows: list[dict], title: str, summary_path=None, rrd_path=None) -> str:
    """The batch's summary table as markdown, with where the CSV and the ``.rrd`` recording are."""
    n_ok = sum(r.get("status") == "ok" for r in rows)
    lines = [f"# {title}", "", f"**{n_ok}/{len(rows)} pair(s) ok**", ""]
    if summary_path:
        lines.append(f"- summary: `{summary_path}`")
    if rrd_path:
        uri = Path(rrd_path).resolve().as_uri()
        lines.append(f"- Rerun recording: [{rrd_path}]({uri}) (open with `pt view {rrd_path}`)")
    failed = [r for r in rows if r.get("status") != "ok"]
    if failed:
        lines += ["", "## Failed", ""] + [f"- `{r['pair']}`: {_cell(r.get('error', ''))}" for r in failed]
    cols = [c for c in ARTIFACT_COLUMNS if any(c in r for r in rows)]
    lines += ["", "## Pairs", "", "| " + " | ".join(cols) + " |", "|" + "---|" * len(cols)]
    lines += ["| " + " | ".join(_cell(r.get(c)) for c in cols) + " |" for r in rows]
    return "\n".join(lines) + "\n"


def _cell(v) -> str:
    if v is None:
        return ""
    if isinstance(v, bool):
        return "yes" if v else "no"
    if isinstance(v, float):
        return _num(v)
    return " ".join(str(v).split()).replace("|", "\\|")


def _num(v) -> str:
    if not isinstance(v, (int, float)) or isinstance(v, bool):
        return "" if v is None else str(v)
    return "nan" if isinstance(v, float) and math.isnan(v) else f"{v:.3g}"


def _pct(v) -> str:
    return f"{v:.0%}" if isinstance(v, (int, float)) else ""
