"""``epipolar_filter``: per tracked point, keep a view if it agrees with at least ``min_agree`` other views.

Agreement of views i and j is geometric: the angle between ray j and the epipolar plane of ray i (spanned
by the baseline and ray i), and the other way round, averaged, converted to pixels with the focal length,
below ``max_error_px``. Rays come from the real (fisheye) camera model. Pairs whose baseline is shorter
than ``min_baseline_m`` carry no epipolar information and are not counted either way. (The paper's code
used the algebraic |x'Fx| < 3.0, which kept every view even with 30 % gross outliers.)

Outputs: uv (N, F, 2) · keep (N, F) · frames (F,) · agree (N, F) number of agreeing views. Attributes:
point_names, removed (views removed per point).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry import se3
from geometry.camera import Camera
from pipeline.stage import Output, stage


@dataclass(frozen=True)
class EpipolarParams:
    min_agree: int = 5  # the release's m
    max_error_px: float = 3.0  # geometric, in pixels at the image's focal length
    min_baseline_m: float = 0.005


def epipolar_agreement(rays_world: np.ndarray, centres: np.ndarray, visible: np.ndarray, f_px: float,
                       max_error_px: float, min_baseline_m: float) -> np.ndarray:
    """rays_world (V, 3) unit rays, centres (V, 3), visible (V,) -> (V,) number of other visible views each
    view agrees with."""
    b = centres[None, :, :] - centres[:, None, :]  # (V, V, 3) baseline i -> j
    bn = np.linalg.norm(b, axis=-1)
    ni = np.cross(b, rays_world[:, None, :])  # normal of the epipolar plane of ray i
    nj = np.cross(b, rays_world[None, :, :])
    ni /= np.maximum(np.linalg.norm(ni, axis=-1, keepdims=True), 1e-12)
    nj /= np.maximum(np.linalg.norm(nj, axis=-1, keepdims=True), 1e-12)
    ang_j = np.arcsin(np.clip(np.abs(np.sum(ni * rays_world[None, :, :], -1)), 0, 1))
    ang_i = np.arcsin(np.clip(np.abs(np.sum(nj * rays_world[:, None, :], -1)), 0, 1))
    err_px = 0.5 * (ang_i + ang_j) * f_px
    ok = (err_px < max_error_px) & (bn > min_baseline_m) & visible[:, None] & visible[None, :]
    np.fill_diagonal(ok, False)
    return ok.sum(1)


def filter_track(uv: np.ndarray, visible: np.ndarray, T_world_cam: np.ndarray, camera: Camera,
                 p: EpipolarParams) -> tuple[np.ndarray, np.ndarray]:
    """One track: uv (F, 2), visible (F,), poses (F, 4, 4) -> keep (F,), agree (F,)."""
    vis = visible & np.all(np.isfinite(uv), 1)
    rays = np.zeros((len(uv), 3))
    rays[:, 2] = 1.0
    if vis.any():
        rays[vis] = camera.unproject(uv[vis])
    rays_w = np.einsum("fij,fj->fi", T_world_cam[:, :3, :3], rays)
    agree = epipolar_agreement(rays_w, T_world_cam[:, :3, 3], vis, camera.params[0], p.max_error_px, p.min_baseline_m)
    return vis & (agree >= p.min_agree), agree


@stage("epipolar_filter", upstream=("ingest", "tracking"), params=EpipolarParams)
def epipolar_filter(inputs, params: EpipolarParams) -> Output:
    ing, tr = inputs["ingest"], inputs["tracking"]
    camera = Camera.from_dict(ing.attrs["camera"])
    frames = tr["frames"]
    T_world_cam = ing["T_world_cam"][frames]
    uv, vis = tr["uv"], tr["visible"].astype(bool)
    keep = np.zeros_like(vis)
    agree = np.zeros(vis.shape, int)
    for n in range(len(uv)):
        keep[n], agree[n] = filter_track(uv[n], vis[n], T_world_cam, camera, params)
    return Output(arrays={"uv": uv, "keep": keep, "frames": frames, "agree": agree},
                  attrs={"point_names": tr.attrs["point_names"],
                         "removed": [int(v) for v in (vis & ~keep).sum(1)]})
