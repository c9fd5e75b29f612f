"""``hand_fusion``: 21 hand keypoints per frame in the episode's first camera frame.

The hand model (HaMeR in the paper) gives a good hand-local shape but a poor absolute placement; Aria's
MPS hand tracking gives a good placement. The fused hand is the model's shape moved so that its palm
frame coincides with the palm frame placed by MPS, then expressed in the first camera frame:

    kp_cam0 = inv(T_world_cam[0]) @ T_world_cam[t] @ T_cam_palm[t] @ inv(T_cam_palm_model[t]) @ kp_cam[t]

``T_cam_palm`` (Aria's palm frame in the camera frame) is, with ``palm_pose="landmark_fit"``, the model's
palm frame carried by the rigid transform that best maps the model's hand onto MPS's landmarks (Kabsch
over the 21 shared points: wrist, finger joints, tips, palm centre). That uses every MPS landmark, so its
rotation is far less noisy than one built from three of them. ``source="mps_landmarks"`` skips the model
and uses MPS's own landmarks (reordered to OpenPose; the thumb CMC, which Aria lacks, is interpolated).

Short gaps of either source (up to ``max_gap_s``) are filled on SE(3) (palm pose slerp, hand-local shape
linear); longer gaps stay invalid.

Outputs: kp_cam0 (T, 21, 3) OpenPose order, first camera frame, metres · valid (T,) bool ·
T_cam0_palm (T, 4, 4) · filled (T,) bool (frame filled by interpolation).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline import se3
from pipeline.hands import INDEX_MCP, MIDDLE_MCP, THUMB_CMC, WRIST, aria_to_openpose, openpose_to_aria
from pipeline.stage import Output, stage

SOURCES = ("fused", "mps_landmarks")


@dataclass(frozen=True)
class HandFusionParams:
    source: str = "fused"  # fused | mps_landmarks
    max_gap_s: float = 0.2  # gaps up to this long are interpolated on SE(3)


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), 1e-12)


def palm_frame(kp: np.ndarray) -> np.ndarray:
    """Palm frame of OpenPose-order keypoints ``kp`` (..., 21, 3) -> T_frame_palm (..., 4, 4).

    Origin: centroid of ThumbCMC, IndexMCP, MiddleMCP. y: Wrist -> MiddleMCP. x: IndexMCP -> MiddleMCP,
    orthogonalised against y. z = x cross y (right-handed)."""
    kp = np.asarray(kp, float)
    if kp.shape[-2:] != (21, 3):
        raise ValueError(f"palm_frame expects (..., 21, 3) keypoints, got {kp.shape}")
    origin = kp[..., [THUMB_CMC, INDEX_MCP, MIDDLE_MCP], :].mean(-2)
    y = _unit(kp[..., MIDDLE_MCP, :] - kp[..., WRIST, :])
    a = kp[..., MIDDLE_MCP, :] - kp[..., INDEX_MCP, :]
    x = _unit(a - np.sum(a * y, -1, keepdims=True) * y)
    z = np.cross(x, y)
    return se3.make_T(np.stack([x, y, z], -1), origin)


def fuse_keypoints(kp_cam: np.ndarray, T_cam_palm: np.ndarray, T_world_cam: np.ndarray) -> np.ndarray:
    """The model's hands ``kp_cam`` (T, 21, 3), camera frame of each frame, moved so that their palm frames
    are ``T_cam_palm`` (T, 4, 4), expressed in the first camera frame -> (T, 21, 3)."""
    kp_cam = np.asarray(kp_cam, float)
    T = len(kp_cam)
    if T_cam_palm.shape != (T, 4, 4) or T_world_cam.shape != (T, 4, 4):
        raise ValueError(f"fuse_keypoints: kp_cam {kp_cam.shape}, T_cam_palm {T_cam_palm.shape}, "
                         f"T_world_cam {T_world_cam.shape} disagree")
    T_cam0_cam = se3.inv(T_world_cam[0])[None] @ T_world_cam
    return se3.apply(T_cam0_cam @ T_cam_palm @ se3.inv(palm_frame(kp_cam)), kp_cam)


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Per frame, the rigid T (..., 4, 4) minimising sum |T src - dst|^2 for (..., N, 3) point sets."""
    cs, cd = src.mean(-2, keepdims=True), dst.mean(-2, keepdims=True)
    H = np.swapaxes(src - cs, -1, -2) @ (dst - cd)
    U, _, Vt = np.linalg.svd(H)
    d = np.sign(np.linalg.det(np.swapaxes(Vt, -1, -2) @ np.swapaxes(U, -1, -2)))
    D = np.zeros(H.shape)
    D[..., 0, 0] = 1.0
    D[..., 1, 1] = 1.0
    D[..., 2, 2] = d
    R = np.swapaxes(Vt, -1, -2) @ D @ np.swapaxes(U, -1, -2)
    t = cd[..., 0, :] - np.einsum("...ij,...j->...i", R, cs[..., 0, :])
    return se3.make_T(R, t)


