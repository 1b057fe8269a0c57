"""Small synthetic episodes for the pipeline and flow tests (given keypoints: no extractor needed)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ptcore.episodes import Episode, write_episode
from ptcore.types import Keypoints


def cube_keypoints(center=(0.5, 0.0, 0.1), side=0.2) -> np.ndarray:
    c = np.asarray(center, float)
    signs = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)
    return c + 0.5 * side * signs


def demo_episode(task: str = "synthetic", m: int = 60) -> Episode:
    t = np.linspace(0.0, 3.0, m)
    s = t / t[-1]
    pos = np.column_stack([0.4 + 0.2 * s, 0.1 * np.sin(2 * np.pi * s), 0.15 - 0.1 * s])
    yaw = 0.5 * s
    quat = np.column_stack([np.zeros(m), np.zeros(m), np.sin(yaw / 2), np.cos(yaw / 2)])
    K = np.tile(np.diag([600.0, 400.0, 300.0]), (m, 1, 1))
    D = np.tile(np.diag([40.0, 35.0, 30.0]), (m, 1, 1))
    kp = Keypoints(ids=[f"k{i}" for i in range(8)], points=cube_keypoints(), source="given", stamp=0.0)
    return Episode(
        role="demonstration",
        task=task,
        metadata={"note": "synthetic"},
        stamps=t,
        positions=pos,
        orientations=quat,
        stiffness=K,
        damping=D,
        gripper=np.full(m, 0.04),
        keypoints=[kp],
    )


def scene_episode(k: int, task: str = "synthetic", scale: float = 0.03) -> Episode:
    rng = np.random.default_rng(100 + k)
    pts = cube_keypoints(center=(0.5 + 0.02 * k, 0.01 * k, 0.1)) + rng.normal(0.0, scale, (8, 3))
    kp = Keypoints(ids=[f"k{i}" for i in range(8)], points=pts, source="given", stamp=0.0)
    return Episode(role="scene", task=task, metadata={"variant": k}, keypoints=[kp])


def write_dataset(root: Path, n_scenes: int = 2, task: str = "synthetic") -> tuple[Path, list[Path]]:
    """``root/<task>/demonstration.mcap`` and ``scene_<k>.mcap``; returns (demo, scenes)."""
    folder = Path(root) / task
    demo = write_episode(folder / "demonstration.mcap", demo_episode(task), overwrite=True)
    scenes = [
        write_episode(folder / f"scene_{k}.mcap", scene_episode(k, task), overwrite=True) for k in range(n_scenes)
    ]
    return demo, scenes
