"""fruit: put the named fruit (lemon, lime or tangerine) into the bowl (the paper's section 4.1; real robot
11/15)."""
from __future__ import annotations

import cv2
import numpy as np

from sim_eval.world.textures import blobs

from .base import (Geom, GraspSpec, Layout, ObjectSpec, Task, WorldState, down_rotation, pick_place_keyframes,
                   pick_place_waypoints, place_apart, pose2d, yaw_nearest, yaw_of)


def _fruit(name, prompt, size):
    return ObjectSpec(name, prompt, (Geom("ellipsoid", size, (0, 0, size[2]), texture=name),),
                      {"top": (0, 0, 2 * size[2])}, radius=max(size[:2]),  # a surface point: the centre is never seen
                      density=900.0)  # fruit is about water


# small fruit: a parallel gripper with an 8 cm opening takes them across with >= 1.2 cm to spare
LEMON = _fruit("lemon", "a lemon", (0.035, 0.025, 0.025))
LIME = _fruit("lime", "a lime", (0.024, 0.024, 0.023))
TANGERINE = _fruit("tangerine", "a tangerine", (0.028, 0.028, 0.024))
_BOWL_WALLS = tuple(
    Geom("box", (0.008, 0.04, 0.03), (0.1 * np.cos(a), 0.1 * np.sin(a), 0.035), texture=f"bowl_wall{k}",
         euler=(0, 0, a))
    for k, a in enumerate(np.linspace(0, 2 * np.pi, 12, endpoint=False)))  # 12 looks, as on a printed bowl


def _bowl_wall_points() -> dict[str, tuple[float, float, float]]:
    """Four points on the bowl's walls, 3 cm below the rim: on the inner faces of the two far walls (30 deg
    either side of +x, away from the person) and the outer faces of the two near ones (150 and 210 deg), the
    faces the head camera sees. Rim points sat on the walls' top edges, whose patches are half background."""
    out = {}
    for name, deg, r in (("far_l", 30, 0.092), ("far_r", -30, 0.092), ("near_l", 150, 0.108), ("near_r", 210, 0.108)):
        a = np.radians(deg)
        out[name] = (round(r * np.cos(a), 6), round(r * np.sin(a), 6), 0.04)
    return out


BOWL = ObjectSpec(
    "bowl", "a bowl",
    (Geom("cylinder", (0.1, 0.005), (0, 0, 0.005), texture="bowl"),) + _BOWL_WALLS,
    {"centre": (0, 0, 0.01), **_bowl_wall_points()},
    movable=False, radius=0.115,
)
FRUITS = ("lemon", "lime", "tangerine")
# The bowl's 12 walls repeat every 30 deg: a yaw beyond half that period looks like another yaw, and its
# rim points (named in the bowl's own frame) could not be told from their neighbours' by any camera. The
# paper varies the bowl's position, not its orientation; as the oven's, its yaw stays within a range.
BOWL_YAW_RANGE = np.radians(15.0)
_COLOURS = {"lemon": (240, 215, 50), "lime": (90, 170, 50), "tangerine": (245, 130, 30)}


def _paint_fruit(kind):
    col = _COLOURS[kind]

    def paint(rng, n, size):
        img = (np.array(col) * (0.75 + 0.35 * n)).clip(0, 255).astype(np.uint8)
        blobs(rng, img, 160, 1, 4, [tuple(int(0.7 * c) for c in col), tuple(min(255, int(1.15 * c)) for c in col)])
        return img

    return paint


