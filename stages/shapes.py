"""``shapes`` (fan-in): rigid object shapes. Each object's labelled points keep their layout from scene to
scene, so a point that could not be measured (no valid view, too little motion; on the robot's phone: a part
seen at a grazing angle, a depth that fell on the wall behind) or that disagrees with the others is put back
by fitting the object's mean shape to the points that agree. With ``refit`` (the default) every point of a
fitted object takes the fit's position: one rigid placement estimated from all agreeing points is less noisy
than each point alone.

The mean shape is learnt from the demonstrations themselves (no ground truth): per object (the prefix of a
point name, ``oven/top_fl`` -> ``oven``), generalised Procrustes alignment of the demonstrations in which
all of its points triangulated, then the per-point median. Objects with fewer than 3 points (a fruit's
top) have no shape: their failures still fail the demonstration. Nor has an object measured whole in fewer
than ``min_demonstrations`` demonstrations (a lab's first few recordings): a median over so few tolerates
hardly any bad one, so its points stay as measured and the task-level attrs ``unshaped`` (and the dataset
report) say so.

Stage outputs: object_points (N, 3) first camera frame, completed (N,) bool (points placed by the shape),
residual_m (N,) each measured point's distance from the fitted shape (NaN: not measured or no shape). A
demonstration whose failed points cannot be completed is dropped with triangulate's reasons. Task level:
shape (N, 3) (NaN for points without a shape), attrs objects {object: demonstrations used}.
``enabled = False`` is the paper's behaviour: any failed point drops the demonstration.
"""
from __future__ import annotations

from dataclasses import dataclass
from itertools import combinations

import numpy as np

from pipeline.stage import TASK_LEVEL, Output, stage

from geometry.rigid import kabsch as rigid_fit


@dataclass(frozen=True)
class ShapeParams:
    enabled: bool = True
    min_confidence: float = 0.5  # a point of a group below it counts as not placed
    inlier_m: float = 0.02  # a placed point within this of the fitted shape is kept as measured
    min_inliers: int = 3  # non-collinear points that must agree before the shape is trusted
    min_spread_m: float = 0.01  # the agreeing points' second singular value (not collinear)
    replace_m: float = 0.02  # a placed point farther than this from the fitted shape is replaced
    # every point of a fitted object takes the fit's position: the rigid fit over the agreeing points
    # averages their errors (measured: bread 8.6 -> 8.0 mm, oven 14.4 -> 11.6 mm). False: only the replaced
    refit: bool = True
    # not in the paper (it has no shapes): the fewest demonstrations, each with all of an object's points, that
    # its mean shape is learnt from; a per-point median over 3 stands one bad one
    min_demonstrations: int = 3


@dataclass
class ObjectShape:
    indices: np.ndarray  # (n,) positions of the object's points in the point list
    points: np.ndarray  # (n, 3) the mean shape, in its own (centred) frame, metres
    spread_m: np.ndarray  # (n,) median distance of each aligned demonstration's point from the mean
    demonstrations: int = 0  # how many demonstrations it was learnt from


