"""The classical correspondence backend (runs here; the paper used Grounding DINO + DIFT).

- grounding: for each group, the reference region is searched for in the episode's first frame by masked
  normalised cross-correlation over rotations and scales (colour), giving a similarity ``W0``;
  where the region holds enough SIFT matches (ratio test, ASIFT views of the region) a RANSAC homography
  replaces it, and SIFT is tried again inside the grounded windows;
- alignment: dense ECC (homography, masked to the region) from each candidate; the best correlation wins.
  Confidence per group: the ECC correlation.

Interface (``Matcher``): ``match(labels, image, params, exclude, further_view) -> {group: GroupMatch}``,
registered in ``stages.backends`` as ``correspondence`` / ``classical``. A backend may also report the other
placements it scored (``GroupMatch.alternatives``, empty by default); the robot's phone chooses among them
with depth (``sim_eval.robot.perception.choose_placements``), the stages keep the backend's choice.
"""
from __future__ import annotations

from dataclasses import dataclass, replace
from typing import Protocol

import numpy as np

from .backends import register
from .labels import Labels


@dataclass(frozen=True)
class ClassicalParams:
    """The classical matcher's parameters (defaults: measured here; the paper used Grounding DINO + DIFT)."""

    ratio: float = 0.8  # Lowe's ratio test
    min_sift_inliers: int = 8
    ransac_px: float = 3.0
    scales: tuple[float, ...] = (0.6, 0.75, 0.9, 1.05, 1.25, 1.5)
    angle_step_deg: float = 15.0
    angle_range_deg: float = 180.0  # rotations searched by NCC grounding: within +-this of the reference's
    view_angle_range_deg: float = 30.0  # the same for further reference views (each shows its side upright)
    ecc_iterations: int = 100
    max_ecc_shift_px: float = 12.0  # at 512 px width
    asift_tilts: tuple[float, ...] = (1.6, 2.5)  # simulated tilts of the reference region (ASIFT)
    reference_upsample: float = 2.0  # the reference region is small: detect on it enlarged
    windows: int = 3  # distinct grounded places searched for local features
    window_factor: float = 2.0  # local matching window: this many region radii around the grounding
    strong_sift_inliers: int = 30  # below it, NCC candidates compete with the SIFT homography
    candidates: int = 8  # NCC placements (best per 45-degree sector of rotation) refined by ECC
    colour_floor: float = 0.9  # un-centred colour NCC at or below this scores 0
    max_scale_ratio: float = 10.0  # a homography's largest / smallest local area scale over the region
    # NCC grounding searches the frame at half its resolution, and at most this wide: a coarse placement
    # needs no more (ECC then aligns at the frame's own resolution); 512 and 640 px frames: half, as always
    grounding_max_width_px: int = 360
    # a lone point's group (a fruit's top; searched without rotation) also reports the best NCC placements at
    # this many other places (``GroupMatch.alternatives``, ECC-refined; the kept placement is chosen as before):
    # a caller that knows more than the image (the robot's depth, the other objects' places) may take one
    lone_elsewhere: int = 4


@dataclass
class GroupMatch:
    """A group's labels carried into the image: W (3, 3) reference px -> image px, or None if not found.
    ``alternatives``: the other placements the backend scored, ``(confidence, W, how)`` best first (a caller
    that knows more than the image, the robot's depth, may prefer one of them; the stages do not use them)."""

    W: np.ndarray | None
    confidence: float
    how: str
    alternatives: tuple[tuple[float, np.ndarray, str], ...] = ()


class Matcher(Protocol):
    """The correspondence backend interface (``stages.backends``): each group of ``labels`` found in ``image``."""

    def __call__(self, labels: Labels, image: np.ndarray, p, exclude: np.ndarray | None = None,
                 further_view: bool = False) -> dict[str, GroupMatch]:
        """``p``: the backend's own params; ``exclude`` (H, W) uint8: pixels that belong to no object (the
        hand); ``further_view``: ``labels`` is a further reference view (it shows its side upright)."""


def _gray(img: np.ndarray) -> np.ndarray:
    import cv2

    return cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2GRAY)


