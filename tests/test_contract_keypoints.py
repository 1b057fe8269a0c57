"""One contract over every keypoint extractor (``ptcore.keypoints.METHODS``) and every matcher
(``ptcore.keypoints.match.METHODS``).

Generic cases (an empty episode, an unknown option, a config of the wrong type) run over the
registry as it is, so a new extractor gets them without a line here. Cases that need a valid
observation come from a recipe per extractor; a registered extractor without a recipe fails
:func:`test_every_extractor_has_a_recipe` until one is added.

Valid input -> ``Keypoints`` with finite (N, 3) points, unique ids, paired in order; bad input ->
a one-line ValueError that starts with the episode (``<file>: <topic>[index]: ...``) or the option
(``<option>: ...``) it is about.
"""

from __future__ import annotations

import copy
import functools
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial.transform import Rotation

from ptcore.episodes import CameraFrame, Episode, PointCloud
from ptcore.keypoints import METHODS, AprilTagConfig, DinoConfig, GridConfig, extract, extract_pair, match
from ptcore.keypoints._synthetic import default_K, pose_matrix, render_tags
from ptcore.keypoints.dino import DinoViT
from ptcore.keypoints.match import METHODS as MATCHERS
from ptcore.types import Keypoints


def assert_one_line(exc: pytest.ExceptionInfo, starts: str) -> None:
    msg = str(exc.value)
    assert isinstance(exc.value, ValueError), type(exc.value)
    assert "\n" not in msg, msg
    assert msg.startswith(starts), msg


def assert_valid_pair(a, b, method: str) -> None:
    for kp in (a, b):
        assert isinstance(kp, Keypoints)
        assert kp.points.dtype == np.float64 and kp.points.ndim == 2 and kp.points.shape[1] == 3
        assert len(kp) >= 1 and np.all(np.isfinite(kp.points))
        assert len({str(i) for i in kp.ids}) == len(kp.ids), "ids repeat"
        assert kp.source == method
    assert list(a.ids) == list(b.ids)  # paired row by row


# ---------------------------------------------------------------------------- observations
@functools.cache
def _tag_scene(shift: float):
    """(colour image, K, T_base_camera) of tags 0, 1, 4 on a table seen from 0.6 m."""
    K = default_K(640, 480)
    R = Rotation.from_rotvec([np.pi, 0, 0]) * Rotation.from_euler("xy", [8, 5], degrees=True)
    T_base_camera = pose_matrix(R.as_rotvec(), [0.5, 0.0, 0.6])
    tags = {0: ([0.45, -0.05, 0.0], 10.0), 1: ([0.55, 0.06, 0.0], -30.0), 4: ([0.5, 0.1, 0.0], 0.0)}
    cams = {
        i: (np.linalg.inv(T_base_camera) @ pose_matrix([0, 0, np.radians(yaw)], np.add(p, [shift, 0, 0])), 0.04)
        for i, (p, yaw) in tags.items()
    }
    return render_tags(cams, K, size=(480, 640)), K, T_base_camera


def tag_episode(path: str, shift: float = 0.0, metadata=None) -> Episode:
    img, K, T = _tag_scene(shift)
    cam = CameraFrame(stamp=0.0, color=img.copy(), depth=None, K=K.copy(), distortion=None, T_base_camera=T.copy())
    return Episode(path=Path(path), role="scene", task="reshelving", metadata=dict(metadata or {}), cameras=[cam])


def surface_cloud(n: int = 3000, seed: int = 0, shift=(0.0, 0.0, 0.0)) -> np.ndarray:
    rng = np.random.default_rng(seed)
    xy = rng.uniform([0.35, -0.12], [0.7, 0.14], size=(n, 2))
    z = 0.05 + 0.03 * np.exp(-((xy[:, 0] - 0.5) ** 2 + xy[:, 1] ** 2) / 0.01)
    return np.column_stack([xy, z]) + shift


def cloud_episode(path: str, points, frame_id: str = "base") -> Episode:
    return Episode(
        path=Path(path),
        role="scene",
        task="cleaning",
        point_clouds=[PointCloud(stamp=0.0, points=np.asarray(points, dtype=np.float64), frame_id=frame_id)],
    )


DK = np.array([[500.0, 0.0, 159.5], [0.0, 500.0, 119.5], [0.0, 0.0, 1.0]])


