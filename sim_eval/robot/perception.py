"""What the robot sees: the phone's RGB-D frame, its ArUco calibration, and the object points in the phone
(egocentric) frame, found by the same correspondence component as the stages and unprojected with depth.

``points_cam`` are in the phone's camera frame (OpenCV axes); the policy's inputs and outputs live there,
as the training data live in the first Aria camera frame.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

import numpy as np

from geometry import se3
from geometry.camera import Camera, scale_pixels
from stages.correspondence import OBLIQUE_STRETCHES

from .silhouette import (SilhouetteParams, chromaticity_of, colour_blobs, heights, looks_like, outline_area, segment,
                         silhouette_top)


def render_phone(scene, width: int | None = None, height: int | None = None, depth: bool = True
                 ) -> tuple[np.ndarray, np.ndarray | None]:
    """RGB (H, W, 3) uint8 and z-depth (H, W) metres of the phone camera now, as rendered (exact); the
    phone's measurement of them is ``phone.sensor_images``."""
    import mujoco

    p = scene.cfg.phone
    w, h = width or p.width, height or p.height
    with mujoco.Renderer(scene.model, h, w) as r:
        r.update_scene(scene.data, camera="phone")
        rgb = r.render().copy()
        d = None
        if depth:
            r.enable_depth_rendering()
            r.update_scene(scene.data, camera="phone")
            d = r.render().astype(np.float64)
    return rgb, d


@dataclass
class PhonePoints:
    points_cam: np.ndarray  # (N, 3) phone frame
    names: list[str]  # output names (fruit: target/*, other0/*, ...)
    uv: np.ndarray  # (N, 2) pixels on the phone frame
    confidence: np.ndarray  # (N,)
    groups: dict  # per group diagnostics of the matcher


DEPTH_FRONT_GAP_M = 0.02  # readings this near the nearest are one surface (depth_at, region_depth)


def depth_at(depth: np.ndarray, uv: np.ndarray, win: int = 3, front_quantile: float = 10.0,
             front_gap_m: float = DEPTH_FRONT_GAP_M) -> np.ndarray:
    """The depth (N,) of the nearest surface around each pixel: in a (2 win + 1)^2 window, the median of the
    valid readings within ``front_gap_m`` of their ``front_quantile`` percentile. A point on an object's edge
    takes the object, not the table behind it (the window's near cluster), and the median leaves the LiDAR's
    noise unbiased (a plain window minimum reads about one noise sigma too near). NaN where the window holds no
    reading. Chosen on the dev split's phone frames (depth at the true pixels, 45 scenes, median |error|):
    bread 5.9 -> 4.4 mm, oven 7.5 -> 4.2 mm, fruit 14.7 -> 5.8 mm against the 3x3 minimum."""
    H, W = depth.shape
    out = np.full(len(uv), np.nan)
    for k, (u, v) in enumerate(np.asarray(uv)):
        if not np.all(np.isfinite([u, v])):
            continue
        x, y = int(round(u)), int(round(v))
        patch = depth[max(0, y - win):min(H, y + win + 1), max(0, x - win):min(W, x + win + 1)].ravel()
        out[k] = front_surface(patch, front_quantile, front_gap_m)
    return out


def front_surface(z: np.ndarray, front_quantile: float = 10.0, front_gap_m: float = DEPTH_FRONT_GAP_M) -> float:
    """The nearest surface among depth readings ``z`` (any shape, metres, NaN ignored): the median of those
    within ``front_gap_m`` of their ``front_quantile`` percentile; NaN where none is valid."""
    z = z[np.isfinite(z)]
    if not z.size:
        return float("nan")
    return float(np.median(z[z <= np.percentile(z, front_quantile) + front_gap_m]))


def region_depth(depth: np.ndarray, outline: np.ndarray, front_quantile: float = 10.0,
                 front_gap_m: float = DEPTH_FRONT_GAP_M) -> float:
    """The depth of the nearest surface inside an object's outline (P, 2) px (NaN rows ignored; ``front_surface``
    of its readings); NaN where it holds none.
    For an object a few LiDAR pixels wide every reading on it lies on a depth edge (flying pixels, holes), and a
    point on its silhouette (a fruit's top seen from above) reads the table behind it in any small window."""
    import cv2

    poly = np.asarray(outline, float)
    poly = poly[np.isfinite(poly).all(1)]
    if len(poly) < 3:
        return float("nan")
    mask = np.zeros(depth.shape, np.uint8)
    cv2.fillPoly(mask, [np.round(poly).astype(np.int32)], 1)
    return front_surface(depth[mask > 0], front_quantile, front_gap_m)


def point_depths(depth: np.ndarray, uv: np.ndarray, lone: np.ndarray, region_uv: np.ndarray) -> np.ndarray:
    """The depth (N,) of each point ``uv`` (N, 2) px of a depth map (H, W) metres. A point that labels its
    object alone (``lone`` (N,) bool: a fruit's top) stands for the object, and such objects are small: at the
    LiDAR's resolution every reading on one is an edge reading, and a point on its silhouette (a fruit's top
    seen from above) reads the surface behind it. Such a point keeps its own reading (``depth_at``) where that
    lies on its object's near surface (within the front gap of its outline's, ``region_depth`` of
    ``region_uv`` (N, P, 2)), else takes the outline's. A point among several of its object (the bowl's rim)
    reads where it is: its outline's nearest surface may be another part of it."""
    z = depth_at(depth, uv)
    for k in np.flatnonzero(lone):
        z_obj = region_depth(depth, region_uv[k])
        if np.isfinite(z_obj) and not abs(z[k] - z_obj) <= DEPTH_FRONT_GAP_M:
            z[k] = z_obj
    return z


@dataclass(frozen=True)
class PlacementParams:
    """Which of a group's placements the phone keeps (``choose_placements``). The matcher scores every
    placement by the image alone; the phone also has depth, the table plane and each object's mean shape
    learnt from the store. A placement's agreement is the fraction of its points, read with depth, that lie
    within ``inlier_m`` of one rigid placement of the object's mean shape (``stages.shapes``), none of them more
    than ``below_table_m`` under the table top (``shape_agreement``). The kept placement stands where it agrees
    at ``min_agree`` or more; otherwise the alternative of highest confidence (at least ``min_confidence``) that
    agrees at ``replace_agree`` or more replaces it, and where none does, the kept one stands."""

    enabled: bool = True
    # chosen on bread's 100 dev scenes (docs/benchmarks.md 2026-12-24 (a)): at stages.shapes' own 2 cm a 10 cm
    # slice matched 30-100 cm off still agrees at 4 of 6 points; at 1 cm the phone's depth noise (~1 cm at 1 m)
    # leaves 4 of 6 or more of 164 of the 173 right placements, and 0 of 7 of the 10 placed 20 cm or more off
    inlier_m: float = 0.01
    min_agree: float = 0.6
    replace_agree: float = 0.8
    below_table_m: float = 0.02
    min_confidence: float = 0.4


