"""``episode``: the training sequence of one demonstration.

The hand's tips corrected by MPS's constant placement error (``mps_prior``); trimmed to the demonstration (first to last frame with a valid hand; invalid frames inside are left out),
stationary points removed (an action point closer than ``stationary_m`` to the last kept one, by the
thumb-index midpoint, with an unchanged gripper), optionally subsampled (``subsample`` = 2 for long tasks).
The object points are the ``shapes`` stage's, those a task names in ``pinch.points`` placed by the pinch.

Outputs: actions (T, 7) float32 first camera frame · object_points (N, 3) float32 · frame_index (T,) episode
frame of each action. Attributes: point_names, first_grasp (index into actions), kept / frames.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.stage import Output, stage


@dataclass(frozen=True)
class EpisodeParams:
    stationary_m: float = 0.01
    subsample: int = 1  # 2 for long tasks
    min_actions: int = 10


def select_frames(actions: np.ndarray, valid: np.ndarray, p: EpisodeParams) -> np.ndarray:
    """Indices (T',) of the frames kept, from actions (T, 7) and valid (T,)."""
    idx = np.nonzero(valid)[0]
    if len(idx) == 0:
        return idx
    mid = 0.5 * (actions[:, :3] + actions[:, 3:6])
    kept = [idx[0]]
    for i in idx[1:]:
        j = kept[-1]
        if np.linalg.norm(mid[i] - mid[j]) >= p.stationary_m or actions[i, 6] != actions[j, 6]:
            kept.append(i)
    if kept[-1] != idx[-1]:
        kept.append(idx[-1])  # the demonstration's end
    kept = np.array(kept)
    return kept[:: max(p.subsample, 1)]


def corrected_tips(actions: np.ndarray, T_world_cam: np.ndarray, correction_cam: np.ndarray) -> np.ndarray:
    """actions (T, 7) with MPS's constant placement error removed from the thumb and index tips: the
    correction (3,), constant in the moving camera's frame, rotated into the first camera frame per frame."""
    R_cam0_cam = np.einsum("ji,tjk->tik", T_world_cam[0, :3, :3], T_world_cam[:, :3, :3])  # (T, 3, 3)
    shift = R_cam0_cam @ np.asarray(correction_cam, float)
    out = actions.copy()
    out[:, :3] += shift
    out[:, 3:6] += shift
    return out


@stage("episode", upstream=("ingest", "actions", "pinch", "mps_prior"), params=EpisodeParams)
def episode(inputs, params: EpisodeParams) -> Output:
    act, tri = inputs["actions"], inputs["pinch"]  # the shapes stage's points, the pinched ones placed by the pinch
    actions, valid = act["actions"], act["valid"].astype(bool)
    actions = corrected_tips(actions, inputs["ingest"]["T_world_cam"], inputs["mps_prior"]["correction_cam_m"])
    keep = select_frames(actions, valid, params)
    if len(keep) < params.min_actions:
        return Output(drop=f"{len(keep)} action points after trimming, need >= {params.min_actions}")
    a = actions[keep].astype(np.float32)
    fg = act.attrs["first_grasp"]
    first = int(np.searchsorted(keep, fg)) if fg is not None else None
    return Output(arrays={"actions": a, "object_points": tri["object_points"].astype(np.float32),
                          "frame_index": keep},
                  attrs={"point_names": tri.attrs["point_names"], "first_grasp": first, "kept": int(len(keep)),
                         "frames": int(len(actions))})
