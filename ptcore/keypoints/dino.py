"""DINO feature correspondences: dense ViT patch features, best buddies, saliency, 3D lifting.

As the paper's last experiment (after Amir et al., "Deep ViT Features as Dense Visual
Descriptors"): patch features of the source and target colour images from a DINOv2 ViT;
mutual nearest neighbours by cosine similarity ("best buddies"); pairs kept where the
normalised CLS-attention saliency of the last layer exceeds ``threshold`` in both images; at most
``max_count`` of them, one per k-means cluster of the pair descriptors (the most salient of each
cluster); each 2D match lifted to 3D with the depth image and calibration, then to base.

The backbone is :class:`DinoViT`, a compact ViT whose parameter names are those of the official
DINOv2 state dict (``cls_token``, ``pos_embed``, ``patch_embed.proj``, ``blocks.N.norm1``,
``blocks.N.attn.qkv``, ``blocks.N.ls1.gamma``, ...), so an official checkpoint loads with strict key
matching. (timm would need torchvision, which does not work beside this machine's torch build.)
It computes what the official model computes at every input size: the position embedding is
interpolated with the official model's own settings (``interpolate_offset`` / ``interpolate_antialias``,
per hub variant), checked against stored outputs of the official code (tests/data, made by
scripts/dinov2_reference.py from a checkout of facebookresearch/dinov2).
Weights come from a local file only; nothing is downloaded at run time.
"""

from __future__ import annotations

import math
import re
import warnings
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.cluster.vq import kmeans2

from ptcore.keypoints._episode import camera_frames, context, episode_name
from ptcore.keypoints._geometry import backproject, check_calibration, check_transform, transform
from ptcore.types import Keypoints

__all__ = [
    "DinoConfig",
    "DinoViT",
    "ViTFeatures",
    "load_dino",
    "dino_architecture",
    "FACETS",
    "portable_random_weights",
    "portable_random_image",
    "best_buddies",
    "select_matches",
    "correspondences",
    "lift_pixels",
    "extract_dino",
    "WEIGHTS_HELP",
]

WEIGHTS_HELP = (
    "DINO needs ViT weights from a local file: give --dino-weights FILE (Python: "
    "DinoConfig(weights=FILE)), an official DINOv2 checkpoint (.pth or .safetensors), e.g. ViT-S/14 "
    "dinov2_vits14_pretrain.pth downloaded once by hand from "
    "https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth "
    "(see https://github.com/facebookresearch/dinov2); nothing is fetched at run time"
)

_MEAN = np.array([0.485, 0.456, 0.406])
_STD = np.array([0.229, 0.224, 0.225])


@dataclass
class DinoConfig:
    """Options of the DINO correspondences.

    weights:    path of a DINOv2 checkpoint (.pth / .safetensors); required unless ``model`` is given
    model:      a ready :class:`DinoViT` or any feature extractor with the :class:`ViTFeatures` call
                signature (tests use a small random ViT and a stub)
    load_size:  the shorter image side is resized to this many pixels (rounded to whole patches)
    stride:     patch stride in (resized) pixels; None = the patch size (no overlap); smaller = denser
    layer:      block whose output features are used (python index, -1 = last)
    facet:      ``"key"`` (Amir et al.'s default) | ``"query"`` | ``"value"`` | ``"token"`` (block ``layer``'s
                output before the final norm, Amir et al.'s token facet) | ``"normed_token"`` (that output
                through the final LayerNorm: DINOv2's ``x_norm_patchtokens`` for the last block)
    threshold:  minimum normalised saliency (0..1) in both images
    max_count:  at most this many correspondences
    depth_window: half-width (pixels) of the window whose median valid depth lifts a match
    frame:      camera frame index in each episode
    seed:       k-means seed (the selection is deterministic for a given seed)
    """

    weights: str | Path | None = None
    model: object | None = None
    load_size: int = 224
    stride: int | None = None
    layer: int = -1
    facet: str = "key"
    threshold: float = 0.2
    max_count: int = 7
    depth_window: int = 2
    frame: int = 0
    seed: int = 0