def shape_agreement(points_cam: np.ndarray, shape, T_base_cam: np.ndarray, p: PlacementParams) -> float:
    """The fraction (0-1) of ``points_cam`` (n, 3; NaN: no depth), one object's points in its mean ``shape``'s
    order (``stages.shapes.ObjectShape``), that one rigid placement of the shape explains within
    ``p.inlier_m``, counting none if an agreeing point lies more than ``p.below_table_m`` under the table."""
    from stages.shapes import ShapeParams, _fit

    placed = np.isfinite(points_cam).all(1)
    fit = _fit(shape.points, np.nan_to_num(points_cam), placed, ShapeParams(inlier_m=p.inlier_m))
    if fit is None:
        return 0.0
    R, t = fit
    agree = placed & (np.linalg.norm(shape.points @ R.T + t - np.nan_to_num(points_cam), axis=1) <= p.inlier_m)
    h = se3.apply(T_base_cam, np.nan_to_num(points_cam)[None])[0][:, 2]
    if (h[agree] < -p.below_table_m).any():
        return 0.0
    return float(agree.mean())


def choose_placements(groups: dict[str, list[tuple[np.ndarray, float, str]]], shapes: dict, T_base_cam: np.ndarray,
                      p: PlacementParams) -> tuple[dict[str, int], dict[str, str], dict[str, float]]:
    """Per group, the index of the placement to keep among ``groups[g]`` = [(points_cam (n, 3), confidence,
    how), ...], the matcher's kept one first, then its alternatives best first; ``shapes`` maps a group to its
    object's mean shape (groups without one keep their first). Also a note per group that changed, and the
    kept placement's agreement per group that has a shape."""
    chosen, notes, agreement = {}, {}, {}
    for g, placements in groups.items():
        chosen[g] = 0
        if g not in shapes:
            continue
        agree0 = agreement[g] = shape_agreement(placements[0][0], shapes[g], T_base_cam, p)
        if agree0 >= p.min_agree:
            continue
        for k, (P, c, how) in enumerate(placements[1:], 1):
            if c < p.min_confidence:
                break
            a = shape_agreement(P, shapes[g], T_base_cam, p)
            if a >= p.replace_agree:
                chosen[g], agreement[g] = k, a
                notes[g] = (f"kept placement {k} ({how}, confidence {c:.2f}, shape {a:.0%}) over the matcher's "
                            f"({placements[0][2]}, {placements[0][1]:.2f}, shape {agree0:.0%})")
                break
    return chosen, notes, agreement


@dataclass(frozen=True)
class LoneParams:
    """Where the objects that one point labels each (the fruits' tops) are placed (``place_lone``). The matcher
    scores such a point's placements by the image alone (``stages.matching.ClassicalParams.lone_elsewhere``
    reports the best ones elsewhere); the phone also knows the other objects' places and the table plane. Two
    objects are not in one place: the most confident of the lone points keeps its place first, and a point within
    ``separation_px`` of a point already placed takes its most confident placement elsewhere. A task whose lone
    objects stand a known height above the table (``min_height_m``-``max_height_m``, the point's depth reading
    against the calibrated table plane) skips the placements outside it. Where no placement qualifies, the
    matcher's stands."""

    enabled: bool = True
    separation_px: float = 8.0  # at the phone's resolution; a fruit's apparent radius there is 8-15 px
    min_height_m: float = float("-inf")
    max_height_m: float = float("inf")
    # the kept top then placed by its object's silhouette over the table plane (``silhouette.silhouette_top``)
    silhouette: SilhouetteParams = field(default_factory=SilhouetteParams)


def place_lone(placements: dict[str, list[tuple[np.ndarray, np.ndarray, float, str]]], T_base_cam: np.ndarray,
               p: LoneParams, plausible: dict[str, list[bool]] | None = None) -> tuple[dict[str, int], dict[str, str]]:
    """Per lone group, the index of the placement to keep among ``placements[g]`` = [(uv (2,) px, point_cam
    (3,) phone frame (NaN: no depth), confidence, how), ...], the matcher's kept one first, then its
    alternatives best first: the groups in order of their kept confidence, each taking its first placement
    that has depth, lies within ``p``'s heights over the table (z = 0 in the base frame) and lies at least
    ``p.separation_px`` from every placement already taken (none: its first). Given ``plausible`` (per group,
    per placement: False where its silhouette is not the object's, ``silhouette.looks_like``), the first such
    placement that is also plausible is taken before any other. Also a note per group that changed."""
    chosen, notes, taken = {}, {}, []

    def admissible(g: str, k: int, checked: bool) -> float | None:  # the placement's height, or None
        uv, P = placements[g][k][:2]
        if not (np.isfinite(uv).all() and np.isfinite(P).all()):
            return None
        if checked and not plausible.get(g, [True] * (k + 1))[k]:
            return None
        h = float(se3.apply(T_base_cam, P[None, None])[0][0, 2])
        ok = p.min_height_m <= h <= p.max_height_m and all(np.linalg.norm(uv - q) >= p.separation_px for q in taken)
        return h if ok else None

    for g in sorted(placements, key=lambda g: -placements[g][0][2]):
        chosen[g] = 0
        passes = (True, False) if plausible is not None else (False,)
        found = next(((k, h) for checked in passes for k in range(len(placements[g]))
                      if (h := admissible(g, k, checked)) is not None), None)
        if found is not None and found[0]:
            k, h = found
            chosen[g] = k
            _, _, c, how = placements[g][k]
            uv0, P0, c0, how0 = placements[g][0]
            h0 = (f"{100 * float(se3.apply(T_base_cam, P0[None, None])[0][0, 2]):.1f} cm"
                  if np.isfinite(P0).all() else "no depth")
            notes[g] = (f"kept placement {k} ({how}, confidence {c:.2f}, {100 * h:.1f} cm over the table) "
                        f"over the matcher's ({how0}, {c0:.2f}, {h0})")
        if np.isfinite(placements[g][chosen[g]][0]).all():  # a group not found takes no place
            taken.append(placements[g][chosen[g]][0])
    return chosen, notes


