"""``correspondence``: the expert labels carried onto each episode's first frame.

A registered correspondence backend (``stages.backends``; here the classical one, ``stages.matching``)
finds each labelled group in the frame. A group that further reference views label is matched from each,
and the view whose warped region correlates best with the frame is kept (``select_view``). Each point is
then refined by its reference patch, warped by the group's homography (``refine_points``; not in the
paper: a planar map misplaces points off its plane).

Stage outputs: uv0 (N, 2) first-frame pixels, confidence (N,), object_radius_px (N,) the apparent radius
of each point's object, region_uv0 (N, P, 2) the outline of each point's object in the first frame (its
labelled region carried by the group's homography; NaN-padded to the longest outline, all NaN where the
group was not found), ordered as ``attrs["point_names"]`` (for prompt-chosen objects, e.g. fruit, the named
object first as ``target/...``).
"""
from __future__ import annotations

import dataclasses
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import NamedTuple

import numpy as np

from geometry.camera import Camera, scale_pixels
from geometry.hands import INDEX_TIP, THUMB_TIP, hand_masks
from pipeline.stage import Output, stage

from . import backends
from .labels import Labels, ordered_names
from .matching import GroupMatch, _gray, _region_mask, apply_homography


@dataclass(frozen=True)
class CorrespondenceParams:
    labels: str = "labels.json"  # relative to the task's folder datasets/<task>/ (or absolute)
    backend: str = "classical"  # a registered correspondence backend (stages.backends)
    backend_params: dict = field(default_factory=dict)  # its own parameters (name -> value)
    hand_radius_m: float = 0.015
    min_confidence: float = 0.5  # a group below it fails the episode
    # per-point refinement (not in the paper): each label's reference patch, warped by its group's homography,
    # is searched for around where the homography put it. A planar map misplaces points off its plane (a
    # handle over a door) and points where it is wrong locally; the patch finds the point itself.
    refine_half_px: int = 5  # patch half-size at 512 px width; 0 = no refinement (the paper)
    refine_search_px: int = 6  # largest shift searched, at 512 px width
    refine_min_ncc: float = 0.7  # the patch must correlate at least this well where it is found
    refine_margin: float = 0.05  # and this much better than anywhere > 2 px away (no bar or edge slides)
    # not in the paper: a planar group (3 or more points) matched with confidence below ``stretch_below`` is
    # matched again on the frame stretched along an axis (0 = x, 1 = y) by each factor, and takes the stretched
    # match whose confidence is highest, where higher than the plain one (``map_labels_stretched``). A head or
    # a phone sees a face more obliquely than the reference view (the oven's front turned away), and stretching
    # undoes that foreshortening (ASIFT's simulated tilts, on the image's side). () = none (the paper); the
    # phone side uses OBLIQUE_STRETCHES
    stretches: tuple[tuple[int, float], ...] = ()
    stretch_below: float = 0.5
    # not in the paper: a first frame wider than this is matched downscaled to this width, and its pixels scaled
    # back (0, the default: every frame at its own resolution). On 10 bread demonstrations at 1408 px, 512 cut the
    # correspondence from 3.24 to 1.37 core-s a demonstration and lost precision (median 1.30 -> 2.40 px at 1408 px),
    # the loaf's grounding failing as often (2 and 3 of 9; docs/benchmarks.md 2026-12-24 (c))
    match_width_px: int = 0
    # not in the paper: the groups the hand's first grasp takes (the object picked up; a task sets them). Where the
    # matcher's placement of one does not contain the grasp point (thumb and index tips at the first grasp,
    # projected into the first frame) within grasp_margin_px (at 512 px width), its most confident other
    # placement that does is taken (none: the matcher's stands). Bread's slice (docs/benchmarks.md 2026-12-24 (c))
    grasped: tuple[str, ...] = ()
    grasp_margin_px: float = 3.0

    def __post_init__(self) -> None:  # the backend's resolved parameters, its defaults included, enter the key
        try:
            st = tuple((int(a), float(f)) for a, f in self.stretches)
        except (TypeError, ValueError):
            raise ValueError(f"correspondence.stretches must be (axis, factor) pairs, got {self.stretches!r}") from None
        if any(a not in (0, 1) or not f > 0 for a, f in st):
            raise ValueError(f"correspondence.stretches: axes are 0 (x) or 1 (y), factors > 0, got {self.stretches!r}")
        object.__setattr__(self, "stretches", st)
        object.__setattr__(self, "grasped", tuple(str(g) for g in self.grasped))
        resolved = backends.get("correspondence", self.backend).params(self.backend_params)
        object.__setattr__(self, "backend_params", dataclasses.asdict(resolved))

    def data_files(self, dataset_dir: Path) -> list[Path]:
        """The files this stage reads besides its inputs (their content enters the stage's key)."""
        path = labels_path(self, dataset_dir)
        try:
            d = json.loads(path.read_text())
            images = [d.get("image", "reference.png")] + [v["image"] for v in d.get("views", [])]
        except (OSError, ValueError, KeyError, TypeError):
            return [path]
        return [path] + [path.parent / im for im in images]


