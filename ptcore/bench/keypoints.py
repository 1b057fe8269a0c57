"""``pt bench keypoints``: extraction time per frame (tags, grid, DINO, matching); ``--accuracy``: errors vs ground
truth.

Timing runs on the sample dataset's images and clouds (``data/``) when present, else on
synthetic inputs. ``--accuracy`` prints, for every sample episode, each tag placed in the scene:
visible or not (projected inside the image, facing the camera, not occluded per the depth image),
found or not, centre position error (mm) and rotation error (deg) against
``metadata.ground_truth``; and for the cleaning scenes the grid-node height error against the
simulated surface (``ptcore.sim.scenes.surface_height``). With ``--dino-weights FILE`` (a DINOv2 checkpoint;
``--dino`` without one is an error that names the file to download by hand) also the DINO correspondences of
every demonstration-scene pair: matches found and lifted, and how well they transport the scene: the
ground-truth tag centres of the demonstration pushed through the map fitted on the DINO keypoints (affine and
GP), against the scene's own tag centres (mm).
"""

from __future__ import annotations

import functools
import glob
import json
import os
import warnings
from pathlib import Path
from types import SimpleNamespace

import numpy as np
from scipy.spatial.transform import Rotation

NAME = "keypoints"
HELP = "keypoint extraction time per frame (apriltag, grid, dino, match); --accuracy: errors vs ground truth"

POSITION_MM, ANGLE_DEG, HEIGHT_MM = 5.0, 2.0, 3.0


def add_arguments(p):
    p.add_argument("--data", type=Path, default=Path("data"), help="sample dataset folder (default data/)")
    p.add_argument("--repeat", type=int, default=5, help="timed repetitions per case (median reported)")
    p.add_argument("--accuracy", action="store_true", help="print the accuracy tables instead of timings")
    p.add_argument("--refine", default="ecc", help="AprilTag corner refinement for --accuracy (default ecc)")
    p.add_argument("--json", type=Path, help="also write the results as JSON")
    p.add_argument(
        "--dino", action="store_true", help="with --accuracy: also the DINO correspondences (needs --dino-weights)"
    )
    p.add_argument(
        "--dino-weights",
        type=Path,
        metavar="FILE",
        help="DINOv2 checkpoint (.pth / .safetensors, e.g. dinov2_vits14_pretrain.pth): DINO accuracy of "
        "the sample pairs with --accuracy, its feature time otherwise",
    )
    p.add_argument("--load-size", type=int, default=224, help="DINO: shorter image side in pixels (default 224)")


def _frames(data: Path, task: str):
    from ptcore.episodes import read_episode

    for f in sorted(glob.glob(str(data / task / "*.mcap"))):
        yield f, read_episode(f)


def tag_visible(gt_tag: dict, cam, margin_px: float = 2.0) -> bool:
    """All 4 corners project inside the image, the face looks at the camera, the depth image sees it."""
    T_cb = np.linalg.inv(cam.T_base_camera)
    corners = np.asarray(gt_tag["corners"]) @ T_cb[:3, :3].T + T_cb[:3, 3]
    centre = T_cb[:3, :3] @ np.asarray(gt_tag["position"]) + T_cb[:3, 3]
    if np.any(corners[:, 2] <= 0):
        return False
    uv = corners @ cam.K.T
    uv = uv[:, :2] / uv[:, 2:]
    H, W = cam.color.shape[:2]
    if np.any(uv < margin_px) or np.any(uv[:, 0] > W - 1 - margin_px) or np.any(uv[:, 1] > H - 1 - margin_px):
        return False
    normal = T_cb[:3, :3] @ Rotation.from_quat(gt_tag["quaternion"]).as_matrix()[:, 2]
    if normal @ (-centre) <= 0:
        return False
    if cam.depth is not None:
        c = cam.K @ centre
        u, v = int(round(c[0] / c[2])), int(round(c[1] / c[2]))
        d = float(cam.depth[v, u])
        if np.isfinite(d) and d > 0 and abs(d - centre[2]) > 0.01:
            return False  # something in front of it
    return True


