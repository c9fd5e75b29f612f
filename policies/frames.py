"""The policy's orientation frame: the store's camera frame as it is, or a gravity-aligned frame.

``orient="gravity"``: per episode, a rotation R_canon_cam and an origin o (the start hand, camera frame) with
  z_canon = up (minus gravity), x_canon = the horizontal direction from the start hand to the centroid of
  the object points, y_canon = z_canon x x_canon; a point moves as p_canon = R_canon_cam (p_cam - o).
Both sides know gravity in their camera frame: the Aria recording from MPS's gravity_world and the camera
poses, the robot from its phone calibration (the base stands upright). So the policy sees the same numbers
from any camera pose, which is what the paper's 3D augmentation teaches it only approximately (up to
+-30 deg). When the start hand stands within ``MIN_HEADING_M`` of the objects horizontally, the heading is
the camera's optical axis, flattened, instead.
"""
from __future__ import annotations

import numpy as np

MIN_HEADING_M = 0.05


def canonical_frame(object_points: np.ndarray, start_action: np.ndarray, gravity: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """object_points (N, 3), start_action (7,), gravity (3,) all in one camera frame ->
    (R_canon_cam (3, 3), origin_cam (3,))."""
    g = np.asarray(gravity, float)
    if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-6:
        raise ValueError(f"gravity must be a finite non-zero 3-vector, got {g!r}")
    up = -g / np.linalg.norm(g)
    origin = 0.5 * (np.asarray(start_action[0:3], float) + np.asarray(start_action[3:6], float))
    heading = np.asarray(object_points, float).mean(0) - origin
    flat = heading - (heading @ up) * up
    if np.linalg.norm(flat) < MIN_HEADING_M:
        flat = np.array([0.0, 0.0, 1.0]) - up[2] * up
        if np.linalg.norm(flat) < 1e-6:  # a camera looking straight down: its image-up axis instead
            flat = np.array([0.0, -1.0, 0.0]) - (-up[1]) * up
    x = flat / np.linalg.norm(flat)
    y = np.cross(up, x)
    return np.stack([x, y, up]), origin


def to_canonical(points: np.ndarray, actions: np.ndarray, R: np.ndarray, o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """points (N, 3), actions (..., 7) camera frame -> the same in the canonical frame (gripper unchanged)."""
    a = np.array(actions, dtype=np.float64, copy=True)
    a[..., 0:3] = (a[..., 0:3] - o) @ R.T
    a[..., 3:6] = (a[..., 3:6] - o) @ R.T
    return (np.asarray(points, float) - o) @ R.T, a


def from_canonical_action(action: np.ndarray, R: np.ndarray, o: np.ndarray) -> np.ndarray:
    """actions (..., 7) canonical -> camera frame."""
    a = np.array(action, dtype=np.float64, copy=True)
    a[..., 0:3] = a[..., 0:3] @ R + o
    a[..., 3:6] = a[..., 3:6] @ R + o
    return a
