"""The generated sample dataset (data/) and the task scenes that made it.

Checks against ground truth: the tags are detectable and their detected corners land on the
ground-truth corners projected with the recorded K and camera pose (< 1 px: this pins the optical
frame convention, the principal point and the tag frames); depth back-projects onto the tag
centres; the cleaning point cloud lies on the surface's height function; the demonstrations do
what the replay needs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore.episodes import read_episode
from ptcore.sim import experts, sample_data, scenes

REPO = Path(__file__).resolve().parents[1]
DATA = REPO / "data"
TASKS = ("reshelving", "dressing", "cleaning")


def _files(task):
    return [DATA / task / "demonstration.mcap"] + sorted((DATA / task).glob("scene_*.mcap"))


@pytest.fixture(scope="module")
def episodes():
    return {task: [read_episode(p) for p in _files(task)] for task in TASKS}


@pytest.fixture(scope="session")
def can_render():
    import mujoco

    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody><geom size='1'/></worldbody></mujoco>")
        r = mujoco.Renderer(model, 8, 8)
        r.close()
    except Exception as exc:  # no EGL/OSMesa here
        pytest.skip(f"MuJoCo cannot render offscreen (MUJOCO_GL={__import__('os').environ.get('MUJOCO_GL')}): {exc}")
    return True


def _project(K, T_base_camera, X):
    Tc = np.linalg.inv(T_base_camera)
    Xc = np.asarray(X) @ Tc[:3, :3].T + Tc[:3, 3]
    assert np.all(Xc[:, 2] > 0)
    return (Xc[:, :2] / Xc[:, 2:3]) @ K[:2, :2].T + K[:2, 2]


def test_layout_size_and_metadata(episodes):
    total = sum(p.stat().st_size for p in DATA.glob("*/*.mcap"))
    assert total < 5e6, f"data/ holds {total / 1e6:.1f} MB"
    for task in TASKS:
        eps = episodes[task]
        assert len(eps) >= 6
        assert eps[0].role == "demonstration" and all(e.role == "scene" for e in eps[1:])
        assert all(e.task == task for e in eps)
        assert any(e.metadata["far_from_demonstration"] for e in eps[1:])
        for e in eps:
            params = e.metadata["scene_params"]
            assert scenes.resolve_scene_params(task, params) == params  # complete and valid
            assert "tags" in e.metadata["ground_truth"]
            assert len(e.cameras) == 1
            cam = e.cameras[0]
            assert (
                cam.color.shape == (768, 1024, 3) and cam.depth.shape == (768, 1024) and cam.depth.dtype == np.float32
            )
            assert cam.frame_id == "camera" and cam.stamp == 0.0
            # the camera is 0.8-1.2 m from the workspace it looks at
            target = np.asarray(params["camera"]["target"])
            assert 0.7 < np.linalg.norm(cam.T_base_camera[:3, 3] - target) < 1.2
        # scenes differ from the demonstration
        params = [e.metadata["scene_params"] for e in eps]
        assert all(p != params[0] for p in params[1:])


def test_far_scenes_are_far(episodes):
    far = {
        task: [e.metadata["scene_params"] for e in episodes[task][1:] if e.metadata["far_from_demonstration"]]
        for task in TASKS
    }
    demo = {task: episodes[task][0].metadata["scene_params"] for task in TASKS}
    assert any(
        abs(p["box"]["yaw_deg"]) >= 90
        and np.hypot(*np.subtract(p["box"]["position"], demo["reshelving"]["box"]["position"])) >= 0.249
        for p in far["reshelving"]
    )
    assert any(p["elbow_deg"] >= 100 for p in far["dressing"])
    assert any(max(np.abs(p["surface"]["slope_deg"])) >= 25 for p in far["cleaning"])


def test_ground_truth_is_reproduced_by_build_scene(episodes):
    for task in TASKS:
        for e in episodes[task]:
            gt = scenes.ground_truth(task, e.metadata["scene_params"])
            _assert_close_tree(gt, e.metadata["ground_truth"])


def _assert_close_tree(a, b, where="gt"):
    if isinstance(a, dict):
        assert a.keys() == b.keys(), where
        for k in a:
            _assert_close_tree(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)) and a and not isinstance(a[0], str):
        np.testing.assert_allclose(np.asarray(a, dtype=float), np.asarray(b, dtype=float), atol=1e-9, err_msg=where)
    elif isinstance(a, float):
        assert abs(a - b) < 1e-9, where
    else:
        assert a == b or (a == [] and b == []), where


def test_tags_are_detected_on_their_ground_truth_corners_and_depth_is_metric(episodes):
    import cv2

    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11), params)
    errors, widths, depth_errors = [], [], []
    for task in ("reshelving", "dressing"):
        for e in episodes[task]:
            cam = e.cameras[0]
            corners, ids, _ = detector.detectMarkers(cv2.cvtColor(cam.color, cv2.COLOR_RGB2GRAY))
            found = {int(i): c[0] for i, c in zip(ids.ravel(), corners, strict=False)}
            tags = e.metadata["ground_truth"]["tags"]
            assert set(found) == {int(k) for k in tags}, (e.path, sorted(found))
            for k, tag in tags.items():
                uv = _project(cam.K, cam.T_base_camera, tag["corners"])
                errors.append(found[int(k)] - uv)
                widths.append(np.ptp(found[int(k)][:, 0]))
                # depth at the projected centre back-projects onto the tag centre
                c = _project(cam.K, cam.T_base_camera, [tag["position"]])[0]
                u, v = np.round(c).astype(int)
                z = float(cam.depth[v, u])
                ray = np.array([(u - cam.K[0, 2]) / cam.K[0, 0], (v - cam.K[1, 2]) / cam.K[1, 1], 1.0]) * z
                X = cam.T_base_camera[:3, :3] @ ray + cam.T_base_camera[:3, 3]
                depth_errors.append(np.linalg.norm(X - tag["position"]))
    errors = np.concatenate(errors)
    assert np.abs(errors).max() < 1.0
    assert np.all(np.abs(errors.mean(axis=0)) < 0.05)  # no bias: principal point and optical frame right
    assert min(widths) >= 60
    assert max(depth_errors) < 2e-3  # pixel rounding only (~1 mm per pixel at 0.9 m)


def test_ground_truth_tag_frames_and_sizes(episodes):
    for task in ("reshelving", "dressing"):
        for e in episodes[task]:
            for _k, tag in e.metadata["ground_truth"]["tags"].items():
                R = Rotation.from_quat(tag["quaternion"]).as_matrix()
                np.testing.assert_allclose(R[:, 2], [0, 0, 1], atol=1e-9)  # all tags face up
                c = np.asarray(tag["corners"])
                np.testing.assert_allclose(np.linalg.norm(c[1] - c[0]), tag["size"], atol=1e-9)
                np.testing.assert_allclose(c.mean(axis=0), tag["position"], atol=1e-12)
            sizes = {k: t["size"] for k, t in e.metadata["ground_truth"]["tags"].items()}
            assert sizes == (
                {"0": 0.056, "1": 0.056} if task == "reshelving" else dict.fromkeys(["10", "11", "12", "13"], 0.064)
            )


def test_cleaning_point_clouds_lie_on_the_surface_in_base_metres(episodes):
    for e in episodes["cleaning"]:
        s = e.metadata["scene_params"]["surface"]
        assert len(e.point_clouds) == 1
        pc = e.point_clouds[0]
        assert pc.frame_id == "base" and len(pc.points) > 2000
        dz = pc.points[:, 2] - scenes.surface_height(s, pc.points[:, 0], pc.points[:, 1])
        assert np.median(np.abs(dz)) < 1e-4 and np.abs(dz).max() < 5e-4
        # the cloud covers most of the footprint
        x, y = scenes.surface_to_base(s, 0.0, 0.0)
        extent = np.ptp(pc.points[:, :2] - [x, y], axis=0)
        assert extent.max() > 0.8 * max(s["size"])
        gt = e.metadata["ground_truth"]["surface"]
        samples = np.asarray(gt["samples"])
        np.testing.assert_allclose(samples[:, 2], scenes.surface_height(s, samples[:, 0], samples[:, 1]), atol=1e-12)


def test_the_height_field_is_the_height_function():
    import mujoco

    params = {
        "surface": {
            "slope_deg": [20.0, -8.0],
            "height": 0.12,
            "yaw_deg": 30.0,
            "curvature": 0.02,
            "bumps": [[0.05, 0.02, 0.02, 0.03]],
        }
    }
    model, data = scenes.compile_scene("cleaning", params)
    s = scenes.resolve_scene_params("cleaning", params)["surface"]
    rng = np.random.default_rng(0)
    uv = rng.uniform(-1, 1, (50, 2)) * [0.17, 0.13]
    x, y = scenes.surface_to_base(s, uv[:, 0], uv[:, 1])
    gid = np.array([model.geom("surface").id], dtype=np.int32)
    hits = []
    for xi, yi in zip(x, y, strict=False):
        geomid = np.zeros(1, dtype=np.int32)
        dist = mujoco.mj_ray(model, data, np.array([xi, yi, 1.0]), np.array([0.0, 0.0, -1.0]), None, 1, -1, geomid)
        assert geomid[0] == gid[0]
        hits.append(1.0 - dist)
    # piecewise-linear height field on a 5 mm grid vs the smooth function
    np.testing.assert_allclose(hits, scenes.surface_height(s, x, y), atol=1e-3)


def test_demonstrations_are_physically_sensible(episodes):
    for task in TASKS:
        d = episodes[task][0]
        t = d.stamps
        assert 5.0 <= t[-1] - t[0] <= 15.0 and np.allclose(np.diff(t), 0.05)
        assert t[0] > d.cameras[0].stamp  # observation before the motion
        np.testing.assert_allclose(np.linalg.norm(d.orientations, axis=1), 1.0, atol=1e-12)
        np.testing.assert_allclose(np.gradient(d.positions, t, axis=0)[1:-1], d.velocities[1:-1], atol=0.02)
        np.testing.assert_allclose(d.stiffness, np.transpose(d.stiffness, (0, 2, 1)), atol=1e-9)
        lam = np.linalg.eigvalsh(d.stiffness)
        assert lam.min() >= experts.K_NORMAL - 1e-6 and lam.max() <= experts.K_ALONG + 1e-6
        np.testing.assert_allclose(d.damping @ d.damping, 4.0 * d.stiffness, rtol=1e-9, atol=1e-6)  # D = 2 sqrt(K)
        r = np.linalg.norm(d.positions[:, :2], axis=1)
        assert r.min() >= 0.3 and r.max() <= 0.8  # a Panda's comfortable reach
        assert d.positions[:, 2].min() > 0.0
        phases = d.metadata["phases"]
        assert phases[0]["start"] == pytest.approx(t[0]) and phases[-1]["end"] == pytest.approx(t[-1])


def test_reshelving_demonstration_grasps_the_box_and_places_it_in_the_slot(episodes):
    d = episodes["reshelving"][0]
    gt = d.metadata["ground_truth"]
    ph = {p["name"]: p for p in d.metadata["phases"]}
    at = lambda s: int(np.argmin(np.abs(d.stamps - s)))
    g = d.gripper
    assert g[0] == pytest.approx(0.08) and g[-1] == pytest.approx(0.08)
    grasp, place = at(ph["grasp"]["end"]), at(ph["place"]["end"])
    assert g[grasp] == pytest.approx(0.0) and np.all(g[grasp : place + 1] < 1e-9)
    box = np.asarray(gt["box"]["position"])
    np.testing.assert_allclose(d.positions[grasp, :2], box[:2], atol=1e-9)
    assert 0.0 < gt["box"]["size"][2] / 2 + box[2] - d.positions[grasp, 2] < 0.04  # fingers on the upper box
    slot = np.asarray(gt["slot"]["position"])
    np.testing.assert_allclose(d.positions[place, :2], slot[:2], atol=1e-9)
    # box bottom on the board: tcp = slot + box height - grasp depth
    depth = d.metadata["expert"]["grasp_depth_below_top"]
    assert d.positions[place, 2] == pytest.approx(slot[2] + gt["box"]["size"][2] - depth)
    # tool points down throughout (tcp z = -base z)
    z_axis = Rotation.from_quat(d.orientations).as_matrix()[:, :, 2]
    np.testing.assert_allclose(z_axis, np.tile([0, 0, -1.0], (len(d), 1)), atol=1e-9)
    # approach from above: the descent is vertical
    i0, i1 = at(ph["descend"]["start"]), at(ph["descend"]["end"])
    np.testing.assert_allclose(d.positions[i0 : i1 + 1, :2], np.tile(box[:2], (i1 - i0 + 1, 1)), atol=1e-9)


def test_dressing_demonstration_follows_the_arm_from_hand_to_shoulder(episodes):
    d = episodes["dressing"][0]
    arm = d.metadata["ground_truth"]["arm"]
    S, E, W, T = (np.asarray(arm[k]) for k in ("shoulder", "elbow", "wrist", "hand_tip"))
    # beyond the hand at the start, near the shoulder at the end
    assert np.linalg.norm(d.positions[0] - T) < 0.06 and np.linalg.norm(d.positions[0] - W) > np.linalg.norm(T - W)
    assert np.linalg.norm(d.positions[-1] - S) < 0.07
    # monotone progress along the arm; the ring centre stays near the arm axis (ring radius 9 cm)
    dist = np.array(
        [_distance_to_polyline(p, [T + 0.05 * (T - W) / np.linalg.norm(T - W), T, W, E, S]) for p in d.positions]
    )
    assert dist.max() < 0.02
    to_shoulder = np.linalg.norm(d.positions - S, axis=1)
    assert np.all(np.diff(to_shoulder) <= 1e-9 + 0.01)  # never moves back along the arm (spline wiggle < 1 cm)
    # tool x along the motion, tool z down
    R = Rotation.from_quat(d.orientations).as_matrix()
    moving = np.linalg.norm(d.velocities, axis=1) > 0.02
    u = d.velocities[moving] / np.linalg.norm(d.velocities[moving], axis=1, keepdims=True)
    assert np.min(np.sum(R[moving, :, 0] * u, axis=1)) > 0.99
    np.testing.assert_allclose(R[:, :, 2], np.tile([0, 0, -1.0], (len(d), 1)), atol=1e-9)


def _distance_to_polyline(p, pts):
    best = np.inf
    for a, b in zip(pts[:-1], pts[1:], strict=False):
        ab = b - a
        s = np.clip(np.dot(p - a, ab) / np.dot(ab, ab), 0, 1)
        best = min(best, np.linalg.norm(p - (a + s * ab)))
    return best


def test_cleaning_demonstration_wipes_in_contact_along_the_normal(episodes):
    d = episodes["cleaning"][0]
    s = d.metadata["scene_params"]["surface"]
    ph = d.metadata["phases"]
    wipes = [p for p in ph if p["name"].startswith(("wipe_", "step_"))]
    assert sum(p["name"].startswith("wipe_") for p in ph) >= 5
    inside = (d.stamps >= wipes[0]["start"] - 1e-9) & (d.stamps <= wipes[-1]["end"] + 1e-9)
    P = d.positions[inside]
    np.testing.assert_allclose(P[:, 2], scenes.surface_height(s, P[:, 0], P[:, 1]), atol=1e-9)  # on the surface
    R = Rotation.from_quat(d.orientations[inside]).as_matrix()
    np.testing.assert_allclose(R[:, :, 2], -scenes.surface_normal(s, P[:, 0], P[:, 1]), atol=1e-6)
    # softer along the normal than along the surface while in contact
    n = scenes.surface_normal(s, P[:, 0], P[:, 1])
    k_n = np.einsum("mi,mij,mj->m", n, d.stiffness[inside], n)
    np.testing.assert_allclose(k_n, experts.K_NORMAL, rtol=1e-9)
    # the zig-zag covers most of the surface (wiper pad radius 3 cm)
    u = P[:, 0] - s["center"][0]
    v = P[:, 1] - s["center"][1]
    assert np.ptp(u) + 0.06 > 0.75 * s["size"][0] and np.ptp(v) + 0.06 > 0.75 * s["size"][1]
    assert np.sum(np.abs(np.diff(np.sign(np.diff(v)))) > 0) >= 5  # back and forth


def test_experts_run_in_every_scene(episodes):
    for task in TASKS:
        for e in episodes[task]:
            L = experts.demonstrate(task, e.metadata["scene_params"])
            assert np.all(np.isfinite(L.positions)) and len(L.stamps) > 100


# Regenerating on another machine is not bit-exact (OpenBLAS kernels, numpy's SIMD loops): label
# arrays agree within sample_data.regeneration_bounds, derived there from each array's computation.
LABEL_ULPS = sample_data.REGENERATION_ULPS


def _assert_regenerated(fresh, ref, where):
    for name, (diff, bound) in sample_data.regeneration_differences(fresh, ref).items():
        assert diff <= bound, f"{where}.{name}: differs by {diff:.2e} (bound {bound:.2e})"


def test_regeneration_gives_the_same_arrays(episodes, can_render):
    e = episodes["dressing"][-1]
    fresh = sample_data.scene_episode("dressing", e.metadata["scene_index"])
    a, b = fresh.cameras[0], e.cameras[0]
    np.testing.assert_array_equal(a.K, b.K)  # written from the scene's parameters, no arithmetic on the way
    np.testing.assert_allclose(a.T_base_camera, b.T_base_camera, atol=1e-12)
    # same pixels on the same machine; tolerate a different GL driver's rounding elsewhere
    assert np.mean(np.abs(a.color.astype(int) - b.color.astype(int))) < 1.0
    assert np.mean(np.abs(a.depth - b.depth) > 1e-3) < 0.01
    for task in TASKS:
        d = sample_data.demonstration_episode(task)
        _assert_regenerated(d, episodes[task][0], task)
    # the same machine gives the same bits twice
    again = sample_data.demonstration_episode(task)
    for name in ("positions", "velocities", "damping"):
        np.testing.assert_array_equal(getattr(again, name), getattr(d, name), err_msg=name)


@pytest.mark.parametrize("task", TASKS)
def test_regenerated_sample_data_transports_the_same(episodes, can_render, task):
    """The demonstration and the far scene regenerated here (as scripts/make_sample_data.py makes them)
    give the committed pair's transported episode within bounds that follow from the computation.

    - keypoints: AprilTag corners / grid nodes move by at most 0.1 px of the camera (a GL driver's
      rounding of a few pixel values shifts a subpixel corner by hundredths of a pixel) -- 0.1 px is
      ``0.1 * z / f`` metres at the camera's distance; on the same GL stack they agree to rounding.
    - transported positions: the affine part follows the keypoints with the lever arm of the labels
      over the keypoints' spread, and the GP's hyperparameters stop where L-BFGS-B's ftol = 1e-9
      (relative) is met, so a keypoint change of rounding size can move them by ~sqrt(ftol) = 3e-5
      (log scale), which moves the residual by 3e-5 of its size.
    """
    from ptcore import pipeline

    demo, scene = episodes[task][0], episodes[task][-1]
    assert scene.metadata["far_from_demonstration"]
    fresh_demo = sample_data.demonstration_episode(task)
    fresh_scene = sample_data.scene_episode(task, scene.metadata["scene_index"])
    a, b = pipeline.generalize(demo, scene), pipeline.generalize(fresh_demo, fresh_scene)
    cam = scene.cameras[0]
    z = np.linalg.norm(cam.T_base_camera[:3, 3] - np.asarray(scene.metadata["scene_params"]["camera"]["target"]))
    px = z / cam.K[0, 0]  # metres per pixel at the workspace
    dkp = max(np.abs(a.source.points - b.source.points).max(), np.abs(a.target.points - b.target.points).max())
    assert dkp <= 0.1 * px, f"keypoints moved by {dkp:.2e} m (> 0.1 px = {0.1 * px:.2e} m)"
    S = a.source.points
    spread = np.sqrt(np.mean(np.sum((S - S.mean(0)) ** 2, axis=1)))
    lever = 1.0 + np.linalg.norm(demo.positions - S.mean(0), axis=1).max() / spread
    residual = np.abs(a.transported.positions - a.map.affine_(demo.positions)).max()
    bound = 2.0 * lever * dkp + 3e-5 * residual + LABEL_ULPS * np.finfo(float).eps
    dpos = np.abs(a.transported.positions - b.transported.positions).max()
    print(f"{task}: keypoints {dkp:.1e} m, positions {dpos:.1e} m (bound {bound:.1e} m)")
    assert dpos <= bound, f"{task}: transported positions differ by {dpos:.2e} m (bound {bound:.2e} m)"
    # orientations: the same rotation (q and -q alike) within the position bound over the lever arm
    qa, qb = a.transported.orientations, b.transported.orientations
    dq = np.minimum(np.linalg.norm(qa - qb, axis=1), np.linalg.norm(qa + qb, axis=1))  # half the angle
    assert dq.max() <= bound / spread + LABEL_ULPS * np.finfo(float).eps, (
        f"{task}: orientations differ by {dq.max():.2e}"
    )
    if a.transported.position_std is not None:
        np.testing.assert_allclose(
            b.transported.position_std, a.transported.position_std, rtol=3e-5, atol=2.0 * lever * dkp + 1e-12
        )


def test_tag_textures_are_the_opencv_markers():
    import cv2

    for ids in scenes.TAG_IDS.values():
        for tag_id in ids.values():
            img = cv2.imread(str(scenes.tag_asset_path(tag_id)), cv2.IMREAD_GRAYSCALE)
            assert np.array_equal(img, scenes.tag_image(tag_id)), tag_id
            assert np.all(img[:16] == 255) and np.all(img[16:24, 16:-16] == 0)  # white border, black frame


def test_build_scene_has_no_robot_and_rejects_bad_params():
    for task in TASKS:
        spec = scenes.build_scene(task)
        model = spec.compile()
        names = [model.body(i).name for i in range(model.nbody)]
        assert not any("panda" in n or "link" in n for n in names)
        assert model.camera("camera") is not None
        # nothing in the robot's footprint around the base (x, y) = 0 above the table
        import mujoco

        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        for g in range(model.ngeom):
            if model.geom(g).name in ("floor", "table", "table_leg"):
                continue
            assert np.linalg.norm(data.geom_xpos[g][:2]) > 0.25, model.geom(g).name
    with pytest.raises(ValueError, match=r"unknown key reshelving.box.colour"):
        scenes.build_scene("reshelving", {"box": {"colour": "red"}})
    with pytest.raises(ValueError, match="below the table"):
        scenes.build_scene("cleaning", {"surface": {"slope_deg": [40.0, 0.0], "height": 0.05}})
    with pytest.raises(ValueError, match="task"):
        scenes.build_scene("juggling")


def test_a_panda_attaches_to_every_scene():
    robot = pytest.importorskip("ptcore.sim.robot")
    import mujoco

    for task, tool in (("reshelving", "gripper"), ("dressing", "ring"), ("cleaning", "wiper")):
        spec = robot.attach_robot(scenes.build_scene(task), tool=tool)
        model = spec.compile()
        data = mujoco.MjData(model)
        mujoco.mj_forward(model, data)
        assert model.site("panda/tcp") is not None
