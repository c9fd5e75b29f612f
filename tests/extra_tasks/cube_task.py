"""A task defined outside sim_eval/ (the test tree only): put a cube into a tray. Registered through
``$EGOZERO_TASK_MODULES`` (tests/test_task_module.py); nothing under sim_eval/ names it."""
from __future__ import annotations

import cv2
import numpy as np

from sim_eval.tasks.base import (Geom, GraspSpec, Layout, ObjectSpec, Task, WorldState, down_rotation,
                                 pick_place_keyframes, pick_place_waypoints, place_apart, pose2d, yaw_nearest, yaw_of)
from sim_eval.world.textures import blobs

H = 0.02  # the cube's half size: 4 cm, a parallel gripper's 8 cm opening takes it with 2 cm to spare
CUBE = ObjectSpec("cube", "a cube", (Geom("box", (H, H, H), (0, 0, H), texture="cube"),),
                  {f"top_{k}": (sx * 0.6 * H, sy * 0.6 * H, 2 * H) for k, (sx, sy) in
                   enumerate(((-1, -1), (-1, 1), (1, 1), (1, -1)))} | {"top_c": (0.0, 0.0, 2 * H)},
                  radius=0.04, density=400.0)
TRAY = ObjectSpec("tray", "a tray",
                  (Geom("box", (0.08, 0.07, 0.004), (0, 0, 0.004), texture="tray"),
                   Geom("box", (0.004, 0.07, 0.012), (0.084, 0, 0.012), rgba=(0.3, 0.2, 0.1, 1)),
                   Geom("box", (0.004, 0.07, 0.012), (-0.084, 0, 0.012), rgba=(0.3, 0.2, 0.1, 1))),
                  {"centre": (0.0, 0.0, 0.008), "c_fl": (-0.06, -0.05, 0.008), "c_fr": (-0.06, 0.05, 0.008),
                   "c_br": (0.06, 0.05, 0.008), "c_bl": (0.06, -0.05, 0.008)},
                  movable=False, radius=0.1)


def _paint_cube(rng, n, size):
    img = (np.array([200, 60, 60]) * (0.7 + 0.4 * n)).clip(0, 255).astype(np.uint8)
    blobs(rng, img, 80, 3, 10, [(250, 250, 250), (30, 30, 30), (60, 60, 200)])
    cv2.rectangle(img, (0, 0), (size // 3, size // 3), (250, 220, 40), -1)  # a corner mark: no symmetry
    return img


def _paint_tray(rng, n, size):
    img = (np.array([120, 170, 120]) * (0.7 + 0.4 * n)).clip(0, 255).astype(np.uint8)
    blobs(rng, img, 120, 2, 8, [(250, 250, 250), (40, 40, 40), (200, 80, 40)])
    cv2.rectangle(img, (0, 0), (size - 1, size // 5), (40, 40, 120), -1)
    return img


class Cube(Task):
    name = "cube"
    description = "put the cube into the tray"
    objects = (CUBE, TRAY)
    looks = {"cube": _paint_cube, "tray": _paint_tray}
    grasp = GraspSpec("down", "thumb_index", pad_offset_m=0.025)
    horizon_steps = 90
    label_groups = {"cube": [f"cube/{k}" for k in CUBE.keypoints], "tray": [f"tray/{k}" for k in TRAY.keypoints]}

    def sample_layout(self, rng, table_height):
        (cx, cy), (tx, ty) = place_apart(rng, 2, [CUBE.radius, TRAY.radius])
        return Layout(table_height, {"cube": pose2d(cx, cy, rng.uniform(-0.5, 0.5), table_height),
                                     "tray": pose2d(tx, ty, rng.uniform(-0.3, 0.3), table_height)})

    def keyframes(self, layout, rng):
        T = layout.poses["cube"]
        pick = T[:3, 3] + [0, 0, H + 0.005]
        place = layout.poses["tray"][:3, 3] + [rng.normal(0, 0.01), rng.normal(0, 0.01), 0.008 + H + 0.005]
        return pick_place_keyframes(pick, place, "cube", rng, object_yaw=yaw_of(T))

    def success(self, layout, state: WorldState):
        c = np.linalg.inv(state.poses["tray"]) @ state.poses["cube"]
        inside = abs(c[0, 3]) < 0.08 and abs(c[1, 3]) < 0.07 and 0.0 < c[2, 3] < 0.02
        return bool(inside), "cube in the tray" if inside else f"cube at {np.round(c[:3, 3], 3)} (tray frame)"

    def oracle_plan(self, layout, T_world_tcp0):
        T = layout.poses["cube"]
        R = yaw_nearest(down_rotation(T[:3, 1]), T_world_tcp0[:3, :3])
        grasp = T[:3, 3] + [0, 0, 2 * H - 0.012]
        place = layout.poses["tray"][:3, 3] + [0, 0, 0.008 + 2 * H - 0.012 + 0.01]
        return pick_place_waypoints(grasp, R, place, 0.12)

    def moved_object(self, layout):
        return "cube"


TASK = Cube()
