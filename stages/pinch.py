"""``pinch`` (fan-in): the pinched object's points placed by the pinch (not in the paper).

Where the hand first closes, a stable pinch straddles the object's vertical axis: the object's point (a fruit's
top) lies on the vertical through the fingertips' midpoint, a fixed height above it. Measured on the fruit's
store (docs/benchmarks.md 2026-12-25 (a)), the Aria's triangulation of a fruit's top is off by a median 13.5 mm,
mostly along the first camera's ray, which the head's few degrees of motion before the grasp hardly constrain
(vertical standard deviation 15 mm), while the tips' midpoint is off by 4-6 mm per axis. A policy trained on the
true points grasped 99 of 100 `dev` fruits with them; one trained on the triangulated points learnt their scatter.

Each named point of each demonstration goes to ``mid + H up``: ``mid`` the tips' midpoint at the first closed
frame (MPS's placement corrected, as ``episode`` does), ``up`` against gravity, ``H`` the median over the
demonstrations of the triangulated point's height over ``mid`` (learnt from the data, as ``mps_prior`` and
``shapes`` learn theirs; below ``min_demonstrations`` nothing moves and the task level says so). The assumption
is the task's (``pinch.points``): it holds for a compact object pinched across its middle, as a person picks a
fruit, not for a point off the pinch (a handle's end); a person who pinches off the middle puts that offset into
the point (the simulated person pinches every fruit at its middle: README "Limits").

Outputs per episode: object_points (N, 3) first camera frame (the ``shapes`` points, the named ones moved);
attrs point_names, moved (the names moved). Task level: height_m (P,) per named point, attrs demonstrations,
reason (why nothing moved).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.stage import TASK_LEVEL, Output, stage

from .episode import corrected_tips


@dataclass(frozen=True)
class PinchParams:
    points: tuple[str, ...] = ()  # () = every point as triangulated (the paper)
    min_demonstrations: int = 5  # a median height over fewer is not learnt: nothing moves


def pinch_frame(actions: np.ndarray, first_grasp: int | None, gravity_cam0: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray] | None:
    """(mid (3,), up (3,)): the tips' midpoint at ``first_grasp`` of actions (T, 7) and the unit vector against
    ``gravity_cam0`` (3,), first camera frame; None without a grasp or where the hand is unknown there."""
    g = np.asarray(gravity_cam0, float)
    if g.shape != (3,) or not np.all(np.isfinite(g)) or np.linalg.norm(g) < 1e-9:
        raise ValueError(f"gravity must be a finite non-zero 3-vector, got {g!r}")
    if first_grasp is None:
        return None
    a = np.asarray(actions, float)[int(first_grasp)]
    if not np.all(np.isfinite(a[:6])):
        return None
    return 0.5 * (a[0:3] + a[3:6]), -g / np.linalg.norm(g)


def place_over_pinch(points_cam0: np.ndarray, rows: list[int], mid: np.ndarray, up: np.ndarray,
                     heights_m: np.ndarray) -> np.ndarray:
    """points_cam0 (N, 3) with each of ``rows`` at ``mid + heights_m[k] up`` (mid, up (3,), heights (len(rows),))."""
    out = np.array(points_cam0, dtype=np.float64, copy=True)
    for k, i in enumerate(rows):
        out[i] = np.asarray(mid, float) + float(heights_m[k]) * np.asarray(up, float)
    return out


@stage("pinch", upstream=("ingest", "actions", "shapes", "mps_prior"), params=PinchParams, fan_in=True)
def pinch(inputs, params: PinchParams) -> dict[str, Output]:
    eids = sorted(inputs)
    names = list(inputs[eids[0]]["shapes"].attrs["point_names"]) if eids else []
    unknown = [n for n in params.points if n not in names]
    if unknown and eids:
        raise ValueError(f"pinch.points names {unknown}, not among the episodes' points {names}")
    rows = [names.index(n) for n in params.points]
    frames, pts = {}, {}
    for e in eids:
        pts[e] = np.asarray(inputs[e]["shapes"]["object_points"], float)
        if not rows:
            continue
        ing, act = inputs[e]["ingest"], inputs[e]["actions"]
        tips = corrected_tips(np.asarray(act["actions"], float), ing["T_world_cam"],
                              inputs[e]["mps_prior"]["correction_cam_m"])
        gravity_cam0 = ing["T_world_cam"][0, :3, :3].T @ np.asarray(ing["gravity_world"], float)
        frames[e] = pinch_frame(tips, act.attrs["first_grasp"], gravity_cam0)
    measured = {e: np.array([(pts[e][i] - f[0]) @ f[1] for i in rows]) for e, f in frames.items()
                if f is not None and np.all(np.isfinite(pts[e][rows]))}
    reason, heights = "", np.full(len(rows), np.nan)
    if not rows:
        reason = "no points named (pinch.points): every point as triangulated"
    elif len(measured) < params.min_demonstrations:
        reason = (f"{len(measured)} demonstrations grasp with the named points measured, need >= "
                  f"{params.min_demonstrations} to learn their height over the pinch: nothing moved")
    else:
        heights = np.median(np.stack(list(measured.values())), 0)
    out = {}
    for e in eids:
        f = frames.get(e)
        move = bool(rows) and f is not None and np.all(np.isfinite(heights))
        p = place_over_pinch(pts[e], rows, f[0], f[1], heights) if move else pts[e]
        out[e] = Output(arrays={"object_points": p},
                        attrs={"point_names": names, "moved": [names[i] for i in rows] if move else []})
    out[TASK_LEVEL] = Output(arrays={"height_m": heights}, attrs={"demonstrations": len(measured), "reason": reason})
    return out