def _region_mask(poly: np.ndarray, shape, dilate: int = 2) -> np.ndarray:
    import cv2

    m = np.zeros(shape[:2], np.uint8)
    cv2.fillPoly(m, [np.round(poly).astype(np.int32)], 255)
    if dilate:
        m = cv2.dilate(m, np.ones((2 * dilate + 1, 2 * dilate + 1), np.uint8))
    return m


def _crop(poly: np.ndarray, shape, pad: int = 6) -> tuple[int, int, int, int]:
    x0, y0 = np.floor(poly.min(0)).astype(int) - pad
    x1, y1 = np.ceil(poly.max(0)).astype(int) + pad
    return max(x0, 0), max(y0, 0), min(x1, shape[1] - 1), min(y1, shape[0] - 1)


def _translate(x: float, y: float) -> np.ndarray:
    return np.array([[1.0, 0, x], [0, 1.0, y], [0, 0, 1.0]])


def warped_templates(tmpl: np.ndarray, mask: np.ndarray, p: ClassicalParams, rotate: bool = True):
    """NCC grounding's search: for each of ``p.scales`` and rotation (``_angles``; 0 only unless ``rotate``),
    yields (angle deg, M (2, 3) template px -> warped px, the warped template (side, side, ...), its warped
    mask), turned and scaled about the template's centre into a square ``side`` px wide (odd)."""
    import cv2

    h, w = tmpl.shape[:2]
    for s in p.scales:
        side = int(np.ceil(max(h, w) * s * 1.5)) | 1
        c_out = (side - 1) / 2.0
        for a in (_angles(p) if rotate else [0.0]):
            M = cv2.getRotationMatrix2D(((w - 1) / 2.0, (h - 1) / 2.0), float(a), float(s))
            M[:, 2] += c_out - np.array([(w - 1) / 2.0, (h - 1) / 2.0])
            yield (a, M, cv2.warpAffine(tmpl, M, (side, side), flags=cv2.INTER_LINEAR),
                   cv2.warpAffine(mask, M, (side, side), flags=cv2.INTER_NEAREST))


def template_search(tmpl: np.ndarray, mask: np.ndarray, image: np.ndarray, p: ClassicalParams,
                    exclude: np.ndarray | None = None, rotate: bool = True) -> list[tuple[float, np.ndarray]]:
    """Masked NCC placements of ``tmpl`` (h, w, 3) in ``image`` over rotations and scales about the
    template's centre: per 45-degree sector of rotation the best (score > 0, W (3, 3) template px -> image
    px), best first.
    Placements whose centre falls on ``exclude`` (H, W) are not considered. The score is texture
    (mean-free NCC) times colour agreement (un-centred NCC of the RGB vectors, i.e. the angle between
    colours, brightness-invariant): either alone matches table or skin."""
    return template_search_places(tmpl, mask, image, p, exclude, rotate)[0]


