"""Reading one Aria recording folder (simulated or real, after MPS) with Meta's own readers, validated.

Every problem raises ``RecordingError`` naming the file and the cause.
"""
from __future__ import annotations

import csv
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from geometry.camera import Camera, fisheye624

TRAJECTORY = "mps/slam/closed_loop_trajectory.csv"
CALIBRATION = "mps/slam/online_calibration.jsonl"
HANDS = "mps/hand_tracking/hand_tracking_results.csv"
HANDS_OLD = "mps/hand_tracking/wrist_and_palm_poses.csv"
FRAMES = "rgb/frames.avi"
FRAME_TIMES = "rgb/frame_timestamps.csv"
HAND_MODEL = "hand_model/keypoints.npz"


class RecordingError(ValueError):
    def __init__(self, path: Path, cause: str):
        super().__init__(f"{path}: {cause}")
        self.path = path


def _need(path: Path) -> Path:
    if not path.is_file():
        raise RecordingError(path, "missing file")
    return path


def _header(path: Path) -> list[str]:
    with open(path, newline="") as f:
        try:
            return next(csv.reader(f))
        except StopIteration:
            raise RecordingError(path, "empty file") from None


def _check_columns(path: Path, required: list[str]) -> None:
    head = set(_header(path))
    missing = [c for c in required if c not in head]
    if missing:
        raise RecordingError(path, f"wrong columns: missing {missing[:5]}{' ...' if len(missing) > 5 else ''}")


def _check_times(path: Path, t: np.ndarray, what: str) -> None:
    if len(t) < 2:
        raise RecordingError(path, f"fewer than 2 {what}")
    if not np.all(np.isfinite(t)):
        raise RecordingError(path, f"NaN {what} timestamps")
    bad = np.nonzero(np.diff(t) <= 0)[0]
    if len(bad):
        raise RecordingError(path, f"non-monotonic {what} timestamps at row {int(bad[0]) + 2}")


@dataclass
class Trajectory:
    t_s: np.ndarray  # (N,) device time
    T_world_device: np.ndarray  # (N, 4, 4)
    gravity_world: np.ndarray  # (3,) unit direction of gravity in the world frame (MPS: usually (0, 0, -1))


def read_trajectory(folder: Path) -> Trajectory:
    from projectaria_tools.core import mps

    path = _need(folder / TRAJECTORY)
    _check_columns(path, ["tracking_timestamp_us", "tx_world_device", "ty_world_device", "tz_world_device",
                          "qx_world_device", "qy_world_device", "qz_world_device", "qw_world_device"])
    try:
        poses = mps.read_closed_loop_trajectory(str(path))
    except Exception as e:  # noqa: BLE001 - the reader's own words
        raise RecordingError(path, f"unreadable ({e})") from e
    with open(path) as f:
        rows = sum(1 for _ in f) - 1
    if len(poses) != rows:  # the reader stops at the first malformed row (and only logs it)
        with open(path) as f:
            bad = f.readlines()[len(poses) + 1]
        cause = "NaN value" if "nan" in bad.lower() else "malformed value"
        raise RecordingError(path, f"{cause} at row {len(poses) + 2} (only {len(poses)} of {rows} poses parsed)")
    if not poses:
        raise RecordingError(path, "no poses")
    t = np.array([p.tracking_timestamp.total_seconds() for p in poses])
    T = np.stack([p.transform_world_device.to_matrix() for p in poses])
    if not np.all(np.isfinite(T)):
        row = int(np.nonzero(~np.all(np.isfinite(T.reshape(len(T), -1)), 1))[0][0]) + 2
        raise RecordingError(path, f"NaN pose values at row {row}")
    _check_times(path, t, "trajectory")
    g = np.mean([np.asarray(p.gravity_world, float) for p in poses], 0)
    if not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1.0:  # m/s^2; a missing column reads as zeros
        raise RecordingError(path, f"no usable gravity vector (mean gravity_world {np.round(g, 3).tolist()} m/s^2)")
    return Trajectory(t, T, g / np.linalg.norm(g))


