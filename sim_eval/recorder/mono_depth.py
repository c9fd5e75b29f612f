"""What a monocular metric depth network would have given on a recording, written beside it as the
sidecar ``sidecars/mono_depth/`` (a model's output, not a sensor of the glasses) for the paper's
monocular-depth ablation (``stages.point_sources.mono_depth``). The main DAG does not read it, and a
recording's digest for the main DAG leaves ``sidecars/`` out.

- ``depth.npz``: ``estimate`` (K, S, S) float16 metres, the network's map of the RGB frames every
  ``stride_s`` over the first ``span_s`` of each demonstration; ``capture_timestamp_ns`` (K,) those
  frames' own RGB stamps; ``tags_estimate`` (S, S) float16 the map of the calibration shot.
- ``tags_rgb.jpg``: the calibration shot of the paper's appendix: ``n_tags`` ArUco tags laid flat on the
  table where the glasses see them, taken from the first head pose before the demonstration, no hand.
- ``tags.json``: the tags' dictionary and printed size (what the operator knows; not their poses).

The network's error model is ``sim_eval.world.mono_depth.MonoDepthModel``.
"""
from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from geometry import se3
from geometry.aruco import ARUCO_DICT, tag_corners
from geometry.camera import Camera
from sim_eval.world.mono_depth import MonoDepthModel, SceneBias, estimate_map

SIDECAR = "mono_depth"


@dataclass(frozen=True)
class MonoSidecarParams:
    stride_s: float = 1.0
    span_s: float = 3.0
    size: int = 256  # the stored maps' side (px)
    n_tags: int = 5  # the paper's appendix: a walkaround of 5 ArUco tags on the table
    tag_size_m: float = 0.08
    tag_clearance_m: float = 0.10  # from an object's centre and between tags
    model: MonoDepthModel = MonoDepthModel()


def sidecar_frames(t_frames: np.ndarray, demo_starts: list[float], fps: float, p: MonoSidecarParams) -> list[int]:
    """Frame indices (sorted) at ``stride_s`` steps over the first ``span_s`` of each demonstration."""
    out = set()
    for t0 in demo_starts:
        for k in range(int(np.floor(p.span_s / p.stride_s + 1e-9)) + 1):
            i = int(round((t0 + k * p.stride_s) * fps))
            if 0 <= i < len(t_frames):
                out.add(i)
    return sorted(out)


def place_tags(rng: np.random.Generator, cam: Camera, T_world_cam: np.ndarray, table_height: float,
               occupied_xy: list[np.ndarray], p: MonoSidecarParams, tries: int = 400) -> list[np.ndarray]:
    """Up to ``n_tags`` tag poses T_world_tag flat on the table (face up, a random yaw) where the camera sees
    them whole, clear of the objects and of each other: rays through random pixels of the image's central
    part meet the table plane there."""
    tags: list[np.ndarray] = []
    for _ in range(tries):
        if len(tags) == p.n_tags:
            break
        uv = rng.uniform([0.2 * cam.width, 0.25 * cam.height], [0.8 * cam.width, 0.85 * cam.height])
        ray_w = T_world_cam[:3, :3] @ cam.unproject(uv[None])[0]
        o = T_world_cam[:3, 3]
        if ray_w[2] > -1e-3:
            continue
        s = (table_height + 0.0005 - o[2]) / ray_w[2]
        c = o + s * ray_w
        if not (-0.30 < c[0] < 0.40 and -0.58 < c[1] < 0.58):  # on the table top, margin for the tag
            continue
        if any(np.linalg.norm(c[:2] - q) < p.tag_clearance_m for q in occupied_xy):
            continue
        if any(np.linalg.norm(c[:2] - T[:2, 3]) < p.tag_clearance_m + p.tag_size_m for T in tags):
            continue
        yaw = rng.uniform(-np.pi, np.pi)
        R = np.array([[np.cos(yaw), -np.sin(yaw), 0], [np.sin(yaw), np.cos(yaw), 0], [0, 0, 1.0]])
        T = se3.make_T(R, c)
        _, vis = cam.project(tag_corners(se3.inv(T_world_cam) @ T, p.tag_size_m))
        if vis.all():
            tags.append(T)
    return tags


def write_sidecar(out: Path, cam: Camera, stamps_ns: list[int], depth_maps: dict[int, np.ndarray],
                  tags_rgb: np.ndarray, tags_depth: np.ndarray, seed: int, p: MonoSidecarParams) -> None:
    """The network's maps of the frames ``depth_maps`` (index -> true z-depth (H, W)) and of the tag shot."""
    import cv2

    rng = np.random.default_rng(np.random.SeedSequence([seed, 0x3D0]))
    bias = SceneBias.draw(rng, p.model)

    def small(z: np.ndarray) -> np.ndarray:
        est = estimate_map(z, cam.width, bias, rng, p.model)
        return cv2.resize(est.astype(np.float32), (p.size, p.size), interpolation=cv2.INTER_AREA).astype(np.float16)

    idx = sorted(depth_maps)
    folder = out / "sidecars" / SIDECAR
    folder.mkdir(parents=True)
    np.savez_compressed(folder / "depth.npz", estimate=np.stack([small(depth_maps[i]) for i in idx]),
                        capture_timestamp_ns=np.array([stamps_ns[i] for i in idx], np.int64),
                        tags_estimate=small(tags_depth),
                        model="simulated metric monocular depth (sim_eval.world.mono_depth)")
    cv2.imwrite(str(folder / "tags_rgb.jpg"), cv2.cvtColor(tags_rgb, cv2.COLOR_RGB2BGR), [cv2.IMWRITE_JPEG_QUALITY, 95])
    (folder / "tags.json").write_text(json.dumps({"dictionary": ARUCO_DICT, "size_m": p.tag_size_m,
                                                  "note": "printed size of the black square"}, indent=1))
