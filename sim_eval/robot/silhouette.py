"""A small object's top from its silhouette in the phone image and the calibrated table plane.

An object that one point labels alone (a fruit's top) is placed by the matcher's template, carried from the
Aria's reference view: the labelled top sits where it sat in that view, and from the phone's viewpoint the top
of a round object is elsewhere in its template (seen from above at a slant, it lies near the silhouette's upper
edge). Its depth reading is the object's near surface, not its top. The silhouette says more: its centroid is
the image of the object's centre (to well under a pixel for an object a few degrees wide), and the centre of an
object resting on the table stands half its height above it. So the top is placed over the point where the ray
through the silhouette's centroid meets the plane at half the top's height, at that height (the height read
with depth, ``perception.point_depths``): ``silhouette_top``.

The silhouette is segmented by OpenCV's GrabCut, seeded by the matched outline and by the depth's heights over
the table (``heights``): probable object inside the outline and wherever the depth stands high, certain object
where it stands higher still and reaches into the outline (else the outline's inner half), probable background
where the depth reads the table, certain background at the window's border. A placement whose silhouette
stands on the table or is not in its reference's colour is not the object (``looks_like``).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry import se3
from geometry.camera import Camera


@dataclass(frozen=True)
class SilhouetteParams:
    """How a lone object's silhouette is segmented and trusted (``silhouette_top``)."""

    enabled: bool = False
    window: float = 2.0  # the window around the outline's bounding box, in outline radii
    core: float = 0.5  # the outline shrunk about its centroid by this: certain object
    iterations: int = 5  # GrabCut's
    min_area: float = 0.4  # the silhouette's area against the outline's: outside [min_area, max_area] the
    max_area: float = 2.5  # silhouette is not the object's, and the point stays as it was
    max_shift: float = 1.0  # nor where its centroid lies further than this many outline radii from the outline's
    # the depth's say: a pixel read this high over the table is probably the object, this low probably not; and
    # the readings higher than ``core_m`` that reach into the outline are the object (else the outline's inner
    # part is)
    object_m: float = 0.015
    table_m: float = 0.005
    core_m: float = 0.02
    edge_px: int = 3  # the depth's flying pixels at an object's edge: its high readings eroded by this first
    # with ``check``, a lone object's placement is taken after those that pass (``looks_like``) where its
    # silhouette is not the outline's size, its median reading stands lower than ``min_height_m`` over the table,
    # or its mean chromaticity lies further (L1) than ``max_chroma`` from the reference's at the labelled point.
    # Chosen on the 100 first `dev` scenes' placements (docs/benchmarks.md 2026-12-25 (b)): of the right ones, 1 %
    # stand lower than 13 mm and 1 % differ by more than 0.154; the median wrong one stands on the table and
    # differs by 0.245
    check: bool = True
    min_height_m: float = 0.01
    max_chroma: float = 0.16
    # with ``blobs`` (and ``check``), an object none of whose placements passes is also sought where the depth
    # shows something standing on the table in its reference's colour (``colour_blobs``): at most ``max_blobs``
    # regions, each of its outline's area within ``min_area``-``max_area`` (the median of its placements' outlines)
    blobs: bool = False
    max_blobs: int = 3


def outline_area(outline_uv: np.ndarray) -> float:
    """The area (px^2) inside ``outline_uv`` (P, 2) px, NaN rows ignored."""
    import cv2

    poly = np.asarray(outline_uv, float)
    poly = poly[np.isfinite(poly).all(1)]
    return abs(cv2.contourArea(poly.astype(np.float32))) if len(poly) >= 3 else 0.0


