"""Portable test inputs for the DINO ViT: random weights and images that are the same on every machine and
numpy version, so that outputs of the official code can be stored and compared without storing weights
(tests/test_keypoints_dino.py, scripts/dinov2_reference.py).
"""

from __future__ import annotations

import math
import re
import zlib

import numpy as np

__all__ = ["portable_random_weights", "portable_random_image"]


def _hash_uniform(name: str, n: int, seed: int) -> np.ndarray:
    """n numbers uniform in [-1, 1), the same on every machine and numpy version: SplitMix64 of the index,
    keyed by the CRC-32 of ``name`` and ``seed`` (integer arithmetic only; numpy's generators make no such
    promise across versions)."""
    key = np.uint64((zlib.crc32(name.encode()) << 32) | (int(seed) & 0xFFFFFFFF))
    with np.errstate(over="ignore"):
        z = key + (np.arange(1, n + 1, dtype=np.uint64) * np.uint64(0x9E3779B97F4A7C15))
        z = (z ^ (z >> np.uint64(30))) * np.uint64(0xBF58476D1CE4E5B9)
        z = (z ^ (z >> np.uint64(27))) * np.uint64(0x94D049BB133111EB)
        z = z ^ (z >> np.uint64(31))
    return (z >> np.uint64(11)).astype(np.float64) * (2.0 / 2**53) - 1.0


def portable_random_weights(state_dict: dict, seed: int = 0) -> dict:
    """Random float32 weights (torch tensors) with the keys and shapes of a DINOv2 state dict, reproducible on
    any machine (see ``_hash_uniform``): for reference checks against the official code, whose stored
    outputs can then be compared without storing the weights.

    Linear/conv weights with std 1/sqrt(fan_in), small biases, LayerNorm weights 1 +- 0.2, LayerScale
    0.1..0.4, tokens +-0.5, and a position embedding that is smooth (a few plane waves per channel, as
    trained embeddings are) plus a rough part, so that every detail of its interpolation shows.
    """
    import torch  # heavy: only these two build tensors

    out = {}
    for name, ref in state_dict.items():
        shape = tuple(ref.shape)
        n = int(np.prod(shape))
        u = _hash_uniform(name, n, seed)
        if name == "pos_embed":
            m = int(round(math.sqrt(shape[1] - 1)))
            c = shape[2]
            f = _hash_uniform(name + "/waves", 9 * c, seed).reshape(3, 3, c)  # 3 waves: fy, fx, phase
            yy, xx = np.meshgrid(np.arange(m) / m, np.arange(m) / m, indexing="ij")
            grid = (
                sum(
                    np.sin(
                        2 * np.pi * (2.5 * f[k, 0] * yy[..., None] + 2.5 * f[k, 1] * xx[..., None]) + np.pi * f[k, 2]
                    )
                    for k in range(3)
                )
                / 3
            )
            rough = 0.2 * u.reshape(shape)[0, 1:].reshape(m, m, c)
            a = np.concatenate([0.5 * u.reshape(shape)[0, :1], (grid + rough).reshape(m * m, c)])[None]
        elif name in ("cls_token", "register_tokens", "mask_token"):
            a = 0.5 * u
        elif name.endswith(".gamma"):
            a = 0.25 + 0.15 * u
        elif re.search(r"(^|\.)norm\d?\.weight$", name):
            a = 1.0 + 0.2 * u
        elif name.endswith(".bias"):
            a = 0.05 * u
        else:
            fan_in = int(np.prod(shape[1:]))
            a = u * math.sqrt(3.0 / fan_in)
        out[name] = torch.from_numpy(np.asarray(a, dtype=np.float32).reshape(shape))
    return out


def portable_random_image(height: int, width: int, seed: int = 0):
    """A normalised input (1, 3, height, width) float32 torch tensor, reproducible on any machine: smooth
    shapes plus texture, about the range of an ImageNet-normalised photo."""
    import torch  # heavy: only these two build tensors

    u = _hash_uniform(f"image/{height}x{width}", 3 * height * width, seed).reshape(3, height, width)
    w = _hash_uniform(f"image/{height}x{width}/waves", 12, seed).reshape(3, 4)
    yy, xx = np.meshgrid(np.arange(height) / 64.0, np.arange(width) / 64.0, indexing="ij")
    smooth = np.stack([np.sin(2 * np.pi * (w[c, 0] * yy + w[c, 1] * xx) + 3 * w[c, 2]) for c in range(3)])
    x = 1.2 * smooth + 0.6 * u
    return torch.from_numpy(x[None].astype(np.float32))
