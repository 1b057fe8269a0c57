"""DINO correspondences: the DINOv2-compatible ViT (strict state-dict loading, the official model's outputs at
non-native sizes, the recognised hub variant), best buddies, saliency threshold, max count, 3D lifting, checked
exactly on a small random ViT and on a feature stub."""

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from ptcore.episodes import CameraFrame, Episode
from ptcore.keypoints import extract_pair
from ptcore.keypoints.dino import (
    DinoConfig,
    DinoViT,
    ViTFeatures,
    _hash_uniform,
    best_buddies,
    correspondences,
    dino_architecture,
    extract_dino,
    lift_pixels,
    load_dino,
    portable_random_image,
    portable_random_weights,
    select_matches,
)

REFERENCE = Path(__file__).parent / "data" / "dinov2_reference.npz"

K = np.array([[500.0, 0.0, 159.5], [0.0, 500.0, 119.5], [0.0, 0.0, 1.0]])


def small_vit(seed=0, registers=0, zero_pos=False):
    torch.manual_seed(seed)
    m = DinoViT(patch_size=14, embed_dim=64, depth=3, num_heads=2, num_register_tokens=registers, pos_grid=6)
    with torch.no_grad():
        for name, p in m.named_parameters():
            p.copy_(torch.randn_like(p) * (0.02 if "pos_embed" in name else 0.2))
            if name.endswith("gamma"):
                p.fill_(0.5)
        if zero_pos:
            m.pos_embed.zero_()
    return m.eval()