def accuracy(data: Path, refine: str = "ecc") -> dict:
    from ptcore.keypoints.apriltag import _episode_tag_size, detect_tags
    from ptcore.keypoints.grid import grid_cloud

    tags_rows, grid_rows = [], []
    for task in ("reshelving", "dressing"):
        for f, ep in _frames(data, task):
            gt = ep.metadata["ground_truth"]["tags"]
            sizes = _episode_tag_size(ep, None)
            for k, cam in enumerate(ep.cameras):
                found = {d.tag_id: d for d in detect_tags(cam.color, cam.K, cam.distortion, sizes, refine=refine)}
                for tag_id, t in sorted(gt.items(), key=lambda kv: int(kv[0])):
                    row = {"episode": f, "frame": k, "tag": int(tag_id), "visible": tag_visible(t, cam)}
                    d = found.get(int(tag_id))
                    row["found"] = d is not None
                    if d is not None:
                        T = cam.T_base_camera @ d.T_camera_tag
                        row["position_mm"] = float(np.linalg.norm(T[:3, 3] - t["position"]) * 1000)
                        row["angle_deg"] = float(
                            np.degrees(
                                (
                                    Rotation.from_matrix(T[:3, :3]).inv() * Rotation.from_quat(t["quaternion"])
                                ).magnitude()
                            )
                        )
                        row["side_px"] = float(
                            np.mean(np.linalg.norm(d.corners_px - np.roll(d.corners_px, -1, 0), axis=1))
                        )
                    tags_rows.append(row)
    for f, ep in _frames(data, "cleaning"):
        from ptcore.sim.scenes import surface_height

        s = ep.metadata["ground_truth"]["surface"]["params"]
        res = grid_cloud(ep.point_clouds[0].points)
        err = np.abs(res.points[:, 2] - surface_height(s, res.points[:, 0], res.points[:, 1])) * 1000
        grid_rows.append(
            {
                "episode": f,
                "nodes": len(res.points),
                "holes": int(res.filled.sum()),
                "cloud_points": len(ep.point_clouds[0].points),
                "max_mm": float(err.max()),
                "median_mm": float(np.median(err)),
            }
        )
    return {"tags": tags_rows, "grid": grid_rows}


def dino_accuracy(
    data: Path, model, load_size: int = 224, tasks: tuple[str, ...] = ("reshelving", "dressing", "cleaning")
) -> list[dict]:
    """DINO keypoints of every demonstration-scene pair of the sample dataset, and the tag-centre transport error
    of the maps fitted on them (the tags are ground truth the DINO keypoints never see)."""
    from ptcore.episodes import read_episode
    from ptcore.keypoints.dino import DinoConfig, extract_dino
    from ptcore.transport import PolicyTransport

    config = DinoConfig(model=model, load_size=load_size)
    rows = []
    for task in tasks:
        demo_file = data / task / "demonstration.mcap"
        if not demo_file.is_file():
            continue
        demo = read_episode(demo_file)
        for f in sorted(glob.glob(str(data / task / "scene_*.mcap"))):
            scene = read_episode(f)
            row = {"episode": f, "matches": 0}
            try:
                with warnings.catch_warnings(record=True) as caught:
                    warnings.simplefilter("always")
                    src, tgt = extract_dino(demo, scene, config)
            except ValueError as exc:  # no salient best buddy, no depth: reported, not fatal
                rows.append({**row, "error": str(exc)})
                continue
            row.update(
                matches=len(src.ids),
                best_buddies=int(src.extra["best_buddies"]),
                dropped_no_depth=sum("without a depth" in str(w.message) for w in caught),
            )
            gt_a, gt_b = demo.metadata["ground_truth"]["tags"], scene.metadata["ground_truth"]["tags"]
            ids = sorted(set(gt_a) & set(gt_b), key=int)
            ta = np.array([gt_a[i]["position"] for i in ids], float)
            tb = np.array([gt_b[i]["position"] for i in ids], float)
            row["tags"] = len(ids)
            for method, least in (("affine", 3), ("gp", 4)):
                if len(src.ids) < least or not ids:
                    continue
                tp = PolicyTransport(method=method, seed=0).fit(src.points, tgt.points)
                err = np.linalg.norm(tp.predict(ta) - tb, axis=1) * 1000
                row[f"{method}_tag_mm"] = {"median": float(np.median(err)), "max": float(err.max())}
                row[f"{method}_keypoint_rmse_mm"] = float(tp.keypoint_rmse * 1000)
            rows.append(row)
    return rows


def _print_dino(rows: list[dict], describe: str) -> None:
    print()
    print(f"DINO correspondences ({describe}); tag-centre error of the map fitted on them, mm (median / max)")
    print(f"{'episode':<34} {'buddies':>7} {'matches':>7} {'no depth':>8} {'tags':>5} {'affine':>15} {'gp':>15}")
    for r in rows:
        if "error" in r:
            print(f"{r['episode']:<34} {'-':>7} {0:>7} {'-':>8}  {r['error'][:80]}")
            continue
        cells = []
        for m in ("affine", "gp"):
            e = r.get(f"{m}_tag_mm")
            cells.append(f"{e['median']:7.1f} /{e['max']:6.1f}" if e else f"{'-':>15}")
        print(
            f"{r['episode']:<34} {r['best_buddies']:>7} {r['matches']:>7} {r['dropped_no_depth']:>8} {r['tags']:>5} "
            f"{cells[0]:>15} {cells[1]:>15}"
        )
    print(
        "(tags: ground-truth tag centres common to both episodes; none in the cleaning scenes, whose ground truth "
        "is the surface)"
    )


