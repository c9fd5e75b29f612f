"""Hand keypoint orders, and the hand drawn as a mask in camera images.

OpenPose / HaMeR / MediaPipe order (21): 0 wrist; 1-4 thumb CMC, MCP, IP, tip; 5-8 index MCP, PIP,
DIP, tip; 9-12 middle; 13-16 ring; 17-20 pinky.

Aria MPS order (21): 0-4 fingertips thumb..pinky; 5 wrist; 6-7 thumb intermediate, distal; 8-10
index proximal, intermediate, distal; 11-13 middle; 14-16 ring; 17-19 pinky; 20 palm centre.
"""
from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from . import se3

if TYPE_CHECKING:
    from .camera import Camera

WRIST, THUMB_CMC, THUMB_TIP, INDEX_MCP, INDEX_TIP, MIDDLE_MCP = 0, 1, 4, 5, 8, 9
OPENPOSE_BONES = [(0, 1), (1, 2), (2, 3), (3, 4), (0, 5), (5, 6), (6, 7), (7, 8), (0, 9), (9, 10), (10, 11),
                  (11, 12), (0, 13), (13, 14), (14, 15), (15, 16), (0, 17), (17, 18), (18, 19), (19, 20)]
# ARIA_FROM_OPENPOSE[i] = OpenPose index of Aria landmark i (-1: Aria's palm centre, no OpenPose twin)
ARIA_FROM_OPENPOSE = np.array([4, 8, 12, 16, 20, 0, 2, 3, 5, 6, 7, 9, 10, 11, 13, 14, 15, 17, 18, 19, -1])


def palm_centre(kp_openpose: np.ndarray) -> np.ndarray:
    """(..., 21, 3) -> (..., 3): mean of the wrist and the four finger MCPs."""
    return kp_openpose[..., [0, 5, 9, 13, 17], :].mean(-2)


def openpose_to_aria(kp: np.ndarray) -> np.ndarray:
    """(..., 21, 3) OpenPose order -> (..., 21, 3) Aria order (landmark 20 = palm centre)."""
    out = kp[..., np.maximum(ARIA_FROM_OPENPOSE, 0), :].copy()
    out[..., 20, :] = palm_centre(kp)
    return out


def aria_to_openpose(kp_aria: np.ndarray) -> np.ndarray:
    """(..., 21, 3) Aria order -> (..., 21, 3) OpenPose order. Aria has no thumb CMC: it is placed
    between the wrist and the thumb MCP (an approximation, flagged in the docs)."""
    out = np.zeros_like(kp_aria)
    for a, o in enumerate(ARIA_FROM_OPENPOSE):
        if o >= 0:
            out[..., o, :] = kp_aria[..., a, :]
    out[..., 1, :] = 0.5 * (out[..., 0, :] + out[..., 2, :])
    return out


def hand_masks(kp_cam0: np.ndarray, valid: np.ndarray, T_cam_cam0: np.ndarray, camera: "Camera",
               radius_m: float, margin_px: float) -> np.ndarray:
    """(F, H, W) uint8 masks of the hand: every bone of kp_cam0 (F, 21, 3) drawn as a thick line in each
    frame (camera poses T_cam_cam0 (F, 4, 4)); frames with an invalid hand get an empty mask."""
    import cv2

    F = len(kp_cam0)
    masks = np.zeros((F, camera.height, camera.width), np.uint8)
    for f in range(F):
        if not valid[f]:
            continue
        kp = se3.apply(T_cam_cam0[f], kp_cam0[f][None])[0]
        uv, ok = camera.project(kp)
        f_px = camera.params[0]
        for a, b in OPENPOSE_BONES:
            if not (np.isfinite(uv[a]).all() and np.isfinite(uv[b]).all()):
                continue
            depth = max(min(kp[a, 2], kp[b, 2]), 0.05)
            r = int(np.ceil(f_px * radius_m / depth + margin_px))
            cv2.line(masks[f], tuple(np.round(uv[a]).astype(int)), tuple(np.round(uv[b]).astype(int)), 255, 2 * r)
        for j in range(21):
            if np.isfinite(uv[j]).all():
                r = int(np.ceil(f_px * radius_m / max(kp[j, 2], 0.05) + margin_px))
                cv2.circle(masks[f], tuple(np.round(uv[j]).astype(int)), r, 255, -1)
    return masks
