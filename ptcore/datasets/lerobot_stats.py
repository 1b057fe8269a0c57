"""LeRobot's episode and dataset statistics (``meta/stats.json``, ``stats/<feature>/<stat>`` of meta/episodes),
as huggingface/lerobot's compute_stats.py computes and aggregates them."""

from __future__ import annotations

import numpy as np

__all__ = [
    "QUANTILES",
    "STAT_KEYS",
    "aggregate_stats",
    "image_stats",
    "jsonable_stats",
    "numeric_stats",
    "sample_indices",
    "stats_from_row",
]

QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
STAT_KEYS = ("min", "max", "mean", "std", "count") + tuple(f"q{int(round(q * 100)):02d}" for q in QUANTILES)


def numeric_stats(data: np.ndarray) -> dict[str, np.ndarray]:
    """compute_episode_stats on a numeric feature: over frames; a (T,) column keeps a (1,) axis."""
    a = np.asarray(data, np.float64)
    a = a.reshape(len(a), -1)
    out = {
        "min": a.min(axis=0),
        "max": a.max(axis=0),
        "mean": a.mean(axis=0),
        "std": a.std(axis=0),
        "count": np.array([len(a)], np.int64),
    }
    for q, key in zip(QUANTILES, STAT_KEYS[5:], strict=False):
        out[key] = np.quantile(a, q, axis=0)
    return out


def sample_indices(n: int) -> np.ndarray:
    """LeRobot's frame sample for image stats: n**0.75 frames (100 to 10,000, all when fewer), evenly spaced."""
    lo = min(100, n)
    k = max(lo, min(int(n**0.75), 10_000))
    return np.round(np.linspace(0, n - 1, k)).astype(int)


def image_stats(frames: np.ndarray) -> dict[str, np.ndarray]:
    """compute_episode_stats on a camera: sampled frames, channel first, in [0, 1], per channel (3, 1, 1).

    uint8 frames take only 256 values a channel, so the statistics (quantiles with numpy's default linear
    interpolation included) are read from one histogram a channel instead of sorting float copies of every
    pixel: the same numbers to rounding, ~20x less time in the writers' process."""
    imgs = np.asarray(frames)[sample_indices(len(frames))]
    h, w = imgs.shape[1:3]
    if max(h, w) >= 300:  # auto_downsample_height_width
        f = int(w / 150) if w > h else int(h / 150)
        imgs = imgs[:, ::f, ::f]
    if imgs.dtype != np.uint8:
        return _image_stats_sorted(imgs)
    channels = imgs.shape[-1]
    counts = np.stack([np.bincount(imgs[..., c].ravel(), minlength=256) for c in range(channels)])
    levels = np.arange(256) / 255.0
    n = counts.sum(axis=1)
    mean = counts @ levels / n
    var = (counts * (levels - mean[:, None]) ** 2).sum(axis=1) / n
    nz = counts > 0
    out = {
        "min": levels[nz.argmax(axis=1)],
        "max": levels[255 - nz[:, ::-1].argmax(axis=1)],
        "mean": mean,
        "std": np.sqrt(var),
    }
    cum = np.cumsum(counts, axis=1)
    for q, key in zip(QUANTILES, STAT_KEYS[5:], strict=False):
        pos = (n - 1) * q  # numpy's "linear" method: between sorted values floor(pos) and floor(pos) + 1
        lo = np.floor(pos)
        a = levels[[np.searchsorted(cum[c], lo[c], side="right") for c in range(channels)]]
        b = levels[[np.searchsorted(cum[c], min(lo[c] + 1, n[c] - 1), side="right") for c in range(channels)]]
        out[key] = a + (b - a) * (pos - lo)
    out = {k: v.reshape(channels, 1, 1) for k, v in out.items()}
    out["count"] = np.array([len(imgs)], np.int64)
    return out


def _image_stats_sorted(imgs: np.ndarray) -> dict[str, np.ndarray]:
    """:func:`image_stats` of frames of any other dtype (already sampled, channel last), from the pixels."""
    imgs = imgs.transpose(0, 3, 1, 2)
    x = imgs.astype(np.float64) / 255.0
    axes = (0, 2, 3)
    out = {"min": x.min(axis=axes), "max": x.max(axis=axes), "mean": x.mean(axis=axes), "std": x.std(axis=axes)}
    out = {k: v.reshape(3, 1, 1) for k, v in out.items()}
    out["count"] = np.array([len(imgs)], np.int64)
    flat = x.transpose(1, 0, 2, 3).reshape(3, -1)
    for q, key in zip(QUANTILES, STAT_KEYS[5:], strict=False):
        out[key] = np.quantile(flat, q, axis=1).reshape(3, 1, 1)
    return out


def aggregate_stats(episodes: list[dict]) -> dict:
    """LeRobot's aggregate_stats: per feature, count-weighted mean, pooled variance, min of mins, max of maxes;
    quantiles q <= 50 the min and q > 50 the max of the episodes' (a bound, not a global quantile)."""
    out = {}
    keys = list(dict.fromkeys(k for ep in episodes for k in ep))
    for key in keys:
        s = [ep[key] for ep in episodes if key in ep]
        means = np.stack([x["mean"] for x in s])
        var = np.stack([x["std"] ** 2 for x in s])
        counts = np.stack([x["count"] for x in s]).astype(np.float64)
        total = counts.sum(axis=0)
        c = counts.reshape(counts.shape + (1,) * (means.ndim - counts.ndim))
        mean = (means * c).sum(axis=0) / total.reshape(total.shape + (1,) * (means.ndim - 1 - total.ndim))
        pooled = ((var + (means - mean) ** 2) * c).sum(axis=0) / total.reshape(
            total.shape + (1,) * (means.ndim - 1 - total.ndim)
        )
        agg = {
            "min": np.min([x["min"] for x in s], axis=0),
            "max": np.max([x["max"] for x in s], axis=0),
            "mean": mean,
            "std": np.sqrt(pooled),
            "count": total.astype(np.int64),
        }
        for q in STAT_KEYS[5:]:
            vals = np.stack([x[q] for x in s])
            agg[q] = vals.min(axis=0) if int(q[1:]) <= 50 else vals.max(axis=0)
        out[key] = agg
    return out


def stats_from_row(row: dict, columns: list[str]) -> dict:
    stats: dict[str, dict] = {}
    for c in columns:
        if c.startswith("stats/"):
            key, name = c[len("stats/") :].rsplit("/", 1)
            stats.setdefault(key, {})[name] = np.asarray(row[c], np.int64 if name == "count" else np.float64)
    return stats


def jsonable_stats(stats: dict) -> dict:
    return {k: {n: (v.tolist() if isinstance(v, np.ndarray) else v) for n, v in s.items()} for k, s in stats.items()}