def _print_accuracy(res: dict) -> bool:
    ok = True
    print(f"{'episode':<34} {'tag':>4} {'visible':>7} {'found':>6} {'pos mm':>8} {'rot deg':>8} {'side px':>8}")
    for r in res["tags"]:
        pos = f"{r['position_mm']:8.2f}" if r["found"] else f"{'-':>8}"
        ang = f"{r['angle_deg']:8.3f}" if r["found"] else f"{'-':>8}"
        side = f"{r['side_px']:8.1f}" if r["found"] else f"{'-':>8}"
        print(f"{r['episode']:<34} {r['tag']:>4} {str(r['visible']):>7} {str(r['found']):>6} {pos} {ang} {side}")
        if r["visible"] and not r["found"]:
            ok = False
        if r["found"] and (r["position_mm"] >= POSITION_MM or r["angle_deg"] >= ANGLE_DEG):
            ok = False
    found = [r for r in res["tags"] if r["found"]]
    vis = [r for r in res["tags"] if r["visible"]]
    if found:
        pe = np.array([r["position_mm"] for r in found])
        ae = np.array([r["angle_deg"] for r in found])
        print(
            f"tags: {sum(r['found'] for r in vis)}/{len(vis)} visible found, {len(found)} found in all; "
            f"position error median {np.median(pe):.2f} max {pe.max():.2f} mm (< {POSITION_MM}); "
            f"rotation error median {np.median(ae):.3f} max {ae.max():.3f} deg (< {ANGLE_DEG})"
        )
    print()
    print(f"{'episode':<34} {'nodes':>6} {'holes':>6} {'points':>7} {'max mm':>8} {'median mm':>10}")
    for r in res["grid"]:
        print(
            f"{r['episode']:<34} {r['nodes']:>6} {r['holes']:>6} {r['cloud_points']:>7} {r['max_mm']:8.2f} "
            f"{r['median_mm']:10.3f}"
        )
        if r["nodes"] != 400 or r["max_mm"] >= HEIGHT_MM:
            ok = False
    print(
        f"overall: {'PASS' if ok else 'FAIL'} (tags < {POSITION_MM} mm and < {ANGLE_DEG} deg, every visible tag found; "
        f"grid heights < {HEIGHT_MM} mm)"
    )
    return ok


def _timings(data: Path, repeat: int, dino_model=None) -> list[dict]:
    """Median seconds per call of each extractor's parts: AprilTag detection per refinement, the grid, DINO's
    features and matches (test-size, ViT-S/14 shape, ``--dino-weights``), and point matching."""
    rows, images = _apriltag_timings(data, repeat)
    rows += _grid_timings(data, repeat)
    rows += _dino_timings(images[0][1].color, repeat, dino_model)
    rows += _match_timings(repeat)
    return rows


def _tag_images(data: Path) -> list[tuple]:
    """(name, camera frame, tag size) of the sample scenes with tags, or one synthetic image of a tag."""
    from ptcore.episodes import read_episode
    from ptcore.keypoints._synthetic import default_K, pose_matrix, render_tags
    from ptcore.keypoints.apriltag import _episode_tag_size

    images = []
    for task in ("reshelving", "dressing"):
        f = data / task / "scene_0.mcap"
        if f.is_file():
            ep = read_episode(f)
            images.append(
                (
                    f"{task}/scene_0 {ep.cameras[0].color.shape[1]}x{ep.cameras[0].color.shape[0]}",
                    ep.cameras[0],
                    _episode_tag_size(ep, None),
                )
            )
    if not images:
        K = default_K()
        img = render_tags({0: (pose_matrix([np.pi, 0, 0], [0, 0, 0.5]), 0.05)}, K)
        images.append(("synthetic 640x480", SimpleNamespace(color=img, K=K, distortion=None), 0.05))
    return images


def _apriltag_timings(data: Path, repeat: int) -> tuple[list[dict], list[tuple]]:
    from ptcore.bench._common import median_time
    from ptcore.keypoints.apriltag import detect_tags

    rows = []
    images = _tag_images(data)
    for name, cam, size in images:
        for refine in ("ecc", "apriltag", "none"):
            t, _ = median_time(
                functools.partial(detect_tags, cam.color, cam.K, cam.distortion, size, refine=refine), repeat
            )
            n = len(detect_tags(cam.color, cam.K, cam.distortion, size, refine=refine))
            rows.append({"case": f"apriltag refine={refine}", "input": f"{name}, {n} tags", "seconds": t})
    return rows, images