def correspondence_points(rgb: np.ndarray, depth: np.ndarray, camera: Camera, labels_file: Path,
                          prompt: str | None, params=None, stretches=OBLIQUE_STRETCHES, lone_region_depth: bool = True,
                          T_base_cam: np.ndarray | None = None, store_path: Path | None = None,
                          placement: PlacementParams | None = None, lone_params: LoneParams | None = None) -> PhonePoints:
    """The task's expert labels carried onto the phone frame by the stages' correspondence backend, then
    unprojected with the phone's depth. The phone image is first scaled so that objects appear about as
    large as in the reference frame (ratio of focal lengths); a weakly matched group is matched again on the
    frame stretched (``stages.correspondence.map_labels_stretched``); uv come back at the phone's resolution. With ``lone_region_depth``
    a point that labels its object alone is read with its object's matched outline (``point_depths``; chosen on
    the fruit's 100 dev scenes, docs/benchmarks.md 2026-12-22 (a)), any other where it is (``depth_at``). Given
    ``T_base_cam`` and a dataset store whose mean shapes it learns (``store_path``), a group whose kept
    placement does not fit its object's shape takes a plausible alternative (``choose_placements``). Given
    ``T_base_cam``, the objects that one point labels each are placed apart, at their heights (``place_lone``)."""
    import cv2

    from stages.correspondence import CorrespondenceParams, map_labels_stretched
    from stages.labels import Labels, ordered_names

    p = params or CorrespondenceParams()
    import json

    labels = Labels.load(Path(labels_file))
    cam_d = json.loads(Path(labels_file).read_text()).get("camera")
    ref_f = Camera.from_dict(cam_d).params[0] if cam_d else None
    s = float(np.clip(ref_f / camera.params[0], 0.25, 1.0)) if ref_f else 1.0
    small = cv2.resize(rgb, (int(round(rgb.shape[1] * s)), int(round(rgb.shape[0] * s))), interpolation=cv2.INTER_AREA)
    placement = placement or PlacementParams()
    choose = placement.enabled and T_base_cam is not None and store_path is not None and Path(store_path).exists()
    lone_params = lone_params or LoneParams()
    lone_groups = [g for g, names in labels.groups.items() if len(names) == 1]
    apart = lone_params.enabled and T_base_cam is not None and len(lone_groups) > 0
    m = map_labels_stretched(labels, small, p, None, stretches, alternatives=choose or apart)
    back = lambda a: scale_pixels(a, 1.0 / s)  # noqa: E731  small px -> phone px
    uv, region = back(m.uv), back(m.region_uv)
    src, dst = ordered_names(labels, prompt)
    idx = [labels.point_names.index(n) for n in src]
    uv, conf, region = uv[idx], m.confidence[idx], region[idx]
    group_size = {n: len(pts) for pts in labels.groups.values() for n in pts}
    lone = np.array([lone_region_depth and group_size[n] == 1 for n in src], bool)

    def unproject(uv_: np.ndarray, lone_: np.ndarray, region_: np.ndarray) -> np.ndarray:
        z = point_depths(depth, uv_, lone_, region_)
        rays = camera.unproject(np.nan_to_num(uv_))
        return rays / rays[:, 2:3] * z[:, None]

    pts = unproject(uv, lone, region)
    diag = dict(m.diag)
    if choose:
        from stages.shapes import ObjectShape

        shapes_by_obj = store_shapes(str(store_path), tuple(dst))
        row = {n: k for k, n in enumerate(src)}  # label name -> row in src / dst order
        groups, shapes, uvs = {}, {}, {}
        for g, names in labels.groups.items():
            rows = [row[n] for n in names if n in row]
            # the shape of the object the group's points belong to (the oven's front is part of the oven)
            sh = next((sh for sh in shapes_by_obj.values() if set(rows) <= set(sh.indices.tolist())), None)
            if sh is None or len(rows) != len(names) or len(rows) < 3:
                continue
            at = [int(np.flatnonzero(sh.indices == r)[0]) for r in rows]  # the group's points, in its own order
            shapes[g] = ObjectShape(np.array(rows), sh.points[at], sh.spread_m[at], sh.demonstrations)
            alts = m.alternatives.get(g, [])
            uvs[g] = [uv[rows]] + [back(h.uv) for h in alts]
            groups[g] = [(pts[rows], float(conf[rows[0]]), m.diag[g]["how"])] + [
                (unproject(u, lone[rows], np.repeat(back(h.outline)[None], len(rows), 0)), h.confidence, h.how)
                for u, h in zip(uvs[g][1:], alts)]
        chosen, notes, agreement = choose_placements(groups, shapes, T_base_cam, placement)
        for g, k in chosen.items():
            if g in agreement:
                diag[g] = {**diag[g], "shape_agreement": agreement[g]}
            if k > 0:
                P, c, how = groups[g][k]
                rows = shapes[g].indices
                pts[rows], uv[rows], conf[rows] = P, uvs[g][k], c
                diag[g] = {"how": how, "confidence": c, "placement": notes[g], "shape_agreement": agreement[g]}
    if apart:
        row = {n: k for k, n in enumerate(src)}
        rows = {g: row[labels.groups[g][0]] for g in lone_groups if labels.groups[g][0] in row}
        placements = {}
        for g, r in rows.items():
            alts = m.alternatives.get(g, [])
            u_alt = [back(h.uv[0]) for h in alts]
            placements[g] = [(uv[r], pts[r], float(conf[r]), m.diag[g]["how"])] + [
                (u, unproject(u[None], lone[[r]], back(h.outline)[None])[0], h.confidence, h.how)
                for u, h in zip(u_alt, alts)]
        sil = lone_params.silhouette
        height_m, looks = None, {}
        if sil.enabled:
            height_m = heights(depth, camera, T_base_cam)
            outlines = {g: [region[r]] + [back(h.outline) for h in m.alternatives.get(g, [])] for g, r in rows.items()}
            segs = {g: {} for g in rows}  # (g, k) -> the outline's segmentation, each computed once

            def seg_of(g: str, k: int):
                if k not in segs[g]:
                    segs[g][k] = segment(rgb, outlines[g][k], sil, height_m)
                return segs[g][k]

            if sil.check:  # (ok, why not) per placement
                chroma = reference_chromaticity(str(labels_file), 2)
                looks = {g: [looks_like(rgb, seg_of(g, k), o, height_m, chroma[labels.groups[g][0]], sil)
                             for k, o in enumerate(outlines[g])] for g in rows}
                for g, r in rows.items():  # none passes: the regions standing on the table in its colour
                    if not sil.blobs or any(ok for ok, _ in looks[g]):
                        continue
                    ref = chroma[labels.groups[g][0]]
                    area = float(np.median([outline_area(o) for o in outlines[g]]))
                    for o in colour_blobs(rgb, height_m, ref, area, sil):
                        c = o.mean(0)
                        placements[g].append((c, unproject(c[None], lone[[r]], o[None])[0], 0.0, "colour blob"))
                        outlines[g].append(o)
                        looks[g].append(looks_like(rgb, seg_of(g, len(outlines[g]) - 1), o, height_m, ref, sil))
        plausible = {g: [ok for ok, _ in v] for g, v in looks.items()} if looks else None
        chosen, notes = place_lone(placements, T_base_cam, lone_params, plausible)
        for g, k in chosen.items():
            if k > 0:
                u, P, c, how = placements[g][k]
                r = rows[g]
                pts[r], uv[r], conf[r] = P, u, c
                why = f" (the matcher's {looks[g][0][1]})" if looks and looks[g][0][1] else ""
                diag[g] = {"how": how, "confidence": c, "placement": notes[g] + why}
            if sil.enabled:
                r = rows[g]
                top = silhouette_top(seg_of(g, k), camera, outlines[g][k], pts[r], T_base_cam, sil)
                if top is not None:
                    pts[r], uv[r], diag[g] = top[0], top[1], {**diag[g], "silhouette": top[2]}
    return PhonePoints(pts, dst, uv, conf, diag)


