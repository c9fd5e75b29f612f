"""``ingest``: one recording (or one demonstration segment of it) -> a Zarr episode.

Output arrays (T frames):
  first_rgb (H, W, 3) uint8, the first frame (the correspondence's, the report's, the exports')
  frame_index (T,) the frames' positions in the recording's RGB stream: the other frames are not copied, a
  stage that needs them reads them from the recording (``stages.aria_reader.FrameSequence``)
  capture_timestamp_ns (T,) · t_s (T,) exposure time, device clock
  T_world_cam (T, 4, 4) RGB camera poses, SE(3)-interpolated at exposure time (the RGB time offset
  applied exactly once) · T_device_cam (4, 4) · gravity_world (3,) unit gravity direction, MPS world frame
  mps_landmarks_device (T, 21, 3) Aria order · mps_T_device_wrist (T, 4, 4) · mps_palm_normal_device,
  mps_wrist_normal_device (T, 3) · mps_confidence (T,) · mps_valid (T,)
  hand_kp_cam (T, 21, 3) OpenPose order, RGB camera frame (the hand model's output) · hand_valid (T,)
Attributes: camera (model dict), image_size [W, H], recording (folder name), recording_path, segment, frames.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry import se3
from pipeline.sources import DigestMemo, folder_digest
from pipeline.stage import EpisodeSource, Output, stage

from .aria_reader import (RecordingError, read_calibration, read_frame, read_frame_index, read_hand_confidence, read_hand_model,
                          read_hands, read_trajectory)


@dataclass(frozen=True)
class IngestParams:
    hand: str = "right"
    camera_label: str = "camera-rgb"
    max_hand_gap_s: float = 0.1  # an MPS hand sample farther than this from a frame is not used
    # segmentation of a recording into demonstrations (by hand presence)
    segment_confidence: float = 0.9
    segment_min_s: float = 3.0
    segment_min_gap_s: float = 1.0
    segment_pre_roll_s: float = 0.5


def segments(t_s: np.ndarray, confidence: np.ndarray, p: IngestParams) -> list[tuple[float, float]]:
    """Demonstrations as (start, end) device times: runs with confidence > threshold, runs closer than
    ``segment_min_gap_s`` merged, shorter than ``segment_min_s`` dropped, ``segment_pre_roll_s`` kept before."""
    on = confidence > p.segment_confidence
    runs, start = [], None
    for i, v in enumerate(on):
        if v and start is None:
            start = t_s[i]
        if not v and start is not None:
            runs.append([start, t_s[i - 1]])
            start = None
    if start is not None:
        runs.append([start, t_s[-1]])
    merged: list[list[float]] = []
    for r in runs:
        if merged and r[0] - merged[-1][1] < p.segment_min_gap_s:
            merged[-1][1] = r[1]
        else:
            merged.append(r)
    return [(max(float(t_s[0]), a - p.segment_pre_roll_s), float(b)) for a, b in merged if b - a >= p.segment_min_s]


def discover(recordings: str, memo: DigestMemo, params: IngestParams | None = None) -> list[EpisodeSource]:
    """Each recording folder gives one episode per demonstration segment (``<folder>`` when it holds one,
    ``<folder>-s<k>`` when several). A recording that cannot be segmented still gives one episode, whose
    ingest then fails with the reason: one bad recording never stops the batch."""
    p = params or IngestParams()
    root = Path(recordings)
    if not root.is_dir():
        raise FileNotFoundError(f"recordings folder {root} does not exist")
    out = []
    for d in sorted(x for x in root.iterdir() if x.is_dir() and not x.name.startswith((".", "_"))):
        try:
            digest = folder_digest(d, memo)
        except (OSError, FileNotFoundError) as e:
            digest = f"unreadable:{e}"
        try:
            t, c = read_hand_confidence(d, p.hand)
            segs = segments(t, c, p)
            if not segs:
                raise RecordingError(d, f"no demonstration: the {p.hand} hand is never seen for "
                                        f">= {p.segment_min_s} s with confidence > {p.segment_confidence}")
        except (RecordingError, OSError, ValueError) as e:
            out.append(EpisodeSource(d.name, str(d.resolve()), digest, {"error": str(e)}))
            continue
        for k, (a, b) in enumerate(segs):
            eid = d.name if len(segs) == 1 else f"{d.name}-s{k}"
            out.append(EpisodeSource(eid, str(d.resolve()), digest,
                                     {"index": k, "start_ns": int(round(a * 1e9)), "end_ns": int(round(b * 1e9))}))
    return out


def _interp_hands(h, t_frames: np.ndarray, max_gap: float):
    """MPS hand data at frame times: linear for points and normals, SE(3) for the wrist; invalid where
    either neighbouring sample is unseen or farther than ``max_gap``."""
    idx = np.clip(np.searchsorted(h.t_s, t_frames), 1, len(h.t_s) - 1)
    i0, i1 = idx - 1, idx
    w = np.clip((t_frames - h.t_s[i0]) / (h.t_s[i1] - h.t_s[i0]), 0.0, 1.0)
    seen = h.confidence >= 0
    valid = seen[i0] & seen[i1] & (t_frames - h.t_s[i0] <= max_gap) & (h.t_s[i1] - t_frames <= max_gap)
    valid &= (t_frames >= h.t_s[0]) & (t_frames <= h.t_s[-1])
    lm = (1 - w)[:, None, None] * h.landmarks_device[i0] + w[:, None, None] * h.landmarks_device[i1]
    T = se3.interpolate_pairs(h.T_device_wrist[i0], h.T_device_wrist[i1], w)
    T[~valid] = np.eye(4)

    def nrm(a):
        v = (1 - w)[:, None] * a[i0] + w[:, None] * a[i1]
        n = np.linalg.norm(v, axis=1, keepdims=True)
        return np.where(n > 1e-9, v / np.maximum(n, 1e-9), 0.0)

    conf = np.minimum(h.confidence[i0], h.confidence[i1])
    return lm, T, nrm(h.palm_normal_device), nrm(h.wrist_normal_device), np.where(valid, conf, -1.0), valid


def _prompt(folder: Path, t0: float, t1: float) -> str | None:
    """The instruction of the demonstration that overlaps [t0, t1] most, from the optional
    ``metadata.json`` ({"demos": [{"prompt", "t_start_s", "t_end_s"}]}, device clock); None without one."""
    f = folder / "metadata.json"
    if not f.exists():
        return None
    try:
        demos = json.loads(f.read_text())["demos"]
        best = max(demos, key=lambda d: min(t1, d["t_end_s"]) - max(t0, d["t_start_s"]))
        return str(best["prompt"])
    except (ValueError, KeyError, TypeError) as e:
        raise RecordingError(f, f"unreadable metadata ({e})") from e


@stage("ingest", params=IngestParams)
def ingest(inputs, params: IngestParams) -> Output:
    src = inputs.source
    folder = Path(src.path)
    seg = src.segment or {}
    if "error" in seg:
        raise RecordingError(folder, seg["error"])
    frames = read_frame_index(folder, seg.get("start_ns"), seg.get("end_ns"))
    H, W = frames.height, frames.width
    cal = read_calibration(folder, W, H, params.camera_label)
    traj = read_trajectory(folder)
    t_frames = frames.capture_ns * 1e-9 + cal.time_offset_s  # the offset, applied once
    inside = (t_frames >= traj.t_s[0]) & (t_frames <= traj.t_s[-1])
    if not inside.any():
        raise RecordingError(folder / "mps/slam/closed_loop_trajectory.csv",
                             f"no overlap between the trajectory [{traj.t_s[0]:.3f}, {traj.t_s[-1]:.3f}] s and the "
                             f"frames [{t_frames[0]:.3f}, {t_frames[-1]:.3f}] s")
    if not inside.all():  # frames outside the trajectory cannot be placed: drop them (only at the ends)
        keep = np.nonzero(inside)[0]
        sl = slice(keep[0], keep[-1] + 1)
        frames.index, frames.capture_ns, t_frames = frames.index[sl], frames.capture_ns[sl], t_frames[sl]
    T_world_device = se3.interpolate(traj.t_s, traj.T_world_device, t_frames)
    T_world_cam = T_world_device @ cal.T_device_cam
    hands = read_hands(folder, params.hand)
    lm, T_dw, pn, wn, conf, mps_valid = _interp_hands(hands, t_frames, params.max_hand_gap_s)
    hm = read_hand_model(folder)
    lut = {int(t): i for i, t in enumerate(hm.capture_ns)}
    idx = np.array([lut.get(int(t), -1) for t in frames.capture_ns])
    if (idx < 0).all():
        raise RecordingError(folder / "hand_model/keypoints.npz", "no frame timestamp matches the RGB frames")
    hand_kp = np.where((idx >= 0)[:, None, None], hm.keypoints_cam[np.maximum(idx, 0)], 0.0)
    hand_valid = (idx >= 0) & hm.valid[np.maximum(idx, 0)]
    return Output(
        arrays={"first_rgb": read_frame(folder, int(frames.index[0])), "frame_index": frames.index,
                "capture_timestamp_ns": frames.capture_ns, "t_s": t_frames,
                "T_world_cam": T_world_cam, "T_device_cam": cal.T_device_cam, "gravity_world": traj.gravity_world,
                "mps_landmarks_device": lm, "mps_T_device_wrist": T_dw, "mps_palm_normal_device": pn,
                "mps_wrist_normal_device": wn, "mps_confidence": conf, "mps_valid": mps_valid,
                "hand_kp_cam": hand_kp, "hand_valid": hand_valid},
        attrs={"camera": cal.camera.to_dict(), "image_size": [int(W), int(H)], "recording": folder.name, "segment": seg,
               "recording_path": str(folder.resolve()), "frames": int(len(t_frames)),
               "time_offset_s": cal.time_offset_s,
               "prompt": _prompt(folder, float(t_frames[0]), float(t_frames[-1]))},
    )
