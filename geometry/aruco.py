"""ArUco tags: detection in an image (OpenCV's aruco module) and a tag's pose from its detected corners
through any camera model (the corners are unprojected to rays first, so a fisheye works as a pinhole does).

A tag's frame: origin at the centre of its black square, z its normal (out of the printed face), x to the
right and y up as the tag is printed; corners in ArUco's order (top-left first, clockwise).
"""
from __future__ import annotations

import numpy as np

from . import se3
from .camera import Camera

ARUCO_DICT = "DICT_4X4_50"


def detect_corners(image_rgb: np.ndarray) -> dict[int, np.ndarray]:
    """Every tag of ``ARUCO_DICT`` in an (H, W, 3) uint8 image: id -> its 4 corners (4, 2) in pixels,
    sub-pixel refined."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICT))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    corners, ids, _ = cv2.aruco.ArucoDetector(d, params).detectMarkers(
        cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2GRAY))
    return {} if ids is None else {int(i): c[0].astype(np.float64) for i, c in zip(ids.ravel(), corners)}


def tag_corners(T_frame_tag: np.ndarray, size_m: float) -> np.ndarray:
    """The 4 corners (4, 3) of a tag of side ``size_m`` placed at T_frame_tag, in that frame."""
    h = size_m / 2
    return se3.apply(T_frame_tag, np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)[None])[0]


def tag_pose(corners_px: np.ndarray, camera: Camera, size_m: float) -> np.ndarray:
    """T_cam_tag (4, 4) of one tag from its detected corners (4, 2): the corners' rays through ``camera``
    (any model) as normalised pinhole coordinates, then OpenCV's IPPE for a square refined by
    Levenberg-Marquardt. Raises ValueError where a corner's ray does not point forward."""
    import cv2

    rays = camera.unproject(np.asarray(corners_px, float))
    if np.any(rays[:, 2] <= 1e-6):
        raise ValueError("tag corner ray at or behind the image plane: no pinhole equivalent")
    xy = (rays[:, :2] / rays[:, 2:3]).astype(np.float64)
    obj = tag_corners(np.eye(4), size_m)
    K = np.eye(3)
    ok, rvec, tvec = cv2.solvePnP(obj, xy, K, None, flags=cv2.SOLVEPNP_IPPE_SQUARE)
    if not ok:
        raise ValueError("tag pose: PnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj, xy, K, None, rvec, tvec)
    return se3.make_T(cv2.Rodrigues(rvec)[0], tvec.ravel())
