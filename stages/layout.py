"""How a task's objects sit relative to each other, learnt from a store's source demonstrations: the
distance between each pair of objects' point centroids, its median and spread over the demonstrations.

A rack and the books standing in it keep their distances to within millimetres (``rigid_groups``: such
objects then make one shape together, ``sim_eval.robot.perception.store_shapes``); a book and the rack it
goes into are placed apart by a few centimetres' spread or more. The figures come from the demonstrations
(the data), not from the simulator's generating layout."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .shapes import ObjectShape, object_shapes, objects_of


@dataclass(frozen=True)
class LayoutPrior:
    objects: tuple[str, ...]  # (G,)
    median_m: np.ndarray  # (G, G) median centroid distance
    spread_m: np.ndarray  # (G, G) normal-scaled MAD of it, at least ``min_spread_m``
    demonstrations: int


def layout_prior(point_sets: np.ndarray, names: list[str], min_spread_m: float = 0.01) -> LayoutPrior:
    """From ``point_sets`` (E, N, 3), each demonstration's points in any one frame per demonstration (NaN: not
    measured), named ``names`` (N,): per pair of objects, the median and the spread (1.4826 MAD, floored at
    ``min_spread_m``: the points' own error) of their centroid distance over the demonstrations that
    measured both."""
    P = np.asarray(point_sets, float)
    objs = objects_of(names)
    C = np.stack([np.nanmean(P[:, idx], axis=1) for idx in objs.values()], 1)  # (E, G, 3)
    D = np.linalg.norm(C[:, :, None] - C[:, None], axis=-1)  # (E, G, G)
    with np.errstate(all="ignore"):
        med = np.nanmedian(D, axis=0)
        mad = 1.4826 * np.nanmedian(np.abs(D - med), axis=0)
    return LayoutPrior(tuple(objs), np.nan_to_num(med), np.maximum(np.nan_to_num(mad), min_spread_m), len(P))


def rigid_groups(prior: LayoutPrior, max_spread_m: float = 0.015) -> list[tuple[str, ...]]:
    """The sets of two or more objects that keep their mutual distances within ``max_spread_m`` over the
    demonstrations (connected through such pairs): a rack and the books standing in it."""
    from scipy.sparse.csgraph import connected_components

    _, label = connected_components(prior.spread_m <= max_spread_m, directed=False)
    comps = [np.flatnonzero(label == c) for c in np.unique(label)]
    return [tuple(prior.objects[k] for k in comp) for comp in sorted(comps, key=lambda c: c[0]) if len(comp) > 1]


def shapes_with_groups(point_sets: np.ndarray, names: list[str], max_spread_m: float = 0.015) -> dict[str, ObjectShape]:
    """Each object's mean shape (``stages.shapes.object_shapes``), then one shape per ``rigid_groups`` set
    of objects (keyed ``rack+near+far``), after them: ``stages.shapes.complete`` fits the group after each
    object's own, so a whole object matched elsewhere is put back where the others of its group say it is.
    A group's shape is kept only where every point of the aligned demonstrations lies within
    ``max_spread_m`` of it (median): equal distances do not make a rigid layout (an object placed on
    either side of another, mirrored, keeps its distance)."""
    shapes = object_shapes(point_sets, names)
    for group in rigid_groups(layout_prior(point_sets, names), max_spread_m):
        joined = ["+".join(group) + "/" + n if n.split("/", 1)[0] in group else n for n in names]
        shapes.update({k: v for k, v in object_shapes(point_sets, joined).items()
                       if "+" in k and float(np.max(v.spread_m)) <= max_spread_m})
    return shapes