# ----------------------------------------------------------------------------- the ViT


def _torch():
    import torch

    return torch


def _build_modules():
    torch = _torch()
    nn = torch.nn
    F = nn.functional

    class LayerScale(nn.Module):
        def __init__(self, dim):
            super().__init__()
            self.gamma = nn.Parameter(torch.ones(dim))

        def forward(self, x):
            return x * self.gamma

    class Mlp(nn.Module):
        def __init__(self, dim, hidden):
            super().__init__()
            self.fc1 = nn.Linear(dim, hidden)
            self.act = nn.GELU()
            self.fc2 = nn.Linear(hidden, dim)

        def forward(self, x):
            return self.fc2(self.act(self.fc1(x)))

    class SwiGLU(nn.Module):
        """The feed-forward of ViT-g/14: ``w3(silu(x1) * x2)`` with ``x1, x2 = w12(x)`` split in halves."""

        def __init__(self, dim, hidden):
            super().__init__()
            self.w12 = nn.Linear(dim, 2 * hidden)
            self.w3 = nn.Linear(hidden, dim)

        def forward(self, x):
            x1, x2 = self.w12(x).chunk(2, dim=-1)
            return self.w3(F.silu(x1) * x2)

    class Attention(nn.Module):
        def __init__(self, dim, num_heads):
            super().__init__()
            self.num_heads = num_heads
            self.scale = (dim // num_heads) ** -0.5
            self.qkv = nn.Linear(dim, dim * 3, bias=True)
            self.proj = nn.Linear(dim, dim)

        def forward(self, x, keep: dict | None = None):
            """``keep``: a dict that receives query, key, value (B, heads, N, hd) and, when it has the key
            ``"attn"``, the attention probabilities (B, heads, N, N)."""
            B, N, C = x.shape
            qkv = self.qkv(x).reshape(B, N, 3, self.num_heads, C // self.num_heads).permute(2, 0, 3, 1, 4)
            q, k, v = qkv[0], qkv[1], qkv[2]  # (B, heads, N, hd)
            if keep is not None and "attn" in keep:
                attn = ((q * self.scale) @ k.transpose(-2, -1)).softmax(dim=-1)
                out = attn @ v
            else:  # the probabilities are not needed: the fused kernel (faster, no N x N matrix)
                attn = None
                out = F.scaled_dot_product_attention(q, k, v)
            if keep is not None:
                keep.update(query=q, key=k, value=v, attn=attn)
            return self.proj(out.transpose(1, 2).reshape(B, N, C))

    class Block(nn.Module):
        def __init__(self, dim, num_heads, hidden, ffn_layer="mlp"):
            super().__init__()
            self.norm1 = nn.LayerNorm(dim, eps=1e-6)
            self.attn = Attention(dim, num_heads)
            self.ls1 = LayerScale(dim)
            self.norm2 = nn.LayerNorm(dim, eps=1e-6)
            self.mlp = SwiGLU(dim, hidden) if ffn_layer == "swiglu" else Mlp(dim, hidden)
            self.ls2 = LayerScale(dim)

        def forward(self, x, keep=None):
            x = x + self.ls1(self.attn(self.norm1(x), keep))
            return x + self.ls2(self.mlp(self.norm2(x)))

    class PatchEmbed(nn.Module):
        def __init__(self, patch, dim):
            super().__init__()
            self.proj = nn.Conv2d(3, dim, kernel_size=patch, stride=patch)

    class _DinoViT(nn.Module):
        """DINOv2-compatible ViT: patch embedding, CLS token, learned position embedding (interpolated to
        any grid as the official model does), optional register tokens, pre-norm blocks with LayerScale,
        GELU MLP (ViT-S/B/L) or SwiGLU (ViT-g) feed-forward."""

        def __init__(
            self,
            patch_size=14,
            embed_dim=384,
            depth=12,
            num_heads=6,
            mlp_ratio=4.0,
            num_register_tokens=0,
            pos_grid=37,
            ffn_layer="mlp",
            hidden_features=None,
            interpolate_offset=None,
            interpolate_antialias=None,
        ):
            super().__init__()
            if ffn_layer not in ("mlp", "swiglu"):
                raise ValueError(f"ffn_layer must be 'mlp' or 'swiglu', got {ffn_layer!r}")
            self.patch_size = patch_size
            self.embed_dim = embed_dim
            self.num_heads = num_heads
            self.num_register_tokens = num_register_tokens
            self.ffn_layer = ffn_layer
            # the official hub models: offset 0.1 with scale factors (no registers), or the output size with
            # antialiasing (the *_reg models); see interpolation()
            hub_offset, hub_antialias = _HUB_INTERPOLATION[bool(num_register_tokens)]
            self.interpolate_offset = float(hub_offset if interpolate_offset is None else interpolate_offset)
            self.interpolate_antialias = bool(hub_antialias if interpolate_antialias is None else interpolate_antialias)
            self.cls_token = nn.Parameter(torch.zeros(1, 1, embed_dim))
            self.pos_embed = nn.Parameter(torch.zeros(1, 1 + pos_grid * pos_grid, embed_dim))
            self.mask_token = nn.Parameter(torch.zeros(1, embed_dim))
            if num_register_tokens:
                self.register_tokens = nn.Parameter(torch.zeros(1, num_register_tokens, embed_dim))
            self.patch_embed = PatchEmbed(patch_size, embed_dim)
            if hidden_features is None:
                hidden_features = int(embed_dim * mlp_ratio)
                if ffn_layer == "swiglu":  # the official SwiGLUFFNFused rounding: 2/3 of it, to a multiple of 8
                    hidden_features = (int(hidden_features * 2 / 3) + 7) // 8 * 8
            self.blocks = nn.ModuleList(
                [Block(embed_dim, num_heads, int(hidden_features), ffn_layer) for _ in range(depth)]
            )
            self.norm = nn.LayerNorm(embed_dim, eps=1e-6)

        @property
        def pos_grid(self) -> int:
            return int(round(math.sqrt(self.pos_embed.shape[1] - 1)))

        @property
        def variant(self) -> str | None:
            """The official hub model this architecture is (``"vits14"`` .. ``"vitg14"``, ``"_reg"`` with
            registers), or None for any other shape."""
            return _hub_variant(
                self.patch_size,
                self.embed_dim,
                len(self.blocks),
                self.ffn_layer,
                self.num_register_tokens,
                self.pos_grid,
            )

        def interpolation(self) -> dict:
            """How the position embedding is resized: ``offset`` > 0 passes ``scale_factor = (n + offset) / grid``
            to bicubic interpolation (DINOv2's ``interpolate_offset``; the hub models without registers use
            0.1), ``offset`` 0 passes the output size; ``antialias`` is DINOv2's ``interpolate_antialias``
            (True for the hub models with registers)."""
            return {"offset": self.interpolate_offset, "antialias": self.interpolate_antialias, "grid": self.pos_grid}

        def describe(self) -> str:
            name = self.variant or (
                f"ViT (patch {self.patch_size}, dim {self.embed_dim}, depth {len(self.blocks)}, "
                f"{self.num_register_tokens} registers, {self.ffn_layer})"
            )
            return (
                f"{name}; position embedding {self.pos_grid}x{self.pos_grid}, bicubic, offset "
                f"{self.interpolate_offset:g}, antialias {self.interpolate_antialias}"
            )

        def _pos(self, h, w):
            pos = self.pos_embed
            m = self.pos_grid
            if (h, w) == (m, m):
                return pos
            grid = pos[:, 1:].float().reshape(1, m, m, -1).permute(0, 3, 1, 2)
            if self.interpolate_offset:
                # DINOv2's historical offset: the scale factors (not the size) set both the output size
                # (floor(m * scale) = n) and the sampling positions, which differ from size=(h, w)
                size = {
                    "scale_factor": (float(h + self.interpolate_offset) / m, float(w + self.interpolate_offset) / m)
                }
            else:
                size = {"size": (h, w)}
            grid = F.interpolate(grid, mode="bicubic", antialias=self.interpolate_antialias, **size)
            if tuple(grid.shape[-2:]) != (h, w):
                raise ValueError(f"position embedding interpolated to {tuple(grid.shape[-2:])}, expected {(h, w)}")
            grid = grid.permute(0, 2, 3, 1).reshape(1, h * w, -1)
            return torch.cat([pos[:, :1].float(), grid], dim=1).to(pos.dtype)

        def forward_features(self, x, layer: int = -1, facet: str = "key", stride: int | None = None):
            """x (1, 3, H, W) normalised -> (features (h*w, C), saliency (h*w,), (h, w)).

            facet (see FACETS): "query" / "key" / "value" of block ``layer``'s attention (heads
            concatenated), "token" its output (before the final norm; DINOv2's ``x_prenorm`` for the last
            block), "normed_token" that output through the final LayerNorm (DINOv2's
            ``x_norm_patchtokens`` for the last block). saliency: CLS attention to each patch in the last
            block, mean over heads.
            """
            if facet not in FACETS:
                raise ValueError(f"facet must be one of {', '.join(FACETS)}, got {facet!r}")
            stride = stride or self.patch_size
            w_ = self.patch_embed.proj
            p = self.patch_size
            h, w = (x.shape[-2] - p) // stride + 1, (x.shape[-1] - p) // stride + 1
            # the patch convolution as im2col + matmul: the same numbers, ~10x faster than conv2d
            # with a 14x14 kernel on CPU
            cols = F.unfold(x, kernel_size=p, stride=stride)  # (B, 3 p p, h w)
            tok = cols.transpose(1, 2) @ w_.weight.reshape(w_.weight.shape[0], -1).T + w_.bias
            tok = torch.cat([self.cls_token.expand(tok.shape[0], -1, -1), tok], dim=1) + self._pos(h, w)
            if self.num_register_tokens:
                tok = torch.cat([tok[:, :1], self.register_tokens.expand(tok.shape[0], -1, -1), tok[:, 1:]], dim=1)
            first = 1 + self.num_register_tokens
            last = len(self.blocks) - 1
            layer = layer % len(self.blocks)
            feats = None
            for i, blk in enumerate(self.blocks):
                keep = None
                if i == last:
                    keep = {"attn": None}
                elif i == layer and facet in ("query", "key", "value"):
                    keep = {}
                tok = blk(tok, keep)
                if i == layer:
                    if facet == "token":
                        feats = tok[0, first:]
                    elif facet == "normed_token":
                        feats = self.norm(tok)[0, first:]
                    else:
                        f = keep[facet][0]  # (heads, N, hd)
                        feats = f.permute(1, 0, 2).reshape(f.shape[1], -1)[first:]
                if i == last:
                    saliency = keep["attn"][0, :, 0, first:].mean(dim=0)
            return feats, saliency, (int(h), int(w))

    return _DinoViT


# (offset, antialias) of the official hub constructors, by "has registers"
_HUB_INTERPOLATION = {False: (0.1, False), True: (0.0, True)}
# the official hub architectures (hubconf dinov2_vit*14[_reg]): (embed_dim, depth, ffn) -> name; patch 14,
# position grid 37 (img_size 518), heads = dim / 64, 4 registers in the *_reg models
_HUB_ARCH = {
    (384, 12, "mlp"): "vits14",
    (768, 12, "mlp"): "vitb14",
    (1024, 24, "mlp"): "vitl14",
    (1536, 40, "swiglu"): "vitg14",
}
FACETS = ("key", "query", "value", "token", "normed_token")


def _hub_variant(patch, dim, depth, ffn, registers, grid) -> str | None:
    name = _HUB_ARCH.get((int(dim), int(depth), ffn))
    if name is None or patch != 14 or grid != 37 or registers not in (0, 4):
        return None
    return name + ("_reg" if registers else "")


_CLASS = None


def DinoViT(**kwargs):
    """A DINOv2-style ViT (torch ``nn.Module``); defaults are ViT-S/14. See :func:`load_dino`.

    ``interpolate_offset`` / ``interpolate_antialias`` default to the official hub models' (offset 0.1 without
    registers; offset 0 with antialiasing with ``num_register_tokens``); ``ffn_layer="swiglu"`` is ViT-g's
    feed-forward (``hidden_features`` default: the official 2/3 rounding of ``embed_dim * mlp_ratio``).
    """
    global _CLASS
    if _CLASS is None:
        _CLASS = _build_modules()
    return _CLASS(**kwargs)


def _read_state_dict(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"--dino-weights: {path} does not exist. {WEIGHTS_HELP}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file

        sd = load_file(str(path))
    else:
        torch = _torch()
        try:
            sd = torch.load(str(path), map_location="cpu", weights_only=True)
        except Exception as exc:  # corrupt file or a pickle with code objects
            raise ValueError(
                f"--dino-weights: {path}: cannot read as a tensor state dict ({exc.__class__.__name__}: "
                f"{' '.join(str(exc).split())[:200]})"
            ) from None
    for wrapper in ("teacher", "model", "state_dict"):
        if isinstance(sd, dict) and wrapper in sd and isinstance(sd[wrapper], dict):
            sd = sd[wrapper]
    if not isinstance(sd, dict):
        raise ValueError(f"--dino-weights: {path}: not a state dict")
    out = {}
    for k, v in sd.items():
        k = re.sub(r"^(module\.|backbone\.)+", "", k)
        k = re.sub(r"^blocks\.\d+\.(\d+)\.", r"blocks.\1.", k)  # chunked blocks (blocks.<chunk>.<i>.)
        out[k] = v
    return out


def dino_architecture(state_dict: dict) -> dict:
    """The :class:`DinoViT` keyword arguments of a DINOv2 state dict, from its shapes only, and the official
    hub variant they are (``"variant"``: ``"vits14"``, ``"vitb14"``, ``"vitl14"``, ``"vitg14"``, with
    ``"_reg"`` for the models with registers; None for any other shape).

    Heads are ``dim // 64`` (all official models have 64-dimensional heads); the feed-forward is the GELU
    MLP (``mlp.fc1``) or, for ViT-g, SwiGLU (``mlp.w12``). Raises KeyError / ValueError on a state dict
    that is not a DINOv2 ViT.
    """
    sd = state_dict
    dim = int(sd["cls_token"].shape[-1])
    patch = int(sd["patch_embed.proj.weight"].shape[-1])
    depth = 1 + max(int(m.group(1)) for k in sd if (m := re.match(r"blocks\.(\d+)\.", k)))
    if "blocks.0.mlp.w12.weight" in sd:
        ffn, hidden = "swiglu", int(sd["blocks.0.mlp.w3.weight"].shape[1])
    else:
        ffn, hidden = "mlp", int(sd["blocks.0.mlp.fc1.weight"].shape[0])
    n = int(sd["pos_embed"].shape[1]) - 1
    grid = int(round(math.sqrt(n)))
    if grid * grid != n:
        raise ValueError(f"pos_embed has {n} patch positions, not a square grid")
    regs = int(sd["register_tokens"].shape[1]) if "register_tokens" in sd else 0
    arch = {
        "patch_size": patch,
        "embed_dim": dim,
        "depth": depth,
        "num_heads": max(1, dim // 64),
        "num_register_tokens": regs,
        "pos_grid": grid,
        "ffn_layer": ffn,
        "hidden_features": hidden,
    }
    return {**arch, "variant": _hub_variant(patch, dim, depth, ffn, regs, grid)}


def load_dino(weights: str | Path, interpolate_offset: float | None = None, interpolate_antialias: bool | None = None):
    """A :class:`DinoViT` built from a checkpoint's shapes (ViT-S/B/L/g, with or without registers), strict load.

    The position embedding is interpolated as the official hub model of that kind does (offset 0.1 with
    scale factors without registers; output size with antialiasing with registers) unless
    ``interpolate_offset`` / ``interpolate_antialias`` say otherwise (a model trained with other settings).
    ``model.variant`` names the recognised hub model, ``model.describe()`` says all of it.
    """
    path = Path(weights)
    sd = _read_state_dict(path)
    try:
        arch = dino_architecture(sd)
    except (KeyError, ValueError) as exc:
        raise ValueError(f"--dino-weights: {path}: not a DINOv2 ViT state dict (missing or bad {exc})") from None
    arch.pop("variant")
    model = DinoViT(**arch, interpolate_offset=interpolate_offset, interpolate_antialias=interpolate_antialias)
    try:
        model.load_state_dict(sd, strict=True)
    except RuntimeError as exc:
        raise ValueError(
            f"--dino-weights: {path}: keys do not match a DINOv2 ViT: {' '.join(str(exc).split())[:300]}"
        ) from None
    return model.eval()


# ----------------------------------------------------------------------------- portable test inputs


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
    torch = _torch()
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
    torch = _torch()
    u = _hash_uniform(f"image/{height}x{width}", 3 * height * width, seed).reshape(3, height, width)
    w = _hash_uniform(f"image/{height}x{width}/waves", 12, seed).reshape(3, 4)
    yy, xx = np.meshgrid(np.arange(height) / 64.0, np.arange(width) / 64.0, indexing="ij")
    smooth = np.stack([np.sin(2 * np.pi * (w[c, 0] * yy + w[c, 1] * xx) + 3 * w[c, 2]) for c in range(3)])
    x = 1.2 * smooth + 0.6 * u
    return torch.from_numpy(x[None].astype(np.float32))


class ViTFeatures:
    """``extractor(image) -> (features (n, C) float64 L2-normalised, saliency (n,) in [0, 1], uv (n, 2))``.

    uv: pixel coordinates (OpenCV convention) of each patch centre in the ORIGINAL image.
    """

    def __init__(self, model, load_size: int = 224, stride: int | None = None, layer: int = -1, facet: str = "key"):
        if facet not in FACETS:
            raise ValueError(f"facet must be one of {', '.join(FACETS)}, got {facet!r}")
        self.model, self.load_size, self.layer, self.facet = model, int(load_size), int(layer), facet
        self.patch = int(model.patch_size)
        self.stride = int(stride or self.patch)
        if not 1 <= self.stride <= self.patch:
            raise ValueError(f"stride must be in 1..{self.patch}, got {self.stride}")

    def __call__(self, image):
        import cv2

        torch = _torch()
        img = np.asarray(image)
        if img.ndim != 3 or img.shape[2] != 3:
            raise ValueError(f"colour image must be (H, W, 3), got shape {img.shape}")
        if int(img.max()) - int(img.min()) < 10:
            raise ValueError("colour image is blank")
        H, W = img.shape[:2]
        scale = self.load_size / min(H, W)
        nh = max(1, round((H * scale - self.patch) / self.stride))
        nw = max(1, round((W * scale - self.patch) / self.stride))
        Hr, Wr = nh * self.stride + self.patch, nw * self.stride + self.patch
        resized = cv2.resize(img, (Wr, Hr), interpolation=cv2.INTER_AREA if Hr < H else cv2.INTER_LINEAR)
        x = (resized.astype(np.float64) / 255.0 - _MEAN) / _STD
        x = torch.from_numpy(x.transpose(2, 0, 1)[None].astype(np.float32))
        with torch.inference_mode():
            feats, sal, (h, w) = self.model.forward_features(x, layer=self.layer, facet=self.facet, stride=self.stride)
        f = feats.double().numpy()
        f /= np.maximum(np.linalg.norm(f, axis=1, keepdims=True), 1e-12)
        s = sal.double().numpy()
        s = (s - s.min()) / max(s.max() - s.min(), 1e-12)
        r, c = np.divmod(np.arange(h * w), w)
        # patch centre in the resized image, then back through the resize (pixel-centre convention)
        ur = c * self.stride + self.patch / 2.0 - 0.5
        vr = r * self.stride + self.patch / 2.0 - 0.5
        uv = np.column_stack([(ur + 0.5) * W / Wr - 0.5, (vr + 0.5) * H / Hr - 0.5])
        return f, s, uv


# ----------------------------------------------------------------------------- matching


def best_buddies(fa: np.ndarray, fb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Mutual nearest neighbours by cosine similarity of L2-normalised features fa (Na, C), fb (Nb, C).

    Returns (ia, ib, similarity) of the pairs, ia increasing.
    """
    sim = fa @ fb.T
    ab = sim.argmax(axis=1)
    ba = sim.argmax(axis=0)
    ia = np.flatnonzero(ba[ab] == np.arange(len(fa)))
    ib = ab[ia]
    return ia, ib, sim[ia, ib]


def select_matches(fa, fb, sa, sb, threshold: float = 0.2, max_count: int = 7, seed: int = 0):
    """Best buddies with saliency above ``threshold`` in both images, at most ``max_count``.

    Above ``max_count``, the pair descriptors (source and target features concatenated) are
    clustered by k-means into ``max_count`` clusters and the most salient pair of each cluster is kept
    (Amir et al.'s selection: spread over distinct parts). Returns (ia, ib, info) ordered by
    decreasing saliency (mean of the two).
    """
    ia, ib, sim = best_buddies(fa, fb)
    n_bb = len(ia)
    keep = (sa[ia] > threshold) & (sb[ib] > threshold)
    ia, ib, sim = ia[keep], ib[keep], sim[keep]
    sal = 0.5 * (sa[ia] + sb[ib])
    if len(ia) > max_count:
        desc = np.hstack([fa[ia], fb[ib]])
        _, label = kmeans2(desc, int(max_count), minit="++", seed=int(seed))
        chosen = []
        for c in range(int(max_count)):
            members = np.flatnonzero(label == c)
            if len(members):
                chosen.append(members[np.argmax(sal[members])])
        chosen = np.array(sorted(chosen))
        ia, ib, sim, sal = ia[chosen], ib[chosen], sim[chosen], sal[chosen]
    order = np.lexsort((ia, -sal))
    info = {"best_buddies": int(n_bb), "salient": int(keep.sum()), "similarity": sim[order], "saliency": sal[order]}
    return ia[order], ib[order], info


def correspondences(image_a, image_b, extractor, threshold: float = 0.2, max_count: int = 7, seed: int = 0):
    """2D correspondences ``(uv_a (k, 2), uv_b (k, 2), info)`` between two colour images."""
    fa, sa, uva = extractor(image_a)
    fb, sb, uvb = extractor(image_b)
    if fa.shape[1] != fb.shape[1]:
        raise ValueError("feature sizes of the two images differ")
    ia, ib, info = select_matches(fa, fb, sa, sb, threshold, max_count, seed)
    info.update(patch_a=ia, patch_b=ib)
    return uva[ia], uvb[ib], info


def lift_pixels(uv, depth, K, distortion=None, T_base_camera=None, window: int = 2) -> np.ndarray:
    """Pixels (k, 2) -> 3D points (k, 3) (base if ``T_base_camera``), NaN rows where no valid depth.

    Depth at a pixel: the median of the valid (finite, > 0) readings in the (2 window + 1)^2 window
    around the nearest pixel.
    """
    K, distortion = check_calibration(K, distortion)
    depth = np.asarray(depth, dtype=np.float64)
    if depth.ndim != 2:
        raise ValueError(f"depth image must be (H, W), got shape {depth.shape}")
    uv = np.asarray(uv, dtype=np.float64).reshape(-1, 2)
    H, W = depth.shape
    z = np.full(len(uv), np.nan)
    for k, (u, v) in enumerate(uv):
        c, r = int(round(u)), int(round(v))
        patch = depth[max(r - window, 0) : r + window + 1, max(c - window, 0) : c + window + 1]
        ok = patch[np.isfinite(patch) & (patch > 0)]
        if ok.size:
            z[k] = np.median(ok)
    pts = backproject(uv, np.nan_to_num(z, nan=1.0), K, distortion)
    pts[np.isnan(z)] = np.nan
    if T_base_camera is not None:
        pts = transform(check_transform(T_base_camera), pts)
    return pts


def _check_config(config: DinoConfig) -> None:
    def integer(name, lo):
        v = getattr(config, name)
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < lo:
            raise ValueError(f"{name}: expected an integer >= {lo}, got {v!r}")

    integer("load_size", 1)
    integer("max_count", 1)
    integer("depth_window", 0)
    integer("layer", -(10**6))
    if config.stride is not None:
        integer("stride", 1)
    t = config.threshold
    if isinstance(t, bool) or not isinstance(t, (int, float, np.integer, np.floating)) or not np.isfinite(t):
        raise ValueError(f"threshold: expected a finite number (saliency, 0..1), got {t!r}")
    if config.facet not in FACETS:
        raise ValueError(f"facet: must be one of {', '.join(FACETS)}, got {config.facet!r}")


def _extractor(config: DinoConfig):
    model = config.model
    if model is None:
        if config.weights is None:
            raise ValueError(WEIGHTS_HELP)
        model = load_dino(config.weights)
    if hasattr(model, "forward_features"):
        return ViTFeatures(model, config.load_size, config.stride, config.layer, config.facet)
    return model  # already an extractor (image -> features, saliency, uv)


def extract_dino(source, target, config: DinoConfig | None = None) -> tuple[Keypoints, Keypoints]:
    """Paired DINO keypoints (ids 0..k-1, most salient first) of two episodes' colour + depth images, in base."""
    config = config or DinoConfig()
    _check_config(config)
    extractor = _extractor(config)
    need = ("color", "depth", "K", "T_base_camera")
    ((ia, cam_a),) = camera_frames(source, config.frame, need=need)
    ((ib, cam_b),) = camera_frames(target, config.frame, need=need)
    with context(source, "/camera/color", ia):
        fa, sa, uva = extractor(cam_a.color)
    with context(target, "/camera/color", ib):
        fb, sb, uvb = extractor(cam_b.color)
    pa, pb, info = select_matches(fa, fb, sa, sb, config.threshold, config.max_count, config.seed)
    if len(pa) == 0:
        raise ValueError(
            f"{episode_name(source)} / {episode_name(target)}: /camera/color: no DINO correspondence "
            f"above saliency {config.threshold} ({info['best_buddies']} best buddies in all)"
        )
    for ep, cam, i in ((source, cam_a, ia), (target, cam_b, ib)):
        d = np.asarray(cam.depth, dtype=np.float64)
        if not np.any(np.isfinite(d) & (d > 0)):
            with context(ep, "/camera/depth", i):
                raise ValueError("depth image has no valid reading (all zero or NaN)")
    with context(source, "/camera/depth", ia):
        xa = lift_pixels(uva[pa], cam_a.depth, cam_a.K, cam_a.distortion, cam_a.T_base_camera, config.depth_window)
    with context(target, "/camera/depth", ib):
        xb = lift_pixels(uvb[pb], cam_b.depth, cam_b.K, cam_b.distortion, cam_b.T_base_camera, config.depth_window)
    ok = np.all(np.isfinite(xa), axis=1) & np.all(np.isfinite(xb), axis=1)
    if not ok.all():
        warnings.warn(
            f"{episode_name(source)} / {episode_name(target)}: /camera/depth: {int((~ok).sum())} DINO "
            "match(es) without a depth reading dropped",
            stacklevel=2,
        )
    if not ok.any():
        raise ValueError(
            f"{episode_name(source)} / {episode_name(target)}: /camera/depth: no valid depth at any of "
            f"the {len(ok)} DINO matches"
        )
    ids = list(range(int(ok.sum())))
    common = {
        "similarity": info["similarity"][ok].tolist(),
        "saliency": info["saliency"][ok].tolist(),
        "best_buddies": info["best_buddies"],
    }
    vit = getattr(extractor, "model", None)
    if hasattr(vit, "describe"):  # which model, interpolation and facet made these keypoints
        common.update(model=vit.describe(), facet=config.facet, layer=config.layer)
    ka = Keypoints(
        ids=ids, points=xa[ok], source="dino", stamp=cam_a.stamp, extra={**common, "uv": uva[pa][ok].tolist()}
    )
    kb = Keypoints(
        ids=ids, points=xb[ok], source="dino", stamp=cam_b.stamp, extra={**common, "uv": uvb[pb][ok].tolist()}
    )
    return ka, kb