def _parabola_peak(left: float, centre: float, right: float) -> float:
    """Sub-pixel offset of a maximum from three samples around it (0 where they do not bend down)."""
    d = left - 2.0 * centre + right
    return 0.5 * (left - right) / d if d < 0 else 0.0


def refine_points(ref_g: np.ndarray, W: np.ndarray, img_g: np.ndarray, uv: np.ndarray, p: CorrespondenceParams,
                  exclude: np.ndarray | None = None) -> np.ndarray:
    """Shift (N, 2) px that moves each point ``uv`` (N, 2) of ``img_g`` to where the reference ``ref_g``
    around it, warped by the homography ``W`` (reference -> image), correlates best (normalised
    cross-correlation, parabolic sub-pixel peak). Zero where the patch is flat, leaves the image, touches
    ``exclude`` (the hand), correlates below ``refine_min_ncc`` or has a rival peak within ``refine_margin``."""
    import cv2

    shift = np.zeros((len(uv), 2))
    scale = img_g.shape[1] / 512.0
    half, search = int(round(p.refine_half_px * scale)), int(round(p.refine_search_px * scale))
    if half <= 0 or search <= 0:
        return shift
    H, Wd = img_g.shape
    img = img_g.astype(np.float32, copy=False)
    warped = cv2.warpPerspective(ref_g.astype(np.float32, copy=False), W, (Wd, H), flags=cv2.INTER_LINEAR,
                                 borderValue=-1.0)
    lo, hi = half + search, half + search + 1  # the searched area around a point
    for n, (x, y) in enumerate(np.round(uv).astype(int)):
        if not (lo <= x < Wd - hi and lo <= y < H - hi):
            continue
        tmpl = warped[y - half:y + half + 1, x - half:x + half + 1]
        on_hand = exclude is not None and exclude[y - lo:y + hi, x - lo:x + hi].any()
        if (tmpl < 0).any() or tmpl.std() < 3.0 or on_hand:
            continue
        r = cv2.matchTemplate(img[y - lo:y + hi, x - lo:x + hi], tmpl, cv2.TM_CCOEFF_NORMED)
        _, best, _, (bx, by) = cv2.minMaxLoc(r)
        rival = r.copy()
        rival[max(by - 2, 0):by + 3, max(bx - 2, 0):bx + 3] = -1.0
        if best < p.refine_min_ncc or rival.max() > best - p.refine_margin:
            continue
        dx = _parabola_peak(r[by, bx - 1], r[by, bx], r[by, bx + 1]) if 0 < bx < r.shape[1] - 1 else 0.0
        dy = _parabola_peak(r[by - 1, bx], r[by, bx], r[by + 1, bx]) if 0 < by < r.shape[0] - 1 else 0.0
        shift[n] = [bx + dx - search, by + dy - search]
    return shift


def region_ncc(view: Labels, group: str, W: np.ndarray, img_g: np.ndarray,
               exclude: np.ndarray | None = None) -> float:
    """Normalised cross-correlation (grey) between the reference region of ``group`` warped by ``W``
    (reference px -> image px) and the image ``img_g`` (H, W) under it, the hand (``exclude``) left out:
    how well this view explains the object's appearance. -1 where under 50 pixels remain."""
    import cv2

    H, Wd = img_g.shape
    mask = cv2.warpPerspective(_region_mask(view.regions[group], view.image.shape), W, (Wd, H),
                               flags=cv2.INTER_NEAREST) > 127
    if exclude is not None:
        mask &= exclude == 0
    if mask.sum() < 50:
        return -1.0
    r = cv2.warpPerspective(_gray(view.image), W, (Wd, H), flags=cv2.INTER_LINEAR).astype(float)[mask]
    t = img_g.astype(float)[mask]
    r, t = r - r.mean(), t - t.mean()
    return float((r * t).sum() / np.sqrt((r * r).sum() * (t * t).sum() + 1e-9))


