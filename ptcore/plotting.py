"""Matplotlib figures of a transport (PNG, Agg backend)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore.io import atomic_output


def pyplot():
    """matplotlib's pyplot on the Agg backend (chosen before pyplot loads: no display needed)."""
    # matplotlib is heavy: only the figures need it
    import matplotlib

    matplotlib.use("Agg", force=False)
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path: Path) -> Path:
    """Write ``fig`` as a PNG through the output guard (atomically) and close it."""
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, bbox_inches="tight", format="png")
    pyplot().close(fig)
    return path


def plot_transport_2d(tp, demo: np.ndarray, path, title: str = "", n_samples: int = 5, grid_n: int = 25) -> Path:
    """Three panels like the paper's Figs. 2 and 6: keypoint pairs with the demonstration; the
    deformation of a grid of points by phi; the transported demonstration with its 2-sigma band
    and posterior samples. Written atomically to ``path``."""
    plt = pyplot()
    S, T = tp.source_, tp.target_
    out = tp.transport(demo, velocities=np.gradient(demo, axis=0))
    samples = tp.sample(demo, n=n_samples, seed=0)

    fig, axes = plt.subplots(1, 3, figsize=(16, 5.2))
    ax = axes[0]
    ax.plot(S[:, 0], S[:, 1], "o-", color="tab:blue", ms=4, label="source keypoints")
    ax.plot(T[:, 0], T[:, 1], "o-", color="black", ms=4, label="target keypoints")
    for s, t in zip(S, T, strict=False):
        ax.plot([s[0], t[0]], [s[1], t[1]], color="0.7", lw=0.6)
    ax.plot(demo[:, 0], demo[:, 1], "--", color="tab:red", label="demonstration")
    ax.set_title("distribution match")

    ax = axes[1]
    pts = np.vstack([S, T, demo])
    lo, hi = pts.min(0), pts.max(0)
    pad = 0.15 * (hi - lo)
    gx, gy = np.meshgrid(
        np.linspace(lo[0] - pad[0], hi[0] + pad[0], grid_n), np.linspace(lo[1] - pad[1], hi[1] + pad[1], grid_n)
    )
    grid = np.c_[gx.ravel(), gy.ravel()]
    warped = tp.predict(grid).reshape(grid_n, grid_n, 2)
    for i in range(grid_n):
        ax.plot(warped[i, :, 0], warped[i, :, 1], color="tab:blue", lw=0.5)
        ax.plot(warped[:, i, 0], warped[:, i, 1], color="tab:blue", lw=0.5)
    ax.plot(T[:, 0], T[:, 1], "o", color="black", ms=3)
    ax.set_title("deformation of space by phi")

    ax = axes[2]
    ax.plot(T[:, 0], T[:, 1], "-", color="black", lw=2, label="target surface")
    mean, std = out.positions, out.position_std
    for k in range(n_samples):
        ax.plot(samples[k, :, 0], samples[k, :, 1], lw=0.6, alpha=0.7)
    # 2-sigma band: draw discs of radius 2*std along the path (isotropic std of the shared-kernel GP)
    from matplotlib.collections import PatchCollection
    from matplotlib.patches import Circle

    discs = [Circle(p, 2 * s) for p, s in zip(mean, std[:, 0], strict=False)]
    ax.add_collection(PatchCollection(discs, facecolor="orange", alpha=0.12, edgecolor="none"))
    ax.plot(mean[:, 0], mean[:, 1], color="tab:red", lw=1.5, label="transported demo")
    ax.set_title(f"transported (2σ band, {n_samples} samples); det J>0: {out.det_positive_fraction:.0%}")
    for ax in axes:
        ax.set_aspect("equal", adjustable="datalim")
        ax.grid(alpha=0.3)
    axes[0].legend(loc="upper right", fontsize=8)
    axes[2].legend(loc="upper right", fontsize=8)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    with atomic_output(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=110, format="png")
    plt.close(fig)
    return Path(path)
