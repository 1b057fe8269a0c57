"""Small deterministic examples bundled with the package (no data files needed), and where the
repository's sample dataset is."""

from __future__ import annotations

from pathlib import Path

import numpy as np


def sample_data_dir() -> Path:
    """The sample dataset (``data/`` of the repository this package runs from, else ``./data``)."""
    repo = Path(__file__).resolve().parents[1]
    return repo / "data" if (repo / "data").is_dir() else Path("data")


def surface_cleaning_2d(n_demo: int = 200, n_keypoints: int = 20) -> dict[str, np.ndarray]:
    """A 2-D surface-cleaning example like the paper's Sec. "2-D surface cleaning": a periodic
    demonstration that approaches a flat surface, wipes along it and retreats, and a new curved,
    shifted and tilted surface.

    Returns ``demo`` (n_demo, 2), ``source`` and ``target`` (n_keypoints, 2) in drawing units.
    """
    s = np.linspace(-30.0, 30.0, n_keypoints)
    source = np.c_[s, np.full_like(s, -20.0)]
    a = np.deg2rad(12.0)
    bump = -20.0 + 9.0 * np.exp(-((s - 5.0) ** 2) / 120.0) + 3.0 * np.sin(s / 6.0)
    curved = np.c_[s, bump]
    rot = np.array([[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]])
    target = curved @ rot.T + [8.0, 6.0]
    t = np.linspace(0.0, 2 * np.pi, n_demo, endpoint=False)
    # approach from above, wipe back and forth just above the surface, lift off: a closed loop
    x = 25.0 * np.sin(t)
    y = -19.0 + 14.0 * (0.5 + 0.5 * np.cos(t)) ** 3
    demo = np.c_[x, y]
    return {"demo": demo, "source": source, "target": target}