def template_search_places(tmpl: np.ndarray, mask: np.ndarray, image: np.ndarray, p: ClassicalParams,
                           exclude: np.ndarray | None = None, rotate: bool = True, elsewhere: int = 0
                           ) -> tuple[list[tuple[float, np.ndarray]], list[tuple[float, np.ndarray]]]:
    """``template_search``'s placements, and the best ``elsewhere`` others at distinct places (score > 0,
    best first): local maxima of every rotation's and scale's scores, each centre at least the template's
    apparent radius (the largest scale's mask's) from every better placement's, the first placement's included."""
    import cv2

    from .masked_ncc import MaskedNCC

    ncc = MaskedNCC(image)  # the image's spectra once, for every rotation and scale
    best: dict[float, tuple[float, np.ndarray]] = {}
    peaks: list[tuple[float, np.ndarray]] = []  # (score, W) local maxima, for the placements elsewhere
    for a, M, t, m in warped_templates(tmpl, mask, p, rotate):
        side = t.shape[0]
        if side >= min(image.shape[:2]) or m.sum() == 0:
            continue
        r, rc = ncc(t, m)  # OpenCV's masked TM_CCOEFF_NORMED and TM_CCORR_NORMED (stages.masked_ncc)
        with np.errstate(invalid="ignore"):
            r = np.maximum(r, 0) * np.clip((rc - p.colour_floor) / (1 - p.colour_floor), 0, 1)
        r[~np.isfinite(r)] = -2.0
        if exclude is not None:
            half = side // 2
            r[exclude[half:half + r.shape[0], half:half + r.shape[1]] > 0] = -2.0
        _, mx, _, loc = cv2.minMaxLoc(r)
        if mx > best.get(a, (-3.0,))[0]:
            best[a] = (float(mx), _translate(*loc) @ np.vstack([M, [0, 0, 1]]))
        if elsewhere > 0:
            peaks += [(sc, _translate(*xy) @ np.vstack([M, [0, 0, 1]])) for sc, xy in
                      local_maxima(r, elsewhere + 1, max(1, int(np.sqrt(m.astype(bool).sum() / np.pi))))]
    # the best of each 45-degree sector: an object's near-symmetries leave strong rivals there. A sector whose
    # best score is 0 holds no evidence (its "best" placement is wherever the arg-max broke a tie): left out
    sectors: dict[int, tuple[float, np.ndarray]] = {}
    for a, v in best.items():
        k = int(a // 45)
        if v[0] > 0 and v[0] > sectors.get(k, (-3.0,))[0]:
            sectors[k] = v
    found = sorted(sectors.values(), key=lambda x: -x[0])
    if elsewhere <= 0 or not found:
        return found, []
    h, w = tmpl.shape[:2]
    centre = lambda W: apply_homography(W, np.array([[(w - 1) / 2.0, (h - 1) / 2.0]]))[0]  # noqa: E731
    radius = max(1.0, np.sqrt(mask.astype(bool).sum() / np.pi) * max(p.scales))
    taken, others = [centre(found[0][1])], []
    for sc, W in sorted(peaks, key=lambda x: -x[0]):
        if len(others) >= elsewhere or sc <= 0:
            break
        c = centre(W)
        if all(np.linalg.norm(c - q) >= radius for q in taken):
            taken.append(c)
            others.append((float(sc), W))
    return found, others


def local_maxima(r: np.ndarray, n: int, sep: int) -> list[tuple[float, tuple[int, int]]]:
    """The ``n`` best local maxima (score, (x, y)) of a score map ``r`` (H, W), best first, each the best within
    ``sep`` px (a square window) of itself; scores <= 0 left out."""
    import cv2

    k = 2 * sep + 1
    dil = cv2.dilate(r.astype(np.float32), np.ones((k, k), np.uint8))
    ys, xs = np.nonzero((r >= dil) & (r > 0))
    order = np.argsort(-r[ys, xs], kind="stable")[:n]
    return [(float(r[ys[i], xs[i]]), (int(xs[i]), int(ys[i]))) for i in order]


def grounding_scale(width: int, p: ClassicalParams) -> float:
    """The factor NCC grounding scales a frame ``width`` px wide by: 0.5, or less above
    ``2 * grounding_max_width_px`` (1408 px Aria frames: 360 / 1408)."""
    return min(0.5, p.grounding_max_width_px / float(width))


def _angles(p: ClassicalParams) -> np.ndarray:
    """The rotations (deg) NCC grounding tries: every ``angle_step_deg``, within +-``angle_range_deg``."""
    if p.angle_range_deg >= 180.0:
        return np.arange(0.0, 360.0, p.angle_step_deg)
    k = int(p.angle_range_deg // p.angle_step_deg)
    return np.arange(-k, k + 1) * p.angle_step_deg


def affine_views(tilts: tuple[float, ...], n_angles: int = 4) -> list[np.ndarray]:
    """ASIFT's simulated views: 2x2 affine maps, a tilt t along a direction phi (t = 1: the identity)."""
    out = [np.eye(2)]
    for t in tilts:
        if t <= 1.0:
            continue
        for phi in np.arange(n_angles) * np.pi / n_angles:
            R = np.array([[np.cos(phi), -np.sin(phi)], [np.sin(phi), np.cos(phi)]])
            out.append(R.T @ np.diag([1.0, 1.0 / t]) @ R)
    return out


SIFT_CONTRAST_THRESHOLD = 0.02  # OpenCV's SIFT: lower than its 0.04, for the small labelled regions

# the reference's features, per (reference image, region mask, parameters): the same labels are matched into
# every episode's first frame (and every phone image), and their ASIFT views cost more than the frame's own
# features (fruit: 8 reference views of the bowl, 1.0 core-s a demonstration). SIFT is deterministic, so a
# process computes them once; the oldest are forgotten past _REFERENCE_MEMO_SIZE
_REFERENCE_MEMO: dict[bytes, tuple[np.ndarray, np.ndarray | None]] = {}
_REFERENCE_MEMO_SIZE = 64


def reference_features_memoised(ref_g: np.ndarray, ref_mask: np.ndarray, p: ClassicalParams
                                ) -> tuple[np.ndarray, np.ndarray | None]:
    """``reference_features`` with OpenCV's SIFT at ``SIFT_CONTRAST_THRESHOLD``, computed once per process for
    each reference image (H, W) uint8, region mask (H, W) and the parameters it reads; read-only arrays."""
    key = _content_key(ref_g, ref_mask, extra=repr((p.reference_upsample, p.asift_tilts, SIFT_CONTRAST_THRESHOLD)))
    return _memoised(_REFERENCE_MEMO, _REFERENCE_MEMO_SIZE, key, lambda sift: reference_features(ref_g, ref_mask, p, sift))


def reference_features(ref_g: np.ndarray, ref_mask: np.ndarray, p: ClassicalParams, sift):
    """SIFT keypoints (K, 2) in reference pixels and descriptors (K, 128) of the masked region, detected on
    the region itself and on affine-simulated views of it (ASIFT, Morel & Yu 2009): an object seen more
    obliquely than in the reference still matches."""
    import cv2

    ys, xs = np.nonzero(ref_mask)
    if len(xs) == 0:
        return np.zeros((0, 2)), None
    x0, y0, x1, y1 = max(xs.min() - 8, 0), max(ys.min() - 8, 0), xs.max() + 9, ys.max() + 9
    crop, cmask = ref_g[y0:y1, x0:x1], ref_mask[y0:y1, x0:x1]
    up = p.reference_upsample
    crop = cv2.resize(crop, None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC)
    cmask = cv2.resize(cmask, None, fx=up, fy=up, interpolation=cv2.INTER_NEAREST)
    pts, descs = [], []
    h, w = crop.shape
    for A in affine_views(p.asift_tilts):
        corners = np.array([[0, 0], [w, 0], [w, h], [0, h]], float) @ A.T
        off = -corners.min(0)
        size = tuple(np.ceil(corners.max(0) + off).astype(int) + 1)
        M = np.c_[A, off]
        img = cv2.warpAffine(crop, M, size, flags=cv2.INTER_LINEAR) if not np.allclose(A, np.eye(2)) else crop
        msk = cv2.warpAffine(cmask, M, size, flags=cv2.INTER_NEAREST) if not np.allclose(A, np.eye(2)) else cmask
        kp, d = sift.detectAndCompute(img, msk)
        if d is None or not kp:  # a small region seen steeply may hold no keypoint
            continue
        q = np.array([k.pt for k in kp])
        q = (q - off) @ np.linalg.inv(A).T / up + [x0, y0]
        pts.append(q)
        descs.append(d)
    if not descs:
        return np.zeros((0, 2)), None
    return np.concatenate(pts), np.concatenate(descs)


def match_homography(pr: np.ndarray, dr: np.ndarray, pt: np.ndarray, dt: np.ndarray,
                     p: ClassicalParams) -> tuple[np.ndarray | None, int]:
    """Reference features (pr (K, 2), dr (K, 128)) against image features (pt (M, 2) image px, dt (M, 128)):
    Lowe's ratio test, then a RANSAC homography (reference px -> image px) and its inlier count; None
    with fewer than ``min_sift_inliers``."""
    import cv2

    good = [m[0] for m in cv2.BFMatcher(cv2.NORM_L2).knnMatch(dr, dt, k=2)
            if len(m) == 2 and m[0].distance < p.ratio * m[1].distance]
    if len(good) < p.min_sift_inliers:
        return None, len(good)
    A = np.float32([pr[m.queryIdx] for m in good])
    B = np.float32([pt[m.trainIdx] for m in good])
    H, inl = cv2.findHomography(A, B, cv2.RANSAC, p.ransac_px, maxIters=2000, confidence=0.999)
    n = int(inl.sum()) if inl is not None else 0
    return (H if n >= p.min_sift_inliers else None), n


def image_features(img_g: np.ndarray, sift, exclude: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """SIFT keypoints (M, 2) and descriptors of the whole image, the excluded pixels left out."""
    kt, dt = sift.detectAndCompute(img_g, None if exclude is None else (exclude == 0).astype(np.uint8) * 255)
    return np.array([k.pt for k in kt]).reshape(-1, 2), dt


# the frame's features, for the reference views matched into it one after another (fruit: 9 views)
_IMAGE_MEMO: dict[bytes, tuple[np.ndarray, np.ndarray | None]] = {}
_IMAGE_MEMO_SIZE = 4


def image_features_memoised(img_g: np.ndarray, exclude: np.ndarray | None) -> tuple[np.ndarray, np.ndarray | None]:
    """``image_features`` with OpenCV's SIFT at ``SIFT_CONTRAST_THRESHOLD``, computed once per process for each
    image (H, W) uint8 and ``exclude`` (H, W) (or None); read-only arrays."""
    key = _content_key(img_g, exclude, extra=repr(SIFT_CONTRAST_THRESHOLD))
    return _memoised(_IMAGE_MEMO, _IMAGE_MEMO_SIZE, key, lambda sift: image_features(img_g, sift, exclude))


def _content_key(*arrays: np.ndarray | None, extra: str) -> bytes:
    """A digest of the arrays' shapes, dtypes and bytes (None counts as itself) and of ``extra``."""
    import hashlib

    h = hashlib.sha256()
    for a in arrays:
        if a is None:
            h.update(b"None;")
            continue
        a = np.ascontiguousarray(a)
        h.update(repr((a.shape, a.dtype.str)).encode())
        h.update(a.tobytes())
    h.update(extra.encode())
    return h.digest()


def _memoised(memo: dict, size: int, key: bytes, compute) -> tuple[np.ndarray, np.ndarray | None]:
    """``memo[key]``, else ``compute(sift)`` (OpenCV's SIFT at ``SIFT_CONTRAST_THRESHOLD``) kept there with its
    arrays made read-only, the oldest entry forgotten past ``size``."""
    found = memo.get(key)
    if found is None:
        import cv2

        found = compute(cv2.SIFT_create(contrastThreshold=SIFT_CONTRAST_THRESHOLD))
        for a in found:
            if a is not None:
                a.flags.writeable = False
        if len(memo) >= size:
            memo.pop(next(iter(memo)))
        memo[key] = found
    return found


def local_sift_homography(pr: np.ndarray, dr: np.ndarray, img_g: np.ndarray, centre: np.ndarray, radius: float,
                          p: ClassicalParams, sift, exclude: np.ndarray | None = None) -> tuple[np.ndarray | None, int]:
    """SIFT matches of the reference features (pr (K, 2), dr (K, 128)) against features detected in a window
    of ``radius`` around ``centre`` of the image, enlarged x``reference_upsample`` (the ratio test then
    only weighs competitors near the grounded object), and a RANSAC homography (reference px -> image px)."""
    import cv2

    H, W = img_g.shape
    x0, y0 = max(int(centre[0] - radius), 0), max(int(centre[1] - radius), 0)
    x1, y1 = min(int(centre[0] + radius) + 1, W), min(int(centre[1] + radius) + 1, H)
    if x1 - x0 < 8 or y1 - y0 < 8 or dr is None or len(pr) < 4:
        return None, 0
    up = p.reference_upsample
    crop = cv2.resize(img_g[y0:y1, x0:x1], None, fx=up, fy=up, interpolation=cv2.INTER_CUBIC)
    mask = None
    if exclude is not None:
        mask = cv2.resize((exclude[y0:y1, x0:x1] == 0).astype(np.uint8) * 255, crop.shape[::-1], interpolation=cv2.INTER_NEAREST)
    kt, dt = sift.detectAndCompute(crop, mask)
    if dt is None or len(kt) < 4:
        return None, 0
    return match_homography(pr, dr, np.array([k.pt for k in kt]) / up + [x0, y0], dt, p)


def local_area_scale(H: np.ndarray, uv: np.ndarray) -> np.ndarray:
    """The determinant (K,) of the homography's Jacobian at each point uv (K, 2): how much it scales areas
    there (negative: it folds the image)."""
    h = np.c_[uv, np.ones(len(uv))] @ H.T  # (K, 3)
    w = h[:, 2:3]
    J = (H[None, :2, :2] * w[:, :, None] - h[:, :2, None] * H[None, 2:3, :2]) / (w[:, :, None] ** 2)
    return np.linalg.det(J)


def _plausible(H: np.ndarray, poly: np.ndarray, shape, max_scale: float = 3.0, max_scale_ratio: float = np.inf
               ) -> bool:
    """A homography that keeps the region convex, in the image, within a sane change of size, and whose
    perspective does not vary its scale over the region by more than ``max_scale_ratio`` (a few matches on a
    small region can fit a steep perspective that no view of a rigid plane gives)."""
    import cv2

    q = apply_homography(H, poly).astype(np.float32)
    if not np.isfinite(q).all() or not cv2.isContourConvex(q.reshape(-1, 1, 2)):
        return False
    d = local_area_scale(H, poly)
    if not (d > 0).all() or d.max() > max_scale_ratio * d.min():
        return False
    a0, a1 = abs(cv2.contourArea(poly.astype(np.float32))), abs(cv2.contourArea(q))
    inside = (q[:, 0] > -5).all() and (q[:, 1] > -5).all() and (q[:, 0] < shape[1] + 5).all() and (q[:, 1] < shape[0] + 5).all()
    return inside and a0 > 0 and 1 / max_scale ** 2 < a1 / a0 < max_scale ** 2


def _ecc(tmpl_g, tmask, img_g, W0, p: ClassicalParams) -> tuple[np.ndarray | None, float]:
    """Dense ECC refinement of the homography W0 (template crop px -> image px); (None, 0) if it fails."""
    import cv2

    try:
        cc, W = cv2.findTransformECCWithMask(
            tmpl_g.astype(np.float32), img_g.astype(np.float32), tmask, np.full(img_g.shape, 255, np.uint8),
            W0.astype(np.float32), cv2.MOTION_HOMOGRAPHY,
            (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, p.ecc_iterations, 1e-6), 3)
    except cv2.error:
        return None, 0.0
    return W.astype(float), float(cc)


@register("correspondence", "classical", params=ClassicalParams)
def classical(labels: Labels, image: np.ndarray, p: ClassicalParams,
              exclude: np.ndarray | None = None, further_view: bool = False) -> dict[str, GroupMatch]:
    """Grounding by SIFT + RANSAC homography where the region has enough matches, else by masked NCC over
    rotations and scales (at half resolution, at most ``grounding_max_width_px`` wide); then dense ECC alignment
    of each region. ECC is kept only if it stays within ``max_ecc_shift_px`` of the grounding (else the
    grounding stands, at its own confidence)."""
    import cv2

    if further_view:  # a further reference view shows its side upright: a narrower search of rotations
        p = replace(p, angle_range_deg=p.view_angle_range_deg)
    cv2.setRNGSeed(0)  # RANSAC inside OpenCV: reproducible
    ref, img_g = labels.image, _gray(image)
    ref_g = _gray(ref)
    sift = cv2.SIFT_create(contrastThreshold=SIFT_CONTRAST_THRESHOLD)
    pt, dt = image_features_memoised(img_g, exclude)  # once per image and process
    f = grounding_scale(image.shape[1], p)  # NCC grounding's scale of this frame
    out = {}
    for g in labels.groups:
        poly = labels.regions[g]
        full_mask = _region_mask(poly, ref.shape)
        pr, dr = reference_features_memoised(ref_g, full_mask, p)  # once per group and process
        H, n_inl = (None, 0) if dr is None or dt is None or len(pr) < 4 or len(pt) < 4 else \
            match_homography(pr, dr, pt, dt, p)
        x0, y0, x1, y1 = _crop(poly, ref.shape)
        tmpl_g = ref_g[y0:y1 + 1, x0:x1 + 1]
        tmask = full_mask[y0:y1 + 1, x0:x1 + 1]
        corners = np.array([[0, 0], [x1 - x0, 0], [x1 - x0, y1 - y0], [0, y1 - y0]], float)
        cands, how, elsewhere = [], "", []
        if H is not None and _plausible(H, poly, ref.shape, max_scale_ratio=p.max_scale_ratio):
            cands.append((min(1.0, n_inl / 20.0), H, f"sift({n_inl} inliers)"))
            how = f"sift({n_inl} inliers)"
        if not cands or n_inl < p.strong_sift_inliers:
            # the best placements of distinct rotations, each refined by ECC: that resolves near-symmetries
            down = lambda a: cv2.resize(a, None, fx=f, fy=f, interpolation=cv2.INTER_AREA)  # noqa: E731
            tm = np.ascontiguousarray(ref[y0:y1 + 1, x0:x1 + 1])
            lone = len(labels.groups[g]) == 1  # a lone point: its position is all there is
            found, away = template_search_places(
                down(tm), (down(tmask) > 127).astype(np.uint8) * 255, down(np.ascontiguousarray(image)), p,
                None if exclude is None else down(exclude), rotate=not lone, elsewhere=p.lone_elsewhere if lone else 0)
            S = np.diag([1.0 / f, 1.0 / f, 1.0])
            to_image = lambda Wt: S @ Wt @ np.linalg.inv(S) @ np.linalg.inv(_translate(x0, y0))  # noqa: E731
            grounded = [(sc, to_image(Wt), f"ncc({sc:.2f})") for sc, Wt in found[:p.candidates]]
            elsewhere = [(sc, to_image(Wt), f"ncc elsewhere({sc:.2f})") for sc, Wt in away]
            cands += grounded
            how += f"{'+' if how else ''}ncc({found[0][0] if found else 0.0:.2f})"
            centres: list[np.ndarray] = []
            radius = p.window_factor * float(np.max(np.linalg.norm(poly - poly.mean(0), axis=1))) + 10
            for _, Wg, _ in grounded:  # features again, only near where the object may be
                c = apply_homography(Wg, poly.mean(0)[None])[0]
                if any(np.linalg.norm(c - q) < radius for q in centres) or len(centres) >= p.windows:
                    continue
                centres.append(c)
                Hl, nl = local_sift_homography(pr, dr, img_g, c, radius, p, sift, exclude)
                if Hl is not None and _plausible(Hl, poly, ref.shape, max_scale_ratio=p.max_scale_ratio):
                    cands.append((min(1.0, nl / 20.0), Hl, f"local sift({nl})"))
                    how += f"+local sift({nl})"
        n_cands = len(cands)  # the placements elsewhere are scored as the others, and only reported
        cands = [(c, W @ _translate(x0, y0), t) for c, W, t in cands + elsewhere]  # crop px -> image px
        scored = []  # (score, W, the group's how, the placement's own)
        for conf0, W0, tag in cands:
            W, cc = _ecc(tmpl_g, tmask, img_g, W0, p)
            shift = np.inf if W is None else np.max(np.linalg.norm(apply_homography(W, corners)
                                                                  - apply_homography(W0, corners), axis=1))
            if W is not None and shift < p.max_ecc_shift_px * image.shape[1] / 512.0:
                cand = (cc, W, how + "+ecc", tag + "+ecc")
            else:
                cand = (conf0, W0, how, tag)
            scored.append(cand)
        if not n_cands:
            out[g] = GroupMatch(None, 0.0, how)
        else:
            k = max(range(n_cands), key=lambda i: scored[i][0])  # the first of equal scores, as before
            crop = np.linalg.inv(_translate(x0, y0))
            rest = sorted((c for i, c in enumerate(scored) if i != k), key=lambda c: -c[0])
            out[g] = GroupMatch(scored[k][1] @ crop, float(scored[k][0]), scored[k][2],
                                tuple((float(c), W @ crop, t) for c, W, _, t in rest))
    return out


def apply_homography(W: np.ndarray, uv: np.ndarray) -> np.ndarray:
    h = np.c_[uv, np.ones(len(uv))] @ W.T
    return h[:, :2] / h[:, 2:]