@functools.cache
def _vit():
    torch.manual_seed(0)
    m = DinoViT(patch_size=14, embed_dim=64, depth=2, num_heads=2, pos_grid=6)
    with torch.no_grad():
        for name, p in m.named_parameters():
            p.copy_(torch.randn_like(p) * (0.02 if "pos_embed" in name else 0.2))
            if name.endswith("gamma"):
                p.fill_(0.5)
        m.pos_embed.zero_()
    return m.eval()


def _texture(seed: int = 4) -> np.ndarray:
    small = np.random.default_rng(seed).integers(0, 255, size=(240 // 8, 320 // 8, 3), dtype=np.uint8)
    return np.kron(small, np.ones((8, 8, 1), np.uint8))


def dino_episode(path: str, shift: int = 0, color="texture", depth="flat") -> Episode:
    img = np.roll(_texture(), shift, axis=1) if isinstance(color, str) else color
    d = np.full((240, 320), 0.8, np.float32) if isinstance(depth, str) else depth
    cam = CameraFrame(stamp=1.0, color=img, depth=d, K=DK.copy(), distortion=None, T_base_camera=np.eye(4))
    return Episode(path=Path(path), role="scene", task="food", cameras=[cam])


def dino_config(**kw):
    return DinoConfig(**{"model": _vit(), "threshold": -1.0, "max_count": 7, "load_size": 224, **kw})


def _with_camera(ep: Episode, **fields) -> Episode:
    ep = copy.copy(ep)
    cam = copy.copy(ep.cameras[0])
    for k, v in fields.items():
        setattr(cam, k, v)
    ep.cameras = [cam]
    return ep


def _nan(a: np.ndarray, index) -> np.ndarray:
    a = np.array(a, dtype=np.float64)
    a[index] = np.nan
    return a


# ------------------------------------------------------------------------------ recipes
# valid: name -> (source, target, config); bad: name -> (source, target, config, expected start)
def _apriltag():
    src, tgt = tag_episode("demo.mcap"), tag_episode("scene.mcap", shift=0.03)
    cfg = {"tag_size": 0.04}
    valid = {
        "cube": (src, tgt, cfg),
        "center-only": (src, tgt, {**cfg, "center_only": True}),
        "chain": (src, tgt, {**cfg, "chain": [0, 1, 4], "chain_points": 2}),
        "metadata-size": (
            tag_episode("demo.mcap", metadata={"tag_size": 0.04}),
            tag_episode("scene.mcap", 0.03, metadata={"tag_size": 0.04}),
            {},
        ),
    }
    noise = np.random.default_rng(0).integers(0, 255, size=(480, 640, 3), dtype=np.uint8)
    bad = {
        "no-color": (_with_camera(src, color=None), tgt, cfg, "demo.mcap: /camera/color[0]: camera frame has no color"),
        "no-calibration": (
            _with_camera(src, K=None),
            tgt,
            cfg,
            "demo.mcap: /camera/calibration[0]: camera frame has no K",
        ),
        "no-camera-pose": (
            src,
            _with_camera(tgt, T_base_camera=None),
            cfg,
            "scene.mcap: /tf[0]: camera frame has no T_base_camera",
        ),
        "nan-calibration": (
            _with_camera(src, K=_nan(src.cameras[0].K, (0, 0))),
            tgt,
            cfg,
            "demo.mcap: /camera/color[0]: camera intrinsics",
        ),
        "nan-camera-pose": (
            src,
            _with_camera(tgt, T_base_camera=_nan(tgt.cameras[0].T_base_camera, (0, 3))),
            cfg,
            "scene.mcap: /camera/color[0]: T_base_camera must be a finite",
        ),
        "blank-image": (
            _with_camera(src, color=np.zeros((480, 640, 3), np.uint8)),
            tgt,
            cfg,
            "demo.mcap: /camera/color[0]: image is blank",
        ),
        "no-tags": (_with_camera(src, color=noise), tgt, cfg, "demo.mcap: /camera/color: 0 tag36h11 tag(s) found"),
        "no-tag-size": (src, tgt, {}, "demo.mcap: /camera/color: no tag size"),
        "negative-tag-size": (src, tgt, {"tag_size": -0.04}, "tag_size: expected a positive"),
        "zero-tag-size": (src, tgt, {"tag_size": 0.0}, "tag_size: expected a positive"),
        "negative-tag-size-in-dict": (src, tgt, {"tag_size": {"0": 0.04, "1": -0.04}}, "tag_size: expected a positive"),
        "tag-size-not-a-number": (src, tgt, {"tag_size": "abc"}, "tag_size: expected a positive"),
        "negative-metadata-tag-size": (
            tag_episode("neg.mcap", metadata={"tag_size": -0.04}),
            tgt,
            {},
            "neg.mcap: metadata tag size: expected a positive",
        ),
        "negative-cube-side": (src, tgt, {**cfg, "cube_side": -0.05}, "cube_side: expected a positive"),
        "min-tags-zero": (src, tgt, {**cfg, "min_tags": 0}, "min_tags: expected an integer >= 1"),
        "too-few-common-tags": (src, tgt, {**cfg, "min_tags": 4}, "demo.mcap: /camera/color: 3 tag36h11 tag(s) found"),
        "frame-out-of-range": (src, tgt, {**cfg, "frame": 3}, "demo.mcap: /camera/color: frame 3 out of range"),
        "negative-chain-points": (
            src,
            tgt,
            {**cfg, "chain": [0, 1], "chain_points": -1},
            "chain_points: expected an integer",
        ),
        "chain-too-short": (src, tgt, {**cfg, "chain": [0], "chain_points": 2}, "chain: chain_points=2 needs"),
        "unknown-refine": (src, tgt, {**cfg, "refine": "magic"}, "refine: must be one of"),
    }
    return valid, bad


def _grid():
    src, tgt = (
        cloud_episode("demo.mcap", surface_cloud()),
        cloud_episode("scene.mcap", surface_cloud(seed=1, shift=(0.02, 0, 0.01))),
    )
    line = np.column_stack([np.linspace(0.3, 0.7, 3000), np.linspace(-0.1, 0.1, 3000), np.full(3000, 0.05)])
    line32 = line.astype(np.float32).astype(np.float64)  # as read from an MCAP cloud: round-off across the line
    vertical = np.column_stack([np.full(3000, 0.5), np.zeros(3000), np.linspace(0, 0.3, 3000)])
    K = np.array([[200.0, 0, 79.5], [0, 200, 59.5], [0, 0, 1]])
    depth_only = lambda d: Episode(
        path=Path("depth.mcap"),
        task="cleaning",
        cameras=[  # noqa: E731
            CameraFrame(stamp=0.0, color=None, depth=d, K=K, distortion=None, T_base_camera=np.eye(4))
        ],
    )
    roi = [[0.4, -0.1, 0.05], [0.65, -0.1, 0.05], [0.65, 0.1, 0.05], [0.4, 0.1, 0.05]]
    valid = {
        "default-roi": (src, tgt, {}),
        "roi": (src, tgt, {"roi": roi, "n": 10}),
        "axis-z": (src, tgt, {"axis": "z", "n": 10}),
        "depth-image": (
            depth_only(np.full((120, 160), 0.5, np.float32)),
            depth_only(np.full((120, 160), 0.6, np.float32)),
            {"n": 8},
        ),
    }
    bad = {
        "no-cloud-no-depth": (
            _with_camera(tag_episode("demo.mcap"), depth=None),
            tgt,
            {},
            "demo.mcap: /camera/depth[0]: camera frame has no depth",
        ),
        "nan-point": (
            cloud_episode("demo.mcap", _nan(surface_cloud(), (7, 2))),
            tgt,
            {},
            "demo.mcap: /scene/points: point cloud has 1 point(s) with NaN",
        ),
        "empty-cloud": (
            src,
            cloud_episode("scene.mcap", np.zeros((0, 3))),
            {},
            "scene.mcap: /scene/points: 0 point(s)",
        ),
        "collinear-cloud": (
            cloud_episode("demo.mcap", line32),
            tgt,
            {},
            "demo.mcap: /scene/points: points are collinear",
        ),
        "collinear-cloud-axis-z": (
            cloud_episode("demo.mcap", vertical),
            tgt,
            {"axis": "z"},
            "demo.mcap: /scene/points: points lie on a line or a point",
        ),
        "identical-points": (
            cloud_episode("demo.mcap", np.tile([0.5, 0.0, 0.1], (1000, 1))),
            tgt,
            {},
            "demo.mcap: /scene/points: points are collinear",
        ),
        "roi-collinear": (
            src,
            tgt,
            {"roi": [roi[0], roi[1], [0.5, -0.1, 0.05], [0.45, -0.1, 0.05]]},
            "demo.mcap: /scene/points: roi: degenerate",
        ),
        "roi-sliver": (
            src,
            tgt,
            {"roi": [roi[0], roi[1], [0.65, -0.0999, 0.05], [0.4, -0.0999, 0.05]]},
            "demo.mcap: /scene/points: roi: degenerate",
        ),
        "roi-wrong-shape": (src, tgt, {"roi": roi[:3]}, "demo.mcap: /scene/points: roi: must be 4"),
        "roi-nan": (src, tgt, {"roi": _nan(roi, (2, 1))}, "demo.mcap: /scene/points: roi: must be 4 finite"),
        "grid-size-1": (src, tgt, {"n": 1}, "demo.mcap: /scene/points: n: grid size"),
        "grid-size-fraction": (src, tgt, {"n": 2.5}, "demo.mcap: /scene/points: n: grid size"),
        "too-few-points": (
            cloud_episode("demo.mcap", surface_cloud(50)),
            tgt,
            {},
            "demo.mcap: /scene/points: 50 point(s), fewer than",
        ),
        "cloud-out-of-range": (src, tgt, {"cloud": 5}, "demo.mcap: /scene/points: cloud 5 out of range"),
        "cloud-not-an-index": (src, tgt, {"cloud": "first"}, "demo.mcap: /scene/points: cloud must be an index"),
        "cloud-not-in-base": (
            cloud_episode("demo.mcap", surface_cloud(), frame_id="camera"),
            tgt,
            {},
            "demo.mcap: /scene/points: point cloud is in frame",
        ),
        "box-inverted": (src, tgt, {"box": ([0.7, 0.2, 0.2], [0.3, -0.2, 0.0])}, "demo.mcap: /scene/points: box: max"),
        "depth-all-zero": (
            depth_only(np.zeros((120, 160), np.float32)),
            tgt,
            {},
            "depth.mcap: /camera/depth[0]: depth image has no valid reading",
        ),
        "depth-all-nan": (
            depth_only(np.full((120, 160), np.nan, np.float32)),
            tgt,
            {},
            "depth.mcap: /camera/depth[0]: depth image has no valid reading",
        ),
        "smoothing-negative": (
            src,
            tgt,
            {"smoothing": -1.0},
            "demo.mcap: /scene/points: smoothing: expected a positive",
        ),
    }
    return valid, bad


def _points():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(50, 3))
    src, tgt = cloud_episode("demo.mcap", a), cloud_episode("scene.mcap", a + 0.1)
    valid = {"as-recorded": (src, tgt, {}), "all-clouds": (src, tgt, {"cloud": "all"})}
    bad = {
        "no-cloud": (
            Episode(path=Path("demo.mcap"), task="cleaning"),
            tgt,
            {},
            "demo.mcap: /scene/points: episode has no point cloud",
        ),
        "nan-point": (
            cloud_episode("demo.mcap", _nan(a, (4, 1))),
            tgt,
            {},
            "demo.mcap: /scene/points: 1 of 50 point(s) have NaN",
        ),
        "inf-point": (
            src,
            cloud_episode("scene.mcap", _nan(a, (0, 0)) * 0 + np.inf),
            {},
            "scene.mcap: /scene/points: 50 of 50 point(s) have NaN",
        ),
        "empty-cloud": (
            cloud_episode("demo.mcap", np.zeros((0, 3))),
            tgt,
            {},
            "demo.mcap: /scene/points: point cloud is empty",
        ),
        "count-mismatch": (
            src,
            cloud_episode("scene.mcap", a[:40]),
            {},
            "recorded points: source has 50 points and target 40",
        ),
        "cloud-out-of-range": (src, tgt, {"cloud": 2}, "demo.mcap: /scene/points: cloud 2 out of range"),
        "cloud-not-in-base": (
            cloud_episode("demo.mcap", a, frame_id="camera"),
            tgt,
            {},
            "demo.mcap: /scene/points: point cloud is in frame",
        ),
    }
    return valid, bad


def _dino():
    src, tgt = dino_episode("demo.mcap"), dino_episode("scene.mcap", shift=2 * 14)
    cfg = dino_config()
    valid = {"tiny-vit": (src, tgt, cfg), "strided": (src, tgt, dino_config(stride=7, max_count=3))}
    bad = {
        "no-weights": (src, tgt, DinoConfig(), "DINO needs ViT weights"),
        "no-color": (_with_camera(src, color=None), tgt, cfg, "demo.mcap: /camera/color[0]: camera frame has no color"),
        "no-depth": (
            src,
            _with_camera(tgt, depth=None),
            cfg,
            "scene.mcap: /camera/depth[0]: camera frame has no depth",
        ),
        "no-calibration": (
            _with_camera(src, K=None),
            tgt,
            cfg,
            "demo.mcap: /camera/calibration[0]: camera frame has no K",
        ),
        "no-camera-pose": (
            src,
            _with_camera(tgt, T_base_camera=None),
            cfg,
            "scene.mcap: /tf[0]: camera frame has no T_base_camera",
        ),
        "blank-image": (
            _with_camera(src, color=np.full((240, 320, 3), 90, np.uint8)),
            tgt,
            cfg,
            "demo.mcap: /camera/color[0]: colour image is blank",
        ),
        "grey-image": (
            _with_camera(src, color=_texture()[:, :, 0]),
            tgt,
            cfg,
            "demo.mcap: /camera/color[0]: colour image must be (H, W, 3)",
        ),
        "depth-all-nan": (
            src,
            _with_camera(tgt, depth=np.full((240, 320), np.nan, np.float32)),
            cfg,
            "scene.mcap: /camera/depth[0]: depth image has no valid reading",
        ),
        "nan-calibration": (
            _with_camera(src, K=_nan(DK, (1, 1))),
            tgt,
            cfg,
            "demo.mcap: /camera/depth[0]: camera intrinsics",
        ),
        "nan-camera-pose": (
            src,
            _with_camera(tgt, T_base_camera=_nan(np.eye(4), (2, 3))),
            cfg,
            "scene.mcap: /camera/depth[0]: T_base_camera must be a finite",
        ),
        "frame-out-of-range": (src, tgt, dino_config(frame=1), "demo.mcap: /camera/color: frame 1 out of range"),
        "max-count-zero": (src, tgt, dino_config(max_count=0), "max_count: expected an integer >= 1"),
        "threshold-nan": (src, tgt, dino_config(threshold=float("nan")), "threshold: expected a finite number"),
        "facet-unknown": (src, tgt, dino_config(facet="attention"), "facet: must be"),
        "stride-too-large": (src, tgt, dino_config(stride=15), "stride must be in 1..14"),
        "no-salient-match": (
            src,
            tgt,
            dino_config(threshold=2.0),
            "demo.mcap / scene.mcap: /camera/color: no DINO correspondence",
        ),
    }
    return valid, bad


RECIPES = {"apriltag": _apriltag, "grid": _grid, "points": _points, "dino": _dino}


@functools.cache
def recipe(method: str):
    return RECIPES[method]()


def _cases(kind: int):
    return [(m, name) for m in sorted(RECIPES) if m in METHODS for name in sorted(recipe(m)[kind])]


def test_every_extractor_has_a_recipe():
    assert set(RECIPES) == set(METHODS)


@pytest.mark.parametrize("method, case", _cases(0))
def test_valid_input_gives_paired_finite_keypoints_with_unique_ids(method, case):
    source, target, config = recipe(method)[0][case]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)  # tags seen in one image only, filled grid holes
        a, b = extract_pair(source, target, method, config)
    assert_valid_pair(a, b, method)
    if method != "dino":  # one episode alone gives the same keypoints as in the pair
        one = extract(source, method, config)
        np.testing.assert_array_equal(one.points, a.points)


