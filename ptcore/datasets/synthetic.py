"""A synthetic RecordedEpisode with known contents (random images, ramps in state and action), for tests
of the writers and of anything that reads their datasets."""

from __future__ import annotations

import numpy as np

from ptcore.datasets.episode import ACTION_KEYS, LOW_DIM_KEYS, RecordedEpisode


def synthetic_episode(
    index: int,
    seed: int | None = None,
    length: int = 12,
    fps: float = 20.0,
    cameras: tuple[str, ...] = ("scene", "hand"),
    size: tuple[int, int] = (32, 48),
    success: bool = True,
    task: str = "synthetic",
    depth: bool = True,
) -> RecordedEpisode:
    """Episode ``index``: state column c of frame t is ``index + 0.01 t + 0.001 c`` (the same ramp plus
    0.5 in the action; quaternion keys normalised), images of ``size`` (H, W) from ``seed`` (default
    ``index``): a random coarse pattern, smoothly upsampled, drifting one pixel a frame, plus +-4 levels of
    noise (so that a lossy video codec keeps them within a few levels, while two seeds differ by tens of levels)."""
    seed = index if seed is None else seed
    rng = np.random.default_rng(seed)
    t = np.arange(length)

    def ramp(width: int, offset: float) -> np.ndarray:
        return (index + offset + 0.01 * t[:, None] + 0.001 * np.arange(width)[None, :]).astype(np.float32)

    low_dim, col = {}, 0
    for key, k in LOW_DIM_KEYS.items():
        low_dim[key] = ramp(k, 0.0) + np.float32(0.001 * col)
        col += k
    actions, col = {}, 0
    for key, k in ACTION_KEYS.items():
        actions[key] = ramp(k, 0.5) + np.float32(0.001 * col)
        col += k
    for group in (low_dim, actions):
        for key in group:
            if key.endswith("quat"):  # the ramp, normalised: quaternions are unit (x, y, z, w)
                group[key] = (group[key] / np.linalg.norm(group[key], axis=1, keepdims=True)).astype(np.float32)
    h, w = size
    images = {cam: _smooth_images(rng, length, h, w) for cam in cameras}
    depths = {cam: rng.uniform(0.3, 2.0, (length, h, w)).astype(np.float32) for cam in cameras} if depth else {}
    return RecordedEpisode(
        task=task,
        index=int(index),
        seed=int(seed),
        source="demonstration.mcap",
        success=bool(success),
        failure_reason=None if success else "object_dropped",
        fps=float(fps),
        timestamps=t / float(fps),
        images=images,
        depth=depths,
        low_dim=low_dim,
        actions=actions,
        states=np.stack([np.linspace(0, 1, 16) + 0.01 * i for i in t]).astype(np.float64),
        metrics={"position_error": 0.001 * index, "success": float(success)},
        label_std=np.full(length, 0.002, np.float32),
        env_args={"env_name": "PandaSynthetic", "type": 1, "env_kwargs": {"control_freq": fps}},
    )


def _smooth_images(rng: np.random.Generator, length: int, h: int, w: int) -> np.ndarray:
    coarse = rng.uniform(0, 255, (5, 5, 3))
    yy = np.linspace(0, 4, h + length)[:, None]
    xx = np.linspace(0, 4, w)[None, :]
    y0, x0 = np.minimum(yy.astype(int), 3), np.minimum(xx.astype(int), 3)
    fy, fx = (yy - y0)[..., None], (xx - x0)[..., None]
    big = (
        coarse[y0, x0] * (1 - fy) * (1 - fx)
        + coarse[y0 + 1, x0] * fy * (1 - fx)
        + coarse[y0, x0 + 1] * (1 - fy) * fx
        + coarse[y0 + 1, x0 + 1] * fy * fx
    )
    frames = np.stack([big[t : t + h] for t in range(length)])
    frames = frames + rng.uniform(-4, 4, frames.shape)
    return np.clip(np.round(frames), 0, 255).astype(np.uint8)
