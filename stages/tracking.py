"""``tracking``: the mapped points through the frames before the first grasp (the object is still there).

Classical backend (the paper used CoTracker3): OpenCV pyramidal Lucas-Kanade on the fisheye frames, each
point tracked from the last frame where it was seen (so that it is picked up again after an occlusion),
kept only if a backward track returns within ``fb_px`` of where it started. A visibility mask removes points
covered by the hand: the fused hand's bones, projected into each frame and drawn ``hand_radius_m`` thick.

A small object (apparent radius up to ``whole_object_max_radius_px``; off by default) is aligned as a whole:
its refinement template is the object's whole region in the first frame, and only the pixels inside the
region count (OpenCV's masked ECC). A patch around a point near such an object's outline is part background,
which moves otherwise (parallax), and a patch bounded by the object's size holds little texture.

A backend is one function ``track(frames, uv0, occluded, p, object_radius_px, object_region_uv0) -> (uv (N, F, 2),
visible (N, F))``; another (CoTracker3) registers in ``stages.backends`` and is chosen by ``TrackingParams.backend``.

Outputs: uv (N, F, 2) pixels (NaN where not visible) · visible (N, F) · frames (F,) episode frame indices,
starting at 0 · hand_mask_frac (F,) fraction of the image the hand covers. Attributes: point_names.
"""
from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from geometry import se3
from geometry.camera import Camera, scale_pixels
from geometry.hands import hand_masks
from pipeline.stage import Output, stage

from . import backends
from .aria_reader import FrameSequence
from .backends import register


@dataclass(frozen=True)
class LucasKanadeParams:
    """The classical tracker's parameters (the paper used CoTracker3)."""

    window_px: int = 21  # LK window at 512 px width (scaled with the image)
    levels: int = 3
    fb_px: float = 1.0  # forward-backward agreement
    refine: bool = True  # align each tracked view to the first frame's patch (affine ECC): no drift
    patch_px: int = 13  # refinement patch at 512 px width (31 before: its parallax drifted points 3D-wrong)
    min_ecc: float = 0.8  # a refinement correlating less with the first frame is not used
    max_refine_shift_px: float = 3.0
    # objects of at most this apparent radius (px at 512 px width) are aligned as a whole, masked to their
    # region (not in the paper; 0 = never). Set per task (a fruit: 4-12 px, its bowl 25-46 px)
    whole_object_max_radius_px: float = 0.0
    # not in the paper: a refinement patch whose first-frame structure tensor is an edge's (its smaller eigenvalue
    # below this fraction of the larger) slides along the edge; it is stretched along the edge's dominant image
    # axis until it is not, to at most ``edge_max_half_px`` (px at 512 px width) either side. 0 = never
    edge_min_ratio: float = 0.0
    edge_max_half_px: int = 48


@dataclass(frozen=True)
class TrackingParams:
    backend: str = "lucas_kanade"  # a registered tracking backend (stages.backends)
    backend_params: dict = field(default_factory=dict)  # its own parameters (name -> value)
    hand_radius_m: float = 0.012  # finger half-width for the occlusion mask
    hand_margin_px: float = 3.0
    max_frames: int = 0  # 0: every frame before the first grasp
    min_confidence: float = 0.5  # correspondences below it are not tracked
    # not in the paper: frames wider than this are tracked downscaled to this width (the backend's windows are
    # sized at 512 px and scale with the frame; at Aria's 1408 px their cost grows with the square), the pixels
    # scaled back. 0 = every frame at its own resolution. Chosen on 10 dev demonstrations at 1408 px
    # (docs/benchmarks.md 2026-12-24 (c))
    track_width_px: int = 704

    def __post_init__(self) -> None:  # the backend's resolved parameters, its defaults included, enter the key
        resolved = backends.get("tracking", self.backend).params(self.backend_params)
        object.__setattr__(self, "backend_params", dataclasses.asdict(resolved))