def _runs(mask: np.ndarray) -> list[tuple[int, int]]:
    """[start, end) of each run of True."""
    d = np.diff(np.concatenate([[0], mask.astype(int), [0]]))
    return list(zip(np.nonzero(d == 1)[0], np.nonzero(d == -1)[0]))


def fill_gaps(t_s: np.ndarray, T_world_palm: np.ndarray, local: np.ndarray, valid: np.ndarray,
              max_gap_s: float) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Fill interior runs of invalid frames no longer than ``max_gap_s`` (from the last valid frame before
    to the first after): palm pose on SE(3), hand-local shape (T, 21, 3) linearly. Returns the filled
    (T_world_palm, local, valid, filled)."""
    T_world_palm, local, valid = T_world_palm.copy(), local.copy(), valid.copy()
    filled = np.zeros_like(valid)
    for a, b in _runs(~valid):
        if a == 0 or b == len(valid) or t_s[b] - t_s[a - 1] > max_gap_s:
            continue
        w = (t_s[a:b] - t_s[a - 1]) / (t_s[b] - t_s[a - 1])
        T_world_palm[a:b] = se3.interpolate_pairs(np.repeat(T_world_palm[a - 1][None], b - a, 0),
                                                  np.repeat(T_world_palm[b][None], b - a, 0), w)
        local[a:b] = (1 - w)[:, None, None] * local[a - 1] + w[:, None, None] * local[b]
        valid[a:b] = True
        filled[a:b] = True
    return T_world_palm, local, valid, filled


def hand_in_cam(kp_model_cam: np.ndarray, lm_cam_aria: np.ndarray, source: str) -> np.ndarray:
    """Per frame, the hand (T, 21, 3) OpenPose order in the camera frame: the model's shape placed by
    MPS (``fused``) or MPS's own landmarks (``mps_landmarks``)."""
    if source == "mps_landmarks":
        return aria_to_openpose(lm_cam_aria)
    # Aria's palm frame is T_cam_palm = K @ palm_frame(model) with K the Kabsch fit, so the fusion formula's
    # T_cam_palm @ inv(palm_frame(model)) is K itself
    return se3.apply(kabsch(openpose_to_aria(kp_model_cam), lm_cam_aria), kp_model_cam)


@stage("hand_fusion", upstream=("ingest",), params=HandFusionParams)
def hand_fusion(inputs, params: HandFusionParams) -> Output:
    if params.source not in SOURCES:
        raise ValueError(f"hand_fusion.source must be one of {SOURCES}, got {params.source!r}")
    ing = inputs["ingest"]
    T_world_cam, T_device_cam, t_s = ing["T_world_cam"], ing["T_device_cam"], ing["t_s"]
    lm_cam = se3.apply(np.repeat(se3.inv(T_device_cam)[None], len(t_s), 0), ing["mps_landmarks_device"])
    valid = ing["mps_valid"].astype(bool)
    kp_model = ing["hand_kp_cam"].astype(float)
    if params.source == "fused":
        valid &= ing["hand_valid"].astype(bool)
    if valid.sum() < 2:
        raise ValueError(f"episode {inputs.episode_id}: the hand is valid in {int(valid.sum())} frames, need >= 2")
    kp_cam = np.where(valid[:, None, None], hand_in_cam(kp_model, lm_cam, params.source), 0.0)
    safe = np.where(valid[:, None, None], kp_cam, kp_cam[np.argmax(valid)])  # finite maths on invalid frames
    T_cam_palm = palm_frame(safe)
    T_world_palm = T_world_cam @ T_cam_palm
    local = se3.apply(se3.inv(T_cam_palm), safe)
    T_world_palm, local, valid, filled = fill_gaps(t_s, T_world_palm, local, valid, params.max_gap_s)
    T_cam0_palm = se3.inv(T_world_cam[0])[None] @ T_world_palm
    kp_cam0 = se3.apply(T_cam0_palm, local)
    kp_cam0[~valid] = np.nan
    return Output(arrays={"kp_cam0": kp_cam0, "valid": valid, "T_cam0_palm": T_cam0_palm, "filled": filled},
                  attrs={"source": params.source, "valid_frames": int(valid.sum()), "filled_frames": int(filled.sum()),
                         "frames": int(len(valid))})

