"""Shared pieces of the comparison benchmarks (``pt bench frames``, ``pt bench surfaces``):
medians and Mann-Whitney ranks, the ``--json`` summary, markdown tables, box plots."""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np

from ptcore.metrics import mann_whitney_rank
from ptcore.plotting import pyplot, save_figure  # noqa: F401  (the benchmarks' figures use them from here)


def default_reference_dir() -> Path:
    env = os.environ.get("PT_REFERENCE_DATA")
    if env:
        return Path(env)
    return Path(__file__).resolve().parents[3] / "shared" / "reference-data"


def summarize(results: dict[str, dict[str, np.ndarray]], higher_is_better: tuple[str, ...] = ()) -> dict:
    """results[method][metric] -> {"medians": {method: {metric: median}}, "rank": {metric: {method: r}}}.

    Ranks use only methods with values for that metric (the paper's one-sided U tests)."""
    medians: dict[str, dict[str, float]] = {}
    metrics: list[str] = []
    for method, per in results.items():
        medians[method] = {}
        for metric, values in per.items():
            v = np.asarray(values, dtype=np.float64)
            v = v[np.isfinite(v)]
            if len(v):
                medians[method][metric] = float(np.median(v))
            if metric not in metrics:
                metrics.append(metric)
    rank: dict[str, dict[str, int]] = {}
    for metric in metrics:
        have = {m: np.asarray(per[metric], dtype=np.float64) for m, per in results.items() if metric in per}
        have = {m: v for m, v in have.items() if np.any(np.isfinite(v))}
        if have:
            rank[metric] = mann_whitney_rank(have, lower_is_better=metric not in higher_is_better)
    return {"medians": medians, "rank": rank}


def write_json(path: Path, summary: dict) -> None:
    from ptcore.io import atomic_write_text

    atomic_write_text(
        path, json.dumps({"medians": summary["medians"], "rank": summary["rank"]}, indent=2, sort_keys=True)
    )


def write_trials(path: Path, results: dict[str, dict[str, np.ndarray]]) -> None:
    """Per-trial values as ``method/metric`` arrays in an npz (no pickle)."""
    from ptcore.io import atomic_output

    arrays = {f"{m}/{k}": np.asarray(v, dtype=np.float64) for m, per in results.items() for k, v in per.items()}
    with atomic_output(path, suffix=".npz") as tmp:
        np.savez(tmp, **arrays)


def fmt(value: float | None) -> str:
    if value is None or not np.isfinite(value):
        return "-"
    a = abs(value)
    if a == 0:
        return "0"
    if a >= 100:
        return f"{value:.0f}"
    if a >= 1:
        return f"{value:.2f}"
    if a >= 1e-3:
        return f"{value:.3f}"
    return f"{value:.2e}"


def markdown_table(rows: list[str], cols: list[str], cell) -> str:
    """cell(row, col) -> str."""
    lines = ["| method | " + " | ".join(cols) + " |", "|---|" + "---|" * len(cols)]
    for r in rows:
        lines.append(f"| {r} | " + " | ".join(cell(r, c) for c in cols) + " |")
    return "\n".join(lines)


def box_plots(results, metrics: list[str], titles: dict[str, str], rank: dict, path: Path, suptitle: str = "") -> Path:
    """One box plot per metric, methods side by side, the Mann-Whitney rank above each box."""
    plt = pyplot()
    fig, axes = plt.subplots(1, len(metrics), figsize=(3.6 * len(metrics), 4.2), squeeze=False)
    for ax, metric in zip(axes[0], metrics, strict=False):
        methods = [m for m in results if metric in results[m] and np.any(np.isfinite(results[m][metric]))]
        data = [np.asarray(results[m][metric])[np.isfinite(results[m][metric])] for m in methods]
        if not methods:
            ax.set_visible(False)
            continue
        ax.boxplot(data, showfliers=True, flierprops={"markersize": 2})
        ax.set_xticks(range(1, len(methods) + 1), methods, rotation=60, fontsize=8)
        ax.set_title(titles.get(metric, metric), fontsize=10)
        top = max(np.max(d) for d in data if len(d))
        for i, m in enumerate(methods):
            r = rank.get(metric, {}).get(m)
            if r is not None:
                ax.annotate(
                    str(r),
                    (i + 1, 1.0),
                    xycoords=("data", "axes fraction"),
                    ha="center",
                    va="bottom",
                    fontsize=9,
                    fontweight="bold",
                )
        ax.set_ylim(top=top * 1.05 if top > 0 else None)
    if suptitle:
        fig.suptitle(suptitle, y=1.04)
    fig.tight_layout()
    return save_figure(fig, path)
