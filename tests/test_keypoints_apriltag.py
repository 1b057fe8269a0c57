"""AprilTag keypoints: detection and pose on synthetic renders with known poses, cube corners, pairing, errors."""

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from ptcore.episodes import CameraFrame, Episode
from ptcore.keypoints import AprilTagConfig, extract, extract_pair, pair_tags
from ptcore.keypoints._synthetic import default_K, pose_matrix, render_tags
from ptcore.keypoints.apriltag import CUBE_SIGNS, detect_tags, tag_keypoints

REPO = Path(__file__).resolve().parents[1]
FACING = Rotation.from_euler("x", 180, degrees=True)  # tag z towards the camera, printed upright


def tag_pose(rng, distance, max_tilt_deg=40.0):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    R = FACING * Rotation.from_rotvec(axis * np.radians(rng.uniform(0, max_tilt_deg)))
    T = pose_matrix(R.as_rotvec(), [rng.uniform(-0.08, 0.08), rng.uniform(-0.06, 0.06), distance])
    return T


def angle_deg(R1, R2):
    return np.degrees(Rotation.from_matrix(R1.T @ R2).magnitude())


@pytest.mark.parametrize("distortion", [None, np.array([-0.15, 0.04, 0.001, -0.001, 0.0])])
def test_pose_on_synthetic_renders(distortion):
    K = default_K()
    rng = np.random.default_rng(3)
    pos, ang = [], []
    for _ in range(6):
        T = tag_pose(rng, rng.uniform(0.3, 0.45))
        img = render_tags({7: (T, 0.04)}, K, distortion=distortion)
        (d,) = detect_tags(img, K, distortion, 0.04)
        assert d.tag_id == 7 and d.extra["refine"] == "ecc"
        pos.append(np.linalg.norm(d.T_camera_tag[:3, 3] - T[:3, 3]))
        ang.append(angle_deg(d.T_camera_tag[:3, :3], T[:3, :3]))
        # corners are reported in the given (distorted) image, OpenCV order TL, TR, BR, BL
        h = 0.02
        obj = np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]])
        import cv2

        uv, _ = cv2.projectPoints(
            obj, cv2.Rodrigues(T[:3, :3])[0], T[:3, 3], K, np.zeros(5) if distortion is None else distortion
        )
        assert np.abs(d.corners_px - uv.reshape(4, 2)).max() < 0.15
    assert np.median(pos) < 1e-3 and max(pos) < 3e-3  # metres
    assert max(ang) < 1.0  # degrees


def test_refinements_all_detect_and_apriltag_offset_removed():
    K = default_K()
    # a generic pose: edges exactly on the pixel grid are a degenerate case for the AprilTag refinement
    T = pose_matrix((FACING * Rotation.from_rotvec([0.1, 0.05, 0.3])).as_rotvec(), [0.02, -0.01, 0.4])
    img = render_tags({3: (T, 0.05)}, K)
    h = 0.025
    uv = (np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]]) @ T[:3, :3].T + T[:3, 3]) @ K.T
    uv = uv[:, :2] / uv[:, 2:]
    for refine in ("ecc", "apriltag", "subpix", "contour", "none"):
        (d,) = detect_tags(img, K, None, 0.05, refine=refine)
        bias = (d.corners_px - uv).mean(axis=0)
        assert np.abs(bias).max() < 0.2, (refine, bias)  # without the -0.5 fix, apriltag is +0.5 px
    (e,) = detect_tags(img, K, None, 0.05, refine="ecc")
    assert np.abs(e.corners_px - uv).max() < 0.05


def test_cube_keypoints_geometry_and_ids():
    T = pose_matrix([0.3, -0.2, 0.9], [0.5, 0.1, 0.2])
    kp = tag_keypoints({"5": (T, 0.04), "2": (np.eye(4), 0.03)}, cube_side=0.06)
    assert kp.source == "apriltag" and kp.frame_id == "base"
    assert kp.ids[:2] == ["2", "2/c0"] and kp.ids[9] == "5" and kp.ids[-1] == "5/c7" and len(kp) == 18
    centre, corners = kp.points[9], kp.points[10:18]
    np.testing.assert_allclose(centre, T[:3, 3])
    local = (corners - T[:3, 3]) @ T[:3, :3]
    np.testing.assert_allclose(local, CUBE_SIGNS * 0.03, atol=1e-12)
    assert tag_keypoints({"2": (np.eye(4), 0.03)}, center_only=True).ids == ["2"]
    np.testing.assert_allclose(np.abs(tag_keypoints({"1": (np.eye(4), 0.03)}, cube_side=None).points[1:]), 0.015)


def _episode(tags, path="scene.mcap", size=(480, 640), color=None, tag_size=None):
    K = default_K(size[1], size[0])
    # looking down from 0.6 m, tilted a little (a tag exactly fronto-parallel and pixel-aligned is
    # the degenerate case of every corner refinement)
    R = Rotation.from_rotvec([np.pi, 0, 0]) * Rotation.from_euler("xy", [8, 5], degrees=True)
    T_base_camera = pose_matrix(R.as_rotvec(), [0.5, 0.0, 0.6])
    cams = {}
    for i, (p, yaw) in tags.items():
        T_base_tag = pose_matrix([0, 0, np.radians(yaw)], p)  # tag lying on the table, z up
        cams[i] = (np.linalg.inv(T_base_camera) @ T_base_tag, 0.04)
    img = render_tags(cams, K, size=size) if color is None else color
    frame = CameraFrame(stamp=0.0, color=img, depth=None, K=K, distortion=None, T_base_camera=T_base_camera)
    meta = {} if tag_size is None else {"tag_size": tag_size}
    return Episode(path=Path(path), role="scene", task="reshelving", metadata=meta, cameras=[frame])