@dataclass
class RgbCalibration:
    camera: Camera
    T_device_cam: np.ndarray  # (4, 4)
    time_offset_s: float  # image exposed at capture timestamp + this


def read_calibration(folder: Path, width: int, height: int, label: str = "camera-rgb") -> RgbCalibration:
    from projectaria_tools.core import mps

    path = _need(folder / CALIBRATION)
    try:
        calibs = mps.read_online_calibration(str(path))
    except Exception as e:  # noqa: BLE001
        raise RecordingError(path, f"unreadable ({e})") from e
    cams = [c.get_camera_calib(label) for c in calibs]
    cams = [c for c in cams if c is not None]
    if not cams:
        raise RecordingError(path, f"no {label!r} calibration")
    c = cams[len(cams) // 2]  # online calibration drifts slowly: take the middle record
    params = np.asarray(c.get_projection_params(), float)
    if len(params) != 15 or not np.all(np.isfinite(params)):
        raise RecordingError(path, f"{label}: expected 15 finite Fisheye624 parameters, got {params}")
    # calibration at the recording's resolution (Aria calibrates at 1408 px; frames may be smaller)
    native = float(c.get_image_size()[0])
    cal_w = native if native and abs(params[1] * 2 - native) < 0.2 * native else float(width)
    cam = fisheye624(params, int(round(cal_w)), int(round(cal_w)))
    if cam.width != width:
        cam = cam.scaled(width, height)
    T = np.asarray(c.get_transform_device_camera().to_matrix(), float)
    return RgbCalibration(cam, T, float(c.get_time_offset_sec_device_camera()))


@dataclass
class HandTrack:
    t_s: np.ndarray  # (M,)
    confidence: np.ndarray  # (M,) -1 when not seen
    landmarks_device: np.ndarray  # (M, 21, 3) Aria order
    T_device_wrist: np.ndarray  # (M, 4, 4)
    palm_normal_device: np.ndarray  # (M, 3)
    wrist_normal_device: np.ndarray  # (M, 3)


def read_hands(folder: Path, side: str = "right") -> HandTrack:
    from projectaria_tools.core.mps import hand_tracking as ht

    path = folder / HANDS
    if not path.is_file():
        raise RecordingError(path, "missing file" + (f" (only the older {HANDS_OLD}, which holds no landmarks)"
                                                      if (folder / HANDS_OLD).is_file() else ""))
    _check_columns(path, ["tracking_timestamp_us", f"{side}_tracking_confidence",
                          f"tx_{side}_landmark_0_device", f"qw_{side}_device_wrist", f"nx_{side}_palm_device"])
    try:
        rows = ht.read_hand_tracking_results(str(path))
    except Exception as e:  # noqa: BLE001
        raise RecordingError(path, f"unreadable ({e})") from e
    M = len(rows)
    t = np.array([r.tracking_timestamp.total_seconds() for r in rows])
    _check_times(path, t, "hand tracking")
    conf = np.full(M, -1.0)
    lm = np.zeros((M, 21, 3))
    Tw = np.tile(np.eye(4), (M, 1, 1))
    pn, wn = np.zeros((M, 3)), np.zeros((M, 3))
    for i, r in enumerate(rows):
        h = r.right_hand if side == "right" else r.left_hand
        if h is None:
            continue
        conf[i] = h.confidence
        lm[i] = np.asarray(h.landmark_positions_device)
        Tw[i] = h.transform_device_wrist.to_matrix()
        n = h.wrist_and_palm_normal_device
        if n is not None:
            pn[i], wn[i] = n.palm_normal_device, n.wrist_normal_device
    seen = conf >= 0
    if not np.all(np.isfinite(lm[seen])) or not np.all(np.isfinite(Tw[seen])):
        raise RecordingError(path, "NaN hand values")
    return HandTrack(t, conf, lm, Tw, pn, wn)


def read_hand_confidence(folder: Path, side: str = "right") -> tuple[np.ndarray, np.ndarray]:
    """Only (t_s, confidence): cheap, for segmenting a recording into demonstrations."""
    path = _need(folder / HANDS)
    head = _header(path)
    try:
        it, ic = head.index("tracking_timestamp_us"), head.index(f"{side}_tracking_confidence")
    except ValueError:
        raise RecordingError(path, f"wrong columns: no tracking_timestamp_us / {side}_tracking_confidence") from None
    data = np.loadtxt(path, delimiter=",", skiprows=1, usecols=(it, ic), ndmin=2)
    _check_times(path, data[:, 0], "hand tracking")
    return data[:, 0] * 1e-6, data[:, 1]


@dataclass
class FrameIndex:
    """Which frames of a recording's RGB stream a demonstration spans, without decoding any."""

    index: np.ndarray  # (T,) int64 positions in the RGB stream, ascending
    capture_ns: np.ndarray  # (T,) int64 device time
    width: int
    height: int


def _in_segment(stamps: np.ndarray, start_ns: int | None, end_ns: int | None) -> np.ndarray:
    """(T,) bool: the timestamps (ns) inside [start_ns, end_ns]; an open end where None."""
    keep = np.ones(len(stamps), bool)
    if start_ns is not None:
        keep &= stamps >= start_ns
    if end_ns is not None:
        keep &= stamps <= end_ns
    return keep


def read_frame_index(folder: Path, start_ns: int | None = None, end_ns: int | None = None) -> FrameIndex:
    """The RGB frames inside [start_ns, end_ns] (device time): their stream positions, times and the image
    size. The video's packets are counted (not decoded) so that a truncated one fails here, at ingest."""
    vrs = sorted(folder.glob("*.vrs"))
    if vrs:
        return _vrs_index(vrs[0], start_ns, end_ns)
    import cv2

    tpath = _need(folder / FRAME_TIMES)
    _check_columns(tpath, ["frame_index", "capture_timestamp_ns"])
    stamps = np.loadtxt(tpath, delimiter=",", skiprows=1, usecols=(1,), dtype=np.int64, ndmin=1)
    _check_times(tpath, stamps.astype(float), "frame")
    vpath = _need(folder / FRAMES)
    cap = cv2.VideoCapture(str(vpath))
    if not cap.isOpened():
        raise RecordingError(vpath, "not a readable video")
    n = 0
    while n < len(stamps) and cap.grab():
        n += 1
    width, height = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
    cap.release()
    if n < len(stamps):
        raise RecordingError(vpath, f"truncated video: {n} frames in it, {tpath.name} lists {len(stamps)}")
    keep = _in_segment(stamps, start_ns, end_ns)
    if not keep.any():
        raise RecordingError(tpath, f"no overlap between the frames [{stamps[0] * 1e-9:.3f}, {stamps[-1] * 1e-9:.3f}] s "
                                    f"and the demonstration segment [{(start_ns or 0) * 1e-9:.3f}, "
                                    f"{(end_ns or 0) * 1e-9:.3f}] s found in the hand tracking")
    return FrameIndex(np.flatnonzero(keep).astype(np.int64), stamps[keep], width, height)


def _vrs_provider(path: Path):
    from projectaria_tools.core import data_provider

    prov = data_provider.create_vrs_data_provider(str(path))
    if prov is None:
        raise RecordingError(path, "not a readable VRS file")
    return prov


VRS_RGB_STREAM = "214-1"


def _vrs_index(path: Path, start_ns, end_ns) -> FrameIndex:
    """The RGB stream (214-1) of a .vrs through projectaria-tools' data provider: times and size, no decoding."""
    from projectaria_tools.core.sensor_data import TimeDomain
    from projectaria_tools.core.stream_id import StreamId

    prov = _vrs_provider(path)
    sid = StreamId(VRS_RGB_STREAM)
    stamps = np.asarray(prov.get_timestamps_ns(sid, TimeDomain.DEVICE_TIME), np.int64)
    keep = _in_segment(stamps, start_ns, end_ns)
    if not keep.any():
        raise RecordingError(path, "no RGB frames in the requested segment")
    cfg = prov.get_image_configuration(sid)
    return FrameIndex(np.flatnonzero(keep).astype(np.int64), stamps[keep], int(cfg.image_width), int(cfg.image_height))


def iter_frames(folder: Path, index) -> Iterator[np.ndarray]:
    """Decode the RGB frames at stream positions ``index`` (ascending), one at a time: (H, W, 3) uint8 RGB.
    Frames before and between them are skipped undecoded; nothing but the current frame is held."""
    folder = Path(folder)
    index = [int(i) for i in index]
    if any(b <= a for a, b in zip(index, index[1:])):
        raise ValueError(f"{folder}: frame positions must ascend, got {index[:6]}...")
    if not index:
        return
    vrs = sorted(folder.glob("*.vrs"))
    if vrs:
        from projectaria_tools.core.stream_id import StreamId

        prov, sid = _vrs_provider(vrs[0]), StreamId(VRS_RGB_STREAM)
        for i in index:
            yield prov.get_image_data_by_index(sid, i)[0].to_numpy_array()
        return
    import cv2

    vpath = folder / FRAMES
    if not vpath.is_file():
        raise RecordingError(vpath, "missing file: the stages read the frames from the recording itself (no cache "
                                    "entry copies them); was the recording moved or deleted after ingest?")
    cap = cv2.VideoCapture(str(vpath))
    try:
        pos = 0
        for i in index:
            while pos < i:
                if not cap.grab():
                    raise RecordingError(vpath, f"truncated video: no frame {pos}")
                pos += 1
            ok, img = cap.read()
            if not ok:
                raise RecordingError(vpath, f"truncated video: frame {i} unreadable")
            pos += 1
            yield np.ascontiguousarray(img[..., ::-1])
    finally:
        cap.release()


def read_frame(folder: Path, i: int) -> np.ndarray:
    """The RGB frame (H, W, 3) uint8 at stream position ``i``."""
    return next(iter_frames(folder, [i]))


class FrameSequence:
    """A demonstration's frames as a lazy sequence, shape (F, H, W, 3): ``len``, ``shape``, and iteration in
    order, which decodes each frame from the recording as it comes (a tracker holds what it needs of them)."""

    def __init__(self, folder: Path, index, width: int, height: int):
        self.folder, self.index = Path(folder), np.asarray(index, np.int64)
        self.shape = (len(self.index), int(height), int(width), 3)

    def __len__(self) -> int:
        return len(self.index)

    def __iter__(self) -> Iterator[np.ndarray]:
        return iter_frames(self.folder, self.index)

    def __getitem__(self, k: int) -> np.ndarray:
        return read_frame(self.folder, int(self.index[k]))


@dataclass
class HandModel:
    keypoints_cam: np.ndarray  # (T, 21, 3) OpenPose order, RGB camera frame
    valid: np.ndarray  # (T,)
    capture_ns: np.ndarray  # (T,)


def read_hand_model(folder: Path) -> HandModel:
    path = _need(folder / HAND_MODEL)
    try:
        z = np.load(path)
        kp, valid, ts = z["keypoints_cam"], z["valid"].astype(bool), z["capture_timestamp_ns"].astype(np.int64)
    except Exception as e:  # noqa: BLE001
        raise RecordingError(path, f"unreadable ({e})") from e
    if kp.shape[1:] != (21, 3) or len(kp) != len(valid) or len(kp) != len(ts):
        raise RecordingError(path, f"expected keypoints_cam (T, 21, 3), valid (T,), capture_timestamp_ns (T,); "
                                   f"got {kp.shape}, {valid.shape}, {ts.shape}")
    if not np.all(np.isfinite(kp[valid])):
        raise RecordingError(path, "NaN keypoints in frames marked valid")
    return HandModel(kp.astype(float), valid, ts)


def recording_meta(folder: Path) -> dict:
    p = folder / "ground_truth/episode.json"
    return json.loads(p.read_text()) if p.is_file() else {}


__all__ = ["RecordingError", "read_trajectory", "read_calibration", "read_hands", "read_hand_confidence",
           "read_frame_index", "iter_frames", "read_frame", "FrameSequence", "read_hand_model"]
