"""The DINOv2-compatible ViT (a torch ``nn.Module``) and reading official checkpoints into it.

Its parameter names are those of the official DINOv2 state dict (``cls_token``, ``pos_embed``,
``patch_embed.proj``, ``blocks.N.norm1``, ``blocks.N.attn.qkv``, ``blocks.N.ls1.gamma``, ...), so an
official checkpoint loads with strict key matching; the position embedding is interpolated with the
official model's own settings (see :mod:`ptcore.keypoints.dino_hub`). This module imports torch at its
top: :mod:`ptcore.keypoints.dino` loads it only when a model is built.
"""

from __future__ import annotations

import math
import re
from pathlib import Path

import torch
from torch import nn
from torch.nn import functional as F

from ptcore.keypoints.dino_hub import FACETS, WEIGHTS_HELP, dino_architecture, hub_interpolation, hub_variant

__all__ = ["DinoViT", "load_dino"]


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


class DinoViT(nn.Module):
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
        hub_offset, hub_antialias = hub_interpolation(num_register_tokens)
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
        return hub_variant(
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
            size = {"scale_factor": (float(h + self.interpolate_offset) / m, float(w + self.interpolate_offset) / m)}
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


def _read_state_dict(path: Path) -> dict:
    if not path.is_file():
        raise FileNotFoundError(f"--dino-weights: {path} does not exist. {WEIGHTS_HELP}")
    if path.suffix == ".safetensors":
        from safetensors.torch import load_file  # torch's optional safetensors reader

        sd = load_file(str(path))
    else:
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
