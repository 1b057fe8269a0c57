"""Detecting tag36h11 markers with OpenCV ``cv2.aruco`` and their poses in the camera frame (IPPE).

Corners as detected are in OpenCV's order: top-left, top-right, bottom-right, bottom-left of the
printed marker (clockwise in the image); the tag frame is OpenCV's (origin at the tag centre, x to the
right and y up on the printed marker, z out of the marker face). The keypoints made from the poses are
:mod:`ptcore.keypoints.apriltag`'s.
"""

from __future__ import annotations

import warnings
from dataclasses import dataclass, field

import numpy as np

from ptcore.keypoints._geometry import check_calibration

__all__ = ["TagDetection", "detect_tags", "check_tag_size", "REFINE"]

# OpenCV corner refinement run inside the detector, per ``refine`` option ("ecc" detects unrefined,
# then aligns the whole marker pattern, see _ecc_corners)
REFINE = {
    "ecc": "CORNER_REFINE_NONE",
    "apriltag": "CORNER_REFINE_APRILTAG",
    "subpix": "CORNER_REFINE_SUBPIX",
    "contour": "CORNER_REFINE_CONTOUR",
    "none": "CORNER_REFINE_NONE",
}


@dataclass
class TagDetection:
    """One detected tag with its pose in the camera frame.

    corners_px: (4, 2) image corners (OpenCV order, see module docstring)
    T_camera_tag: (4, 4); reprojection_error: RMS pixels of the 4 corners under the estimated pose
    """

    tag_id: int
    corners_px: np.ndarray
    T_camera_tag: np.ndarray
    size: float
    reprojection_error: float = 0.0
    extra: dict = field(default_factory=dict)


def _gray(image: np.ndarray) -> np.ndarray:
    # heavy, imported on first use: OpenCV
    import cv2

    if image is None:
        raise ValueError("no colour image")
    image = np.asarray(image)
    if image.ndim == 3 and image.shape[2] == 3:
        image = cv2.cvtColor(np.ascontiguousarray(image, dtype=np.uint8), cv2.COLOR_RGB2GRAY)
    elif image.ndim == 3 and image.shape[2] == 1:
        image = image[:, :, 0]
    if image.ndim != 2:
        raise ValueError(f"image must be (H, W) or (H, W, 3), got shape {image.shape}")
    if image.dtype != np.uint8:
        image = np.clip(image, 0, 255).astype(np.uint8)
    if int(image.max()) - int(image.min()) < 10:
        raise ValueError(f"image is blank (all pixels within {int(image.min())}..{int(image.max())})")
    return image


def _detector(refine: str):
    # heavy, imported on first use: OpenCV
    import cv2

    if refine not in REFINE:
        raise ValueError(f"refine must be one of {sorted(REFINE)}, got {refine!r}")
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = getattr(cv2.aruco, REFINE[refine])
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    return cv2.aruco.ArucoDetector(dictionary, params)


def check_tag_size(tag_size, name: str = "tag_size"):
    """A positive edge length in metres, or a ``{tag_id: size}`` dict of them; None passes."""
    if tag_size is None:
        return None
    values = tag_size.values() if isinstance(tag_size, dict) else [tag_size]
    for v in values:
        if (
            isinstance(v, (bool, np.bool_))
            or not isinstance(v, (int, float, np.integer, np.floating))
            or not (np.isfinite(v) and v > 0)
        ):
            raise ValueError(
                f"{name}: expected a positive edge length in metres (or {{tag_id: size}}), got {tag_size!r}"
            )
    return tag_size


def _size_of(tag_size, tag_id: int) -> float:
    if isinstance(tag_size, dict):
        for key in (tag_id, str(tag_id)):
            if key in tag_size:
                return float(tag_size[key])
        raise ValueError(f"no tag size for tag {tag_id} (sizes given for {sorted(map(str, tag_size))})")
    if tag_size is None:
        raise ValueError("no tag size: give --tag-size METRES (edge of the black square)")
    return float(tag_size)


