"""Writers for the files a real Aria capture has after Meta's MPS (facts.md section 3), and the RGB frames.

Conventions: ``T_a_b`` maps frame b to a; the device frame is the left SLAM camera; timestamps are device
time. The RGB frames' capture timestamps are device time *before* the camera's time offset: the image
was exposed at ``t_capture + TimeOffsetSec_Device_Camera``.
"""
from __future__ import annotations

import csv
import json
from pathlib import Path

import cv2
import numpy as np

from geometry.se3 import to_quat_xyzw

TRAJ_COLUMNS = ["graph_uid", "tracking_timestamp_us", "utc_timestamp_ns", "tx_world_device", "ty_world_device",
                "tz_world_device", "qx_world_device", "qy_world_device", "qz_world_device", "qw_world_device",
                "device_linear_velocity_x_device", "device_linear_velocity_y_device",
                "device_linear_velocity_z_device", "angular_velocity_x_device", "angular_velocity_y_device",
                "angular_velocity_z_device", "gravity_x_world", "gravity_y_world", "gravity_z_world", "quality_score"]


def hand_columns() -> list[str]:
    cols = ["tracking_timestamp_us"]
    for side in ("left", "right"):
        cols.append(f"{side}_tracking_confidence")
        for i in range(21):
            cols += [f"{a}_{side}_landmark_{i}_device" for a in ("tx", "ty", "tz")]
    for side in ("left", "right"):
        cols += [f"{a}_{side}_device_wrist" for a in ("tx", "ty", "tz", "qx", "qy", "qz", "qw")]
    for side in ("left", "right"):
        for part in ("palm", "wrist"):
            cols += [f"{a}_{side}_{part}_device" for a in ("nx", "ny", "nz")]
    return cols


def write_trajectory(path: Path, t_us: np.ndarray, T_world_device: np.ndarray, utc_offset_ns: int) -> None:
    """closed_loop_trajectory.csv; velocities by finite differences, in the device frame."""
    path.parent.mkdir(parents=True, exist_ok=True)
    q = to_quat_xyzw(T_world_device)
    p = T_world_device[:, :3, 3]
    dt = np.gradient(t_us * 1e-6)
    v_world = np.gradient(p, axis=0) / dt[:, None]
    R = T_world_device[:, :3, :3]
    v_dev = np.einsum("nji,nj->ni", R, v_world)
    dR = np.einsum("nji,njk->nik", R[:-1], R[1:])
    w = np.zeros_like(p)
    w[:-1] = np.stack([dR[:, 2, 1] - dR[:, 1, 2], dR[:, 0, 2] - dR[:, 2, 0], dR[:, 1, 0] - dR[:, 0, 1]], -1) / (
        2 * dt[:-1, None])
    w[-1] = w[-2]
    with open(path, "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(TRAJ_COLUMNS)
        for i in range(len(t_us)):
            wr.writerow(["sim-graph-0", int(t_us[i]), int(t_us[i]) * 1000 + utc_offset_ns, *np.round(p[i], 7),
                         *np.round(q[i], 9), *np.round(v_dev[i], 6), *np.round(w[i], 6), 0.0, 0.0, -9.81, 1.0])


def write_online_calibration(path: Path, t_us: np.ndarray, params: list[float], T_device_rgb: np.ndarray,
                             time_offset_s: float, utc_offset_ns: int, width: int) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    q = to_quat_xyzw(T_device_rgb[None])[0]
    with open(path, "w") as f:
        for t in t_us:
            rec = {"tracking_timestamp_us": int(t), "utc_timestamp_ns": int(t) * 1000 + utc_offset_ns,
                   "CameraCalibrations": [{
                       "Label": "camera-rgb", "SerialNumber": "sim-rgb-0",
                       "Projection": {"Name": "FisheyeRadTanThinPrism", "Description": "",
                                      "Params": [float(v) for v in params]},
                       "T_Device_Camera": {"Translation": [float(v) for v in T_device_rgb[:3, 3]],
                                           "UnitQuaternion": [float(q[3]), [float(q[0]), float(q[1]), float(q[2])]]},
                       "TimeOffsetSec_Device_Camera": float(time_offset_s),
                       "ValidRadius": float(width)}],
                   "ImuCalibrations": []}
            f.write(json.dumps(rec) + "\n")


def write_hand_tracking(path: Path, t_us: np.ndarray, confidence: np.ndarray, landmarks_device: np.ndarray,
                        T_device_wrist: np.ndarray, palm_normal: np.ndarray, wrist_normal: np.ndarray) -> None:
    """hand_tracking_results.csv for the right hand (the left one is never seen: confidence -1)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    qw = to_quat_xyzw(T_device_wrist)
    with open(path, "w", newline="") as f:
        wr = csv.writer(f)
        wr.writerow(hand_columns())
        for i in range(len(t_us)):
            seen = confidence[i] >= 0
            lm = np.round(landmarks_device[i].reshape(-1), 6) if seen else np.zeros(63)
            wrist = [*np.round(T_device_wrist[i, :3, 3], 6), *np.round(qw[i], 8)] if seen else [0] * 6 + [1]
            pn = np.round(palm_normal[i], 6) if seen else np.zeros(3)
            wn = np.round(wrist_normal[i], 6) if seen else np.zeros(3)
            wr.writerow([int(t_us[i]), -1.0, *np.zeros(63), float(confidence[i]) if seen else -1.0, *lm,
                         0, 0, 0, 0, 0, 0, 1, *wrist, 0, 0, 0, 0, 0, 0, *pn, *wn])


class FrameWriter:
    """RGB frames as Motion-JPEG AVI (``rgb/frames.avi``) plus ``rgb/frame_timestamps.csv``."""

    def __init__(self, folder: Path, width: int, height: int, fps: float, quality: int):
        folder.mkdir(parents=True, exist_ok=True)
        self.folder = folder
        self.vw = cv2.VideoWriter(str(folder / "frames.avi"), cv2.VideoWriter_fourcc(*"MJPG"), fps, (width, height))
        if not self.vw.isOpened():
            raise RuntimeError("OpenCV cannot write MJPG video here")
        self.vw.set(cv2.VIDEOWRITER_PROP_QUALITY, quality)
        self.stamps: list[int] = []

    def write(self, rgb: np.ndarray, capture_ns: int) -> None:
        self.vw.write(cv2.cvtColor(rgb, cv2.COLOR_RGB2BGR))
        self.stamps.append(int(capture_ns))

    def close(self) -> None:
        self.vw.release()
        with open(self.folder / "frame_timestamps.csv", "w", newline="") as f:
            wr = csv.writer(f)
            wr.writerow(["frame_index", "capture_timestamp_ns"])
            for i, s in enumerate(self.stamps):
                wr.writerow([i, s])