def window_sizes(p: LucasKanadeParams, width: int, N: int, object_radius_px: np.ndarray | None) -> np.ndarray:
    """(N,) odd LK window per point: ``window_px`` (scaled with the image), no larger than the point's
    object (a window wider than a small object tracks its silhouette, not a point on it)."""
    win = np.full(N, int(round(p.window_px * width / 512.0)) | 1)
    if object_radius_px is not None:
        r = np.nan_to_num(np.asarray(object_radius_px, float), nan=1e9)
        win = np.minimum(win, np.maximum(np.round(1.6 * r).astype(int), 7) | 1)
    return win


def structure_ratio(gx: np.ndarray, gy: np.ndarray, x: int, y: int, hx: int, hy: int) -> tuple[float, np.ndarray]:
    """The structure tensor of the gradients ``gx``, ``gy`` (H, W) over the patch (2 hy + 1, 2 hx + 1) centred on
    pixel (x, y): its smaller eigenvalue over the larger, and the smaller's eigenvector (2,) (along an edge)."""
    px, py = gx[y - hy:y + hy + 1, x - hx:x + hx + 1].ravel(), gy[y - hy:y + hy + 1, x - hx:x + hx + 1].ravel()
    w, V = np.linalg.eigh(np.array([[px @ px, px @ py], [px @ py, py @ py]], float))
    return float(w[0] / w[1]) if w[1] > 0 else 0.0, V[:, 0]