@pytest.mark.parametrize("method, case", _cases(1))
def test_bad_input_is_a_one_line_error_naming_the_episode_or_option(method, case):
    source, target, config, starts = recipe(method)[1][case]
    with warnings.catch_warnings():
        warnings.simplefilter("ignore", UserWarning)
        with pytest.raises(ValueError) as exc:
            extract_pair(source, target, method, config)
    assert_one_line(exc, starts)


# ----------------------------------------------------------- generic: over the registry as is
@pytest.mark.parametrize("method", sorted(METHODS))
def test_empty_episode_names_the_episode(method):
    empty = Episode(path=Path("empty.mcap"), role="scene", task="none")
    config = dino_config() if method == "dino" else {}
    with pytest.raises(ValueError) as exc:
        extract_pair(empty, empty, method, config)
    assert_one_line(exc, "empty.mcap: ")


@pytest.mark.parametrize("method", sorted(METHODS))
def test_unknown_option_names_it(method):
    empty = Episode(path=Path("empty.mcap"))
    with pytest.raises(ValueError) as exc:
        extract_pair(empty, empty, method, {"no_such_option": 1})
    assert_one_line(exc, f"no_such_option: unknown option of keypoint method {method!r}")


@pytest.mark.parametrize("method", sorted(METHODS))
def test_config_of_another_method_is_refused(method):
    other = GridConfig() if method != "grid" else AprilTagConfig()
    empty = Episode(path=Path("empty.mcap"))
    with pytest.raises(ValueError) as exc:
        extract_pair(empty, empty, method, other)
    assert_one_line(exc, f"config for {method!r} must be")


