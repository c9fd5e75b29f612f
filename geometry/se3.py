"""SE(3) helpers. ``T_a_b`` (4, 4) maps points in frame b to frame a. Quaternions are (x, y, z, w)."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp


def make_T(R: np.ndarray, t: np.ndarray) -> np.ndarray:
    """(..., 3, 3), (..., 3) -> (..., 4, 4)."""
    R, t = np.asarray(R, float), np.asarray(t, float)
    T = np.zeros(R.shape[:-2] + (4, 4))
    T[..., :3, :3] = R
    T[..., :3, 3] = t
    T[..., 3, 3] = 1.0
    return T


def inv(T: np.ndarray) -> np.ndarray:
    """Inverse of rigid transforms (..., 4, 4)."""
    R = T[..., :3, :3]
    Rt = np.swapaxes(R, -1, -2)
    return make_T(Rt, -np.einsum("...ij,...j->...i", Rt, T[..., :3, 3]))


def apply(T: np.ndarray, p: np.ndarray) -> np.ndarray:
    """Apply T (..., 4, 4) to points p (..., N, 3) -> (..., N, 3)."""
    return np.einsum("...ij,...nj->...ni", T[..., :3, :3], p) + T[..., None, :3, 3]


def from_quat_xyzw(q: np.ndarray, t: np.ndarray) -> np.ndarray:
    return make_T(Rotation.from_quat(np.asarray(q, float).reshape(-1, 4)).as_matrix().reshape(np.shape(q)[:-1] + (3, 3)), t)


def to_quat_xyzw(T: np.ndarray) -> np.ndarray:
    flat = T.reshape(-1, 4, 4)
    return Rotation.from_matrix(flat[:, :3, :3]).as_quat().reshape(T.shape[:-2] + (4,))


def interpolate(times: np.ndarray, T: np.ndarray, query: np.ndarray) -> np.ndarray:
    """Interpolate poses ``T`` (N, 4, 4) at ``times`` (N,) (increasing) to ``query`` (M,) on SE(3):
    slerp for rotations, linear for translations. Query times must lie inside [times[0], times[-1]]."""
    times, query = np.asarray(times, float), np.asarray(query, float)
    if np.any(np.diff(times) <= 0):
        raise ValueError("pose times must be strictly increasing")
    if query.min() < times[0] - 1e-12 or query.max() > times[-1] + 1e-12:
        raise ValueError(f"query times [{query.min()}, {query.max()}] outside [{times[0]}, {times[-1]}]")
    query = np.clip(query, times[0], times[-1])
    R = Slerp(times, Rotation.from_matrix(T[:, :3, :3]))(query).as_matrix()
    t = np.stack([np.interp(query, times, T[:, :3, 3][:, k]) for k in range(3)], -1)
    return make_T(R, t)


def interpolate_pairs(T0: np.ndarray, T1: np.ndarray, w: np.ndarray) -> np.ndarray:
    """Per row, the pose a fraction ``w`` (N,) of the way from T0 (N, 4, 4) to T1 (N, 4, 4) on SE(3):
    R0 exp(w log(R0^T R1)) for rotations, linear for translations."""
    R0 = Rotation.from_matrix(T0[:, :3, :3])
    rel = (R0.inv() * Rotation.from_matrix(T1[:, :3, :3])).as_rotvec()
    R = (R0 * Rotation.from_rotvec(rel * w[:, None])).as_matrix()
    t = (1 - w)[:, None] * T0[:, :3, 3] + w[:, None] * T1[:, :3, 3]
    return make_T(R, t)


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray = np.array([0.0, 0.0, 1.0])) -> np.ndarray:
    """T_world_cam (..., 4, 4) of an OpenCV camera (x right, y down, z forward) at ``eye`` (..., 3) looking at
    ``target`` (..., 3)."""
    z = np.asarray(target, float) - np.asarray(eye, float)
    z = z / np.linalg.norm(z, axis=-1, keepdims=True)
    x = np.cross(z, up)
    x = x / np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    return make_T(np.stack([x, y, z], -1), np.broadcast_to(eye, z.shape))


def rotation_about(axis: np.ndarray, angle: float) -> np.ndarray:
    """The rotation (3, 3) by ``angle`` (rad) about the unit vector ``axis`` (3,), right-handed."""
    return Rotation.from_rotvec(float(angle) * np.asarray(axis, float)).as_matrix()


def rot_angle_deg(R: np.ndarray) -> np.ndarray:
    """Rotation angle (degrees) of (..., 3, 3)."""
    c = (np.trace(R, axis1=-2, axis2=-1) - 1.0) / 2.0
    return np.degrees(np.arccos(np.clip(c, -1.0, 1.0)))
