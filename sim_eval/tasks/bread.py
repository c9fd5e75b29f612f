"""bread: put a slice of bread on a plate (the paper's section 4.1; real robot 11/15)."""
from __future__ import annotations

import cv2
import numpy as np

from sim_eval.world.textures import blobs

from .base import (Geom, GraspSpec, Layout, ObjectSpec, Task, WorldState, down_rotation, pick_place_keyframes,
                   pick_place_waypoints, place_apart, pose2d, yaw_nearest, yaw_of)

# a 10 x 5 cm slice (half a slice): a parallel gripper (8 cm opening) closes across its width with +-1.5 cm
# to spare, which the hand labels' error (1-2 cm, as the paper's) needs
BREAD = ObjectSpec(
    "bread", "a slice of bread",
    (Geom("box", (0.05, 0.025, 0.008), (0, 0, 0.008), texture="bread"),
     # the raised crust along one long edge, as on a real slice: the slice has no rotational symmetry
     Geom("box", (0.05, 0.0055, 0.0025), (0.0, 0.0195, 0.0185), rgba=(0.42, 0.24, 0.09, 1.0))),
    {"corner_fl": (-0.05, -0.025, 0.016), "corner_fr": (-0.05, 0.025, 0.016), "corner_bl": (0.05, -0.025, 0.016),
     "corner_br": (0.05, 0.025, 0.016), "centre": (0.0, 0.0, 0.016), "edge_f": (-0.05, 0.0, 0.016)},
    radius=0.06, density=300.0,  # a slice of bread is light
)
PLATE = ObjectSpec(
    "plate", "a plate",
    (Geom("cylinder", (0.11, 0.005), (0, 0, 0.005), texture="plate"),),
    {"centre": (0, 0, 0.01), "rim_n": (0.1, 0, 0.01), "rim_s": (-0.1, 0, 0.01), "rim_e": (0, 0.1, 0.01),
     "rim_w": (0, -0.1, 0.01)},
    movable=False, radius=0.11,
)


def _paint_bread(rng, n, size):
    base = np.array([222, 184, 120]) * (0.75 + 0.35 * n)
    img = base.clip(0, 255).astype(np.uint8)
    blobs(rng, img, 40, size // 40, size // 14, [(150, 110, 60), (245, 225, 185), (110, 75, 35)])
    cv2.rectangle(img, (0, 0), (size - 1, size - 1), (115, 70, 30), size // 14)
    # the crust is thick on one side only, as on a real slice: the slice has no rotational symmetry
    cv2.rectangle(img, (0, 0), (size - 1, size // 6), (90, 50, 20), -1)
    return img


def _paint_plate(rng, n, size):
    img = np.full((size, size, 3), 235, np.uint8)
    for r in range(size // 2, 8, -size // 12):
        cv2.circle(img, (size // 2, size // 2), r, (40, 70, 160), 2, lineType=cv2.LINE_AA)
    blobs(rng, img, 40, 3, 9, [(40, 70, 160), (200, 60, 60), (60, 140, 80)])
    # a printed motif on one side (plates are decorated): it fixes the plate's rotation
    cv2.ellipse(img, (size // 2, size // 2), (size // 2 - 4, size // 2 - 4), 0, -35, 35, (200, 40, 40), size // 10)
    cv2.circle(img, (size // 2 + size // 5, size // 2), size // 14, (30, 30, 30), -1, lineType=cv2.LINE_AA)
    return img


class Bread(Task):
    name = "bread"
    description = "put a slice of bread on a plate"
    objects = (BREAD, PLATE)
    looks = {"bread": _paint_bread, "plate": _paint_plate}
    # the TCP is at the pads' tips; the pads reach 2 cm back from it. A person pinches the slice on its top
    # face (1.6 cm up)
    grasp = GraspSpec("down", "thumb_index", pad_offset_m=0.030)
    horizon_steps = 90  # control steps at 10 Hz (the demonstrations take 6-9 s)
    label_groups = {"bread": ["bread/corner_fl", "bread/corner_fr", "bread/corner_bl", "bread/corner_br",
                              "bread/centre", "bread/edge_f"],
                    "plate": ["plate/centre", "plate/rim_n", "plate/rim_s", "plate/rim_e", "plate/rim_w"]}
    paper = {"vision": 0, "affordance": 0, "no_augmentation": 0, "mono_depth": 0, "egozero": 11, "privileged": None}

    def sample_layout(self, rng, table_height):
        (bx, by), (px, py) = place_apart(rng, 2, [BREAD.radius, PLATE.radius])
        return Layout(table_height, {"bread": pose2d(bx, by, rng.uniform(-np.pi, np.pi), table_height),
                                     "plate": pose2d(px, py, rng.uniform(-np.pi, np.pi), table_height)})

    def keyframes(self, layout, rng):
        Tb, Tp = layout.poses["bread"], layout.poses["plate"]
        # pinch the slice at a point on its top surface (grasp point varies per person): along the slice's
        # length anywhere, across its width at the middle: thumb on one long edge, index on the other
        local = np.array([rng.uniform(-0.025, 0.025), rng.normal(0, 0.003), 0.016])
        pick = Tb[:3, :3] @ local + Tb[:3, 3]
        offset = pick - Tb[:3, 3]
        place = Tp[:3, 3] + [rng.normal(0, 0.015), rng.normal(0, 0.015), 0.011] + [offset[0], offset[1], 0.0]
        place[2] = Tp[2, 3] + 0.010 + 0.016
        return pick_place_keyframes(pick, place, "bread", rng, object_yaw=yaw_of(Tb))

    def success(self, layout, state: WorldState):
        b, p = state.poses["bread"][:3, 3], state.poses["plate"][:3, 3]
        d = float(np.hypot(*(b[:2] - p[:2])))
        if d > 0.11 - 0.03:
            return False, f"bread centre {100 * d:.1f} cm from the plate centre"
        if not (p[2] + 0.005 < b[2] < p[2] + 0.05):
            return False, "bread not resting on the plate"
        return True, "bread on plate"

    def oracle_plan(self, layout, T_world_tcp0):
        Tb, Tp = layout.poses["bread"], layout.poses["plate"]
        R = yaw_nearest(down_rotation(Tb[:3, 1]), T_world_tcp0[:3, :3])  # close across the slice's width
        grasp = Tb[:3, 3] + [0, 0, 0.004]  # the TCP is at the pads' tips
        place = Tp[:3, 3] + [0, 0, 0.010 + 0.004 + 0.008]
        return pick_place_waypoints(grasp, R, place, 0.12)

    def moved_object(self, layout):
        return "bread"


TASK = Bread()