def _paint_wall(k):  # each of the 12 walls its own colour, as on a printed bowl
    def paint(rng, n, size):
        hue = np.array([[[int(180 * k / 12), 200, 220]]], np.uint8)
        col = cv2.cvtColor(hue, cv2.COLOR_HSV2RGB)[0, 0].astype(float)
        img = (np.array([70, 120, 190]) * (0.8 + 0.3 * n)).clip(0, 255).astype(np.uint8)
        img[: size // 2] = (col * (0.8 + 0.3 * n[: size // 2])).clip(0, 255).astype(np.uint8)
        blobs(rng, img, 30, 3, 9, [(240, 240, 240), (30, 30, 40), tuple(int(c) for c in col)])
        return img

    return paint


def _paint_bowl(rng, n, size):
    img = (np.array([70, 120, 190]) * (0.8 + 0.3 * n)).clip(0, 255).astype(np.uint8)
    blobs(rng, img, 60, 3, 8, [(240, 240, 240), (30, 60, 120), (240, 200, 60)])
    cv2.rectangle(img, (0, 0), (size // 3, size - 1), (240, 240, 240), -1)  # a white band: fixes the rotation
    blobs(rng, img, 20, 4, 10, [(200, 40, 40), (30, 60, 120)])
    return img


class Fruit(Task):
    name = "fruit"
    description = "put the named fruit into the bowl"
    objects = (LEMON, LIME, TANGERINE, BOWL)
    looks = {**{f: _paint_fruit(f) for f in FRUITS}, **{f"bowl_wall{k}": _paint_wall(k) for k in range(12)},
             "bowl": _paint_bowl}
    grasp = GraspSpec("down", "thumb_index", pad_offset_m=0.025)  # a person pinches a fruit 5 mm above its middle
    horizon_steps = 100
    label_groups = {"lemon": ["lemon/top"], "lime": ["lime/top"], "tangerine": ["tangerine/top"],
                    "bowl": ["bowl/centre", "bowl/far_l", "bowl/far_r", "bowl/near_l", "bowl/near_r"]}
    prompt_objects = list(FRUITS)
    # the bowl is a 3D object seen from a different side in each demonstration, and one view's homography
    # cannot carry its points to another side (measured on 16 demonstrations: the bowl's correspondence error
    # 11.1 px with the one reference, 2.0 px with the best of 8 views by region correlation)
    extra_views = (("bowl",), 7)
    paper = {"vision": 0, "affordance": 7, "no_augmentation": 0, "mono_depth": 0, "egozero": 11, "privileged": None}

    def sample_layout(self, rng, table_height):
        specs = [LEMON, LIME, TANGERINE, BOWL]
        pts = place_apart(rng, 4, [s.radius for s in specs], min_gap=0.04)
        yaws = [rng.uniform(-np.pi, np.pi) for _ in specs]  # drawn for every object: the stream stays as it was
        yaws[specs.index(BOWL)] *= BOWL_YAW_RANGE / np.pi
        poses = {s.name: pose2d(x, y, yaw, table_height) for s, (x, y), yaw in zip(specs, pts, yaws)}
        return Layout(table_height, poses, target=str(rng.choice(FRUITS)))

    def prompt(self, layout):
        return f"put the {layout.target} into the bowl"

    def keyframes(self, layout, rng):
        spec = self.spec(layout.target)
        T = layout.poses[layout.target]
        pick = T[:3, 3] + [0, 0, spec.geoms[0].size[2] + 0.005]  # the fruit's middle (ellipsoid centre)
        bowl = layout.poses["bowl"][:3, 3]
        place = bowl + [rng.normal(0, 0.02), rng.normal(0, 0.02), 0.01 + (pick[2] - T[2, 3])]
        # the lemon is pinched across its narrow axis; the round fruits any way
        oyaw = yaw_of(T) if layout.target == "lemon" else None
        return pick_place_keyframes(pick, place, layout.target, rng, lift=0.15, object_yaw=oyaw)

    def success(self, layout, state: WorldState):
        poses = state.poses
        bowl = poses["bowl"][:3, 3]
        inside = {f: bool(np.hypot(*(poses[f][:3, 3][:2] - bowl[:2])) < 0.085 and poses[f][2, 3] < bowl[2] + 0.06)
                  for f in FRUITS}
        if not inside[layout.target]:
            return False, f"{layout.target} not in the bowl"
        wrong = [f for f in FRUITS if f != layout.target and inside[f]]
        if wrong:
            return False, f"wrong fruit in the bowl: {wrong}"
        return True, f"{layout.target} in the bowl"

    def oracle_plan(self, layout, T_world_tcp0):
        R0 = T_world_tcp0[:3, :3]
        Tf = layout.poses[layout.target]
        spec = self.spec(layout.target)
        axis = Tf[:3, 1] if layout.target == "lemon" else R0[:3, 1]  # the lemon across its narrow axis
        R = yaw_nearest(down_rotation(axis), R0)
        grasp = Tf[:3, 3] + [0, 0, spec.geoms[0].size[2] - 0.010]
        place = layout.poses["bowl"][:3, 3] + [0, 0, 0.095]
        return pick_place_waypoints(grasp, R, place, 0.15)

    def moved_object(self, layout):
        return layout.target


TASK = Fruit()
