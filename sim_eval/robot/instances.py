"""Novel object instances (the paper's object-generalisation claim): the task's objects with looks and sizes
never in a demonstration, for ``eval.instances=novel``.

Every object is scaled by one factor per object drawn from ``scale_range`` (geoms, keypoints, jointed parts,
keep-clear zones; a carried object's narrowest horizontal side stays within ``max_grip_m`` so the gripper's
8 cm opening still takes it with the labels' error to spare), and every look is drawn from another texture
seed and turned in hue. The demonstrations, the labels and the policy saw none of these."""
from __future__ import annotations

import copy
import dataclasses

import cv2
import numpy as np

from sim_eval.tasks.base import Geom, JointPart, ObjectSpec, Task
from sim_eval.world.textures import _noise

SCALE_RANGE = (0.85, 1.15)
MAX_GRIP_M = 0.06


def _scale3(v, s):
    return tuple(float(x) * s for x in v)


def _geom(g: Geom, s: float) -> Geom:
    return dataclasses.replace(g, size=_scale3(g.size, s), pos=_scale3(g.pos, s))


def _part(p: JointPart, s: float) -> JointPart:
    return dataclasses.replace(p, geoms=tuple(_geom(g, s) for g in p.geoms), origin=_scale3(p.origin, s),
                               keypoints={k: _scale3(v, s) for k, v in p.keypoints.items()},
                               sites={k: _scale3(v, s) for k, v in p.sites.items()})


def _narrowest(o: ObjectSpec) -> float:
    g = o.geoms[0]
    return 2 * min(g.size[:2]) if g.type in ("box", "ellipsoid") else 2 * g.size[0]


def _look(painter, seed: int, hue: int):
    def paint(rng, n, size):
        r2 = np.random.default_rng([seed, int(rng.integers(1 << 30))])
        img = painter(r2, _noise(r2, size)[..., None], size)
        hsv = cv2.cvtColor(np.ascontiguousarray(img), cv2.COLOR_RGB2HSV)
        hsv[..., 0] = ((hsv[..., 0].astype(int) + hue) % 180).astype(np.uint8)
        return cv2.cvtColor(hsv, cv2.COLOR_HSV2RGB)

    return paint


def novel_instance(task: Task, rng: np.random.Generator) -> Task:
    """A copy of ``task`` whose objects look and measure otherwise (the same names, keypoints scaled)."""
    objects = []
    for o in task.objects:
        s = float(rng.uniform(*SCALE_RANGE))
        if o.movable:
            s = min(s, MAX_GRIP_M / _narrowest(o)) if _narrowest(o) * s > MAX_GRIP_M else s
        objects.append(dataclasses.replace(
            o, geoms=tuple(_geom(g, s) for g in o.geoms), keypoints={k: _scale3(v, s) for k, v in o.keypoints.items()},
            parts=tuple(_part(p, s) for p in o.parts), radius=o.radius * s,
            keep_clear=tuple((x * s, y * s, r * s) for x, y, r in o.keep_clear)))
    seed, hue = int(rng.integers(1 << 30)), int(rng.integers(20, 160))
    novel = copy.copy(task)
    novel.objects = tuple(objects)
    novel.looks = {k: _look(p, seed, hue) for k, p in task.looks.items()}
    return novel
