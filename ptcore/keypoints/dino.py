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

Here: the options, the features of an image, the matching and the lifting. The ViT and its checkpoints
are :mod:`ptcore.keypoints.dino_vit` (torch, loaded on first use), the official architectures
:mod:`ptcore.keypoints.dino_hub`, the machine-independent test inputs :mod:`ptcore.keypoints.dino_portable`.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.cluster.vq import kmeans2

from ptcore.keypoints._episode import camera_frames, context, episode_name
from ptcore.keypoints._geometry import backproject, check_calibration, check_transform, transform
from ptcore.keypoints.dino_hub import FACETS, WEIGHTS_HELP, dino_architecture
from ptcore.keypoints.dino_portable import _hash_uniform as _hash_uniform  # re-exported: the tests check it
from ptcore.keypoints.dino_portable import portable_random_image, portable_random_weights
from ptcore.types import Keypoints

__all__ = [
    "DinoConfig",
    "DinoViT",  # noqa: F822 (module __getattr__: torch on first use)
    "ViTFeatures",
    "load_dino",  # noqa: F822 (module __getattr__)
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


# the ViT itself needs torch: built and loaded by ptcore.keypoints.dino_vit, imported on first use
_VIT_NAMES = ("DinoViT", "load_dino")


def __getattr__(name: str):
    if name in _VIT_NAMES:
        from ptcore.keypoints import dino_vit  # heavy: imports torch at its top

        return getattr(dino_vit, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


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
        import cv2  # heavy (OpenCV, torch): loaded when an image is featurised
        import torch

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
        from ptcore.keypoints.dino_vit import load_dino  # heavy: imports torch at its top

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