def complete_points(pts: PhonePoints, store_path: Path) -> PhonePoints:
    """``pts`` with each object's unplaced or disagreeing points put back by its mean shape, learnt from the
    dataset store's source demonstrations (``stages.shapes``); ``groups["shapes"]`` lists the points so
    replaced."""
    from stages.shapes import complete

    if not Path(store_path).exists():  # an oracle's evaluation before any dataset: nothing to learn shapes from
        return PhonePoints(pts.points_cam, pts.names, pts.uv, pts.confidence,
                           {**pts.groups, "shapes": {"replaced": [], "skipped": f"no store {store_path}"}})
    done, replaced, _ = complete(pts.points_cam, pts.confidence, store_shapes(str(store_path), tuple(pts.names)))
    groups = {**pts.groups, "shapes": {"replaced": [n for n, r in zip(pts.names, replaced) if r]}}
    return PhonePoints(done, pts.names, pts.uv, pts.confidence, groups)


@dataclass(frozen=True)
class PixelFitParams:
    """Each object's mean shape placed by its points' pixels, depth weighed robustly (``fit_to_pixels``). A
    matched point's pixel is good to a few px where its depth reading may be another surface's: a bowl's wall
    or a plate's rim in front of the labelled point, an edge reading off the object. The rigid placement of the
    shape minimises the points' reprojection errors (``sigma_px``) and their depth errors (``sigma_m``) under a
    Cauchy loss, so a few wrong readings of either kind pull it little. Where at least as many points agree with
    it as with the fit to the readings (and at least ``min_points``), every point of the object takes its position.
    Chosen on 100 dev scenes per task (docs/benchmarks.md 2026-12-24 (b))."""

    enabled: bool = True
    sigma_px: float = 3.0  # a matched point's pixel error, at the phone's resolution
    sigma_m: float = 0.01  # a depth reading's error on the labelled surface (the phone's LiDAR, ~1 cm at 1 m)
    min_points: int = 3  # objects with fewer matched points keep their readings
    # a point agrees with a placement where it projects within agree_px of its pixel and its reading lies no more
    # than agree_m behind it (a reading in front is something in front of it); the placement by pixels replaces
    # the rigid fit to the readings (``stages.shapes``) only where at least as many points agree with it, and at
    # least min_points (a shape that fits no pixel is no placement)
    agree_px: float = 6.0
    agree_m: float = 0.02
    # an object that stood the same way up in the demonstrations (its shape's up axis, measured against MPS's
    # gravity, within max_up_spread_deg of its median, median: the plate 1.8, the oven 1.9, the bowl 3.6, the
    # slice of bread 13.7) is placed upright on the phone's table plane (the ArUco calibration's): the angle
    # between them enters the fit over sigma_tilt_deg (the calibration's own rotation error on the dev scenes:
    # up to 3.6 deg). False: the placement's tilt is free
    upright: bool = True
    sigma_tilt_deg: float = 3.0
    max_up_spread_deg: float = 5.0
    # not in the paper: an upright object that fits its pixels nowhere (fewer than min_points agree) is placed
    # again from each pair of its read points (``place_upright_by_pair``): upright on the table plane, turned
    # about its normal so the pair's horizontal direction is the readings', the pair at its readings. A
    # placement is scored by the phone's depth at all of its points' pixels (``depth_support``), which needs no
    # match: a point whose reading lies within agree_m of it supports it, one whose reading lies more than
    # pair_contradict_m behind it (the depth sees past where the object would be) contradicts it. The best
    # placement (supporting less contradicting, then supporting) with at least pair_min_support supporting and at
    # most pair_max_contradicting points is kept. Off: the object keeps its readings (and the check refuses it)
    pairs: bool = False
    pair_min_separation_m: float = 0.08  # a shorter pair turns the placement too much for its readings' errors
    pair_length_tol_m: float = 0.03  # the readings' distance within this of the shape's, and their height difference
    # a thin part (a handle 2.7 cm proud of its door) placed a centimetre or two off sees the surface behind it
    pair_contradict_m: float = 0.05
    pair_min_support: int = 5
    pair_max_contradicting: int = 1
    # not in the paper: where no pair passes (its readings' distance off the shape's by more than the tolerance:
    # the readings of a foreshortened face scatter 2-6 cm), each pair's upright placement is refitted on the readings
    # within consensus_m of it (yaw and position, least squares, three rounds: ``upright_fit``). The placement most
    # readings agree with (then the fewest contradicting, then the smallest residual) is kept where at least
    # consensus_min_inliers readings agree, the depth supports at least consensus_min_support of its points and
    # contradicts at most pair_max_contradicting. Off: the object is refused as before
    consensus: bool = False
    consensus_m: float = 0.04
    consensus_min_inliers: int = 4
    consensus_min_support: int = 4


def place_by_pixels(shape: np.ndarray, uv: np.ndarray, points_cam: np.ndarray, camera: Camera,
                    p: PixelFitParams | None = None, up_shape: np.ndarray | None = None,
                    up_cam: np.ndarray | None = None) -> np.ndarray | None:
    """The points (n, 3), phone frame, of one object's mean ``shape`` (n, 3; its own frame) placed rigidly by
    its points' pixels ``uv`` (n, 2) and their depth readings ``points_cam`` (n, 3), NaN rows left out: the
    placement minimising the reprojection errors over ``p.sigma_px`` and the depth errors over ``p.sigma_m``
    under a Cauchy loss, from the better of two starts: the rigid fit to the readings (``stages.shapes._fit``)
    and the pixels' own PnP. Given the shape's up axis ``up_shape`` (3,) and the table's normal ``up_cam`` (3,),
    phone frame, both unit, the angle between the placed up axis and the normal enters over
    ``p.sigma_tilt_deg``. None with fewer than ``p.min_points`` (at least 3) points both matched and read."""
    import cv2
    from scipy.optimize import least_squares
    from scipy.spatial.transform import Rotation

    from stages.shapes import ShapeParams, _fit, kabsch

    p = p or PixelFitParams()
    ok = np.isfinite(uv).all(1) & np.isfinite(points_cam).all(1)
    if ok.sum() < max(p.min_points, 3):
        return None
    fit = _fit(shape, np.nan_to_num(points_cam), ok, ShapeParams())
    R0, t0 = fit if fit is not None else kabsch(shape[ok], points_cam[ok])
    S, uv_ok, z_ok = shape[ok], uv[ok], points_cam[ok, 2]

    upright = up_shape is not None and up_cam is not None

    def residuals(x: np.ndarray) -> np.ndarray:
        R = Rotation.from_rotvec(x[:3]).as_matrix()
        P = S @ R.T + x[3:]
        proj, _ = camera.project(P)
        r = [((proj - uv_ok) / p.sigma_px).ravel(), (P[:, 2] - z_ok) / p.sigma_m]
        if upright:  # |R up - n| is the tilt's chord: the angle, for small ones
            r.append((R @ up_shape - up_cam) / np.radians(p.sigma_tilt_deg))
        return np.concatenate(r)

    starts = [np.concatenate([Rotation.from_matrix(R0).as_rotvec(), t0])]
    if ok.sum() >= 4:  # the placement the pixels alone give (PnP on the undistorted rays)
        rays = camera.unproject(uv_ok)
        found, rvec, tvec = cv2.solvePnP(S.astype(np.float64), (rays[:, :2] / rays[:, 2:3]).astype(np.float64),
                                         np.eye(3), None, flags=cv2.SOLVEPNP_SQPNP)
        if found and np.isfinite(tvec).all() and float(tvec[2, 0]) > 0:
            starts.append(np.concatenate([rvec.ravel(), tvec.ravel()]))
    sol = min((least_squares(residuals, x0, loss="cauchy", f_scale=1.0, x_scale=np.r_[[0.1] * 3, [0.01] * 3])
               for x0 in starts), key=lambda r: r.cost)
    P = shape @ Rotation.from_rotvec(sol.x[:3]).as_matrix().T + sol.x[3:]
    return P if np.isfinite(P).all() else None