def texture(seed=0, shape=(224, 280)):
    rng = np.random.default_rng(seed)
    small = rng.integers(0, 255, size=(shape[0] // 7, shape[1] // 7, 3), dtype=np.uint8)
    return np.kron(small, np.ones((7, 7, 1), np.uint8))


def test_official_dinov2_key_names():
    keys = set(small_vit(registers=4).state_dict())
    for k in (
        "cls_token",
        "pos_embed",
        "mask_token",
        "register_tokens",
        "patch_embed.proj.weight",
        "patch_embed.proj.bias",
        "blocks.0.norm1.weight",
        "blocks.0.attn.qkv.weight",
        "blocks.0.attn.qkv.bias",
        "blocks.0.attn.proj.weight",
        "blocks.0.ls1.gamma",
        "blocks.0.norm2.bias",
        "blocks.0.mlp.fc1.weight",
        "blocks.0.mlp.fc2.bias",
        "blocks.2.ls2.gamma",
        "norm.weight",
        "norm.bias",
    ):
        assert k in keys, k
    # ViT-S/14 defaults have the shapes of dinov2_vits14_pretrain.pth
    sd = DinoViT().state_dict()
    assert tuple(sd["pos_embed"].shape) == (1, 1370, 384) and tuple(sd["blocks.11.mlp.fc1.weight"].shape) == (1536, 384)
    assert sum(v.numel() for v in sd.values()) == 22_056_576


@pytest.mark.parametrize("suffix", [".pth", ".safetensors"])
@pytest.mark.parametrize("registers", [0, 4])
def test_checkpoint_roundtrip_strict(tmp_path, suffix, registers):
    m = small_vit(registers=registers)
    path = tmp_path / f"vit{suffix}"
    if suffix == ".pth":
        torch.save({"teacher": {f"backbone.{k}": v for k, v in m.state_dict().items()}}, path)  # a training checkpoint
    else:
        from safetensors.torch import save_file

        save_file({k: v.contiguous() for k, v in m.state_dict().items()}, str(path))
    loaded = load_dino(path)
    assert loaded.num_register_tokens == registers and len(loaded.blocks) == 3 and loaded.num_heads == 1
    img = texture()
    # heads are inferred as dim // 64; compare with the same head count
    ref = small_vit(registers=registers)
    ref_heads = [b.attn.num_heads for b in ref.blocks]
    for b in ref.blocks:
        b.attn.num_heads, b.attn.scale = 1, 64**-0.5
    fa, sa, uva = ViTFeatures(loaded)(img)
    fb, sb, uvb = ViTFeatures(ref)(img)
    np.testing.assert_allclose(fa, fb, atol=1e-5)
    np.testing.assert_allclose(sa, sb, atol=1e-5)
    assert ref_heads == [2, 2, 2]
    bad = dict(m.state_dict())
    bad["blocks.0.extra.weight"] = torch.zeros(1)
    torch.save(bad, tmp_path / "bad.pth")
    with pytest.raises(ValueError, match="keys do not match"):
        load_dino(tmp_path / "bad.pth")


def test_missing_weights_error_says_how_to_supply():
    with pytest.raises(ValueError, match=r"--dino-weights FILE.*dinov2_vits14_pretrain\.pth"):
        extract_dino(_episode(texture()), _episode(texture()), DinoConfig())
    with pytest.raises(FileNotFoundError, match="does not exist"):
        load_dino("/nonexistent/dinov2_vits14_pretrain.pth")


def test_patch_centres_and_position_interpolation():
    m = small_vit()
    img = texture(shape=(224, 280))
    f, s, uv = ViTFeatures(m, load_size=224)(img)  # no resize: 16 x 20 patches of 14 px
    assert f.shape == (320, 64) and s.min() == 0.0 and s.max() == 1.0
    np.testing.assert_allclose(np.linalg.norm(f, axis=1), 1.0)
    np.testing.assert_allclose(uv[0], [6.5, 6.5])
    np.testing.assert_allclose(uv[21], [14 + 6.5, 14 + 6.5])
    f2, _, uv2 = ViTFeatures(m, load_size=224, stride=7)(img)
    assert len(f2) == 31 * 39 and np.allclose(uv2[1] - uv2[0], [7, 0])
    with torch.no_grad():  # at the native grid the embedding is used as is
        assert m._pos(6, 6) is m.pos_embed
        assert tuple(m._pos(16, 20).shape) == (1, 321, 64)


def test_small_vit_matches_a_shifted_image_exactly():
    # zero position embeddings: the ViT is equivariant to a cyclic shift of whole patches, so best
    # buddies must be exactly the shifted patches, through the real code path
    m = small_vit(zero_pos=True)
    a = texture(seed=4)
    b = np.roll(a, 3 * 14, axis=1)
    ex = ViTFeatures(m, load_size=224)
    uva, uvb, info = correspondences(a, b, ex, threshold=-1.0, max_count=400)  # keep all
    assert info["best_buddies"] == 320 and len(uva) == 320
    np.testing.assert_allclose((uvb[:, 0] - uva[:, 0]) % 280, 42.0)
    np.testing.assert_allclose(uvb[:, 1], uva[:, 1])
    uva, uvb, info = correspondences(a, b, ex, threshold=0.2, max_count=7)
    assert len(uva) == 7 and np.all(info["saliency"] > 0.2) and np.all(np.diff(info["saliency"]) <= 0)
    np.testing.assert_allclose((uvb[:, 0] - uva[:, 0]) % 280, 42.0)


class Stub:
    """Known features: 10 objects seen in both images (a permutation), clutter, background."""

    def __init__(self, n=60, seed=0):
        rng = np.random.default_rng(seed)
        self.n = n
        self.uv_a = np.column_stack([np.arange(n) * 5.0 + 2.0, np.full(n, 50.0)])
        self.uv_b = np.column_stack([np.arange(n) * 5.0 + 3.0, np.full(n, 70.0)])
        codes = np.linalg.qr(rng.normal(size=(64, 64)))[0][:12]  # orthonormal object codes
        self.objects_a = np.array([3, 8, 12, 20, 25, 31, 40, 44, 50, 55])
        self.objects_b = np.array([41, 2, 17, 33, 9, 28, 52, 5, 46, 22])
        fa = rng.normal(size=(n, 64)) * 0.01 + codes[10]  # background: one code, no best buddy beyond one
        fb = rng.normal(size=(n, 64)) * 0.01 + codes[11]
        sal_obj = np.array([0.9, 0.85, 0.8, 0.75, 0.7, 0.65, 0.6, 0.55, 0.3, 0.15])  # last one below 0.2
        self.sa, self.sb = np.full(n, 0.05), np.full(n, 0.05)
        for k, (i, j) in enumerate(zip(self.objects_a, self.objects_b, strict=False)):
            fa[i] = codes[k] + 0.001 * rng.normal(size=64)
            fb[j] = codes[k] + 0.001 * rng.normal(size=64)
            self.sa[i], self.sb[j] = sal_obj[k], sal_obj[k] + 0.05
        self.fa = fa / np.linalg.norm(fa, axis=1, keepdims=True)
        self.fb = fb / np.linalg.norm(fb, axis=1, keepdims=True)
        self.sa[0], self.sb[0] = 1.0, 1.0  # min-max normalised saliency
        self.sa[1], self.sb[1] = 0.0, 0.0

    def __call__(self, image):
        return (self.fa, self.sa, self.uv_a) if image[0, 0, 0] == 0 else (self.fb, self.sb, self.uv_b)


def test_stub_best_buddies_threshold_and_count():
    st = Stub()
    ia, ib, sim = best_buddies(st.fa, st.fb)
    pairs = set(zip(ia.tolist(), ib.tolist(), strict=False))
    assert set(zip(st.objects_a.tolist(), st.objects_b.tolist(), strict=False)) <= pairs
    ia, ib, info = select_matches(st.fa, st.fb, st.sa, st.sb, threshold=0.2, max_count=20)
    np.testing.assert_array_equal(ia, st.objects_a[:9])  # the 0.15-saliency object is cut, order by saliency
    np.testing.assert_array_equal(ib, st.objects_b[:9])
    ia, ib, info = select_matches(st.fa, st.fb, st.sa, st.sb, threshold=0.2, max_count=7)
    assert len(ia) == 7 and set(zip(ia.tolist(), ib.tolist(), strict=False)) <= set(
        zip(st.objects_a.tolist(), st.objects_b.tolist(), strict=False)
    )
    ia2, ib2, _ = select_matches(st.fa, st.fb, st.sa, st.sb, threshold=0.2, max_count=7)
    np.testing.assert_array_equal(ia, ia2)  # deterministic


def _episode(color, depth=None, T=None, path="ep.mcap"):
    depth = np.full(color.shape[:2], 0.8, np.float32) if depth is None else depth
    cam = CameraFrame(
        stamp=1.0, color=color, depth=depth, K=K, distortion=None, T_base_camera=np.eye(4) if T is None else T
    )
    return Episode(path=Path(path), role="scene", task="food", cameras=[cam])


def test_stub_lifting_exact():
    st = Stub()
    img_a = np.zeros((240, 320, 3), np.uint8)
    img_a[5:, 5:] = 200
    img_b = np.full((240, 320, 3), 200, np.uint8)
    img_b[5:, 5:] = 0
    # a tilted plane in front of camera A; camera B moved in base
    v, u = np.mgrid[0:240, 0:320]
    depth_a = (0.8 + 0.001 * u + 0.0005 * v).astype(np.float64)
    T_b = np.eye(4)
    T_b[:3, 3] = [0.1, -0.2, 0.3]
    src = _episode(img_a, depth_a.astype(np.float32), path="a.mcap")
    tgt = _episode(img_b, np.full((240, 320), 1.2, np.float32), T_b, path="b.mcap")
    a, b = extract_pair(src, tgt, "dino", DinoConfig(model=st, max_count=20, depth_window=0))
    assert a.ids == b.ids == list(range(9)) and a.source == b.source == "dino"
    uv_a, uv_b = st.uv_a[st.objects_a[:9]], st.uv_b[st.objects_b[:9]]
    za = 0.8 + 0.001 * uv_a[:, 0] + 0.0005 * uv_a[:, 1]
    exp_a = np.column_stack([(uv_a[:, 0] - 159.5) / 500 * za, (uv_a[:, 1] - 119.5) / 500 * za, za])
    exp_b = np.column_stack([(uv_b[:, 0] - 159.5) / 500 * 1.2, (uv_b[:, 1] - 119.5) / 500 * 1.2, np.full(9, 1.2)]) + [
        0.1,
        -0.2,
        0.3,
    ]
    np.testing.assert_allclose(a.points, exp_a, atol=1e-6)
    np.testing.assert_allclose(b.points, exp_b, atol=1e-6)
    np.testing.assert_allclose(a.extra["uv"], uv_a)


def test_lift_pixels_window_median_and_missing_depth():
    depth = np.zeros((20, 20))
    depth[10, 10] = 1.0
    depth[10, 11] = 3.0
    depth[9, 10] = 2.0
    p = lift_pixels([[10.2, 9.8], [2, 2]], depth, K, window=1)
    np.testing.assert_allclose(p[0, 2], 2.0)  # median of 1, 2, 3
    assert np.all(np.isnan(p[1]))


def test_bad_inputs():
    st = Stub()
    img = np.zeros((240, 320, 3), np.uint8)
    img[5:, 5:] = 200
    other = 200 - img
    with pytest.raises(ValueError, match=r"^b\.mcap: /camera/depth\[0\]: depth image has no valid reading"):
        extract_dino(
            _episode(img, path="a.mcap"),
            _episode(other, np.zeros((240, 320), np.float32), path="b.mcap"),
            DinoConfig(model=st),
        )
    m = small_vit()
    with pytest.raises(ValueError, match=r"^black\.mcap: /camera/color\[0\]: colour image is blank"):
        extract_dino(
            _episode(np.zeros((240, 320, 3), np.uint8), path="black.mcap"), _episode(texture()), DinoConfig(model=m)
        )
    ep = _episode(img, path="nodepth.mcap")
    ep.cameras[0].depth = None
    with pytest.raises(ValueError, match=r"^nodepth\.mcap: /camera/depth\[0\]: camera frame has no depth"):
        extract_dino(ep, _episode(other), DinoConfig(model=st))


# ----------------------------------------------------------------------------- the official DINOv2


def _relative(a, b):
    a, b = np.asarray(a, np.float64), np.asarray(b, np.float64)
    return float(np.linalg.norm(a - b) / np.linalg.norm(b))


def test_portable_random_numbers_are_pinned():
    # the stored reference outputs were made from these weights and inputs: a change here is a change there
    np.testing.assert_array_equal(
        _hash_uniform("pos_embed", 3, 0), [0.750507256492775, -0.809141634420476, -0.7125445796262708]
    )
    np.testing.assert_array_equal(_hash_uniform("x", 2, 7), [-0.19594218873213487, 0.2998549593878377])


@pytest.mark.parametrize("name", ["mlp", "registers", "swiglu"])
def test_outputs_match_the_official_dinov2_at_non_native_sizes(tmp_path, name):
    """Stored outputs of the official code (scripts/dinov2_reference.py write; float64): an official-architecture
    model with 2 blocks, dim 128, 2 heads, an 8 x 8 position grid, portable random weights, at 6 x 9 and 10 x 11
    patches. Ours runs in float32 through load_dino: 1e-5 relative is ~100 float32 roundings, far below the
    1e-3..1e-1 of a different interpolation (asserted too, so that the test can fail)."""
    ref = np.load(REFERENCE, allow_pickle=False)
    cfg = json.loads(str(ref["config"]))
    common, kw = cfg["common"], cfg["models"][name]
    arch = dict(
        patch_size=common["patch_size"],
        embed_dim=common["embed_dim"],
        depth=common["depth"],
        num_heads=common["num_heads"],
        num_register_tokens=kw["num_register_tokens"],
        pos_grid=common["img_size"] // common["patch_size"],
        ffn_layer="swiglu" if kw["ffn_layer"] == "swiglufused" else "mlp",
    )
    path = tmp_path / f"{name}.pth"
    torch.save(portable_random_weights(DinoViT(**arch).state_dict(), cfg["seed"]), path)
    model = load_dino(path)
    assert dino_architecture(torch.load(path, weights_only=True))["variant"] is None and model.variant is None
    assert (model.interpolate_offset, model.interpolate_antialias) == (
        kw["interpolate_offset"],
        kw["interpolate_antialias"],
    )
    sizes = [tuple(s) for s in cfg["sizes"]]
    assert all(s != (common["img_size"],) * 2 for s in sizes)

    def differences():
        out = []
        for h, w in sizes:
            x = portable_random_image(h, w, cfg["seed"])
            with torch.inference_mode():
                key, sal, hw = model.forward_features(x, facet="key")
                normed, _, _ = model.forward_features(x, facet="normed_token")
            assert hw == (h // 14, w // 14)
            out += [
                _relative(key, ref[f"{name}/{h}x{w}/key"]),
                _relative(sal, ref[f"{name}/{h}x{w}/saliency"]),
                _relative(normed, ref[f"{name}/{h}x{w}/normed_token"]),
            ]
        return np.array(out)

    assert differences().max() < 1e-5
    for offset, antialias in ((0.0, False), (0.1, True), (0.0, not kw["interpolate_antialias"])):
        if (offset, antialias) == (kw["interpolate_offset"], kw["interpolate_antialias"]):
            continue
        model.interpolate_offset, model.interpolate_antialias = offset, antialias
        d = differences()
        assert d[0::3].min() > 1e-3, (offset, antialias, d)  # the key facet at both sizes


HUB_SHAPES = {
    "vits14": {},
    "vitb14": {"embed_dim": 768, "num_heads": 12},
    "vitl14": {"embed_dim": 1024, "depth": 24, "num_heads": 16},
    "vitg14": {"embed_dim": 1536, "depth": 40, "num_heads": 24, "ffn_layer": "swiglu"},
}


@pytest.mark.parametrize("registers", [0, 4])
@pytest.mark.parametrize("variant", list(HUB_SHAPES))
def test_hub_variant_recognised_from_the_shapes(variant, registers):
    with torch.device("meta"):  # shapes only, no memory (ViT-g has 1.1 B parameters)
        m = DinoViT(**HUB_SHAPES[variant], num_register_tokens=registers)
    sd = m.state_dict()
    arch = dino_architecture(sd)
    name = variant + ("_reg" if registers else "")
    assert arch["variant"] == m.variant == name
    assert arch["num_heads"] == HUB_SHAPES[variant].get("num_heads", 6)
    if variant == "vitg14":  # the official SwiGLUFFNFused: 2/3 of 4 x 1536, to a multiple of 8
        assert tuple(sd["blocks.39.mlp.w12.weight"].shape) == (8192, 1536) and arch["hidden_features"] == 4096
    assert m.interpolation() == (
        {"offset": 0.0, "antialias": True, "grid": 37} if registers else {"offset": 0.1, "antialias": False, "grid": 37}
    )
    assert m.describe().startswith(name + ";")
    with torch.device("meta"):
        assert DinoViT(**{**HUB_SHAPES[variant], "depth": 2}).variant is None


def test_interpolation_override_and_facets(tmp_path):
    m = small_vit(registers=4)
    torch.save(m.state_dict(), tmp_path / "reg.pth")
    loaded = load_dino(tmp_path / "reg.pth", interpolate_offset=0.1, interpolate_antialias=False)
    assert loaded.interpolation() == {"offset": 0.1, "antialias": False, "grid": 6}
    x = portable_random_image(56, 70)
    with torch.inference_mode():
        tok, sal, _ = m.forward_features(x, facet="token")
        normed, sal2, _ = m.forward_features(x, facet="normed_token")
        mid, _, _ = m.forward_features(x, layer=1, facet="normed_token")
        mid_tok, _, _ = m.forward_features(x, layer=1, facet="token")
        torch.testing.assert_close(normed, m.norm(tok))  # normed_token: the final LayerNorm of the token facet
        torch.testing.assert_close(mid, m.norm(mid_tok))
    torch.testing.assert_close(sal, sal2)
    assert not torch.allclose(mid_tok, tok)
    f, s, uv = ViTFeatures(m, facet="normed_token")(texture())
    assert f.shape == (320, 64)
    a, b = extract_dino(
        _episode(texture(seed=4)),
        _episode(np.roll(texture(seed=4), 28, axis=1)),
        DinoConfig(model=m, facet="normed_token"),
    )
    assert a.extra["model"] == m.describe() and a.extra["facet"] == "normed_token" and len(a.ids) >= 1
    with pytest.raises(ValueError, match="facet must be one of key, query, value, token, normed_token"):
        ViTFeatures(m, facet="x_norm")


def test_bench_dino_accuracy_on_the_sample_pairs(tmp_path):
    """``pt bench keypoints --accuracy --dino-weights F``: the DINO rows of the sample pairs (a small random ViT
    through a weights file: the numbers say nothing about DINOv2, the path and the bookkeeping are checked)."""
    from ptcore.bench.keypoints import dino_accuracy

    data = Path(__file__).resolve().parents[1] / "data"
    if not (data / "reshelving" / "demonstration.mcap").is_file():
        pytest.skip("sample dataset data/ not generated")
    torch.save(small_vit(seed=1).state_dict(), tmp_path / "vit.pth")
    rows = dino_accuracy(data, load_dino(tmp_path / "vit.pth"), tasks=("reshelving",))
    assert [Path(r["episode"]).name for r in rows] == [f"scene_{k}.mcap" for k in range(5)]
    for r in rows:
        assert 1 <= r["matches"] <= 7 <= r["best_buddies"] and r["tags"] == 2
        if r["matches"] >= 3:
            e = r["affine_tag_mm"]
            assert np.isfinite(e["median"]) and e["median"] <= e["max"]


def test_bench_dino_without_weights_names_the_file_to_download():
    import argparse

    from ptcore.bench import keypoints as bench

    p = argparse.ArgumentParser()
    bench.add_arguments(p)
    with pytest.raises(ValueError, match=r"^--dino: .*dinov2_vits14_pretrain\.pth downloaded once by hand"):
        bench.run(p.parse_args(["--accuracy", "--dino"]))
    with pytest.raises(FileNotFoundError, match=r"dinov2_vits14_pretrain\.pth does not exist"):
        bench.run(p.parse_args(["--accuracy", "--dino-weights", "/nonexistent/dinov2_vits14_pretrain.pth"]))
