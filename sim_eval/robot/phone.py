"""The phone-like static RGB-D camera of the robot scene, and its calibration from a rendered ArUco tag.

The camera is a pinhole (default 640x480). Its pose in the robot frame is found once per evaluation as
the paper does with its phone: ArUco tags at known poses in the robot frame are detected with OpenCV's aruco
module and one PnP over all their corners gives ``T_robot_cam``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry import se3
from geometry.camera import Camera, pinhole

ARUCO_DICT = "DICT_4X4_50"


@dataclass(frozen=True)
class PhoneParams:
    """The phone's RGB-D camera and how it errs (``sensor=False``: the renderer's exact images).

    Depth as an iPhone's LiDAR gives it: ARKit's ``sceneDepth`` map is 256 x 192 (Apple's ARKit
    documentation), upsampled here to the RGB frame; its noise grows with range, sigma = ``depth_sigma_1m``
    x z^2 (about 1 cm at 1 m); at depth edges (a jump over ``edge_m`` within a depth pixel's neighbours) a
    ``hole_fraction`` of the pixels read nothing (NaN) and the rest are flying pixels, a random mix of the
    near and far depth. RGB: Gaussian sensor noise of ``rgb_noise_dn`` grey levels after a slight blur
    (``rgb_blur_px``, the optics)."""

    width: int = 640
    height: int = 480
    fovy_deg: float = 55.0
    sensor: bool = True
    depth_width: int = 256
    depth_height: int = 192
    depth_sigma_1m: float = 0.01
    edge_m: float = 0.05
    hole_fraction: float = 0.3
    rgb_noise_dn: float = 2.0
    rgb_blur_px: float = 0.7

    def camera(self) -> Camera:
        f = 0.5 * self.height / np.tan(np.radians(self.fovy_deg) / 2)
        return pinhole(f, f, (self.width - 1) / 2, (self.height - 1) / 2, self.width, self.height)


def sensor_images(rgb: np.ndarray, depth: np.ndarray, p: PhoneParams, rng: np.random.Generator
                  ) -> tuple[np.ndarray, np.ndarray]:
    """What the phone measures of a rendered RGB (H, W, 3) uint8 and z-depth (H, W) metres: (rgb, depth
    with NaN holes), the error model of ``PhoneParams``."""
    import cv2

    if not p.sensor:
        return rgb, depth
    H, W = depth.shape
    low = cv2.resize(depth.astype(np.float32), (p.depth_width, p.depth_height), interpolation=cv2.INTER_NEAREST)
    k = np.ones((3, 3), np.uint8)
    near, far = cv2.erode(low, k), cv2.dilate(low, k)
    edge = (far - near) > p.edge_m
    u = rng.random(low.shape).astype(np.float32)
    hole = edge & (rng.random(low.shape) < p.hole_fraction)
    low = np.where(edge, u * near + (1 - u) * far, low)  # flying pixels between the two surfaces
    low = low + rng.normal(0, 1, low.shape).astype(np.float32) * p.depth_sigma_1m * low ** 2
    up = cv2.resize(low, (W, H), interpolation=cv2.INTER_LINEAR).astype(np.float64)
    holes = cv2.resize(hole.astype(np.uint8), (W, H), interpolation=cv2.INTER_NEAREST) > 0
    up[holes] = np.nan
    img = cv2.GaussianBlur(rgb, (0, 0), p.rgb_blur_px) if p.rgb_blur_px > 0 else rgb
    img = np.clip(img.astype(np.float64) + rng.normal(0, p.rgb_noise_dn, img.shape), 0, 255).astype(np.uint8)
    return img, up


def marker_png(marker_id: int = 0, pixels: int = 480, border_bits: int = 1) -> bytes:
    """The tag as a PNG with a white margin (MuJoCo texture)."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICT))
    img = cv2.aruco.generateImageMarker(d, marker_id, pixels, borderBits=border_bits)
    img = cv2.copyMakeBorder(img, pixels // 6, pixels // 6, pixels // 6, pixels // 6, cv2.BORDER_CONSTANT, value=255)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    return buf.tobytes()


def tag_geom_xml(T_robot_tag: np.ndarray, size_m: float, name: str = "aruco0") -> tuple[str, str]:
    """(asset xml, geom xml) of a thin box showing the tag, centred on T_robot_tag (tag's z = its normal).
    ``size_m`` is the black square's side; the texture's white margin makes the box 4/3 of it."""
    from scipy.spatial.transform import Rotation

    half = size_m * (4.0 / 3.0) / 2
    x, y, z, w = Rotation.from_matrix(T_robot_tag[:3, :3]).as_quat()
    p = T_robot_tag[:3, 3]
    asset = (f'<texture name="tex_{name}" type="2d" file="{name}.png"/>'
             f'<material name="mat_{name}" texture="tex_{name}" texuniform="false" specular="0" shininess="0"/>')
    geom = (f'<geom name="{name}" type="box" size="{half} {half} 0.0005" pos="{p[0]} {p[1]} {p[2]}" '
            f'quat="{w} {x} {y} {z}" material="mat_{name}" contype="0" conaffinity="0"/>')
    return asset, geom


def mujoco_camera_xml(T_robot_cam: np.ndarray, p: PhoneParams, name: str = "phone") -> str:
    """A MuJoCo camera at an OpenCV pose (x right, y down, z forward)."""
    R = T_robot_cam[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # MuJoCo cameras look along -z, y up
    pos = T_robot_cam[:3, 3]
    xy = " ".join(f"{v:.9f}" for v in np.concatenate([R[:, 0], R[:, 1]]))
    return f'<camera name="{name}" pos="{pos[0]} {pos[1]} {pos[2]}" xyaxes="{xy}" fovy="{p.fovy_deg}"/>'


def detect_corners(image_rgb: np.ndarray) -> dict[int, np.ndarray]:
    """Every tag of the dictionary in the image: id -> its 4 corners (4, 2), sub-pixel refined."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICT))
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    corners, ids, _ = cv2.aruco.ArucoDetector(d, params).detectMarkers(
        cv2.cvtColor(np.ascontiguousarray(image_rgb), cv2.COLOR_RGB2GRAY))
    return {} if ids is None else {int(i): c[0].astype(np.float64) for i, c in zip(ids.ravel(), corners)}


def tag_corners(T_robot_tag: np.ndarray, size_m: float) -> np.ndarray:
    """The 4 corners (4, 3) of a tag in the robot frame, in ArUco's order (top-left first, clockwise)."""
    h = size_m / 2
    return se3.apply(T_robot_tag, np.array([[-h, h, 0], [h, h, 0], [h, -h, 0], [-h, -h, 0]], float)[None])[0]


def calibrate(image_rgb: np.ndarray, camera: Camera, tags: dict[int, np.ndarray], size_m: float) -> np.ndarray:
    """T_robot_cam from one image of tags at known robot-frame poses ``tags`` (id -> T_robot_tag): one PnP
    over every seen tag's corners (IPPE start from the largest tag, then Levenberg-Marquardt on all)."""
    import cv2

    seen = detect_corners(image_rgb)
    ids = [i for i in tags if i in seen]
    if not ids:
        raise RuntimeError(f"ArUco calibration: none of the tags {sorted(tags)} is visible in the phone image")
    obj = np.concatenate([tag_corners(tags[i], size_m) for i in ids])
    img = np.concatenate([seen[i] for i in ids])
    fx, fy, cx, cy = camera.params
    K = np.array([[fx, 0, cx], [0, fy, cy], [0, 0, 1.0]])
    ok, rvec, tvec = cv2.solvePnP(obj, img, K, None, flags=cv2.SOLVEPNP_SQPNP)
    if not ok:
        raise RuntimeError("ArUco calibration: PnP failed")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, K, None, rvec, tvec)
    return se3.inv(se3.make_T(cv2.Rodrigues(rvec)[0], tvec.ravel()))