def patch_halves(p: LucasKanadeParams, gray0: np.ndarray, uv0: np.ndarray,
                 max_half: np.ndarray | None = None) -> np.ndarray:
    """(N, 2) half-sizes (x, y) of each point's refinement patch in the first frame ``gray0`` (H, W) at uv0 (N, 2):
    ``patch_px`` (scaled with the image) bounded by ``max_half`` (N,); an edge's (``edge_min_ratio``) stretched
    along its dominant axis, one pixel at a time, until its structure tensor is no edge's, to at most
    ``edge_max_half_px`` (scaled) and no farther than the image's border."""
    import cv2

    H, W = gray0.shape
    base = np.full(len(uv0), int(round(p.patch_px * W / 512.0)) // 2)
    if max_half is not None:
        base = np.minimum(base, np.asarray(max_half, int))
    halves = np.stack([base, base], 1)
    if not p.edge_min_ratio:
        return halves
    g = gray0.astype(np.float32)
    gx, gy = cv2.Sobel(g, cv2.CV_32F, 1, 0, ksize=3), cv2.Sobel(g, cv2.CV_32F, 0, 1, ksize=3)
    longest = int(round(p.edge_max_half_px * W / 512.0))
    for n in range(len(uv0)):
        if not np.isfinite(uv0[n]).all():
            continue
        x, y = np.round(uv0[n]).astype(int)
        h = int(base[n])
        if x - h < 0 or y - h < 0 or x + h >= W or y + h >= H:
            continue
        ratio, along = structure_ratio(gx, gy, x, y, h, h)
        if ratio >= p.edge_min_ratio:
            continue
        axis = 0 if abs(along[0]) >= abs(along[1]) else 1  # the image axis the edge runs along
        room = min((x, W - 1 - x) if axis == 0 else (y, H - 1 - y))
        hh = [h, h]
        while hh[axis] < min(longest, room) and ratio < p.edge_min_ratio:
            hh[axis] += 1
            ratio, _ = structure_ratio(gx, gy, x, y, *hh)
        halves[n] = hh
    return halves


def object_templates(p: LucasKanadeParams, width: int, uv0: np.ndarray, object_radius_px: np.ndarray | None,
                     object_region_uv0: np.ndarray | None) -> list[np.ndarray | None]:
    """Per point (N), the masked template of a small object (``whole_object_max_radius_px``): a uint8 mask
    (2 h + 1, 2 h + 1) centred on the point's pixel ``round(uv0)``, 255 inside the object's region
    ``object_region_uv0`` (N, P, 2; NaN-padded), its half-size h reaching the region's farthest vertex
    (at least the refinement patch's); None where the point's object is larger, unknown, or the option off."""
    import cv2

    out: list[np.ndarray | None] = [None] * len(uv0)
    if not p.whole_object_max_radius_px or object_radius_px is None or object_region_uv0 is None:
        return out
    if not hasattr(cv2, "findTransformECCWithMask"):
        raise RuntimeError(f"tracking: whole_object_max_radius_px needs OpenCV's findTransformECCWithMask "
                           f"(OpenCV 5 has it; this is {cv2.__version__})")
    limit = p.whole_object_max_radius_px * width / 512.0
    half0 = int(round(p.patch_px * width / 512.0)) // 2
    for n in range(len(uv0)):
        poly = np.asarray(object_region_uv0[n], float)
        poly = poly[np.isfinite(poly).all(1)]
        if not (np.isfinite(object_radius_px[n]) and object_radius_px[n] <= limit and len(poly) >= 3
                and np.isfinite(uv0[n]).all()):
            continue
        x0, y0 = np.round(uv0[n]).astype(int)
        h = max(half0, int(np.ceil(np.linalg.norm(poly - uv0[n], axis=1).max())) + 1)
        mask = np.zeros((2 * h + 1, 2 * h + 1), np.uint8)
        cv2.fillPoly(mask, [np.round((poly - [x0 - h, y0 - h]) * 8).astype(np.int32)], 255, shift=3)
        out[n] = mask
    return out


@register("tracking", "lucas_kanade", params=LucasKanadeParams)
def lucas_kanade(frames: np.ndarray, uv0: np.ndarray, occluded: np.ndarray, p: LucasKanadeParams,
                 object_radius_px: np.ndarray | None = None,
                 object_region_uv0: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """frames (F, H, W, 3) RGB (an array, or a ``FrameSequence`` decoding from the recording: iterated once,
    in order), uv0 (N, 2), occluded (F, H, W) -> uv (N, F, 2), visible (N, F).
    ``object_radius_px`` (N,): the apparent size of each point's object (bounds its window);
    ``object_region_uv0`` (N, P, 2): its outline in the first frame (NaN-padded; small objects' templates)."""
    import cv2

    F, N = len(frames), len(uv0)
    wins = window_sizes(p, frames.shape[2], N, object_radius_px)
    templates = object_templates(p, frames.shape[2], uv0, object_radius_px, object_region_uv0)
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 0.01)
    gray = [cv2.cvtColor(np.ascontiguousarray(f), cv2.COLOR_RGB2GRAY) for f in frames]
    halves = patch_halves(p, gray[0], uv0, wins // 2) if F else np.zeros((N, 2), int)
    uv = np.full((N, F, 2), np.nan)
    vis = np.zeros((N, F), bool)
    ok0 = np.all(np.isfinite(uv0), 1)
    uv[ok0, 0], vis[ok0, 0] = uv0[ok0], True
    last = np.where(ok0, 0, -1)  # frame where each point was last seen
    pos = np.where(ok0[:, None], uv0, 0.0).astype(np.float32)
    H, W = gray[0].shape
    A = None
    for t in range(1, F):
        for src, w in {(int(a), int(b)) for a, b in zip(last, wins) if a >= 0}:
            idx = np.nonzero((last == src) & (wins == w))[0]
            lk = dict(winSize=(w, w), maxLevel=p.levels, criteria=crit)
            p0 = pos[idx].reshape(-1, 1, 2)
            p1, st, _ = cv2.calcOpticalFlowPyrLK(gray[src], gray[t], p0, None, **lk)
            pb, stb, _ = cv2.calcOpticalFlowPyrLK(gray[t], gray[src], p1, None, **lk)
            fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
            good = (st[:, 0] == 1) & (stb[:, 0] == 1) & (fb < p.fb_px)
            q = p1.reshape(-1, 2)
            inside = (q[:, 0] >= 0) & (q[:, 0] <= W - 1) & (q[:, 1] >= 0) & (q[:, 1] <= H - 1)
            good &= inside
            qi = np.clip(np.round(q).astype(int), 0, [W - 1, H - 1])
            good &= occluded[t][qi[:, 1], qi[:, 0]] == 0
            for k, n in enumerate(idx):
                if good[k]:
                    uv[n, t], vis[n, t] = q[k], True
        if p.refine:
            r, okr, A = refine_to_first(gray[0], gray[t], np.where(ok0[:, None], uv0, 0.0), np.nan_to_num(uv[:, t]),
                                        vis[:, t].copy(), p, A, templates=templates, halves=halves)
            uv[:, t] = np.where(okr[:, None], r, np.nan)
            vis[:, t] = okr
        for n in np.nonzero(vis[:, t])[0]:
            pos[n], last[n] = uv[n, t], t
    return uv, vis


def refine_to_first(gray0: np.ndarray, gray: np.ndarray, uv0: np.ndarray, uv: np.ndarray, vis: np.ndarray,
                    p: LucasKanadeParams, A_prev: np.ndarray | None = None,
                    max_patch: np.ndarray | None = None,
                    templates: list[np.ndarray | None] | None = None,
                    halves: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Refine tracked points uv (N, 2) in ``gray`` against patches of the first frame ``gray0`` around uv0
    (N, 2) with an affine ECC (initialised at the tracked point, with the previous frame's linear part
    ``A_prev`` (N, 2, 2)). Chained optical flow drifts; this alignment to the first frame does not.
    ``templates`` (N; ``object_templates``): where not None, the point's patch is that mask's size and only
    its pixels count. ``halves`` (N, 2): each patch's half-sizes (x, y) (``patch_halves``; by default ``patch_px``
    bounded by ``max_patch`` (N,)). Returns the refined uv, the refined visibility and the linear parts."""
    import cv2

    N = len(uv0)
    if halves is None:
        halves = patch_halves(dataclasses.replace(p, edge_min_ratio=0.0), gray0, uv0,
                              None if max_patch is None else np.asarray(max_patch) // 2)
    H, W = gray.shape
    out, ok = uv.copy(), vis.copy()
    A = np.repeat(np.eye(2)[None], N, 0) if A_prev is None else A_prev.copy()
    g = gray.astype(np.float32)
    everywhere = None  # the input image's mask for the masked ECC: all of it
    crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 30, 1e-4)
    for n in range(N):
        if not vis[n]:
            continue
        tmask = templates[n] if templates is not None else None
        hx, hy = (int(halves[n][0]), int(halves[n][1])) if tmask is None else ((len(tmask) - 1) // 2,) * 2
        x0, y0 = np.round(uv0[n]).astype(int)
        if x0 - hx < 0 or y0 - hy < 0 or x0 + hx >= gray0.shape[1] or y0 + hy >= gray0.shape[0]:
            continue  # too close to the border for a full patch: keep the flow estimate
        tmpl = gray0[y0 - hy:y0 + hy + 1, x0 - hx:x0 + hx + 1].astype(np.float32)
        # warp: patch px (relative to its corner) -> image px; the patch centre maps to the tracked point
        c = np.array([uv0[n][0] - (x0 - hx), uv0[n][1] - (y0 - hy)])
        M = np.zeros((2, 3), np.float32)
        M[:, :2] = A[n]
        M[:, 2] = uv[n] - A[n] @ c
        try:
            if tmask is None:
                cc, M = cv2.findTransformECC(tmpl, g, M, cv2.MOTION_AFFINE, crit, None, 1)
            else:
                if everywhere is None:
                    everywhere = np.full(g.shape, 255, np.uint8)
                cc, M = cv2.findTransformECCWithMask(tmpl, g, tmask, everywhere, M, cv2.MOTION_AFFINE, crit, 1)
        except cv2.error:
            continue  # no refinement: the flow estimate stands (the epipolar filter and RANSAC judge it)
        q = M[:, :2] @ c + M[:, 2]
        if cc < p.min_ecc or np.linalg.norm(q - uv[n]) > p.max_refine_shift_px * W / 512.0 \
                or not (0 <= q[0] <= W - 1 and 0 <= q[1] <= H - 1):
            continue  # the patch changed too much (an edge point, parallax behind it): keep the flow estimate
        out[n], A[n] = q, M[:, :2]
    return out, ok, A


class ScaledFrames:
    """A ``FrameSequence`` (F, H, W, 3) downscaled to ``width`` px (INTER_AREA; the aspect kept) as it is decoded:
    ``shape`` the scaled one, ``scale`` the factor."""

    def __init__(self, frames, width: int):
        F, H, W, C = frames.shape
        self.frames, self.size = frames, (int(width), int(round(H * width / W)))
        self.scale = width / W
        self.shape = (F, self.size[1], self.size[0], C)

    def __len__(self) -> int:
        return len(self.frames)

    def __iter__(self):
        import cv2

        return (cv2.resize(f, self.size, interpolation=cv2.INTER_AREA) for f in self.frames)


def scale_masks(masks: np.ndarray, hw: tuple[int, int]) -> np.ndarray:
    """(F, H, W) uint8 masks resized to (F, h, w) (nearest: a pixel is masked where the nearest full one is)."""
    import cv2

    return np.stack([cv2.resize(m, (hw[1], hw[0]), interpolation=cv2.INTER_NEAREST) for m in masks]) if len(masks) \
        else np.zeros((0, *hw), np.uint8)


def track_at_width(fn, frames, uv0: np.ndarray, occluded: np.ndarray, p, object_radius_px: np.ndarray,
                   object_region_uv0: np.ndarray, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The tracking backend ``fn`` on ``frames`` (F, H, W, 3) downscaled to ``width`` px where they are wider
    (``ScaledFrames``; 0: as they are): uv0 (N, 2), the masks ``occluded`` (F, H, W), the radii (N,) and
    outlines (N, P, 2) scaled with them, the tracked uv (N, F, 2) scaled back to the frames' own pixels."""
    if not width or frames.shape[2] <= width:
        return fn(frames, uv0, occluded, p, object_radius_px, object_region_uv0=object_region_uv0)
    small = ScaledFrames(frames, width)
    s = small.scale
    uv, vis = fn(small, scale_pixels(uv0, s), scale_masks(occluded, small.shape[1:3]), p, object_radius_px * s,
                 object_region_uv0=scale_pixels(object_region_uv0, s))
    return scale_pixels(uv, 1.0 / s), vis


@stage("tracking", upstream=("ingest", "hand_fusion", "actions", "correspondence"), params=TrackingParams,
       reads_recording=True)
def tracking(inputs, params: TrackingParams) -> Output:
    backend = backends.get("tracking", params.backend)
    ing, hf, co = inputs["ingest"], inputs["hand_fusion"], inputs["correspondence"]
    first_grasp = inputs["actions"].attrs["first_grasp"]
    T_all = len(ing["t_s"])
    F = first_grasp if first_grasp is not None else T_all
    if params.max_frames:
        F = min(F, params.max_frames)
    if F < 2:
        raise ValueError(f"episode {inputs.episode_id}: the first grasp is at frame {first_grasp}: "
                         "no frames to track the object in before it")
    camera = Camera.from_dict(ing.attrs["camera"])
    T_world_cam = ing["T_world_cam"][:F]
    T_cam_cam0 = se3.inv(se3.inv(T_world_cam[0])[None] @ T_world_cam)
    masks = hand_masks(hf["kp_cam0"][:F], hf["valid"][:F], T_cam_cam0, camera, params.hand_radius_m,
                       params.hand_margin_px)
    uv0 = co["uv0"].copy()
    uv0[co["confidence"] < params.min_confidence] = np.nan
    frames = FrameSequence(Path(inputs.source.path), ing["frame_index"][:F], *ing.attrs["image_size"])  # decoded as used
    uv, vis = track_at_width(backend.fn, frames, uv0, masks, backend.params(params.backend_params),
                             co["object_radius_px"], co["region_uv0"], params.track_width_px)
    return Output(arrays={"uv": uv, "visible": vis, "frames": np.arange(F),
                          "hand_mask_frac": masks.reshape(F, -1).mean(1) / 255.0},
                  attrs={"point_names": co.attrs["point_names"], "first_grasp": first_grasp,
                         "visible_fraction": float(vis.mean())})