def test_unknown_method_is_refused():
    empty = Episode(path=Path("empty.mcap"))
    with pytest.raises(ValueError) as exc:
        extract(empty, "sift")
    assert_one_line(exc, "keypoint method must be one of")


# ----------------------------------------------------------------------------- matchers
def _surface(n: int = 8) -> np.ndarray:
    u = np.linspace(0, 1, n)
    U, V = np.meshgrid(u, u)
    return np.column_stack([0.3 * U.ravel(), 0.25 * V.ravel(), 0.02 * np.sin(3 * U.ravel())])


def _deformed(P: np.ndarray) -> np.ndarray:
    x, y, z = P.T
    return np.column_stack([x + 0.01 * np.sin(6 * y), y + 0.01 * np.cos(5 * x), z + 0.01 * np.sin(4 * x)]) + [
        0.1,
        -0.05,
        0.2,
    ]


@pytest.mark.parametrize("method", MATCHERS)
def test_matcher_pairs_points_one_to_one(method):
    S = _surface()
    perm = np.random.default_rng(0).permutation(len(S))
    T = _deformed(S)[perm]
    res = match(S, T, method)
    assert len(res) >= 3 and np.all(np.isfinite(res.source)) and np.all(np.isfinite(res.target))
    assert len(set(res.source_index.tolist())) == len(res) == len(set(res.target_index.tolist()))
    assert np.isfinite(res.residual) and res.residual < 5e-3
    np.testing.assert_array_equal(perm[res.target_index], res.source_index)