def test_extract_in_base_and_pairing_warns():
    src = _episode(
        {0: ([0.45, -0.05, 0.0], 10.0), 1: ([0.55, 0.06, 0.0], -30.0), 4: ([0.5, 0.1, 0.0], 0.0)}, "demo.mcap"
    )
    tgt = _episode(
        {0: ([0.48, -0.02, 0.0], 40.0), 1: ([0.52, 0.02, 0.0], 5.0), 9: ([0.42, 0.1, 0.0], 0.0)}, "scene.mcap"
    )
    cfg = AprilTagConfig(tag_size=0.04, cube_side=0.05)
    a = extract(src, "apriltag", cfg)
    assert [i for i in a.ids if "/" not in i] == ["0", "1", "4"] and len(a) == 27
    np.testing.assert_allclose(a.points[0], [0.45, -0.05, 0.0], atol=1.5e-3)
    yaw = Rotation.from_quat(a.extra["tags"]["1"]["quaternion"]).as_euler("xyz", degrees=True)[2]
    assert abs(yaw - (-30.0)) < 1.0
    with pytest.warns(UserWarning) as rec:
        s, t = extract_pair(src, tgt, "apriltag", cfg)
    messages = " ".join(str(w.message) for w in rec)
    assert "tag 4 is in the source" in messages and "tag 9 is in the target" in messages
    assert s.ids == t.ids and s.ids[0] == "0" and s.ids[9] == "1" and len(s) == 18
    with pytest.raises(ValueError, match="fewer than the 3 required"), pytest.warns(UserWarning):
        pair_tags(a, extract(tgt, "apriltag", cfg), min_tags=3)


def test_center_only_and_metadata_size():
    ep = _episode({2: ([0.5, 0.0, 0.0], 0.0)}, tag_size=0.04)
    kp = extract(ep, "apriltag", {"center_only": True})
    assert kp.ids == ["2"]
    np.testing.assert_allclose(kp.points[0], [0.5, 0.0, 0.0], atol=1.5e-3)


def test_bad_input_errors_name_episode_and_topic():
    blank = np.full((480, 640, 3), 0, np.uint8)
    with pytest.raises(ValueError, match=r"^black\.mcap: /camera/color\[0\]: image is blank"):
        extract(_episode({}, "black.mcap", color=blank), "apriltag", {"tag_size": 0.04})
    noise = np.random.default_rng(0).integers(0, 255, size=(480, 640, 3), dtype=np.uint8)
    with pytest.raises(ValueError, match=r"^none\.mcap: /camera/color: 0 tag36h11 tag\(s\) found"):
        extract(_episode({}, "none.mcap", color=noise), "apriltag", {"tag_size": 0.04})
    with pytest.raises(ValueError, match=r"^nosize\.mcap: /camera/color: no tag size: give --tag-size"):
        extract(_episode({1: ([0.5, 0, 0], 0)}, "nosize.mcap"), "apriltag")
    ep = _episode({1: ([0.5, 0, 0], 0)}, "nopose.mcap")
    ep.cameras[0].T_base_camera = None
    with pytest.raises(ValueError, match=r"^nopose\.mcap: /tf\[0\]: camera frame has no T_base_camera"):
        extract(ep, "apriltag", {"tag_size": 0.04})
    with pytest.raises(ValueError, match="no camera calibration"):
        detect_tags(noise, None, None, 0.04)


def test_frames_all_averages_detections():
    ep = _episode({3: ([0.5, 0.02, 0.0], 15.0)}, tag_size=0.04)
    ep.cameras.append(ep.cameras[0])
    kp = extract(ep, "apriltag", {"frame": "all"})
    one = extract(ep, "apriltag", {"frame": 0})
    np.testing.assert_allclose(kp.points, one.points, atol=1e-9)
    assert kp.extra["frames"] == [0, 1]


@pytest.mark.skipif(
    not (REPO / "data" / "reshelving" / "scene_0.mcap").is_file(), reason="sample dataset data/ not generated"
)
def test_sample_scenes_match_ground_truth():
    from ptcore.episodes import read_episode

    for f in ("data/reshelving/scene_3.mcap", "data/dressing/scene_4.mcap"):
        ep = read_episode(REPO / f)
        kp = extract(ep, "apriltag", {"center_only": True})
        gt = ep.metadata["ground_truth"]["tags"]
        assert kp.ids == sorted(gt, key=int)
        for i, p in zip(kp.ids, kp.points, strict=False):
            assert np.linalg.norm(p - gt[i]["position"]) < 5e-3
            q = kp.extra["tags"][i]["quaternion"]
            assert (Rotation.from_quat(q).inv() * Rotation.from_quat(gt[i]["quaternion"])).magnitude() < np.radians(2)