def upright_rotation(up_from: np.ndarray, up_to: np.ndarray) -> np.ndarray:
    """The smallest rotation (3, 3) taking the unit vector ``up_from`` (3,) onto the unit vector ``up_to`` (3,)."""
    from scipy.spatial.transform import Rotation

    a, b = np.asarray(up_from, float), np.asarray(up_to, float)
    axis = np.cross(a, b)
    s, c = np.linalg.norm(axis), float(a @ b)
    if s < 1e-12:
        if c > 0:
            return np.eye(3)
        perp = np.cross(a, [1.0, 0.0, 0.0] if abs(a[0]) < 0.9 else [0.0, 1.0, 0.0])
        return Rotation.from_rotvec(np.pi * perp / np.linalg.norm(perp)).as_matrix()
    return Rotation.from_rotvec(axis / s * np.arctan2(s, c)).as_matrix()


def place_upright_by_pair(shape: np.ndarray, i: int, j: int, read_i: np.ndarray, read_j: np.ndarray,
                          up_shape: np.ndarray, up_cam: np.ndarray) -> np.ndarray:
    """The points (n, 3), phone frame, of an object's mean ``shape`` (n, 3; its own frame) standing upright (its
    up axis ``up_shape`` (3,) along the table's normal ``up_cam`` (3,), phone frame), turned about the normal so
    that its points ``i`` -> ``j`` run horizontally as the readings ``read_i`` -> ``read_j`` (3,) do, and
    placed with the pair's midpoint at the readings' midpoint."""
    n = np.asarray(up_cam, float) / np.linalg.norm(up_cam)
    R0 = upright_rotation(np.asarray(up_shape, float) / np.linalg.norm(up_shape), n)
    flat = np.eye(3) - np.outer(n, n)
    a, b = flat @ (R0 @ (shape[j] - shape[i])), flat @ (np.asarray(read_j) - np.asarray(read_i))
    R = se3.rotation_about(n, np.arctan2(n @ np.cross(a, b), a @ b)) @ R0
    t = 0.5 * (np.asarray(read_i) + np.asarray(read_j)) - R @ (0.5 * (shape[i] + shape[j]))
    return shape @ R.T + t


def depth_support(placed: np.ndarray, depth: np.ndarray, camera: Camera, agree_m: float, contradict_m: float
                  ) -> tuple[int, int]:
    """How many of a placement's points ``placed`` (n, 3), phone frame, the phone's ``depth`` (H, W; metres along
    the optical axis) supports (the nearest surface around its pixel, ``depth_at``, within ``agree_m`` of it)
    and contradicts (that surface more than ``contradict_m`` behind it: the phone sees past where the point
    would be). A point out of view, without a reading, or behind something nearer counts for neither."""
    proj, vis = camera.project(placed)
    z = depth_at(depth, np.where(vis[:, None], proj, np.nan))
    with np.errstate(invalid="ignore"):
        d = z - placed[:, 2]
        return int((vis & (np.abs(d) <= agree_m)).sum()), int((vis & (d > contradict_m)).sum())


