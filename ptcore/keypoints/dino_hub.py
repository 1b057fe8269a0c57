"""The official DINOv2 architectures (facebookresearch/dinov2 hubconf ``dinov2_vit*14[_reg]``): the feature
facets a ViT offers, the hub variants recognised from a checkpoint's shapes and how each interpolates its
position embedding. No torch here: a state dict's shapes are read through ``.shape``.
"""

from __future__ import annotations

import math
import re

__all__ = ["FACETS", "WEIGHTS_HELP", "dino_architecture", "hub_variant", "hub_interpolation"]

WEIGHTS_HELP = (
    "DINO needs ViT weights from a local file: give --dino-weights FILE (Python: "
    "DinoConfig(weights=FILE)), an official DINOv2 checkpoint (.pth or .safetensors), e.g. ViT-S/14 "
    "dinov2_vits14_pretrain.pth downloaded once by hand from "
    "https://dl.fbaipublicfiles.com/dinov2/dinov2_vits14/dinov2_vits14_pretrain.pth "
    "(see https://github.com/facebookresearch/dinov2); nothing is fetched at run time"
)

FACETS = ("key", "query", "value", "token", "normed_token")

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


def hub_variant(patch, dim, depth, ffn, registers, grid) -> str | None:
    name = _HUB_ARCH.get((int(dim), int(depth), ffn))
    if name is None or patch != 14 or grid != 37 or registers not in (0, 4):
        return None
    return name + ("_reg" if registers else "")


def hub_interpolation(registers: int) -> tuple[float, bool]:
    """(offset, antialias) of the official hub model with (``registers`` > 0) or without registers."""
    return _HUB_INTERPOLATION[bool(registers)]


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
    return {**arch, "variant": hub_variant(patch, dim, depth, ffn, regs, grid)}
