"""The phone-like static RGB-D camera of the robot scene, and its calibration from a rendered ArUco tag.

The camera is a pinhole (default 640x480). Its pose in the robot frame is found once per evaluation as
the paper does with its phone: ArUco tags at known poses in the robot frame are detected with OpenCV's aruco
module and one PnP over all their corners gives ``T_robot_cam``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry import se3
from geometry.aruco import detect_corners, tag_corners
from geometry.camera import Camera, pinhole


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


def mujoco_camera_xml(T_robot_cam: np.ndarray, p: PhoneParams, name: str = "phone") -> str:
    """A MuJoCo camera at an OpenCV pose (x right, y down, z forward)."""
    R = T_robot_cam[:3, :3] @ np.diag([1.0, -1.0, -1.0])  # MuJoCo cameras look along -z, y up
    pos = T_robot_cam[:3, 3]
    xy = " ".join(f"{v:.9f}" for v in np.concatenate([R[:, 0], R[:, 1]]))
    return f'<camera name="{name}" pos="{pos[0]} {pos[1]} {pos[2]}" xyaxes="{xy}" fovy="{p.fovy_deg}"/>'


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