def segment(rgb: np.ndarray, outline_uv: np.ndarray, p: SilhouetteParams, height_m: np.ndarray | None = None
            ) -> tuple[np.ndarray, int, int] | None:
    """The object's silhouette (h, w) bool in a window of ``rgb`` (H, W, 3) uint8 around ``outline_uv`` (P, 2)
    px (NaN rows ignored), with the window's left and top pixel; None where the outline holds no area.
    ``height_m`` (H, W; NaN: no reading), each pixel's depth reading's height over the table, seeds it too."""
    import cv2

    poly = np.asarray(outline_uv, float)
    poly = poly[np.isfinite(poly).all(1)]
    area = outline_area(poly)
    if area < 4.0:
        return None
    r = np.sqrt(area / np.pi)
    H, W = rgb.shape[:2]
    lo = np.floor(poly.min(0) - p.window * r).astype(int)
    hi = np.ceil(poly.max(0) + p.window * r).astype(int)
    x0, y0 = max(0, lo[0]), max(0, lo[1])
    x1, y1 = min(W, hi[0] + 1), min(H, hi[1] + 1)
    if x1 - x0 < 8 or y1 - y0 < 8:
        return None
    crop = np.ascontiguousarray(rgb[y0:y1, x0:x1, :3])
    local = poly - [x0, y0]
    mask = np.full(crop.shape[:2], cv2.GC_PR_BGD, np.uint8)
    cv2.fillPoly(mask, [np.round(local).astype(np.int32)], cv2.GC_PR_FGD)
    inside = mask == cv2.GC_PR_FGD
    c = local.mean(0)
    core = np.zeros(crop.shape[:2], np.uint8)
    cv2.fillPoly(core, [np.round(c + p.core * (local - c)).astype(np.int32)], 1)
    if height_m is not None:
        h = height_m[y0:y1, x0:x1]
        with np.errstate(invalid="ignore"):
            mask[h > p.object_m] = cv2.GC_PR_FGD
            mask[h < p.table_m] = cv2.GC_PR_BGD
            high = cv2.erode((h > p.core_m).astype(np.uint8), np.ones((3, 3), np.uint8), iterations=p.edge_px)
        n, lab = cv2.connectedComponents(high, connectivity=8)
        touching = np.setdiff1d(np.unique(lab[inside & (high > 0)]), [0])
        if touching.size:
            core = np.isin(lab, touching).astype(np.uint8)
    mask[core > 0] = cv2.GC_FGD
    mask[[0, -1], :] = cv2.GC_BGD
    mask[:, [0, -1]] = cv2.GC_BGD
    bgd, fgd = np.zeros((1, 65)), np.zeros((1, 65))
    cv2.setRNGSeed(0)  # GrabCut's k-means start draws from OpenCV's thread RNG: one seed, whatever ran before
    cv2.grabCut(crop, mask, None, bgd, fgd, p.iterations, cv2.GC_INIT_WITH_MASK)
    fg = ((mask == cv2.GC_FGD) | (mask == cv2.GC_PR_FGD)).astype(np.uint8)
    n, lab = cv2.connectedComponents(fg, connectivity=8)
    if n < 2:
        return None
    overlap = np.bincount(lab[core > 0].ravel(), minlength=n)
    overlap[0] = 0
    return lab == int(np.argmax(overlap)), int(x0), int(y0)


def chromaticity_of(rgb: np.ndarray) -> np.ndarray:
    """The chromaticity (..., 3) of colours ``rgb`` (..., 3): each channel over their sum (brightness-invariant)."""
    return rgb / (rgb.sum(-1, keepdims=True) + 1e-6)


Segmentation = tuple[np.ndarray, int, int]  # ``segment``'s answer: the silhouette (h, w) bool, its window's x0, y0


def area_ratio(seg: Segmentation, outline_uv: np.ndarray) -> float:
    """The silhouette's area against its outline's (``outline_uv`` (P, 2) px)."""
    return float(seg[0].sum()) / outline_area(outline_uv)


def looks_like(rgb: np.ndarray, seg: Segmentation | None, outline_uv: np.ndarray, height_m: np.ndarray,
               chroma_ref: np.ndarray, p: SilhouetteParams) -> tuple[bool, str]:
    """Whether the object ``segment`` found around ``outline_uv`` (P, 2) px (``seg``; None: none) is as large as
    its outline (within ``p.min_area``-``p.max_area`` of its area, as ``silhouette_top`` trusts it), stands on
    the table (the median of its ``height_m`` readings, (H, W) metres, at least ``p.min_height_m``) and is in the
    colour of the reference (``chroma_ref`` (3,), r, g, b over their sum; NaN: not checked) in ``rgb``
    (H, W, 3), and why not."""
    if seg is None:
        return False, "no silhouette"
    fg, x0, y0 = seg
    ratio = area_ratio(seg, outline_uv)
    if not p.min_area <= ratio <= p.max_area:
        return False, f"silhouette {ratio:.0%} of the outline"
    win = (slice(y0, y0 + fg.shape[0]), slice(x0, x0 + fg.shape[1]))
    h = height_m[win][fg]
    h = h[np.isfinite(h)]
    if not h.size or np.median(h) < p.min_height_m:
        return False, f"stands {100 * np.median(h):.1f} cm over the table" if h.size else "no depth"
    pix = rgb[win][fg].astype(float)
    d = float(np.abs(chromaticity_of(pix).mean(0) - chroma_ref).sum())
    if np.isfinite(chroma_ref).all() and not d <= p.max_chroma:
        return False, f"colour {d:.2f} from the reference's"
    return True, ""


