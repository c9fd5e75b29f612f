"""``actions``: per frame, thumb tip xyz, index tip xyz (first camera frame, metres) and the gripper.

gripper = +1 (closed) when the thumb-index distance is below ``close_distance_m`` after a moving
majority over ``smooth_s`` (the release: fps/3 frames), else -1.

Outputs: actions (T, 7) float64 (NaN rows where the hand is invalid) · valid (T,) bool · t_s (T,).
Attributes: first_grasp (frame index of the first closed frame, or null), fps.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.hands import INDEX_TIP, THUMB_TIP
from pipeline.stage import Output, stage


@dataclass(frozen=True)
class ActionParams:
    close_distance_m: float = 0.07
    smooth_s: float = 1.0 / 3.0  # moving-majority window (the release: fps / 3 frames)


def moving_majority(closed: np.ndarray, valid: np.ndarray, window: int) -> np.ndarray:
    """(T,) bool: closed in more than half of the valid frames of a centred window of ``window`` frames."""
    half = max(window, 1) // 2
    c = np.concatenate([[0], np.cumsum(closed & valid)])
    n = np.concatenate([[0], np.cumsum(valid)])
    i = np.arange(len(closed))
    lo, hi = np.maximum(i - half, 0), np.minimum(i + half + 1, len(closed))
    return 2 * (c[hi] - c[lo]) > (n[hi] - n[lo])


def gripper_from_distance(dist: np.ndarray, valid: np.ndarray, fps: float, p: ActionParams) -> np.ndarray:
    """(T,) in {-1, +1}: +1 where the smoothed thumb-index distance says closed."""
    window = max(1, int(round(fps * p.smooth_s)))
    closed = moving_majority(np.nan_to_num(dist, nan=1.0) < p.close_distance_m, valid, window)
    return np.where(closed, 1.0, -1.0)


@stage("actions", upstream=("ingest", "hand_fusion"), params=ActionParams)
def actions(inputs, params: ActionParams) -> Output:
    hf = inputs["hand_fusion"]
    kp, valid = hf["kp_cam0"], hf["valid"].astype(bool)
    t_s = inputs["ingest"]["t_s"]
    fps = float(1.0 / np.median(np.diff(t_s)))
    thumb, index = kp[:, THUMB_TIP], kp[:, INDEX_TIP]
    grip = gripper_from_distance(np.linalg.norm(thumb - index, axis=1), valid, fps, params)
    act = np.concatenate([thumb, index, grip[:, None]], 1)
    act[~valid] = np.nan
    closed = np.nonzero(valid & (grip > 0))[0]
    return Output(arrays={"actions": act, "valid": valid, "t_s": t_s},
                  attrs={"first_grasp": int(closed[0]) if len(closed) else None, "fps": fps})
