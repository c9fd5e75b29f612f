"""Other sources of the object points, for the paper's ablations (Table 1). Each is a stage that takes the
place of ``triangulate`` in a variant DAG (``stages.dag:build_mono``, ``stages.dag:build_privileged``);
everything downstream (episode, outliers, augment, quality, the store) is unchanged.

- ``mono_depth``: the labels' first-frame pixels unprojected with a *monocular depth estimate*. No depth
  network runs here, so the estimate is simulated the way the paper reports them behaving: the true depth
  warped by a smooth random spatial field, times a scale and plus a shift (relative depth is only known up
  to an affine map), then calibrated per scene by an affine fit to the depths of ArUco tags at known places
  (the paper's appendix). In the recordings the "tags" are four known points on the table; the true depth
  of a labelled pixel is that of its true keypoint (exact where the correspondence is right).
- ``privileged``: the true keypoints in the first camera frame (simulated recordings only): the upper bound
  that shows what perception costs.
"""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry import se3
from geometry.camera import Camera
from pipeline.stage import Output, stage

from .ground_truth import ground_truth

TABLE_TAGS_XY = ((-0.22, 0.30), (0.36, 0.34), (0.36, -0.30), (-0.24, -0.22))  # on the table (world x, y)


@dataclass(frozen=True)
class MonoDepthParams:
    field_amplitude: float = 0.10  # relative depth error of the smooth field (peak)
    field_waves: int = 3  # sinusoids in the field
    field_period_px: float = 350.0  # their spatial period at 512 px width
    scale_range: tuple[float, float] = (0.6, 1.4)  # the estimate's unknown scale
    shift_range_m: tuple[float, float] = (-0.15, 0.15)  # and shift
    seed: int = 0
    frame_match_s: float = 0.002


def smooth_field(uv: np.ndarray, width: int, rng: np.random.Generator, p: MonoDepthParams) -> np.ndarray:
    """A smooth random relative error (N,) at pixels uv (N, 2): a sum of random plane waves."""
    out = np.zeros(len(uv))
    s = width / 512.0
    for _ in range(p.field_waves):
        k = rng.normal(size=2)
        k = 2 * np.pi * k / np.linalg.norm(k) / (p.field_period_px * s * rng.uniform(0.7, 1.3))
        out += np.sin(uv @ k + rng.uniform(0, 2 * np.pi))
    return p.field_amplitude * out / p.field_waves


def simulate_mono_depth(z_true: np.ndarray, uv: np.ndarray, z_tags: np.ndarray, uv_tags: np.ndarray, width: int,
                        rng: np.random.Generator, p: MonoDepthParams) -> tuple[np.ndarray, dict]:
    """Calibrated monocular depth (N,) of the points: the estimate is (1 + field) z a + b with unknown a, b;
    the calibration fits z_tags ~ alpha est + beta on the tags (least squares) and applies it."""
    a = rng.uniform(*p.scale_range)
    b = rng.uniform(*p.shift_range_m)
    seed = int(rng.integers(1 << 31))  # one field per scene, shared by the points and the tags

    def estimate(z: np.ndarray, q: np.ndarray) -> np.ndarray:
        return (1.0 + smooth_field(q, width, np.random.default_rng(seed), p)) * z * a + b

    e_pts, e_tags = estimate(z_true, uv), estimate(z_tags, uv_tags)
    A = np.c_[e_tags, np.ones_like(e_tags)]
    (alpha, beta), *_ = np.linalg.lstsq(A, z_tags, rcond=None)
    return alpha * e_pts + beta, {"scale": float(a), "shift_m": float(b), "fit": [float(alpha), float(beta)]}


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


@stage("triangulate", upstream=("ingest", "correspondence"), params=MonoDepthParams)
def mono_depth(inputs, params: MonoDepthParams) -> Output:
    ing, co = inputs["ingest"], inputs["correspondence"]
    camera = Camera.from_dict(ing.attrs["camera"])
    kp_cam0, T_wc0, demo = _truth(ing, co, params.frame_match_s)
    uv = co["uv0"]
    rays = camera.unproject(uv)
    z_true = kp_cam0[:, 2]
    h = float(demo["table_height"])
    tags_cam = se3.apply(se3.inv(T_wc0), np.array([[x, y, h] for x, y in TABLE_TAGS_XY])[None])[0]
    uv_tags, vis = camera.project(tags_cam)
    if vis.sum() < 2:
        return Output(drop=f"mono depth: {int(vis.sum())} calibration tags in view, need >= 2")
    tag = f"{ing.attrs.get('recording', '')}|{ing.attrs.get('segment', '')}"  # one estimate per episode
    rng = np.random.default_rng(np.random.SeedSequence([params.seed, *tag.encode()]))
    z, info = simulate_mono_depth(z_true, uv, tags_cam[vis, 2], uv_tags[vis], camera.width, rng, params)
    pts = rays / rays[:, 2:3] * z[:, None]
    n = len(pts)
    return Output(arrays={"object_points": pts, **_no_multiview(n)},
                  attrs={"point_names": co.attrs["point_names"], "failed": [], "width": camera.width,
                         "source": "mono_depth (simulated)", "mono": info})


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