def colour_blobs(rgb: np.ndarray, height_m: np.ndarray, chroma_ref: np.ndarray, area_px: float,
                 p: SilhouetteParams) -> list[np.ndarray]:
    """The outlines (P, 2) px of the regions of ``rgb`` (H, W, 3) whose pixels stand at least ``p.min_height_m``
    over the table (``height_m`` (H, W) metres, NaN: no reading) and lie within ``p.max_chroma`` (L1) of the
    chromaticity ``chroma_ref`` (3,), each ``p.min_area``-``p.max_area`` times ``area_px``; the most alike in
    colour first, at most ``p.max_blobs``."""
    import cv2

    if not (np.isfinite(chroma_ref).all() and area_px > 0):
        return []
    chroma = chromaticity_of(cv2.GaussianBlur(rgb, (5, 5), 0).astype(np.float32))
    dist = np.abs(chroma - np.asarray(chroma_ref, np.float32)).sum(2)
    mask = ((dist <= p.max_chroma) & (np.nan_to_num(height_m, nan=-1.0) >= p.min_height_m)).astype(np.uint8)
    mask = cv2.morphologyEx(mask, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))
    n, lab, stats, _ = cv2.connectedComponentsWithStats(mask, connectivity=8)
    found = []
    for k in range(1, n):
        if not p.min_area * area_px <= stats[k, cv2.CC_STAT_AREA] <= p.max_area * area_px:
            continue
        region = lab == k
        contours, _ = cv2.findContours(region.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        c = max(contours, key=cv2.contourArea)[:, 0].astype(float)  # (P, 2) px, at most 32 of its points kept
        found.append((float(dist[region].mean()), c[np.linspace(0, len(c) - 1, min(len(c), 32)).astype(int)]))
    return [c for _, c in sorted(found, key=lambda t: t[0])[:p.max_blobs]]


def heights(depth: np.ndarray, camera: Camera, T_base_cam: np.ndarray) -> np.ndarray:
    """Each pixel's height (H, W) metres over the table (z = 0 in the base frame) of its depth reading (z-depth
    (H, W) metres, NaN: none)."""
    H, W = depth.shape
    u, v = np.meshgrid(np.arange(W, dtype=float), np.arange(H, dtype=float))
    rays = camera.unproject(np.stack([u, v], -1))
    P = rays / rays[..., 2:3] * depth[..., None]
    return P @ T_base_cam[2, :3] + T_base_cam[2, 3]


def silhouette_top(seg: Segmentation | None, camera: Camera, outline_uv: np.ndarray, top_cam: np.ndarray,
                   T_base_cam: np.ndarray, p: SilhouetteParams) -> tuple[np.ndarray, np.ndarray, str] | None:
    """The top (3,) phone frame and its pixel (2,) of an object resting on the table (z = 0 in the base
    frame), from its silhouette ``seg`` (``segment`` around ``outline_uv`` (P, 2) px; None: none) and
    ``top_cam`` (3,), its top as read with depth (whose height over the table it keeps), and a note; None where
    the silhouette is not trusted."""
    import cv2

    if seg is None or not np.isfinite(top_cam).all():
        return None
    fg, x0, y0 = seg
    ratio = area_ratio(seg, outline_uv)
    if not p.min_area <= ratio <= p.max_area:
        return None
    m = cv2.moments(fg.astype(np.uint8), binaryImage=True)
    uv_c = np.array([m["m10"] / m["m00"] + x0, m["m01"] / m["m00"] + y0])
    poly = np.asarray(outline_uv, float)
    poly = poly[np.isfinite(poly).all(1)]
    if np.linalg.norm(uv_c - poly.mean(0)) > p.max_shift * np.sqrt(outline_area(outline_uv) / np.pi):
        return None
    top_base = se3.apply(T_base_cam, np.asarray(top_cam, float)[None, None])[0][0]
    h_top = float(top_base[2])
    if h_top <= 0:
        return None
    o = T_base_cam[:3, 3]
    ray = T_base_cam[:3, :3] @ camera.unproject(uv_c[None])[0]
    if ray[2] >= 0:
        return None
    t = (0.5 * h_top - o[2]) / ray[2]
    centre = o + t * ray
    top_base_new = np.array([centre[0], centre[1], h_top])
    top_cam_new = se3.apply(se3.inv(T_base_cam), top_base_new[None, None])[0][0]
    uv_new = camera.project(top_cam_new[None])[0][0]
    note = (f"silhouette {ratio:.0%} of the outline, centroid ({uv_c[0]:.1f}, {uv_c[1]:.1f}) px; top moved "
            f"{1000 * np.linalg.norm(top_cam_new - top_cam):.1f} mm")
    return top_cam_new, uv_new, note
