"""Other sources of the object points, for the paper's ablations (Table 1). Each is a stage that takes the
place of ``triangulate`` in a variant DAG (``stages.dag:build_mono``, ``stages.dag:build_privileged``);
everything downstream (episode, outliers, augment, quality, the store) is unchanged.

- ``mono_depth``: the tracked labels unprojected with a *monocular depth network's* map, calibrated to ArUco
  tags as the paper's appendix does. It reads what a recording has beside it, the sidecar
  ``sidecars/mono_depth/`` (for the simulated recordings, ``sim_eval.recorder.mono_depth`` writes what the
  simulated network gives; for real ones, run the network on the frames and write the same files):
  the network's maps of some RGB frames (``depth.npz``: ``estimate`` (K, S, S) metres,
  ``capture_timestamp_ns`` (K,), ``tags_estimate`` (S, S)) and a shot of ArUco tags on the table
  (``tags_rgb.jpg``, with ``tags.json``: their printed size). The tags are detected (OpenCV), each one's pose
  found from its corners' rays (PnP), and an affine map fitted from the network's depth at the corners to
  their depth; the labels' pixels are those that tracking found in the first mapped frame of the pre-grasp
  window, their depth that frame's calibrated map there, and the points are carried into the first camera
  frame with the SLAM poses. Nothing reads the ground truth.
- ``privileged``: the true keypoints in the first camera frame (simulated recordings only): the upper bound
  that shows what perception costs.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry import se3
from geometry.aruco import detect_corners, tag_corners, tag_pose
from geometry.camera import Camera
from pipeline.stage import Output, stage

from .aria_reader import RecordingError
from .ground_truth import ground_truth

SIDECAR = "mono_depth"


@dataclass(frozen=True)
class MonoDepthParams:
    min_tags: int = 2  # tags detected in the calibration shot, at least
    max_corner_ray_deg: float = 80.0  # tags seen farther off-axis are not used (no pinhole equivalent)


def sample_map(depth: np.ndarray, uv: np.ndarray, width: int) -> np.ndarray:
    """Bilinear samples (N,) of a map (S, S) at image pixels uv (N, 2) of a ``width``-px image (OpenCV
    pixel centres); NaN outside the map or where a neighbour is 0 (nothing imaged)."""
    S = depth.shape[0]
    q = (np.asarray(uv, float) + 0.5) * (S / width) - 0.5
    out = np.full(len(q), np.nan)
    ok = np.isfinite(q).all(1) & (q[:, 0] >= 0) & (q[:, 1] >= 0) & (q[:, 0] <= S - 1) & (q[:, 1] <= S - 1)
    if not ok.any():
        return out
    x, y = q[ok, 0], q[ok, 1]
    x0, y0 = np.minimum(np.floor(x).astype(int), S - 2), np.minimum(np.floor(y).astype(int), S - 2)
    fx, fy = x - x0, y - y0
    d = depth.astype(np.float64)
    c = np.stack([d[y0, x0], d[y0, x0 + 1], d[y0 + 1, x0], d[y0 + 1, x0 + 1]])
    v = (c[0] * (1 - fx) * (1 - fy) + c[1] * fx * (1 - fy) + c[2] * (1 - fx) * fy + c[3] * fx * fy)
    v[(c <= 0).any(0)] = np.nan
    out[ok] = v
    return out


def calibrate_tags(tags_rgb: np.ndarray, tags_estimate: np.ndarray, camera: Camera, size_m: float,
                   p: MonoDepthParams) -> tuple[float, float, dict]:
    """(alpha, beta, info): the affine map z = alpha estimate + beta fitted over the detected tags' corners,
    each tag's corner depths from its own pose (``geometry.aruco.tag_pose``). Raises ValueError with fewer
    than ``min_tags`` usable tags."""
    found = detect_corners(tags_rgb)
    z, est, used = [], [], []
    for i, c in sorted(found.items()):
        rays = camera.unproject(c)
        if np.degrees(np.arccos(np.clip(rays[:, 2] / np.linalg.norm(rays, axis=1), -1, 1))).max() > p.max_corner_ray_deg:
            continue
        try:
            T_cam_tag = tag_pose(c, camera, size_m)
        except ValueError:
            continue
        e = sample_map(tags_estimate, c, camera.width)
        if not np.isfinite(e).all():
            continue
        z.append(tag_corners(T_cam_tag, size_m)[:, 2])
        est.append(e)
        used.append(i)
    if len(used) < p.min_tags:
        raise ValueError(f"{len(used)} usable ArUco tags in the calibration shot (detected {sorted(found)}), "
                         f"need >= {p.min_tags}")
    z, est = np.concatenate(z), np.concatenate(est)
    A = np.c_[est, np.ones_like(est)]
    (alpha, beta), *_ = np.linalg.lstsq(A, z, rcond=None)
    resid = A @ np.array([alpha, beta]) - z
    return float(alpha), float(beta), {"tags": used, "fit": [float(alpha), float(beta)],
                                       "tag_rms_m": float(np.sqrt(np.mean(resid ** 2)))}


def read_sidecar(recording: Path) -> tuple[dict, np.ndarray, float]:
    """(depth.npz arrays, the tag shot (H, W, 3) RGB, the tags' size) of ``recording/sidecars/mono_depth``."""
    import cv2

    folder = recording / "sidecars" / SIDECAR
    for f in ("depth.npz", "tags_rgb.jpg", "tags.json"):
        if not (folder / f).is_file():
            raise RecordingError(folder / f, "missing: the mono-depth ablation needs the depth network's sidecar "
                                 "(the simulated recorder writes it; for a real recording, run the network)")
    with np.load(folder / "depth.npz") as z:
        arrays = {k: z[k] for k in ("estimate", "capture_timestamp_ns", "tags_estimate")}
    img = cv2.imread(str(folder / "tags_rgb.jpg"))
    if img is None:
        raise RecordingError(folder / "tags_rgb.jpg", "unreadable image")
    size = float(json.loads((folder / "tags.json").read_text())["size_m"])
    return arrays, img[:, :, ::-1].copy(), size


def _no_multiview(n: int) -> dict[str, np.ndarray]:
    """The triangulation-only arrays the quality stage reads, as 'not applicable'."""
    return {"ok": np.ones(n, bool), "inliers": np.zeros((n, 1), bool), "reproj_error_px": np.full(n, np.nan),
            "max_angle_deg": np.zeros(n), "covariance": np.zeros((n, 3, 3)), "n_inliers": np.zeros(n, int)}


def _truth(ing, co, max_dt: float):
    found = ground_truth(Path(ing.attrs["recording_path"]), ing["t_s"], max_dt)
    if found is None:
        raise ValueError(f"recording {ing.attrs['recording_path']}: no ground_truth/ (a simulated recording is "
                         "needed for this variant)")
    gt, j, demo = found
    names = co.attrs["label_names"]
    kp_world = np.array([demo["keypoints_world_t0"][n] for n in names])
    T_wc0 = gt["T_world_cam"][j[0]]
    return se3.apply(se3.inv(T_wc0), kp_world[None])[0], T_wc0, demo


@stage("triangulate", upstream=("ingest", "tracking"), params=MonoDepthParams, sidecars=(SIDECAR,))
def mono_depth(inputs, params: MonoDepthParams) -> Output:
    ing, tr = inputs["ingest"], inputs["tracking"]
    camera = Camera.from_dict(ing.attrs["camera"])
    # the recording as discovered now: the ingest entry may be shared with an identical recording elsewhere
    rec = Path(inputs.source.path) if inputs.source is not None else Path(ing.attrs["recording_path"])
    arrays, tags_rgb, size = read_sidecar(rec)
    try:
        alpha, beta, info = calibrate_tags(tags_rgb, arrays["tags_estimate"], camera, size, params)
    except ValueError as e:
        return Output(drop=f"mono depth: {e}")
    names = tr.attrs["point_names"]
    uv, vis, frames = tr["uv"], tr["visible"], tr["frames"]  # (N, F, 2), (N, F), (F,)
    stamps = ing["capture_timestamp_ns"][frames]
    at = {int(t): k for k, t in enumerate(arrays["capture_timestamp_ns"])}
    mapped = [(f, at[int(t)]) for f, t in enumerate(stamps) if int(t) in at]  # (tracked frame, map index)
    if not mapped:
        return Output(drop="mono depth: no frame of the depth network's sidecar falls in the tracked pre-grasp "
                           f"window ({len(frames)} frames)")
    T_world_cam = ing["T_world_cam"][frames]
    N = len(names)
    pts = np.full((N, 3), np.nan)
    used_frame = np.full(N, -1)
    for n in range(N):
        for f, k in mapped:  # the first mapped frame where tracking sees the point
            if not vis[n, f] or not np.isfinite(uv[n, f]).all():
                continue
            e = sample_map(arrays["estimate"][k], uv[n, f][None], camera.width)[0]
            if not np.isfinite(e):
                continue
            ray = camera.unproject(uv[n, f][None])[0]
            p_cam = ray / ray[2] * (alpha * e + beta)
            pts[n] = se3.apply(se3.inv(T_world_cam[0]) @ T_world_cam[f], p_cam[None])[0]
            used_frame[n] = int(frames[f])
            break
    ok = np.isfinite(pts).all(1)
    failed = [f"{names[n]}: not tracked in any frame the depth network mapped" for n in np.flatnonzero(~ok)]
    return Output(arrays={"object_points": np.where(ok[:, None], pts, 0.0), **_no_multiview(N), "ok": ok,
                          "mono_frame": used_frame},
                  attrs={"point_names": names, "failed": failed, "width": camera.width,
                         "source": "mono_depth (depth network sidecar, ArUco-calibrated)", "mono": info})


@dataclass(frozen=True)
class PrivilegedParams:
    frame_match_s: float = 0.002


@stage("triangulate", upstream=("ingest", "correspondence"), params=PrivilegedParams)
def privileged(inputs, params: PrivilegedParams) -> Output:
    ing, co = inputs["ingest"], inputs["correspondence"]
    camera = Camera.from_dict(ing.attrs["camera"])
    kp_cam0, _, _ = _truth(ing, co, params.frame_match_s)
    return Output(arrays={"object_points": kp_cam0, **_no_multiview(len(kp_cam0))},
                  attrs={"point_names": co.attrs["point_names"], "failed": [], "width": camera.width,
                         "source": "privileged (true keypoints)"})
