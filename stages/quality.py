"""``quality``: one episode's figures, measured against ground truth when the recording has it (simulated
recordings do: ``ground_truth/``; real ones do not, and get only the figures that need none).

- correspondence error (px): first-frame labels against the true keypoints projected with the true pose;
- tracking error (px): every visible tracked view against the true projection;
- triangulation error (mm): object points against the true keypoints in the true first camera frame;
- action label error (cm): thumb and index points of the kept actions against the true fingertips;
- mean inlier reprojection error (px), also scaled to Aria's 1408 px width (needs no ground truth).
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry import se3
from geometry.camera import Camera
from geometry.hands import INDEX_TIP, THUMB_TIP
from pipeline.stage import Output, stage

from .ground_truth import ground_truth

ARIA_WIDTH = 1408


@dataclass(frozen=True)
class QualityParams:
    frame_match_s: float = 0.002  # an episode frame matches a ground-truth frame closer than this




def _med(x) -> float | None:
    x = np.asarray(x, float)
    x = x[np.isfinite(x)]
    return float(np.median(x)) if len(x) else None


@stage("quality", upstream=("ingest", "correspondence", "tracking", "triangulate", "shapes", "pinch", "episode",
                            "augment"),
       params=QualityParams)
def quality(inputs, params: QualityParams) -> Output:
    ing, co, tr, tri, ep = (inputs[k] for k in ("ingest", "correspondence", "tracking", "triangulate", "episode"))
    camera = Camera.from_dict(ing.attrs["camera"])
    sh = inputs["shapes"]
    reproj = tri["reproj_error_px"]
    figures = {"reproj_error_px": float(np.nanmean(reproj)),
               "reproj_error_px_1408": float(np.nanmean(reproj) * ARIA_WIDTH / camera.width),
               "actions": int(ep.attrs["kept"]), "inliers_mean": float(np.mean(tri["n_inliers"])),
               "max_angle_deg_min": float(np.nanmin(tri["max_angle_deg"])),
               "points_completed": int(np.sum(sh["completed"]))}
    arrays = {}
    t_s = ing["t_s"]
    found = ground_truth(Path(ing.attrs["recording_path"]), t_s, params.frame_match_s)
    if found is not None:
        gt, j, demo = found
        names = co.attrs["label_names"]  # ground-truth names, in output order
        kp_world = np.array([demo["keypoints_world_t0"][n] for n in names])
        T_wc_true = gt["T_world_cam"][j]
        kp_cam0 = se3.apply(se3.inv(T_wc_true[0]), kp_world[None])[0]
        uv_true0, _ = camera.project(kp_cam0)
        corr = np.linalg.norm(co["uv0"] - uv_true0, axis=1)
        frames = tr["frames"]
        kp_cams = se3.apply(se3.inv(T_wc_true[frames]), np.repeat(kp_world[None], len(frames), 0))  # (F, N, 3)
        uv_true, _ = camera.project(kp_cams)
        tr_err = np.linalg.norm(tr["uv"] - np.swapaxes(uv_true, 0, 1), axis=-1)  # (N, F)
        tr_err = np.where(tr["visible"], tr_err, np.nan)
        tri_err = np.linalg.norm(sh["object_points"] - kp_cam0, axis=1)  # as triangulated and shape-completed
        fi = ep["frame_index"]
        hand = se3.apply(se3.inv(T_wc_true[0]), gt["hand_kp_world"][j[fi]])  # (T', 21, 3) true cam0
        a = ep["actions"].astype(float)
        thumb_err = np.linalg.norm(a[:, 0:3] - hand[:, THUMB_TIP], axis=1)
        index_err = np.linalg.norm(a[:, 3:6] - hand[:, INDEX_TIP], axis=1)
        figures.update({
            "correspondence_error_px": _med(corr), "tracking_error_px": _med(tr_err),
            "triangulation_error_mm": _med(1e3 * tri_err), "triangulation_error_mm_max": float(np.max(1e3 * tri_err)),
            "action_error_cm": _med(100 * 0.5 * (thumb_err + index_err)),
            "thumb_error_cm": _med(100 * thumb_err), "index_error_cm": _med(100 * index_err),
            "success": bool(demo.get("success", True)),
        })
        arrays = {"correspondence_error_px": corr, "triangulation_error_mm": 1e3 * tri_err,
                  "tracking_error_px": np.array([np.nan if (m := _med(row)) is None else m for row in tr_err]),
                  "object_points_true": kp_cam0, "uv0_true": uv_true0}
        if inputs["pinch"].attrs.get("moved"):  # points placed by the pinch (stages.pinch): the store holds those
            held_err = 1e3 * np.linalg.norm(np.asarray(ep["object_points"], float) - kp_cam0, axis=1)
            figures["object_point_error_mm"] = _med(held_err)
            arrays["object_point_error_mm"] = held_err
    return Output(arrays=arrays, attrs={"figures": figures, "ground_truth": found is not None})