def kabsch(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R (3, 3), t (3,) minimising sum |R src_i + t - dst_i|^2 for src, dst (n, 3), n >= 3; a proper rotation."""
    T = rigid_fit(src, dst)
    return T[:3, :3], T[:3, 3]


def objects_of(names: list[str]) -> dict[str, list[int]]:
    """Object name -> positions of its points in ``names`` (``oven/top_fl`` belongs to ``oven``)."""
    objects: dict[str, list[int]] = {}
    for i, n in enumerate(names):
        objects.setdefault(n.split("/", 1)[0], []).append(i)
    return objects


def object_shapes(point_sets: np.ndarray, names: list[str], iterations: int = 5,
                  min_demonstrations: int = 3) -> dict[str, ObjectShape]:
    """Mean shapes from ``point_sets`` (E, N, 3), the demonstrations' points in any frames (NaN: not measured),
    named ``names`` (N,). Per object, only the demonstrations that measured all its points count; objects with
    fewer than 3 points, or fewer than ``min_demonstrations`` (at least 3) such demonstrations, get no shape."""
    point_sets = np.asarray(point_sets, float)
    out = {}
    for obj, idx in objects_of(names).items():
        if len(idx) < 3:
            continue
        P = point_sets[:, idx]  # (E, n, 3)
        P = P[np.isfinite(P).all(axis=(1, 2))]
        if len(P) < max(min_demonstrations, 3):
            continue
        mean = P[0] - P[0].mean(0)
        for _ in range(iterations):
            aligned = np.stack([(R @ p.T).T + t for p in P for R, t in [kabsch(p, mean)]])
            mean = np.median(aligned, axis=0)
            mean -= mean.mean(0)
        spread = np.median(np.linalg.norm(aligned - mean, axis=2), axis=0)
        out[obj] = ObjectShape(np.array(idx), mean, spread, len(P))
    return out


def complete(points: np.ndarray, confidence: np.ndarray, shapes: dict[str, ObjectShape],
             p: ShapeParams | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Points (N, 3) with each object's unplaced or disagreeing points replaced by its fitted mean shape.

    Per object: among the placed points (finite, confidence >= ``min_confidence``), the largest set that one
    rigid placement of the shape explains within ``inlier_m`` (every 3-point hypothesis, then a refit on its
    inliers); with at least ``min_inliers`` non-collinear agreeing points, every unplaced point, and every
    placed one farther than ``replace_m`` from the fit, takes the shape's position (with ``refit``, every
    point of the object does: the fit averages the agreeing points' errors). Returns the points, a mask
    (N,) of the points replaced (unplaced or disagreeing), and each placed point's distance (N,) from the
    fitted shape (NaN: not placed, or its object was not fitted)."""
    p = p or ShapeParams()
    out = np.array(points, float, copy=True)
    replaced = np.zeros(len(out), bool)
    residual = np.full(len(out), np.nan)
    conf = np.asarray(confidence, float)
    for shape in shapes.values():
        idx = shape.indices
        obs = out[idx]
        placed = np.isfinite(obs).all(1) & (conf[idx] >= p.min_confidence)
        fit = _fit(shape.points, obs, placed, p)
        if fit is None:
            continue
        R, t = fit
        res = np.linalg.norm(shape.points @ R.T + t - obs, axis=1)
        residual[idx] = np.where(placed, res, np.nan)
        fill = ~placed | ~(res <= p.replace_m)
        moved = np.ones_like(fill) if p.refit else fill
        out[idx[moved]] = shape.points[moved] @ R.T + t
        replaced[idx[fill]] = True
    return out, replaced, residual


def _non_collinear(pts: np.ndarray, min_spread_m: float) -> bool:
    return np.linalg.svd(pts - pts.mean(0), compute_uv=False)[1] >= min_spread_m


def _fit(shape: np.ndarray, obs: np.ndarray, placed: np.ndarray, p: ShapeParams):
    """The rigid placement (R (3, 3), t (3,)) of ``shape`` (n, 3) that the most placed ``obs`` (n, 3) agree with,
    refit on them; None without ``min_inliers`` non-collinear agreeing points."""
    cand = np.flatnonzero(placed)
    if len(cand) < p.min_inliers:
        return None
    best = None
    for trio in combinations(cand, 3):
        tri = list(trio)
        if not _non_collinear(shape[tri], p.min_spread_m):
            continue
        R, t = kabsch(shape[tri], obs[tri])
        res = np.linalg.norm(shape @ R.T + t - obs, axis=1)
        inl = placed & (res < p.inlier_m)
        score = (int(inl.sum()), -float(res[inl].sum()))
        if best is None or score > best[0]:
            best = (score, inl)
    if best is None:
        return None
    inl = best[1]
    for _ in range(2):  # refit on the inliers, re-select
        R, t = kabsch(shape[inl], obs[inl])
        new = placed & (np.linalg.norm(shape @ R.T + t - obs, axis=1) < p.inlier_m)
        if new.sum() < p.min_inliers:
            break
        inl = new
    if inl.sum() < p.min_inliers or not _non_collinear(shape[inl], p.min_spread_m):
        return None
    return kabsch(shape[inl], obs[inl])


@stage("shapes", upstream=("triangulate",), params=ShapeParams, fan_in=True)
def shapes(inputs, params: ShapeParams) -> dict[str, Output]:
    eids = sorted(inputs)
    names = inputs[eids[0]]["triangulate"].attrs["point_names"] if eids else []
    pts = np.array([inputs[e]["triangulate"]["object_points"] for e in eids], float).reshape(len(eids), len(names), 3)
    ok = np.array([inputs[e]["triangulate"]["ok"] for e in eids], bool).reshape(len(eids), len(names))
    pts = np.where(ok[..., None], pts, np.nan)
    objs = object_shapes(pts, names, min_demonstrations=params.min_demonstrations) if params.enabled else {}
    unshaped = {}
    if params.enabled:
        for obj, idx in objects_of(names).items():
            whole = int(np.isfinite(pts[:, idx]).all(axis=(1, 2)).sum())
            if len(idx) >= 3 and obj not in objs:
                unshaped[obj] = (f"no mean shape: all its points measured in {whole} demonstrations < "
                                 f"shapes.min_demonstrations = {params.min_demonstrations}; points kept as measured")
    out = {}
    for i, e in enumerate(eids):
        done, replaced, residual = complete(pts[i], ok[i].astype(float), objs, params)
        missing = ~np.isfinite(done).all(1)
        drop = None
        if missing.any():
            lost = {names[n] for n in np.flatnonzero(missing)}
            why = [f for f in inputs[e]["triangulate"].attrs.get("failed", []) if f.split(":")[0] in lost]
            drop = "triangulation failed for " + "; ".join(why or sorted(lost))
        out[e] = Output(arrays={"object_points": done, "completed": replaced, "residual_m": residual},
                        attrs={"point_names": names, "completed": [names[n] for n in np.flatnonzero(replaced)]},
                        drop=drop)
    shape_arr = np.full((len(names), 3), np.nan)
    for sh in objs.values():
        shape_arr[sh.indices] = sh.points
    attrs = {"objects": {o: sh.demonstrations for o, sh in objs.items()}, "point_names": names, "episodes": len(eids)}
    if unshaped:  # only then: a store whose objects all have shapes keeps its content key
        attrs["unshaped"] = unshaped
    out[TASK_LEVEL] = Output(arrays={"shape": shape_arr}, attrs=attrs)
    return out
