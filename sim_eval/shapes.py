"""Rigid object shapes: each object's labelled points keep their layout from scene to scene, so points the
matcher could not place (a part seen at a grazing angle, a depth that fell on the wall behind) are put back
by fitting the object's mean shape to the points it did place.

The mean shape comes from the dataset store (the triangulated human demonstrations, no ground truth): per
object (the prefix of a point name, ``oven/top_fl`` -> ``oven``), generalised Procrustes alignment of the
source demonstrations' points, then the per-point median.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations
from pathlib import Path

import numpy as np


@dataclass(frozen=True)
class ShapeParams:
    min_confidence: float = 0.5  # a point of a group below it counts as not placed
    inlier_m: float = 0.02  # a placed point within this of the fitted shape is kept as measured
    min_inliers: int = 3  # non-collinear points that must agree before the shape is trusted
    min_spread_m: float = 0.01  # the agreeing points' second singular value (not collinear)


@dataclass
class ObjectShape:
    indices: np.ndarray  # (n,) positions of the object's points in the point list
    points: np.ndarray  # (n, 3) the mean shape, in its own (centred) frame, metres
    spread_m: np.ndarray  # (n,) median distance of each aligned demonstration's point from the mean


def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (3, 3), t (3,) minimising sum |R src_i + t - dst_i|^2 for src, dst (n, 3), n >= 3; a proper rotation."""
    cs, cd = src.mean(0), dst.mean(0)
    U, _, Vt = np.linalg.svd((src - cs).T @ (dst - cd))
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(Vt.T @ U.T))])
    R = Vt.T @ D @ U.T
    return R, cd - R @ cs


def object_shapes(point_sets: np.ndarray, names: list[str], iterations: int = 5) -> dict[str, ObjectShape]:
    """Mean shapes from ``point_sets`` (E, N, 3), the demonstrations' points in any frames, named ``names`` (N,).
    Objects with fewer than 3 points get no shape."""
    point_sets = np.asarray(point_sets, float)
    objects: dict[str, list[int]] = {}
    for i, n in enumerate(names):
        objects.setdefault(n.split("/", 1)[0], []).append(i)
    out = {}
    for obj, idx in objects.items():
        if len(idx) < 3 or len(point_sets) == 0:
            continue
        P = point_sets[:, idx]  # (E, n, 3)
        P = P[np.isfinite(P).all(axis=(1, 2))]
        if len(P) == 0:
            continue
        mean = P[0] - P[0].mean(0)
        for _ in range(iterations):
            aligned = np.stack([(R @ p.T).T + t for p in P for R, t in [kabsch(p, mean)]])
            mean = np.median(aligned, axis=0)
            mean -= mean.mean(0)
        spread = np.median(np.linalg.norm(aligned - mean, axis=2), axis=0)
        out[obj] = ObjectShape(np.array(idx), mean, spread)
    return out


def shapes_from_store(store_path: Path, names: list[str]) -> dict[str, ObjectShape]:
    """The mean shapes of the source (not augmented) demonstrations of a dataset store, for points ``names``
    in the store's order."""
    from policies.data import load_store

    store = load_store(store_path)
    if list(store.point_names) != list(names):
        raise ValueError(f"{store_path}: point names {store.point_names} differ from the evaluation's {names}")
    sets = np.stack([e.object_points for e in store.episodes if not e.augmented])
    return object_shapes(sets, names)


def complete(points: np.ndarray, confidence: np.ndarray, shapes: dict[str, ObjectShape],
             p: ShapeParams | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Points (N, 3) with each object's unplaced or disagreeing points replaced by its fitted mean shape.

    Per object: among the placed points (finite, confidence >= ``min_confidence``), the largest set that one
    rigid placement of the shape explains within ``inlier_m`` (every 3-point hypothesis, then a refit on its
    inliers); with at least ``min_inliers`` non-collinear agreeing points, every other point of the object
    takes the shape's position. Returns the points and a mask (N,) of the points so replaced."""
    p = p or ShapeParams()
    out = np.array(points, float, copy=True)
    replaced = np.zeros(len(out), bool)
    conf = np.asarray(confidence, float)
    for shape in shapes.values():
        idx = shape.indices
        obs = out[idx]
        placed = np.isfinite(obs).all(1) & (conf[idx] >= p.min_confidence)
        cand = np.flatnonzero(placed)
        if len(cand) < p.min_inliers:
            continue
        best = None
        for trio in combinations(cand, 3):
            tri = list(trio)
            if np.linalg.svd(shape.points[tri] - shape.points[tri].mean(0), compute_uv=False)[1] < p.min_spread_m:
                continue
            R, t = kabsch(shape.points[tri], obs[tri])
            res = np.linalg.norm(shape.points @ R.T + t - obs, axis=1)
            inl = placed & (res < p.inlier_m)
            score = (int(inl.sum()), -float(res[inl].sum()))
            if best is None or score > best[0]:
                best = (score, inl)
        if best is None:
            continue
        inl = best[1]
        for _ in range(2):  # refit on the inliers, re-select
            R, t = kabsch(shape.points[inl], obs[inl])
            res = np.linalg.norm(shape.points @ R.T + t - obs, axis=1)
            new = placed & (res < p.inlier_m)
            if new.sum() < p.min_inliers:
                break
            inl = new
        pts_in = shape.points[inl]
        if inl.sum() < p.min_inliers or np.linalg.svd(pts_in - pts_in.mean(0), compute_uv=False)[1] < p.min_spread_m:
            continue
        R, t = kabsch(shape.points[inl], obs[inl])
        fill = ~inl
        out[idx[fill]] = shape.points[fill] @ R.T + t
        replaced[idx[fill]] = True
    return out, replaced
