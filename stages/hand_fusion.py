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

MPS's placement carries an error that is constant over a demonstration, which no per-frame fusion removes
and which sets a floor of about 1.3 cm under the action labels. The hand model's placement is poor in each
frame (centimetres laterally, several centimetres in depth) but has no such constant part, so over the ~100
frames of a demonstration the mean offset between the model's hand and MPS's hand measures MPS's constant
error. ``offset_statistics`` gives that mean and its covariance: the model-minus-MPS offsets (failures
beyond 3.5 sigma left out), their scatter as the per-frame covariance, an effective sample count that
shrinks with their lag-1 autocorrelation (a model whose errors persist over frames earns less trust). This
stage places the hand with MPS as it is and outputs those statistics; the fan-in stage ``mps_prior``
learns the spread of MPS's error from all demonstrations and shrinks each one's estimate by it (the
``episode`` stage applies the correction). Not in the paper.

Short gaps of either source (up to ``max_gap_s``) are filled on SE(3) (palm pose slerp, hand-local shape
linear); longer gaps stay invalid.

Outputs: kp_cam0 (T, 21, 3) OpenPose order, first camera frame, metres · valid (T,) bool ·
T_cam0_palm (T, 4, 4) · filled (T,) bool (frame filled by interpolation) · mps_offset_mean (3,) and
mps_offset_cov (3, 3): the model-minus-MPS offset in the camera frame and its covariance.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry import se3
from geometry.rigid import kabsch
from geometry.hands import INDEX_MCP, MIDDLE_MCP, THUMB_CMC, WRIST, aria_to_openpose, openpose_to_aria
from pipeline.stage import Output, stage

SOURCES = ("fused", "mps_landmarks")


@dataclass(frozen=True)
class HandFusionParams:
    source: str = "fused"  # fused | mps_landmarks
    max_gap_s: float = 0.2  # gaps up to this long are interpolated on SE(3)
    outlier_k: float = 3.5  # a frame whose offset lies further (Mahalanobis) is a model failure, left out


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




def offset_statistics(offsets: np.ndarray, outlier_k: float = 3.5, iterations: int = 5
                      ) -> tuple[np.ndarray, np.ndarray, float]:
    """MPS's constant placement error as measured by per-frame offsets ``offsets`` (N, 3) = model - MPS (any
    fixed frame, metres, time order): (the mean offset (3,), the covariance (3, 3) of that mean, the
    effective number of frames). Under offsets_t = b + n_t, n_t ~ N(0, C): C is the scatter of the frames
    within ``outlier_k`` (Mahalanobis; the others are the model's failures, left out) and the mean's
    covariance C / N_eff with N_eff = n_in (1 - rho) / (1 + rho), rho the mean lag-1 autocorrelation over
    the three axes of the residuals of consecutive kept frames (clipped to [0, 0.99], then corrected for its
    small-sample bias). Fewer than 4 frames: (0, diag(inf), 0)."""
    d = np.asarray(offsets, float)
    if d.ndim != 2 or d.shape[1] != 3:
        raise ValueError(f"offset_statistics expects (N, 3) offsets, got {d.shape}")
    none = (np.zeros(3), np.diag(np.full(3, np.inf)), 0.0)
    if len(d) < 4:
        return none
    mu = np.median(d, 0)
    C = np.diag((1.4826 * np.median(np.abs(d - mu), 0)) ** 2 + 1e-10)  # a robust start
    w = np.ones(len(d))
    for _ in range(iterations):
        r = d - mu
        w = (np.sqrt(np.einsum("ni,ij,nj->n", r, np.linalg.inv(C), r)) < outlier_k).astype(float)
        if w.sum() < 4:
            return none
        mu = (w[:, None] * d).sum(0) / w.sum()
        r = d - mu
        C = (w[:, None] * r).T @ r / w.sum() + 1e-10 * np.eye(3)
    r = d - mu
    pair = (w[:-1] > 0) & (w[1:] > 0)  # consecutive kept frames: a failure neither decides nor breaks the correlation
    lag1 = np.mean([np.corrcoef(r[:-1][pair, i], r[1:][pair, i])[0, 1] for i in range(3)]) if pair.sum() > 3 else 0.0
    # the lag-1 estimate is biased low over a short series (Marriott and Pope 1954: by about (1 + 4 rho) / n)
    rho = float(np.clip(np.nan_to_num(lag1), 0.0, 0.99))
    rho = min(0.99, rho + (1 + 4 * rho) / max(int(pair.sum()), 1))
    n_eff = float(w.sum() * (1 - rho) / (1 + rho))
    return mu, C / max(n_eff, 1e-9), n_eff


def shrink(mu: np.ndarray, cov_mean: np.ndarray, prior_sigma_m: np.ndarray) -> np.ndarray:
    """The posterior mean (3,) of b given a measured mean ``mu`` (3,) with covariance ``cov_mean`` (3, 3)
    and a zero-mean prior b ~ N(0, diag(prior_sigma_m^2)); an axis with no prior spread is not corrected."""
    sig = np.broadcast_to(np.asarray(prior_sigma_m, float), (3,))
    if not np.all(np.isfinite(cov_mean)) or not np.any(sig > 0):
        return np.zeros(3)
    P = np.linalg.inv(cov_mean)
    prior = np.diag(np.where(sig > 0, 1.0 / np.maximum(sig, 1e-12) ** 2, 1e18))
    return np.linalg.solve(P + prior, P @ mu)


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
    mu, cov, n_eff = np.zeros(3), np.diag(np.full(3, np.inf)), 0.0
    if params.source == "fused":
        mu, cov, n_eff = offset_statistics(openpose_to_aria(kp_model[valid]).mean(1) - lm_cam[valid].mean(1),
                                           params.outlier_k)
    kp_cam = np.where(valid[:, None, None], hand_in_cam(kp_model, lm_cam, params.source), 0.0)
    safe = np.where(valid[:, None, None], kp_cam, kp_cam[np.argmax(valid)])  # finite maths on invalid frames
    T_cam_palm = palm_frame(safe)
    T_world_palm = T_world_cam @ T_cam_palm
    local = se3.apply(se3.inv(T_cam_palm), safe)
    T_world_palm, local, valid, filled = fill_gaps(t_s, T_world_palm, local, valid, params.max_gap_s)
    T_cam0_palm = se3.inv(T_world_cam[0])[None] @ T_world_palm
    kp_cam0 = se3.apply(T_cam0_palm, local)
    kp_cam0[~valid] = np.nan
    return Output(arrays={"kp_cam0": kp_cam0, "valid": valid, "T_cam0_palm": T_cam0_palm, "filled": filled,
                          "mps_offset_mean": mu, "mps_offset_cov": cov},
                  attrs={"source": params.source, "valid_frames": int(valid.sum()), "filled_frames": int(filled.sum()),
                         "mps_offset_n_eff": n_eff, "frames": int(len(valid))})

