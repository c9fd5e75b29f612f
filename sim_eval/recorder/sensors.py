"""The simulated sensors of a recording, each one function drawing its errors from the recording's RNG
(called in this order: SLAM, MPS hand tracking, then, after the frames are rendered, the hand model).
The error model is ``RecordParams``'s (README: "Simulated sensor errors")."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from geometry.camera import Camera
from geometry.hands import openpose_to_aria
from geometry.se3 import apply, inv


def visible(cam: Camera, kp_cam: np.ndarray, half_fov_deg: float = 56.0) -> bool:
    """Is the hand (21, 3), camera frame, in view: at least half its keypoints inside the rendered field?"""
    _, ok = cam.project(kp_cam)
    theta = np.degrees(np.arctan2(np.hypot(kp_cam[:, 0], kp_cam[:, 1]), kp_cam[:, 2]))
    return bool(np.mean(ok & (theta < half_fov_deg)) >= 0.5)


def slam_trajectory(rng: np.random.Generator, T_world_cam: np.ndarray, T_device_rgb: np.ndarray, params
                    ) -> tuple[np.ndarray, np.ndarray]:
    """MPS's closed-loop device poses from the true RGB camera poses (S, 4, 4): (true, with per-sample
    noise N(0, slam_pos_sigma_m) and N(0, slam_rot_sigma_deg)), each (S, 4, 4) T_world_device."""
    T_wd_true = T_world_cam @ inv(T_device_rgb)
    n = len(T_world_cam)
    noise_R = Rotation.from_rotvec(rng.normal(0, np.radians(params.slam_rot_sigma_deg) / np.sqrt(3), (n, 3)))
    T_wd = T_wd_true.copy()
    T_wd[:, :3, :3] = noise_R.as_matrix() @ T_wd_true[:, :3, :3]
    T_wd[:, :3, 3] += rng.normal(0, params.slam_pos_sigma_m / np.sqrt(3), (n, 3))
    return T_wd_true, T_wd


def mps_hand_tracking(rng: np.random.Generator, t_hand: np.ndarray, hand_state, T_world_cam: np.ndarray, cam: Camera,
                      T_device_rgb: np.ndarray, n_demos: int, params):
    """MPS hand tracking at the times ``t_hand`` (H,), the true RGB camera at ``T_world_cam`` (H, 4, 4): a per-demonstration bias N(0, mps_bias_sigma_m) per
    axis plus per-frame noise on the landmarks and the wrist pose, noisy normals. Returns (confidence (H,),
    landmarks (H, 21, 3) Aria order, T_device_wrist (H, 4, 4), palm normals (H, 3), wrist normals (H, 3)),
    device frame; confidence -1 where the hand is out of view."""
    bias = {i: rng.normal(0, params.mps_bias_sigma_m, 3) for i in range(n_demos)}
    conf, lm_dev, T_dw, pn, wn = [], [], [], [], []
    sig_n = np.radians(params.mps_normal_sigma_deg) / np.sqrt(2)
    for t, T_wc_t in zip(t_hand, T_world_cam):
        i, st, present = hand_state(t)
        kp_cam = apply(inv(T_wc_t), st.kp_world[None])[0]
        vis = present and visible(cam, kp_cam)
        T_dev_world = T_device_rgb @ inv(T_wc_t)
        kp_dev = apply(T_dev_world, st.kp_world[None])[0]
        e = bias[i] + rng.normal(0, params.mps_frame_sigma_m, 3)
        lm = openpose_to_aria(kp_dev) + e + rng.normal(0, params.mps_frame_sigma_m / 2, (21, 3))
        Tw = T_dev_world @ st.T_world_palm
        Tw[:3, 3] += e
        Tw[:3, :3] = Rotation.from_rotvec(rng.normal(0, sig_n, 3)).as_matrix() @ Tw[:3, :3]
        z = Tw[:3, 2]
        conf.append(float(rng.uniform(0.93, 0.99)) if vis else -1.0)
        lm_dev.append(lm)
        T_dw.append(Tw)
        pn.append(Rotation.from_rotvec(rng.normal(0, sig_n, 3)).apply(z))
        wn.append(Rotation.from_rotvec(rng.normal(0, sig_n, 3)).apply(z))
    return np.array(conf), np.array(lm_dev), np.array(T_dw), np.array(pn), np.array(wn)


def hand_model_output(rng: np.random.Generator, kp_cam: list[np.ndarray], vis: list[bool], demo: list[int],
                      n_demos: int, params, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """A HaMeR-like model's output per frame (``dt`` s apart) from the true keypoints (21, 3) in the RGB
    camera frame: good local shape (a per-demonstration error plus per-frame noise, hm_shape_sigma_m), poor
    global placement (depth hm_depth_sigma_m, lateral hm_lateral_sigma_m, rotation hm_rot_sigma_deg), frames
    missing at hm_missing_fraction. The per-frame errors are independent, or with ``hm_correlation_s`` > 0 an
    AR(1) process of that time constant (same marginal spread). Returns keypoints (F, 21, 3) (0 where
    invalid) and validity (F,)."""
    shape_err = {i: rng.normal(0, params.hm_shape_sigma_m / np.sqrt(6), (21, 3)) for i in range(n_demos)}
    a = float(np.exp(-dt / params.hm_correlation_s)) if params.hm_correlation_s > 0 else 0.0
    prev = None
    out, valid = [], []
    for k, v, i in zip(kp_cam, vis, demo):
        c = k.mean(0)
        w_rot = rng.normal(0, np.radians(params.hm_rot_sigma_deg) / np.sqrt(3), 3)
        tn = np.array([rng.normal(0, params.hm_lateral_sigma_m), rng.normal(0, params.hm_lateral_sigma_m),
                       rng.normal(0, params.hm_depth_sigma_m)])
        w_local = rng.normal(0, params.hm_shape_sigma_m / np.sqrt(6), (21, 3))
        if a > 0:  # correlated over frames: e_t = a e_(t-1) + sqrt(1 - a^2) w_t
            if prev is not None:
                w_rot, tn, w_local = (a * p + np.sqrt(1 - a * a) * w for p, w in zip(prev, (w_rot, tn, w_local)))
            prev = (w_rot, tn, w_local)
        Rn = Rotation.from_rotvec(w_rot).as_matrix()
        local = k - c + shape_err[i] + w_local
        out.append(local @ Rn.T + c + tn)
        valid.append(bool(v and rng.random() >= params.hm_missing_fraction))
    kp = np.array(out)
    valid = np.array(valid)
    kp[~valid] = 0.0
    return kp, valid