def _marker_template(tag_id: int, ppb: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Marker with a 1-bit white border at ``ppb`` px per bit; mask (half a bit of the border); corner coords."""
    # heavy, imported on first use: OpenCV
    import cv2

    d = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_APRILTAG_36h11)
    tpl = np.full((10 * ppb, 10 * ppb), 255, np.uint8)
    tpl[ppb : 9 * ppb, ppb : 9 * ppb] = cv2.aruco.generateImageMarker(d, int(tag_id), 8 * ppb, borderBits=1)
    mask = np.zeros_like(tpl)
    h = ppb // 2
    mask[h : 10 * ppb - h, h : 10 * ppb - h] = 255
    corners = np.array([[ppb, ppb], [9 * ppb, ppb], [9 * ppb, 9 * ppb], [ppb, 9 * ppb]], np.float64) - 0.5
    return tpl, mask, corners


def _ecc_corners(gray: np.ndarray, tag_id: int, corners: np.ndarray) -> np.ndarray | None:
    """Refine the 4 corners by aligning the known marker pattern to the image (ECC, homography model).

    Uses every edge of the code, not just the outline; returns None when ECC does not converge or the
    result moves a corner by more than 2 px (the caller then keeps sub-pixel corners).
    """
    # heavy, imported on first use: OpenCV
    import cv2

    side = float(np.mean(np.linalg.norm(corners - np.roll(corners, -1, axis=0), axis=1)))
    ppb = int(np.clip(np.ceil(side / 4.0), 4, 16))  # template at ~2x the image scale
    tpl, mask, tc = _marker_template(tag_id, ppb)
    H = cv2.getPerspectiveTransform(tc.astype(np.float32), corners.astype(np.float32)).astype(np.float32)
    criteria = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-7)
    try:
        cc, H = cv2.findTransformECCWithMask(
            tpl.astype(np.float32),
            gray.astype(np.float32),
            mask,
            np.full(gray.shape, 255, np.uint8),
            H,
            cv2.MOTION_HOMOGRAPHY,
            criteria,
            1,
        )
    except cv2.error:
        return None
    refined = cv2.perspectiveTransform(tc.reshape(-1, 1, 2), H.astype(np.float64)).reshape(4, 2)
    if cc < 0.5 or not np.all(np.isfinite(refined)) or np.abs(refined - corners).max() > 2.0:
        return None
    return refined


def detect_tags(
    image, K, distortion=None, tag_size: float | dict | None = None, refine: str = "ecc"
) -> list[TagDetection]:
    """Detect tag36h11 markers in ``image`` and estimate their poses (camera frame), sorted by id.

    image: (H, W, 3) uint8 RGB or (H, W) grey; K (3, 3); distortion (k,) plumb_bob or None;
    tag_size: black-square edge in metres (float or ``{id: size}``); refine: see :class:`AprilTagConfig`.
    Returns ``[]`` when no tag is found; raises ValueError for a blank image.
    A tag id seen twice keeps the detection with the larger image area.
    ``corners_px`` are in the given (distorted) image, OpenCV's pixel convention (centre of the top-left pixel = (0,
    0)).
    """
    # heavy, imported on first use: OpenCV
    import cv2

    check_tag_size(tag_size)
    gray = _gray(image)
    K, distortion = check_calibration(K, distortion)
    detector = _detector(refine)
    if refine == "ecc" and distortion is not None:
        # ECC's homography model holds on the pinhole image: detect and refine there
        work = cv2.undistort(gray, K, distortion)
    else:
        work = gray
    corners, ids, _ = detector.detectMarkers(work)
    if ids is None or len(ids) == 0:
        return []
    best: dict[int, np.ndarray] = {}
    for c, i in zip(corners, np.asarray(ids).ravel(), strict=False):
        c = np.asarray(c, dtype=np.float64).reshape(4, 2)
        i = int(i)
        if i not in best or cv2.contourArea(c.astype(np.float32)) > cv2.contourArea(best[i].astype(np.float32)):
            best[i] = c
    out = []
    for tag_id in sorted(best):
        c = best[tag_id]
        method = refine
        if refine == "apriltag":
            c = c - 0.5  # the AprilTag refinement puts pixel centres at +0.5 (AprilRobotics/apriltag#121)
        elif refine == "ecc":
            e = _ecc_corners(work, tag_id, c)
            if e is None:
                c = (
                    cv2.cornerSubPix(
                        work,
                        c.astype(np.float32).reshape(-1, 1, 2),
                        (3, 3),
                        (-1, -1),
                        (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 30, 0.01),
                    )
                    .reshape(4, 2)
                    .astype(np.float64)
                )
                method = "subpix"
            else:
                c = e
        if refine == "ecc" and distortion is not None:
            pinhole, dist = c, np.zeros(5)
            # report corners in the original (distorted) image
            rays = np.column_stack([(c - K[:2, 2]) / np.diag(K)[:2], np.ones(4)])
            c_img, _ = cv2.projectPoints(rays, np.zeros(3), np.zeros(3), K, distortion)
            c = c_img.reshape(4, 2)
        else:
            pinhole, dist = c, (np.zeros(5) if distortion is None else distortion)
        try:
            s = _size_of(tag_size, tag_id)
        except ValueError:
            if not isinstance(tag_size, dict):
                raise
            warnings.warn(
                f"tag {tag_id} found but its size is unknown (sizes given for "
                f"{', '.join(sorted(map(str, tag_size)))}): skipped",
                stacklevel=2,
            )
            continue
        h = s / 2.0
        obj = np.array([[-h, h, 0.0], [h, h, 0.0], [h, -h, 0.0], [-h, -h, 0.0]])
        n, rvecs, tvecs, errs = cv2.solvePnPGeneric(obj, pinhole, K, dist, flags=cv2.SOLVEPNP_IPPE_SQUARE)
        if n == 0:
            continue
        k = int(np.argmin(np.asarray(errs).ravel()))
        R, _ = cv2.Rodrigues(rvecs[k])
        T = np.eye(4)
        T[:3, :3] = R
        T[:3, 3] = np.asarray(tvecs[k]).ravel()
        if T[2, 3] <= 0:
            continue
        out.append(TagDetection(tag_id, c, T, s, float(np.asarray(errs).ravel()[k]), extra={"refine": method}))
    return out
