"""``outliers`` (fan-in): reject demonstrations whose object points are implausible, by the MAD rule.

For each object point n and demonstration d: the distance from a reference on the human's hand to the
point, ``reference``:

- ``"first_grasp"`` (the default, the release's code): the fingertip midpoint at the first grasp. For the
  grasped object's points this is a short, tight distance; for the other objects' points it is the layout
  itself, and where the layouts have modes (the broom's basket left or right of its board) a correct
  demonstration of the rarer mode is beyond the threshold.
- ``"closest_fingertip"`` (the paper's text: "more than 1 median absolute deviation distance from the
  closest human fingertip point"): the smallest distance from the point to either fingertip over the whole
  demonstration, which is short for every point the hand works at, whatever the layout.

Over demonstrations, threshold_n = median_n + ``k`` * MAD_n (normal-scaled, x1.4826). A
demonstration is dropped when ``min_points`` or more of its points exceed their threshold (the release:
k = 1, 2 points). Not in the paper: a point named in ``decisive`` drops the demonstration alone when it exceeds
its threshold. The grasped object's point is the one to name: its distance to the grasp is short and tight,
and an object labelled by that one point (a fruit's top) never makes 2 points. Every rejection is listed with
its reason.

The rule needs a sample: below ``min_demonstrations`` the median and MAD of so few distances say little (the
MAD's standard error is about 0.8 / sqrt(D) of itself; with 3 demonstrations and k = 1 a good one goes out by
chance), so it keeps every demonstration and says so (task-level attrs ``skipped``, the dataset report).

Outputs: per episode distances (N,) and exceed (N,); task level: thresholds (N,), median (N,), mad (N,),
attrs rejected {episode: reason}.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from pipeline.stage import TASK_LEVEL, Output, stage

MAD_TO_SIGMA = 1.4826
REFERENCES = ("first_grasp", "closest_fingertip")


@dataclass(frozen=True)
class MadParams:
    k: float = 1.0
    min_points: int = 2
    enabled: bool = True
    # not in the paper (its datasets hold 100+ demonstrations): below this the rule keeps every demonstration
    min_demonstrations: int = 10
    reference: str = "first_grasp"  # or "closest_fingertip" (the paper's text); see the module docstring
    decisive: tuple[str, ...] = ()  # point names any one of which beyond its threshold drops a demonstration

    def __post_init__(self) -> None:
        if self.reference not in REFERENCES:
            raise ValueError(f"outliers.reference must be one of {REFERENCES}, got {self.reference!r}")


def grasp_midpoint(actions: np.ndarray, first_grasp: int | None) -> np.ndarray:
    i = first_grasp if first_grasp is not None else len(actions) - 1
    return 0.5 * (actions[i, :3] + actions[i, 3:6])


def hand_distances(object_points: np.ndarray, actions: np.ndarray, first_grasp: int | None,
                   reference: str) -> np.ndarray:
    """object_points (N, 3), actions (T, >= 6) (thumb xyz, index xyz, ...), same frame -> distances (N,), metres."""
    if reference == "first_grasp":
        return np.linalg.norm(object_points - grasp_midpoint(actions, first_grasp), axis=1)
    tips = np.concatenate([actions[:, 0:3], actions[:, 3:6]])  # (2T, 3)
    return np.linalg.norm(object_points[:, None] - tips[None], axis=2).min(1)


def mad_reject(dist: np.ndarray, k: float, min_points: int, decisive: np.ndarray | None = None
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """dist (D, N) -> (rejected (D,), exceed (D, N), threshold (N,), mad (N,)). ``decisive`` (N,) bool: the
    points that reject a demonstration alone."""
    med = np.median(dist, 0)
    mad = MAD_TO_SIGMA * np.median(np.abs(dist - med), 0)
    thr = med + k * mad
    exceed = dist > thr
    rejected = exceed.sum(1) >= min_points
    if decisive is not None:
        rejected |= (exceed & decisive[None]).any(1)
    return rejected, exceed, thr, mad


@stage("outliers", upstream=("episode",), params=MadParams, fan_in=True)
def outliers(inputs, params: MadParams) -> dict[str, Output]:
    eids = sorted(inputs)
    names = inputs[eids[0]]["episode"].attrs["point_names"] if eids else []
    dist = np.array([hand_distances(np.asarray(inputs[e]["episode"]["object_points"]),
                                    np.asarray(inputs[e]["episode"]["actions"]),
                                    inputs[e]["episode"].attrs["first_grasp"], params.reference)
                     for e in eids]).reshape(len(eids), len(names))
    skipped = None
    unknown = [n for n in params.decisive if n not in names]
    if unknown and eids:
        raise ValueError(f"outliers.decisive names {unknown}, not among the episodes' points {names}")
    decisive = np.array([n in params.decisive for n in names], bool)
    if params.enabled and len(eids) >= max(params.min_demonstrations, 3):
        rejected, exceed, thr, mad = mad_reject(dist, params.k, params.min_points, decisive)
    else:
        if params.enabled:
            skipped = (f"MAD rule not applied: {len(eids)} demonstrations < outliers.min_demonstrations = "
                       f"{params.min_demonstrations}; every demonstration kept")
        rejected, exceed = np.zeros(len(eids), bool), np.zeros_like(dist, bool)
        thr, mad = np.full(len(names), np.inf), np.zeros(len(names))
    out, reasons = {}, {}
    for i, e in enumerate(eids):
        why = None
        if rejected[i]:
            pts = [f"{names[n]} {100 * dist[i, n]:.1f} cm > {100 * thr[n]:.1f} cm" for n in np.nonzero(exceed[i])[0]]
            alone = "" if exceed[i].sum() >= params.min_points else ", a decisive point"
            why = (f"MAD rule: {int(exceed[i].sum())} points beyond median + {params.k} MAD{alone} "
                   f"({'; '.join(pts)})")
            reasons[e] = why
        out[e] = Output(arrays={"distance": dist[i], "exceed": exceed[i]}, drop=why)
    attrs = {"rejected": reasons, "episodes": len(eids), "point_names": names}
    if skipped:  # only then: a store built where the rule applies keeps its content key
        attrs["skipped"] = skipped
    out[TASK_LEVEL] = Output(arrays={"threshold": thr, "median": np.median(dist, 0) if len(eids) else thr, "mad": mad},
                             attrs=attrs)
    return out
