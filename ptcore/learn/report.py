"""The picture of ``pt bench learn``: success vs dataset size, one line per generator (PNG and Rerun)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore.plotting import pyplot, save_figure
from ptcore.viz.rerun_log import recording

__all__ = ["plot_success", "log_rerun"]

_COLOURS = {"gp": "tab:blue", "rigid-per-object": "tab:orange", "affine": "tab:green", "none": "tab:gray"}


def plot_success(rows: list[dict], transported: dict | None, path, title: str = "") -> Path:
    """Success rate (with its 95 % interval as a band) vs dataset size on a log axis, per generator, and the
    transported policy's own rate (and 90 % of it) as horizontal lines; written through the output guard."""
    plt = pyplot()
    fig, ax = plt.subplots(figsize=(6.0, 4.0))
    for g in dict.fromkeys(r["generator"] for r in rows):
        rs = sorted((r for r in rows if r["generator"] == g), key=lambda r: r["size"])
        x = np.array([r["size"] for r in rs], float)
        y = np.array([r["success_rate"] for r in rs])
        lo = np.array([r["ci_low"] for r in rs])
        hi = np.array([r["ci_high"] for r in rs])
        c = _COLOURS.get(g)
        ax.plot(x, y, "o-", color=c, label=g)
        ax.fill_between(x, lo, hi, color=c, alpha=0.15, linewidth=0)
    if transported:
        ax.axhline(transported["success_rate"], color="k", lw=1, ls="--", label="transported policy (gp)")
        ax.axhline(0.9 * transported["success_rate"], color="k", lw=0.8, ls=":", label="90 % of it")
    ax.set_xscale("log")
    ax.set_xlabel("dataset size (successful episodes)")
    ax.set_ylabel(f"success rate over {rows[0]['n_eval'] if rows else 0} held-out scenes")
    ax.set_ylim(-0.02, 1.02)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8, loc="best")
    if title:
        ax.set_title(title, fontsize=10)
    return save_figure(fig, Path(path))


def log_rerun(result: dict, path, figure=None) -> Path:
    """The rows as scalar series on a ``size`` timeline (``learn/<task>/<generator>/success_rate``, its
    interval bounds beside it), the training curves on a ``step`` timeline, and the PNG."""
    import rerun as rr  # optional heavy dependency: only the recording needs it

    with recording({"mode": "save", "path": str(path)}, application_id="pt-bench-learn") as rec:
        for r in sorted(result["rows"], key=lambda r: r["size"]):
            rec.set_time("size", sequence=int(r["size"]))
            base = f"learn/{r['task']}/{r['generator']}"
            rec.log(f"{base}/success_rate", rr.Scalars(r["success_rate"]))
            rec.log(f"{base}/ci_low", rr.Scalars(r["ci_low"]))
            rec.log(f"{base}/ci_high", rr.Scalars(r["ci_high"]))
        for name, curve in result.get("curves", {}).items():
            for row in curve:
                rec.set_time("step", sequence=int(row["step"]))
                rec.log(f"training/{name}/loss", rr.Scalars(row["loss"]))
                if "val_loss" in row:
                    rec.log(f"training/{name}/val_loss", rr.Scalars(row["val_loss"]))
        if figure is not None and Path(figure).is_file():
            rec.log("learn/figure", rr.EncodedImage(path=str(figure)), static=True)
    return Path(path)