def _bad_matches():
    S = _surface()
    line = np.column_stack([np.linspace(0, 1, 10), np.zeros(10), np.zeros(10)])
    plane = np.column_stack([S[:, :2], np.zeros(len(S))])
    return {
        "nan-target": (S, _nan(S, (3, 1)), {}, "match: target_points has NaN"),
        "inf-source": (_nan(S, (0, 0)) * 0 + np.inf, S, {}, "match: source_points has NaN or inf"),
        "two-points": (S[:2], S, {}, "match: source_points must be (n, 2) or (n, 3) with n >= 3"),
        "one-dimensional": (S[:, 0], S, {}, "match: source_points must be (n, 2) or (n, 3)"),
        "four-columns": (np.c_[S, S[:, :1]], S, {}, "match: source_points must be (n, 2) or (n, 3)"),
        "dims-differ": (S[:, :2], S, {}, "match: source is 2-D and target 3-D"),
        "identical-source": (np.tile(S[:1], (10, 1)), S, {}, "match: source_points are all identical"),
        "identical-target": (S, np.tile(S[:1], (10, 1)), {}, "match: target_points are all identical"),
        "collinear-source": (line, S, {}, "match: source_points are collinear"),
        "coplanar-target-3d": (S, plane, {}, "match: target_points are coplanar"),
        "outlier-weight": (S, S, {"w": 1.0}, "match: w must be in [0, 1)"),
        "unknown-method": (S, S, {"method": "icp"}, "match: method must be one of"),
    }


BAD_MATCHES = _bad_matches()


@pytest.mark.parametrize("case", sorted(BAD_MATCHES))
@pytest.mark.parametrize("method", MATCHERS)
def test_matcher_bad_input_is_a_one_line_error_naming_the_argument(method, case):
    S, T, kw, starts = BAD_MATCHES[case]
    with pytest.raises(ValueError) as exc:
        match(S, T, **{"method": method, **kw})
    assert_one_line(exc, starts)
