"""A monocular metric depth network as the simulator models it (no network runs here).

The paper's ablation unprojects its labels with Depth Pro (Bochkovskii et al. 2024) and finds, even after
an affine calibration to ArUco tags, errors over 5 cm: the maps are warped unevenly (its appendix). The
model: the true z-depth times a smooth random spatial field (a sum of plane waves), times an unknown scale
plus an unknown shift. The scale and shift are drawn once per scene and jittered per image (a network's
metric scale drifts with the view); the field is drawn per image.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class MonoDepthModel:
    field_amplitude: float = 0.10  # relative depth error of the smooth field (peak)
    field_waves: int = 3  # sinusoids in the field
    field_period_px: float = 350.0  # their spatial period at 512 px width
    scale_range: tuple[float, float] = (0.6, 1.4)  # the estimate's unknown scale, per scene
    shift_range_m: tuple[float, float] = (-0.15, 0.15)  # and shift
    image_scale_sigma: float = 0.03  # per image, relative, around the scene's scale
    image_shift_sigma_m: float = 0.01  # per image, around the scene's shift


def smooth_field(uv: np.ndarray, width: int, rng: np.random.Generator, p: MonoDepthModel) -> np.ndarray:
    """A smooth random relative error (...,) at pixels uv (..., 2): a sum of random plane waves."""
    uv = np.asarray(uv, float)
    out = np.zeros(uv.shape[:-1])
    s = width / 512.0
    for _ in range(p.field_waves):
        k = rng.normal(size=2)
        k = 2 * np.pi * k / np.linalg.norm(k) / (p.field_period_px * s * rng.uniform(0.7, 1.3))
        out += np.sin(uv @ k + rng.uniform(0, 2 * np.pi))
    return p.field_amplitude * out / p.field_waves


@dataclass(frozen=True)
class SceneBias:
    """One scene's unknown scale and shift of the network's depth."""

    scale: float
    shift_m: float

    @classmethod
    def draw(cls, rng: np.random.Generator, p: MonoDepthModel) -> "SceneBias":
        return cls(float(rng.uniform(*p.scale_range)), float(rng.uniform(*p.shift_range_m)))


def estimate_map(z: np.ndarray, width: int, bias: SceneBias, rng: np.random.Generator, p: MonoDepthModel
                 ) -> np.ndarray:
    """The network's depth map (H, W) of a true z-depth map (H, W) (0 where nothing is imaged stays 0)
    rendered at ``width`` px; ``rng`` draws this image's field and its jitter of the scene's bias."""
    H, W = z.shape
    s = width / W
    vv, uu = np.mgrid[0:H, 0:W]
    uv = np.stack([(uu + 0.5) * s - 0.5, (vv + 0.5) * s - 0.5], -1)
    field = smooth_field(uv, width, rng, p)
    a = bias.scale * (1.0 + rng.normal(0, p.image_scale_sigma))
    b = bias.shift_m + rng.normal(0, p.image_shift_sigma_m)
    return np.where(z > 0, (1.0 + field) * z * a + b, 0.0)


def simulate_mono_depth(z_true: np.ndarray, uv: np.ndarray, z_tags: np.ndarray, uv_tags: np.ndarray, width: int,
                        rng: np.random.Generator, p: MonoDepthModel) -> tuple[np.ndarray, dict]:
    """Calibrated monocular depth (N,) of points (true depth z_true (N,) at pixels uv (N, 2)) in one image
    whose tags' corners have depths z_tags (K,) at uv_tags (K, 2): the estimate is (1 + field) z a + b; the
    calibration fits z_tags ~ alpha est + beta on the tags (least squares) and applies it. (The phone side of
    the ablation, where the tags' depths come from the ArUco calibration.)"""
    a = rng.uniform(*p.scale_range)
    b = rng.uniform(*p.shift_range_m)
    seed = int(rng.integers(1 << 31))  # one field per image, shared by the points and the tags

    def estimate(z: np.ndarray, q: np.ndarray) -> np.ndarray:
        return (1.0 + smooth_field(q, width, np.random.default_rng(seed), p)) * z * a + b

    e_pts, e_tags = estimate(z_true, uv), estimate(z_tags, uv_tags)
    alpha, beta = fit_affine(e_tags, z_tags)
    return alpha * e_pts + beta, {"scale": float(a), "shift_m": float(b), "fit": [float(alpha), float(beta)]}


def fit_affine(estimate: np.ndarray, z: np.ndarray) -> tuple[float, float]:
    """(alpha, beta) minimising sum (alpha estimate + beta - z)^2 over the calibration points (K,)."""
    A = np.c_[estimate, np.ones_like(estimate)]
    (alpha, beta), *_ = np.linalg.lstsq(A, z, rcond=None)
    return float(alpha), float(beta)