def select_view(candidates: list[tuple[int, Labels, GroupMatch]], group: str, img_g: np.ndarray,
                exclude: np.ndarray | None = None) -> tuple[int, Labels, GroupMatch]:
    """Of a group's matches from several reference views ``(view index, view, match)``, the one whose
    warped region correlates best with the image (``region_ncc``); a lone candidate as it is."""
    if len(candidates) == 1:
        return candidates[0]
    scores = [region_ncc(v, group, m.W, img_g, exclude) for _, v, m in candidates]
    return candidates[int(np.argmax(scores))]


class MappedLabels(NamedTuple):
    """The labels found in one image, in ``labels.point_names`` order."""

    uv: np.ndarray  # (N, 2) pixels, NaN where the group was not found
    confidence: np.ndarray  # (N,)
    diag: dict  # per group: how it was found, its confidence
    radius_px: np.ndarray  # (N,) the apparent radius of each point's object region
    region_uv: np.ndarray  # (N, P, 2) each point's object region (outline) in the image, NaN-padded
    # where asked for: per group, its other placements (``Hypothesis``), best first
    alternatives: dict[str, list["Hypothesis"]] | None = None


class Hypothesis(NamedTuple):
    """One placement of a group's labels in an image."""

    uv: np.ndarray  # (n, 2) the group's points, in ``labels.groups[g]`` order, pixels
    confidence: float
    outline: np.ndarray  # (P, 2) the group's region in the image
    how: str


def outline_radius(outline: np.ndarray) -> float:
    """The apparent radius (px) of a region with ``outline`` (P, 2) px: that of the disc of its area (trackers
    size their windows by it)."""
    import cv2

    return float(np.sqrt(abs(cv2.contourArea(outline.astype(np.float32))) / np.pi))


def put_outline(region: np.ndarray, idx: list[int], outline: np.ndarray) -> np.ndarray:
    """``region`` (N, P, 2), NaN-padded outlines, with rows ``idx`` set to ``outline`` (Q, 2), or one per row
    (len(idx), Q, 2); widened (NaN) where Q > P."""
    q = outline.shape[-2]
    if q > region.shape[1]:
        region = np.concatenate([region, np.full((len(region), q - region.shape[1], 2), np.nan)], 1)
    region[idx] = np.nan
    region[idx, :q] = outline
    return region