def _grid_timings(data: Path, repeat: int) -> list[dict]:
    from ptcore.bench._common import median_time
    from ptcore.episodes import read_episode
    from ptcore.keypoints.grid import grid_cloud

    clouds = []
    for k in (0, 3):
        f = data / "cleaning" / f"scene_{k}.mcap"
        if f.is_file():
            clouds.append((f"cleaning/scene_{k}", read_episode(f).point_clouds[0].points))
    if not clouds:
        rng = np.random.default_rng(0)
        xy = rng.uniform(-0.15, 0.15, size=(5000, 2))
        clouds.append(("synthetic", np.column_stack([xy, 0.02 * np.sin(10 * xy[:, 0])])))
    rows = []
    for name, pts in clouds:
        t, _ = median_time(functools.partial(grid_cloud, pts), repeat)
        rows.append({"case": "grid 20x20", "input": f"{name}, {len(pts)} points", "seconds": t})
    return rows


def _dino_timings(img: np.ndarray, repeat: int, dino_model=None) -> list[dict]:
    # torch is heavy: only the DINO timings need it
    import torch

    from ptcore.bench._common import median_time
    from ptcore.keypoints.dino import DinoViT, ViTFeatures, select_matches

    torch.manual_seed(0)
    models = {
        "test-size ViT (patch 14, dim 64, depth 2)": DinoViT(
            patch_size=14, embed_dim=64, depth=2, num_heads=2, pos_grid=8
        ),
        "ViT-S/14 shape (dim 384, depth 12), random weights": DinoViT(),
    }
    if dino_model is not None:
        models[f"{dino_model.describe().split(';')[0]} (--dino-weights)"] = dino_model
    rows = []
    for label, model in models.items():
        model.eval()
        ex = ViTFeatures(model, load_size=224)
        t, _ = median_time(functools.partial(ex, img), repeat)
        f, s, _ = ex(img)
        rows.append(
            {
                "case": f"dino features {label}",
                "input": f"{img.shape[1]}x{img.shape[0]} -> {len(f)} patches, torch threads {torch.get_num_threads()}",
                "seconds": t,
            }
        )
        t, _ = median_time(functools.partial(select_matches, f, f[::-1].copy(), s, s[::-1].copy()), repeat)
        rows.append(
            {
                "case": f"dino best buddies + selection ({label.split(' (')[0]})",
                "input": f"{len(f)} x {len(f)} patches",
                "seconds": t,
            }
        )
    return rows


def _match_timings(repeat: int) -> list[dict]:
    from ptcore.bench._common import median_time
    from ptcore.keypoints.match import match

    rng = np.random.default_rng(0)
    u = np.linspace(0, 1, 20)
    U, V = np.meshgrid(u, u)
    S = np.column_stack([0.3 * U.ravel(), 0.25 * V.ravel(), 0.02 * np.sin(3 * U.ravel())])
    T = (S + 0.02 * np.sin(6 * S[:, [1, 0, 0]]))[rng.permutation(400)]
    rows = []
    for method in ("cpd", "assignment"):
        t, _ = median_time(functools.partial(match, S, T, method=method), repeat)
        rows.append(
            {"case": f"match method={method}", "input": "400 x 400 points (threadpool_limits(1) inside)", "seconds": t}
        )
    return rows


def run(args) -> int:
    from ptcore.bench._common import machine_info, print_machine

    dino_model = None
    if args.dino and args.dino_weights is None:
        from ptcore.keypoints.dino import WEIGHTS_HELP

        raise ValueError(f"--dino: {WEIGHTS_HELP}")
    if args.dino_weights is not None:
        from ptcore.keypoints.dino import load_dino

        dino_model = load_dino(args.dino_weights)  # a missing or bad file fails here, before any work
    print_machine()
    if args.accuracy:
        if not (args.data / "reshelving").is_dir():
            raise ValueError(f"--accuracy needs the sample dataset: {args.data}/<task>/*.mcap not found")
        res = accuracy(args.data, args.refine)
        ok = _print_accuracy(res)
        if dino_model is not None:
            res["dino"] = dino_accuracy(args.data, dino_model, args.load_size)
            res["dino_model"] = dino_model.describe()
            _print_dino(res["dino"], res["dino_model"])
        else:
            print("DINO: not run (give --dino-weights FILE, e.g. dinov2_vits14_pretrain.pth)")
        out = {"machine": machine_info(), "accuracy": res, "pass": ok}
    else:
        rows = _timings(args.data, args.repeat, dino_model)
        print(f"{'case':<62} {'median ms':>10}  input")
        for r in rows:
            print(f"{r['case']:<62} {r['seconds'] * 1000:10.1f}  {r['input']}")
        out = {"machine": machine_info(), "timings": rows, "repeat": args.repeat}
        ok = True
    if args.json:
        tmp = args.json.with_name(f".{args.json.name}.tmp")
        tmp.write_text(json.dumps(out, indent=1, default=float) + "\n")
        os.replace(tmp, args.json)
    return 0 if ok else 1