def _upright_frame(shape: np.ndarray, up_shape: np.ndarray, up_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The table's unit normal (3,), phone frame, and the object's ``shape`` (n, 3) stood upright along it (n, 3)."""
    n_up = np.asarray(up_cam, float) / np.linalg.norm(up_cam)
    return n_up, shape @ upright_rotation(np.asarray(up_shape, float) / np.linalg.norm(up_shape), n_up).T


def _separated_pairs(shape_up: np.ndarray, read: np.ndarray, min_separation_m: float):
    """The pairs (i, j), i < j, of read points (``read`` (n, 3), NaN rows unread) at least ``min_separation_m``
    apart in the object's shape (``shape_up`` (n, 3))."""
    ok = np.flatnonzero(np.isfinite(read).all(1))
    for a in range(len(ok)):
        for b in range(a + 1, len(ok)):
            i, j = int(ok[a]), int(ok[b])
            if np.linalg.norm(shape_up[j] - shape_up[i]) >= min_separation_m:
                yield i, j


def best_upright_pair(shape: np.ndarray, read: np.ndarray, depth: np.ndarray, camera: Camera, up_shape: np.ndarray,
                      up_cam: np.ndarray, p: PixelFitParams) -> tuple[np.ndarray, dict] | None:
    """Of the upright placements from each pair of an object's read points ``read`` (n, 3; NaN rows unread) whose
    shape points lie at least ``p.pair_min_separation_m`` apart and whose readings keep the shape's distance
    and height difference within ``p.pair_length_tol_m``, the best by ``depth_support`` (most supporting less
    contradicting, then most supporting) if it has at least ``p.pair_min_support`` supporting and at most
    ``p.pair_max_contradicting`` contradicting points: its points (n, 3) and a note; else None."""
    n_up, shape_up = _upright_frame(shape, up_shape, up_cam)
    best = None
    for i, j in _separated_pairs(shape_up, read, p.pair_min_separation_m):
        ds, dr = shape_up[j] - shape_up[i], read[j] - read[i]
        if (abs(np.linalg.norm(dr) - np.linalg.norm(ds)) > p.pair_length_tol_m
                or abs(dr @ n_up - ds @ n_up) > p.pair_length_tol_m):
            continue
        P = place_upright_by_pair(shape, i, j, read[i], read[j], up_shape, up_cam)
        sup, con = depth_support(P, depth, camera, p.agree_m, p.pair_contradict_m)
        if best is None or (sup - con, sup) > (best[1]["support"] - best[1]["contradicting"], best[1]["support"]):
            best = (P, {"pair": [i, j], "support": sup, "contradicting": con})
    if best is None or best[1]["support"] < p.pair_min_support or best[1]["contradicting"] > p.pair_max_contradicting:
        return None
    return best


def upright_fit(shape_up: np.ndarray, read: np.ndarray, idx: np.ndarray, up_cam: np.ndarray) -> np.ndarray:
    """The points (n, 3), phone frame, of an object's shape already standing upright (``shape_up`` (n, 3), its up
    axis along ``up_cam`` (3,) unit) turned about ``up_cam`` and moved to fit its points ``idx`` to their readings
    ``read`` (n, 3) in the least-squares sense (the yaw from the points' horizontal offsets about their centroids,
    the translation from the centroids)."""
    n = np.asarray(up_cam, float)
    A, B = shape_up[idx], read[idx]
    ca, cb = A.mean(0), B.mean(0)
    flat = np.eye(3) - np.outer(n, n)
    a, b = (A - ca) @ flat.T, (B - cb) @ flat.T
    Rz = se3.rotation_about(n, np.arctan2(float(np.sum(np.cross(a, b) @ n)), float(np.sum(a * b))))
    return shape_up @ Rz.T + (cb - Rz @ ca)


def consensus_upright(shape: np.ndarray, read: np.ndarray, depth: np.ndarray, camera: Camera, up_shape: np.ndarray,
                      up_cam: np.ndarray, p: PixelFitParams) -> tuple[np.ndarray, dict] | None:
    """An upright object's placement (n, 3) that the most of its readings ``read`` (n, 3; NaN rows unread) agree
    with (within ``p.consensus_m``): from each pair of read points ``p.pair_min_separation_m`` or more apart in its
    ``shape`` (n, 3), the upright placement (``place_upright_by_pair``) refitted on the readings that agree with it
    (``upright_fit``, three rounds). Kept, with a note, where ``p.consensus_min_inliers`` or more readings agree
    and the phone's ``depth`` supports at least ``p.consensus_min_support`` of its points and contradicts at most
    ``p.pair_max_contradicting`` (``depth_support``); else None."""
    n_up, shape_up = _upright_frame(shape, up_shape, up_cam)
    best = None
    for i, j in _separated_pairs(shape_up, read, p.pair_min_separation_m):
        P = place_upright_by_pair(shape, i, j, read[i], read[j], up_shape, up_cam)
        for _ in range(3):
            with np.errstate(invalid="ignore"):
                inl = np.flatnonzero(np.linalg.norm(P - read, axis=1) <= p.consensus_m)
            if len(inl) < 2:
                break
            P = upright_fit(shape_up, read, inl, n_up)
        with np.errstate(invalid="ignore"):
            d = np.linalg.norm(P - read, axis=1)
        inl = np.flatnonzero(d <= p.consensus_m)
        sup, con = depth_support(P, depth, camera, p.agree_m, p.pair_contradict_m)
        key = (len(inl), -con, -float(d[inl].mean()) if len(inl) else -np.inf)
        if best is None or key > best[0]:
            best = (key, P, {"inliers": [int(k) for k in inl], "support": sup, "contradicting": con})
    if (best is None or len(best[2]["inliers"]) < p.consensus_min_inliers
            or best[2]["support"] < p.consensus_min_support or best[2]["contradicting"] > p.pair_max_contradicting):
        return None
    return best[1], best[2]


def pixel_agreement(placed: np.ndarray, uv: np.ndarray, points_cam: np.ndarray, camera: Camera,
                    p: PixelFitParams) -> int:
    """How many of an object's points agree with its placement ``placed`` (n, 3): matched (``uv`` (n, 2)) and
    read (``points_cam`` (n, 3)), projecting within ``p.agree_px`` of the pixel, the reading no more than
    ``p.agree_m`` behind the placed point."""
    ok = np.isfinite(uv).all(1) & np.isfinite(points_cam).all(1)
    proj, vis = camera.project(placed)
    with np.errstate(invalid="ignore"):
        near = np.linalg.norm(proj - uv, axis=1) <= p.agree_px
        front = points_cam[:, 2] - placed[:, 2] <= p.agree_m
    return int((ok & vis & near & front).sum())


def fit_to_pixels(pts: PhonePoints, camera: Camera, store_path: Path, p: PixelFitParams | None = None,
                  T_base_cam: np.ndarray | None = None, depth: np.ndarray | None = None) -> PhonePoints:
    """``pts`` with each object that has a mean shape in the store (``stages.shapes``; the objects themselves,
    not the rigid groups of several) placed by its points' pixels and depths (``place_by_pixels``) where at least
    as many of its points agree with that placement (``pixel_agreement``) as with the rigid fit to its confident
    readings (the shapes stage's), and at least ``p.min_points``: every point of the object then takes the
    placement's position; otherwise the readings stand for ``complete_points``. ``groups["pixel_fit"]`` keeps,
    per object, both counts and which was kept. Given ``T_base_cam`` (4, 4), an object that stood upright in the
    demonstrations (``store_up_axes``) is placed upright on the table (``p.upright``); with the phone's ``depth``
    (H, W) too, one that fits its pixels nowhere is placed from a pair of its readings where ``p.pairs`` says so
    (``best_upright_pair``; its note then holds ``by_pair``), or, failing that, from the readings most agree with
    where ``p.consensus`` says so (``consensus_upright``; ``by_consensus``)."""
    from stages.shapes import ShapeParams, _fit

    p = p or PixelFitParams()
    if not p.enabled or not Path(store_path).exists():
        return pts
    out, notes = pts.points_cam.copy(), {}
    upright = p.upright and T_base_cam is not None
    ups = store_up_axes(str(store_path), tuple(pts.names), p.max_up_spread_deg) if upright else {}
    up_cam = np.asarray(T_base_cam, float)[2, :3] if upright else None  # the base's z, phone frame
    for obj, sh in store_shapes(str(store_path), tuple(pts.names)).items():
        if "+" in obj:
            continue
        idx = sh.indices
        uv, read = pts.uv[idx], pts.points_cam[idx]
        P = place_by_pixels(sh.points, uv, read, camera, p, ups.get(obj), up_cam)
        if P is None:
            continue
        # the rigid fit to the confident readings, as the shapes stage's completion makes it
        sp = ShapeParams()
        placed = np.isfinite(read).all(1) & (pts.confidence[idx] >= sp.min_confidence)
        fit = _fit(sh.points, np.nan_to_num(read), placed, sp)
        n_pix = pixel_agreement(P, uv, read, camera, p)
        n_read = -1 if fit is None else pixel_agreement(sh.points @ fit[0].T + fit[1], uv, read, camera, p)
        kept = n_pix >= max(n_read, p.min_points, 3)
        notes[obj] = {"agree_pixels": n_pix, "agree_readings": n_read, "kept": kept}
        if kept:
            out[idx] = P
        elif (p.pairs and depth is not None and obj in ups and max(n_pix, n_read) < max(p.min_points, 3)):
            found = best_upright_pair(sh.points, read, depth, camera, ups[obj], up_cam, p)
            if found is not None:
                out[idx] = found[0]
                notes[obj]["by_pair"] = found[1]
            elif p.consensus:
                found = consensus_upright(sh.points, read, depth, camera, ups[obj], up_cam, p)
                if found is not None:
                    out[idx] = found[0]
                    notes[obj]["by_consensus"] = found[1]
    return PhonePoints(out, pts.names, pts.uv, pts.confidence, {**pts.groups, "pixel_fit": notes})


@dataclass(frozen=True)
class TurnParams:
    """An upright object's placement turned about the vertical where its colours say so (``turn_by_colour``).
    The points of an object with repeating faces (the fruit's bowl: 12 walls, one every 30 deg) can be matched
    one face over: every point fits its pixels and its depth, and only the faces' colours tell. Each labelled
    point's colour in the reference views (chromaticity, brightness-invariant; the mean over the views that
    label it) is compared with the phone's at the placed point's pixel, in (2 ``patch_px`` + 1)^2 px patches.
    The placement turned about the vertical through its point nearest its points' centroid (the one that does not
    move is not scored), every ``step_deg`` within +-``range_deg``, replaces it where the points' mean colour
    distance falls below ``margin`` times the placement's own. Off by default: tried on the fruit's `dev` scenes, it
    gained 1 of 50 held-out scenes and lost a policy episode (docs/benchmarks.md 2026-12-24 (d))."""

    enabled: bool = False
    range_deg: float = 45.0
    step_deg: float = 1.0
    margin: float = 0.5
    patch_px: int = 2


def chromaticity(img: np.ndarray, uv: np.ndarray, half: int) -> np.ndarray:
    """The mean chromaticity (3,) (r, g, b over their sum) of the (2 half + 1)^2 px patch of ``img`` (H, W, 3)
    around pixel ``uv`` (2,); NaN where the pixel lies outside the image."""
    x, y = int(round(float(uv[0]))), int(round(float(uv[1])))
    if not (np.isfinite(uv).all() and 0 <= x < img.shape[1] and 0 <= y < img.shape[0]):
        return np.full(3, np.nan)
    patch = img[max(0, y - half):y + half + 1, max(0, x - half):x + half + 1].reshape(-1, 3).astype(float)
    return chromaticity_of(patch).mean(0)


@lru_cache(maxsize=4)
def reference_chromaticity(labels_file: str, half: int) -> dict[str, np.ndarray]:
    """Per label name, its chromaticity (3,) in the reference views that label it (``chromaticity``; the mean)."""
    from stages.labels import Labels

    labels = Labels.load(Path(labels_file))
    out = {}
    for n in labels.point_names:
        c = [chromaticity(v.image, np.asarray(v.points[n], float), half) for v in labels.all_views() if n in v.points]
        out[n] = np.nanmean(c, 0) if c else np.full(3, np.nan)
    return out


def turned_about_vertical(P: np.ndarray, deg: float, up_cam: np.ndarray) -> np.ndarray:
    """``P`` (n, 3), phone frame, turned ``deg`` about the vertical ``up_cam`` (3,) unit through its point nearest
    its centroid (an object turns about its middle)."""
    from scipy.spatial.transform import Rotation

    pivot = P[int(np.argmin(np.linalg.norm(P - P.mean(0), axis=1)))]
    return (P - pivot) @ Rotation.from_rotvec(np.radians(deg) * np.asarray(up_cam, float)).as_matrix().T + pivot


def turn_about_vertical(P: np.ndarray, colours: np.ndarray, rgb: np.ndarray, camera: Camera, up_cam: np.ndarray,
                        p: TurnParams) -> tuple[float, float, float]:
    """The turn (deg) about the vertical ``up_cam`` (3,) unit, phone frame, through the point of ``P`` (n, 3) nearest
    their centroid, that brings the chromaticity of ``rgb`` (H, W, 3) at the other points' pixels nearest their
    reference ``colours`` (n, 3) (L1, the mean over the points in view), every ``p.step_deg`` within
    +-``p.range_deg`` (the middle of the run of turns within a tenth of the best's gain of it); 0 unless the best
    brings the distance below ``p.margin`` times the unturned one. Also the distances unturned and at the turn kept
    (NaN: no point in view)."""
    pivot = int(np.argmin(np.linalg.norm(P - P.mean(0), axis=1)))
    moving = [k for k in range(len(P)) if k != pivot]

    def distance(Q: np.ndarray) -> float:
        uv, vis = camera.project(Q[moving])
        d = np.array([np.abs(chromaticity(rgb, u, p.patch_px) - colours[k]).sum() if v else np.nan
                      for u, v, k in zip(uv, vis, moving)])
        return float(np.nanmean(d)) if np.isfinite(d).any() else float("nan")

    d0 = distance(P)
    if not np.isfinite(d0):
        return 0.0, d0, d0
    angles = np.arange(-p.range_deg, p.range_deg + 0.5 * p.step_deg, p.step_deg)
    d = np.array([distance(turned_about_vertical(P, a, up_cam)) for a in angles])
    k = int(np.nanargmin(d))
    if not d[k] < p.margin * d0:
        return 0.0, d0, d0
    # a patch inside a face scores alike wherever it lies there: the middle of the run of near-best turns
    near = d <= d[k] + 0.1 * (d0 - d[k])
    lo, hi = k, k
    while lo > 0 and near[lo - 1]:
        lo -= 1
    while hi < len(d) - 1 and near[hi + 1]:
        hi += 1
    mid = (lo + hi) // 2
    return float(angles[mid]), d0, float(d[mid])


def turn_by_colour(pts: PhonePoints, rgb: np.ndarray, camera: Camera, labels_file: Path, prompt: str | None,
                   store_path: Path, T_base_cam: np.ndarray, p: TurnParams) -> PhonePoints:
    """``pts`` with each upright object's points (``store_up_axes``) turned about the vertical (the table's normal,
    ``T_base_cam``) where their colours in ``rgb`` (H, W, 3) say so (``turn_about_vertical``, against the reference
    views' colours, ``reference_chromaticity``); ``groups["turn"]`` keeps, per object, the angle kept (deg) and the
    colour distances before and after."""
    from stages.labels import Labels, ordered_names

    if not p.enabled or not Path(store_path).exists():
        return pts
    src, _ = ordered_names(Labels.load(Path(labels_file)), prompt)
    ref = reference_chromaticity(str(labels_file), p.patch_px)
    ups = store_up_axes(str(store_path), tuple(pts.names), PixelFitParams().max_up_spread_deg)
    up = np.asarray(T_base_cam, float)[2, :3]  # the base's z, phone frame
    out, notes = pts.points_cam.copy(), {}
    for obj, sh in store_shapes(str(store_path), tuple(pts.names)).items():
        P = pts.points_cam[sh.indices]
        if obj not in ups or len(P) < 3 or not np.isfinite(P).all():
            continue
        deg, d0, d1 = turn_about_vertical(P, np.array([ref[src[i]] for i in sh.indices]), rgb, camera, up, p)
        notes[obj] = {"deg": deg, "colour_before": d0, "colour_after": d1}
        if deg:
            out[sh.indices] = turned_about_vertical(P, deg, up)
    return PhonePoints(out, pts.names, pts.uv, pts.confidence, {**pts.groups, "turn": notes})


@dataclass(frozen=True)
class CheckParams:
    """What the robot knows besides the image, used to refuse object points that cannot be right (the
    episode then records "perception failed" and the arm does not move): every point placed (a group not
    found whose object's mean shape could not put it back has no position); every point within
    ``max_reach_m`` of the base's vertical axis (the Panda reaches 0.855 m; an object's far side a little
    more), no lower than ``min_height_m`` under the table top and no higher than ``max_height_m`` over it (the
    ArUco calibration gives the table plane). Chosen on the dev split: the scenes so refused had points
    0.4-1.4 m off (a group matched on the wall behind the table); refusing scenes whose objects fit no
    consistent mean shape too was tried and dropped: it refused 5 of 45 scenes whose points were 1-5 cm off,
    4 of which the policy then succeeded on. With ``misfit`` (off by default), a group whose kept placement,
    read with depth, fits its object's mean shape nowhere (``shape_agreement`` 0: no three of its points
    within ``PlacementParams.inlier_m`` of one placement of the shape) is refused too. On bread's 60 dev
    scenes it refused 4: 3 placed 24-46 cm off, and 1 whose points the shapes stage put back within 17 mm;
    successes 54 -> 52 (docs/benchmarks.md 2026-12-24 (a)), so it is not the default. An object fewer than
    ``min_agreeing`` of whose points agree in the image (``pixel_agreement``: each within 6 px of its pixel, its
    reading not behind it) with both its placement by pixels and the fit to its readings is refused
    (``fit_to_pixels`` counts them)."""

    enabled: bool = True
    max_reach_m: float = 1.2
    min_height_m: float = -0.05
    max_height_m: float = 0.6
    misfit: bool = False
    # an object whose matched points agree (``pixel_agreement``) on fewer than this many with both its placement by
    # pixels and the fit to its readings fits its pixels nowhere (0: off). Chosen on 100 dev scenes per task
    # (docs/benchmarks.md 2026-12-24 (b)): 8 of the 9 objects under 3 were more than 5 cm off
    min_agreeing: int = 3


def check_points(pts: PhonePoints, T_base_cam: np.ndarray, table_z_base: float = 0.0,
                 p: CheckParams | None = None) -> list[str]:
    """The reasons (empty: none) why the object points ``pts`` (phone frame) cannot be where the scene is."""
    p = p or CheckParams()
    why = []
    if p.misfit:
        why += [f"{g} fits its mean shape nowhere (depth)" for g, d in pts.groups.items()
                if isinstance(d, dict) and d.get("shape_agreement") == 0.0]
    if p.min_agreeing:
        counts = pts.groups.get("pixel_fit", {})
        agreeing = {obj: max(d["agree_pixels"], d["agree_readings"]) for obj, d in counts.items()
                    if "by_pair" not in d and "by_consensus" not in d}
        why += [f"{obj} fits its pixels nowhere ({n} points agree)"
                for obj, n in agreeing.items() if n < p.min_agreeing]
    if not np.isfinite(pts.points_cam).all():  # a group not found that no mean shape could put back
        why.append("points without depth: " + ", ".join(n for n, q in zip(pts.names, pts.points_cam) if not np.isfinite(q).all()))
    P = se3.apply(T_base_cam, np.nan_to_num(pts.points_cam)[None])[0]
    for n, q, ok in zip(pts.names, P, np.isfinite(pts.points_cam).all(1)):
        if not ok:
            continue
        h = q[2] - table_z_base
        if np.hypot(q[0], q[1]) > p.max_reach_m:
            why.append(f"{n} out of reach ({np.hypot(q[0], q[1]):.2f} m from the base)")
        elif not p.min_height_m <= h <= p.max_height_m:
            why.append(f"{n} {h:+.2f} m from the table top")
    return why


@lru_cache(maxsize=4)
def store_shapes(store_path: str, names: tuple[str, ...]) -> dict:
    """The mean object shapes of a dataset store's source demonstrations, each object's and each rigid
    group's (``stages.layout.shapes_with_groups``), for the points ``names`` in the store's order."""
    from policies.data import load_store
    from stages.layout import shapes_with_groups

    store = load_store(Path(store_path))
    if list(store.point_names) != list(names):
        raise ValueError(f"{store_path}: point names {store.point_names} differ from the evaluation's {list(names)}")
    # objects that keep their places relative to each other (a rack and the books in it) also make one shape
    return shapes_with_groups(np.stack([e.object_points for e in store.episodes if not e.augmented]), list(names))


@lru_cache(maxsize=4)
def store_up_axes(store_path: str, names: tuple[str, ...], max_spread_deg: float) -> dict[str, np.ndarray]:
    """Per object with a mean shape (``store_shapes``; the objects, not the rigid groups), its up axis (3,) unit,
    in the shape's frame: against gravity (MPS's, in each demonstration's first camera frame), the shape fitted
    rigidly to each demonstration's points; the per-component median over the demonstrations. Only objects whose
    axes lie within ``max_spread_deg`` of it, median (one that stood the same way up each time; a few
    demonstrations' points are wrong)."""
    from policies.data import load_store
    from stages.shapes import kabsch

    store = load_store(Path(store_path))
    eps = [e for e in store.episodes if not e.augmented]
    out = {}
    for obj, sh in store_shapes(store_path, names).items():
        if "+" in obj:
            continue
        axes = []
        for e in eps:
            if e.gravity is None:  # a store from before gravity was kept
                continue
            q = np.asarray(e.object_points, float)[sh.indices]
            g = np.asarray(e.gravity, float)
            if not (np.isfinite(q).all() and np.isfinite(g).all() and np.linalg.norm(g) > 0):
                continue
            R, _ = kabsch(sh.points, q)  # shape -> first camera frame
            axes.append(R.T @ (-g / np.linalg.norm(g)))
        if len(axes) < 3:
            continue
        axes = np.array(axes)
        up = np.median(axes, 0)
        up /= np.linalg.norm(up)
        if np.median(np.degrees(np.arccos(np.clip(axes @ up, -1.0, 1.0)))) <= max_spread_deg:
            out[obj] = up
    return out


def privileged_points(scene, T_world_cam: np.ndarray, names: list[str]) -> np.ndarray:
    """The true keypoints (N, 3) in the phone frame, in the order of ``names`` (fruit: target/* first)."""
    kw = scene.task.keypoints_world(scene.layout)
    order = scene.task.object_order(scene.layout)
    pts = []
    for n in names:
        obj, pt = n.split("/", 1)
        pts.append(kw[f"{order.get(obj, obj)}/{pt}"])
    return se3.apply(se3.inv(T_world_cam), np.array(pts)[None])[0]


def mono_depth_points(rgb: np.ndarray, depth: np.ndarray, camera: Camera, labels_file: Path, prompt: str | None,
                      T_cam_tags: list[np.ndarray], seed: int) -> PhonePoints:
    """The ablation: the labels' pixels (same correspondence) unprojected with a *simulated monocular* depth
    (sim_eval.world.mono_depth: the rendered depth warped by a smooth field, an unknown scale and shift), calibrated
    by an affine fit to the depths of the ArUco tags' corners (known from the calibration)."""
    from sim_eval.world.mono_depth import MonoDepthModel, simulate_mono_depth

    pts = correspondence_points(rgb, depth, camera, labels_file, prompt)
    corners = np.concatenate(T_cam_tags)  # (K, 3) tag corners in the phone frame
    uv_t, vis = camera.project(corners)
    z_true = pts.points_cam[:, 2].copy()  # the LiDAR's reading, as correspondence_points took it
    z, _ = simulate_mono_depth(z_true, pts.uv, corners[vis, 2], uv_t[vis], camera.width,
                               np.random.default_rng(seed), MonoDepthModel())
    rays = camera.unproject(np.nan_to_num(pts.uv))
    pts.points_cam = rays / rays[:, 2:3] * z[:, None]
    return pts