def _place(view: Labels, group: str, W: np.ndarray, ref_g: np.ndarray, img_g: np.ndarray, p,
           exclude: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
    """The points (n, 2) of ``group`` carried by ``W`` and refined (``refine_points``), and its outline (P, 2)."""
    pts = view.groups[group]
    uv = apply_homography(W, np.array([view.points[n] for n in pts]))
    uv += refine_points(ref_g, W, img_g, uv, p, exclude)
    return uv, apply_homography(W, view.regions[group])


def map_labels(labels: Labels, image: np.ndarray, p: CorrespondenceParams,
               exclude: np.ndarray | None = None, alternatives: bool = False) -> MappedLabels:
    """Every label in ``image`` -> uv (N, 2) and confidence (N,) in ``labels.point_names`` order,
    per-group diagnostics, the apparent radius (N,) of each point's region in pixels and that region's
    outline. A group that further reference views label is matched from each, and the best view's match is
    kept. With ``alternatives``, each group's other placements (every view's, the backend's
    ``GroupMatch.alternatives``) come back too, refined as the kept one is, best first."""
    backend = backends.get("correspondence", p.backend)
    bp = backend.params(p.backend_params)

    views = labels.all_views()
    matched: dict[str, list[tuple[int, Labels, GroupMatch]]] = {g: [] for g in labels.groups}
    failed: dict[str, tuple[int, Labels, GroupMatch]] = {}  # the first failure: its diagnostics are reported
    for k, view in enumerate(views):
        for g, m in backend.fn(view, image, bp, exclude, further_view=k > 0).items():
            if m.W is not None:
                matched[g].append((k, view, m))
            else:
                failed.setdefault(g, (k, view, m))
    img_u8 = _gray(image)
    img_g = img_u8.astype(np.float32)  # once, for every group
    ref_gs: dict[int, np.ndarray] = {}
    uv = np.full((len(labels.point_names), 2), np.nan)
    conf = np.zeros(len(labels.point_names))
    radius = np.full(len(labels.point_names), np.nan)
    regions: dict[int, np.ndarray] = {}
    diag = {}
    alts: dict[str, list[Hypothesis]] = {}

    def ref_g_of(k: int, view: Labels) -> np.ndarray:
        if k not in ref_gs:
            ref_gs[k] = _gray(view.image).astype(np.float32)
        return ref_gs[k]

    for g, pts in labels.groups.items():
        k, view, m = select_view(matched[g], g, img_u8, exclude) if matched[g] else failed[g]
        diag[g] = {"how": m.how if len(views) == 1 else f"view {k}: {m.how}", "confidence": m.confidence}
        if alternatives:
            others = [(c, W, h, kk, v) for kk, v, mm in matched[g] for c, W, h in
                      ([] if kk == k else [(mm.confidence, mm.W, mm.how)]) + list(mm.alternatives)]
            alts[g] = []
            for c, W, h, kk, v in sorted(others, key=lambda o: -o[0]):
                uv_g, outline_g = _place(v, g, W, ref_g_of(kk, v), img_g, p, exclude)
                alts[g].append(Hypothesis(uv_g, c, outline_g, h if len(views) == 1 else f"view {kk}: {h}"))
        if m.W is None:
            continue
        idx = [labels.point_names.index(n) for n in pts]
        uv[idx], outline = _place(view, g, m.W, ref_g_of(k, view), img_g, p, exclude)
        conf[idx] = m.confidence
        radius[idx] = outline_radius(outline)
        regions.update({i: outline for i in idx})
    P = max((len(r) for r in regions.values()), default=1)
    region_uv = np.full((len(labels.point_names), P, 2), np.nan)
    for i, r in regions.items():
        region_uv[i, :len(r)] = r
    return MappedLabels(uv, conf, diag, radius, region_uv, alts if alternatives else None)


# the stretches the phone side retries with, and the ones a task may set for its stores (stretch_below 0.5)
OBLIQUE_STRETCHES: tuple[tuple[int, float], ...] = ((0, 1.6), (0, 2.5), (1, 1.6), (1, 2.5))


def map_labels_stretched(labels: Labels, image: np.ndarray, p: CorrespondenceParams, exclude: np.ndarray | None = None,
                         stretches: tuple[tuple[int, float], ...] | None = None, alternatives: bool = False) -> MappedLabels:
    """``map_labels`` on ``image`` (H, W, 3), then, for each group of 3 or more points matched with confidence
    below ``p.stretch_below``, again on ``image`` (and ``exclude`` (H, W)) stretched by each ``(axis, factor)``
    of ``stretches`` (default ``p.stretches``): a group takes the stretched match whose confidence is highest,
    where higher than the plain one. A ``MappedLabels`` in ``image`` pixels; ``how`` in its diagnostics names
    the stretch. With ``alternatives``, a retried group's alternatives also hold its stretched placements
    (mapped back to ``image``), all best first."""
    import cv2

    stretches = p.stretches if stretches is None else stretches
    m = map_labels(labels, image, p, exclude, alternatives)
    uv, conf, diag, radius, region = m[:5]
    # planar groups only (3 or more points, a homography): a lone point (a fruit's top) has no face to unfold,
    # and on the phone's dev scenes its stretched matches scored higher in the wrong places (fruit: 2 of 15 worse)
    weak = [g for g, d in diag.items() if d["confidence"] < p.stretch_below and len(labels.groups[g]) >= 3]
    if not weak or not stretches:
        return m
    uv, conf, diag, radius, region = uv.copy(), conf.copy(), dict(diag), radius.copy(), region.copy()
    alts = None if m.alternatives is None else {g: list(a) for g, a in m.alternatives.items()}
    pool: dict[str, list[Hypothesis]] = {g: [] for g in weak}  # a retried group's placements, its plain one first
    kept: dict[str, int | None] = {}  # the index in pool of the placement the group keeps

    def add(g: str, uv_g: np.ndarray, c: float, outline: np.ndarray, how: str) -> int | None:
        if not np.isfinite(uv_g).all():
            return None
        pool[g].append(Hypothesis(uv_g, c, outline[np.isfinite(outline).all(1)], how))
        return len(pool[g]) - 1

    if alts is not None:
        for g in weak:
            idx = [labels.point_names.index(n) for n in labels.groups[g]]
            kept[g] = add(g, uv[idx].copy(), float(conf[idx[0]]), region[idx[0]], diag[g]["how"])
    H, W = image.shape[:2]
    for axis, f in stretches:
        size = (int(round(W * f)), H) if axis == 0 else (W, int(round(H * f)))
        ex = None if exclude is None else cv2.resize(exclude.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
        mt = map_labels(labels, cv2.resize(image, size, interpolation=cv2.INTER_LINEAR), p, ex, alternatives)
        uv_t, conf_t, diag_t, radius_t, region_t = mt[:5]
        back = (W if axis == 0 else H) / size[axis]

        def unstretch(a: np.ndarray) -> np.ndarray:  # stretched px -> ``image`` px along the axis
            a = a.copy()
            a[..., axis] = (a[..., axis] + 0.5) * back - 0.5
            return a

        uv_t, region_t = unstretch(uv_t), unstretch(region_t)
        tag = f" (stretched {'xy'[axis]} x{f})"
        stretched_at = {}
        if alts is not None:  # the stretched run's placements too, mapped back to ``image``
            for g in weak:
                idx = [labels.point_names.index(n) for n in labels.groups[g]]
                stretched_at[g] = add(g, uv_t[idx], float(conf_t[idx[0]]), region_t[idx[0]], diag_t[g]["how"] + tag)
                for h in mt.alternatives[g]:
                    add(g, unstretch(h.uv), h.confidence, unstretch(h.outline), h.how + tag)
        for g in weak:
            if diag_t[g]["confidence"] > diag[g]["confidence"]:
                idx = [labels.point_names.index(n) for n in labels.groups[g]]
                uv[idx], conf[idx] = uv_t[idx], conf_t[idx]
                radius[idx] = radius_t[idx] * np.sqrt(back)  # an area's radius scales with the root of one axis
                region = put_outline(region, idx, region_t[idx])  # outlines NaN-padded to the longest
                diag[g] = {"how": diag_t[g]["how"] + tag, "confidence": diag_t[g]["confidence"]}
                kept[g] = stretched_at.get(g)
    if alts is not None:  # a retried group's alternatives: every placement but the one kept
        for g, placed in pool.items():
            alts[g] = sorted([h for i, h in enumerate(placed) if i != kept[g]] + alts[g], key=lambda h: -h.confidence)
    return MappedLabels(uv, conf, diag, radius, region, alts)


def take_grasped(labels: Labels, m: MappedLabels, groups: tuple[str, ...], grasp_uv: np.ndarray,
                 margin_px: float) -> MappedLabels:
    """``m`` with each group of ``groups`` whose placement's outline does not contain ``grasp_uv`` (2,) px within
    ``margin_px`` placed by its most confident alternative that does (``m.alternatives``; none: as it is)."""
    import cv2

    if m.alternatives is None or not np.isfinite(grasp_uv).all():
        return m
    point = (float(grasp_uv[0]), float(grasp_uv[1]))

    def outside(outline: np.ndarray) -> float:  # px outside the outline (< 0: inside); inf: no outline
        o = outline[np.isfinite(outline).all(-1)].astype(np.float32)
        return np.inf if len(o) < 3 else -cv2.pointPolygonTest(o, point, True)

    uv, conf, diag, radius, region = m.uv.copy(), m.confidence.copy(), dict(m.diag), m.radius_px.copy(), m.region_uv.copy()
    for g in groups:
        if g not in labels.groups:
            raise ValueError(f"correspondence.grasped names {g!r}, not a label group ({sorted(labels.groups)})")
        idx = [labels.point_names.index(n) for n in labels.groups[g]]
        if outside(region[idx[0]]) <= margin_px:
            continue
        h = next((h for h in m.alternatives.get(g, []) if outside(h.outline) <= margin_px), None)
        if h is None:
            continue
        uv[idx], conf[idx] = h.uv, h.confidence
        region, radius[idx] = put_outline(region, idx, h.outline), outline_radius(h.outline)
        diag[g] = {"how": h.how + " (holds the first grasp)", "confidence": h.confidence}
    return MappedLabels(uv, conf, diag, radius, region, m.alternatives)


def map_labels_at_width(labels: Labels, image: np.ndarray, p: CorrespondenceParams, exclude: np.ndarray | None,
                        grasp_uv: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, dict, np.ndarray, np.ndarray]:
    """``map_labels_stretched`` on ``image`` (H, W, 3) downscaled to ``p.match_width_px`` where it is wider (the
    labels rescaled to the frame that is matched, ``exclude`` (H, W) with it); with ``p.grasped`` and the first
    grasp's pixel ``grasp_uv`` (2,), the grasped groups placed where they hold it (``take_grasped``). Returns uv
    (N, 2), confidence (N,), diagnostics, object radius (N,) px and outlines (N, P, 2), all in ``image`` pixels."""
    import cv2

    H, W = image.shape[:2]
    s = 1.0
    if p.match_width_px and W > p.match_width_px:
        s = p.match_width_px / W
        size = (p.match_width_px, int(round(H * s)))
        image = cv2.resize(image, size, interpolation=cv2.INTER_AREA)
        if exclude is not None:
            exclude = cv2.resize(exclude.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST)
    if image.shape != labels.image.shape:
        labels = labels.rescaled(image.shape[1], image.shape[0])
    grasping = bool(p.grasped) and grasp_uv is not None
    m = map_labels_stretched(labels, image, p, exclude, alternatives=grasping)
    if grasping:
        m = take_grasped(labels, m, p.grasped, scale_pixels(grasp_uv, s), p.grasp_margin_px * image.shape[1] / 512.0)
    uv, conf, diag, radius, region_uv = m[:5]
    if s != 1.0:  # matched px -> ``image`` px (pixel centres at integers)
        back = np.array([W / image.shape[1], H / image.shape[0]])
        uv, region_uv = scale_pixels(uv, back), scale_pixels(region_uv, back)
        radius = radius * np.sqrt(back.prod())
    return uv, conf, diag, radius, region_uv


def labels_path(p: CorrespondenceParams, dataset_dir: str | Path) -> Path:
    return Path(dataset_dir) / p.labels  # an absolute p.labels stays as it is


@stage("correspondence", upstream=("ingest", "hand_fusion", "actions"), params=CorrespondenceParams)
def correspondence(inputs, params: CorrespondenceParams) -> Output:
    ing = inputs["ingest"]
    path = labels_path(params, inputs.context["dataset_dir"])
    labels = Labels.load(path)
    image = ing["first_rgb"]
    hf = inputs["hand_fusion"]
    camera = Camera.from_dict(ing.attrs["camera"])
    exclude = hand_masks(hf["kp_cam0"][:1], hf["valid"][:1], np.eye(4)[None], camera, params.hand_radius_m, 4.0)[0]
    grasp_uv = None
    first = inputs["actions"].attrs.get("first_grasp")
    if params.grasped and first is not None and bool(hf["valid"][first]):
        tips = hf["kp_cam0"][first][[THUMB_TIP, INDEX_TIP]]  # the hand where it closes, first camera frame
        grasp_uv = camera.project(tips.mean(0)[None])[0][0]
    uv, conf, diag, radius, region_uv = map_labels_at_width(labels, image, params, exclude, grasp_uv)
    src, dst = ordered_names(labels, ing.attrs.get("prompt"))
    idx = [labels.point_names.index(n) for n in src]
    weak = [g for g, d in diag.items() if d["confidence"] < params.min_confidence]
    return Output(arrays={"uv0": uv[idx], "confidence": conf[idx], "object_radius_px": radius[idx],
                          "region_uv0": region_uv[idx]},
                  attrs={"point_names": dst, "label_names": src, "groups": diag, "labels": path.name},
                  drop=(f"correspondence not found for {weak} (confidence < {params.min_confidence})" if weak else None))
