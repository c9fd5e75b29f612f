"""book: pick up a book and insert it into a rack, between two books (the paper's section 4.1; real robot 9/15).

The rack stands on the table with its row of books running away from the person (rack frame +x): a low lip
at the near end, a backboard at the far end, and two free books standing in it with an empty slot between
them, the book's thickness plus 12 mm wide. The covers face the person, so the head camera sees the book's
cover, the near neighbour's cover above the lip and the far neighbour's cover above the near one (a
spine, 3 cm wide, is 8-9 px at 512 px: narrower than a tracking patch).

The book stands upright on the table in the orientation it will have in the slot (the rack's yaw): the
controller holds the wrist's yaw while the gripper is closed (``GraspSpec.hold_yaw_closed``; the paper's
action space has no orientation at all, and its book and shelf vary in position only). The book takes the
pads' yaw as they close, so the wrist's yaw is read from the open hand (``yaw_source="last_open"``): a yaw
error of 4.6 deg turns the book's 15 cm width across the 12 mm clearance. The far neighbour is taller than
the near one: the gripper's far finger, outside the book's far cover, comes to rest on the far neighbour's
top as the book reaches the rack's base, and the book is let go there (it drops the last 1-2 cm between its
neighbours).
"""
from __future__ import annotations

import cv2
import numpy as np

from geometry.se3 import make_T

from sim_eval.world.textures import blobs

from sim_eval.world.hand import HandShape, keypoints_palm, palm_rotation

from .base import (PREGRASP_CLOSURE, Geom, GraspSpec, Keyframe, Layout, ObjectSpec, Task, Waypoint, WorldState,
                   approach_yaw, down_rotation, pose2d, yaw_nearest, yaw_of)

# the book: 3 x 15 x 21 cm (thickness along its x, width along y, height z), 0.5 kg
BOOK_T, BOOK_W, BOOK_H = 0.030, 0.150, 0.210
CLEARANCE = 0.012  # the slot is the book's thickness plus this (12 mm: a vertical drop went in with sideways errors up to 15 mm)
BASE_TOP = 0.015  # the rack's base board, 1.5 cm thick
NEAR_H, FAR_H = 0.140, 0.200  # the neighbours' heights: the far one taller (the far finger stops on it)
NB_T = 0.030  # both neighbours' thickness
_GAP = 0.0005  # each neighbour stands this far off its wall at the start (no initial penetration)
INNER = BOOK_T + CLEARANCE + 2 * NB_T + 2 * _GAP  # the rack's inner length between its walls (x)
_WALL_T = 0.012
LIP_H = 0.070  # the near lip's height above the base
NEAR_X = -INNER / 2 + _GAP + NB_T / 2  # neighbour centres (rack frame x)
FAR_X = INNER / 2 - _GAP - NB_T / 2


def _cover(x: float, w: float, z0: float, z1: float) -> list[tuple[float, float, float]]:
    return [(x, -w, z0), (x, w, z0), (x, w, z1), (x, -w, z1)]


BOOK = ObjectSpec(
    "book", "a book",
    (Geom("box", (BOOK_T / 2, BOOK_W / 2, BOOK_H / 2), (0, 0, BOOK_H / 2), texture="book"),),
    # on the near cover (the face the person sees), inset 2.5 cm from its edges, and its middle
    {"cover_tl": (-BOOK_T / 2, -0.05, 0.185), "cover_tr": (-BOOK_T / 2, 0.05, 0.185),
     "cover_bl": (-BOOK_T / 2, -0.05, 0.06), "cover_br": (-BOOK_T / 2, 0.05, 0.06),
     "cover_c": (-BOOK_T / 2, 0.0, 0.12)},
    radius=0.08, density=0.5 / (BOOK_T * BOOK_W * BOOK_H),
)
RACK = ObjectSpec(
    "rack", "a book rack",
    (Geom("box", (INNER / 2 + _WALL_T, 0.10, BASE_TOP / 2), (0, 0, BASE_TOP / 2), texture="rack"),
     Geom("box", (_WALL_T / 2, 0.10, LIP_H / 2), (-INNER / 2 - _WALL_T / 2, 0, BASE_TOP + LIP_H / 2), texture="rack"),
     Geom("box", (_WALL_T / 2, 0.10, 0.06), (INNER / 2 + _WALL_T / 2, 0, BASE_TOP + 0.06), texture="rack")),
    # on the lip's front face (the person's side), 3 cm below its top
    {"lip_l": (-INNER / 2 - _WALL_T, -0.07, BASE_TOP + LIP_H - 0.03),
     "lip_r": (-INNER / 2 - _WALL_T, 0.07, BASE_TOP + LIP_H - 0.03),
     "lip_c": (-INNER / 2 - _WALL_T, 0.0, BASE_TOP + LIP_H - 0.02)},
    movable=False, radius=0.12,
)
# the neighbours' frames: origin at their bottom centre, standing on the rack's base
NEAR = ObjectSpec(
    "near", "the book at the front of the rack",
    (Geom("box", (NB_T / 2, 0.07, NEAR_H / 2), (0, 0, NEAR_H / 2), texture="book_near"),),
    # on its near cover, above the lip (the lip hides its lower half)
    {"cover_l": (-NB_T / 2, -0.045, 0.115), "cover_r": (-NB_T / 2, 0.045, 0.115), "cover_c": (-NB_T / 2, 0.0, 0.095)},
    radius=0.07, density=600.0,
)
FAR = ObjectSpec(
    "far", "the book at the back of the rack",
    (Geom("box", (NB_T / 2, 0.08, FAR_H / 2), (0, 0, FAR_H / 2), texture="book_far"),),
    # on its near cover (the slot's far side), above the near neighbour's top
    {"cover_l": (-NB_T / 2, -0.05, 0.175), "cover_r": (-NB_T / 2, 0.05, 0.175), "cover_c": (-NB_T / 2, 0.0, 0.16)},
    radius=0.08, density=600.0,
)


def _near_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    """The near neighbour's cover above the lip (object frame)."""
    return _cover(-NB_T / 2, 0.07, LIP_H, NEAR_H)


def _far_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    """The far neighbour's cover above the near neighbour's top (object frame)."""
    return _cover(-NB_T / 2, 0.08, NEAR_H - 0.01, FAR_H)


def _book_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    return _cover(-BOOK_T / 2, BOOK_W / 2, 0.0, BOOK_H)


def _lip_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    x = -INNER / 2 - _WALL_T
    return _cover(x, 0.10, BASE_TOP, BASE_TOP + LIP_H)


def _paint_cover(base_rgb, band_rgb, marks):
    """A book cover: a colour, a title band, print; ``marks`` fix its orientation."""

    def paint(rng, n, size):
        img = (np.array(base_rgb) * (0.75 + 0.35 * n)).clip(0, 255).astype(np.uint8)
        cv2.rectangle(img, (0, size // 6), (size - 1, size // 3), band_rgb, -1)
        blobs(rng, img, 50, 2, 7, marks)
        cv2.circle(img, (size // 4, 2 * size // 3), size // 9, band_rgb, -1, lineType=cv2.LINE_AA)
        cv2.rectangle(img, (size // 2, size // 2), (size - size // 8, size - size // 8), marks[0], size // 40)
        return img

    return paint


def _paint_rack(rng, n, size):
    img = (np.array([160, 110, 60]) * (0.75 + 0.4 * n)).clip(0, 255).astype(np.uint8)
    for k in range(10):  # wood grain
        y = int(rng.uniform(0, size))
        cv2.line(img, (0, y), (size - 1, y + int(rng.normal(0, 8))), (120, 80, 40), 2, lineType=cv2.LINE_AA)
    blobs(rng, img, 40, 2, 6, [(90, 60, 30), (200, 160, 110), (240, 240, 240)])
    cv2.rectangle(img, (0, 0), (size // 5, size - 1), (60, 40, 25), -1)  # a dark band: fixes the rotation
    return img


def open_pinch_yaw(closing_yaw: float, natural_yaw: float, pitch: float, closure: float = 0.1) -> float:
    """The hand yaw (finger direction, rad) at which the nearly open hand's thumb -> index direction, seen from
    above, points along ``closing_yaw``; of the two, the one nearer ``natural_yaw``. The hand's obliquity
    depends on its pitch and closure (-30 to -41 deg at 0.1 closure, the tips 7.5-8 cm apart, at pitches 0.8-1.1 rad, against the -35 deg of
    ``PINCH_AXIS_YAW`` at 0.35 closure): a person about to pinch a book's top edge holds the open fingers
    square to it, and the robot reads its closing axis from that open hand (``GraspSpec.yaw_source``)."""
    kp = keypoints_palm(HandShape(1.0), closure)
    v = palm_rotation(0.0, pitch) @ (kp[8] - kp[4])
    yaw0 = closing_yaw - float(np.arctan2(v[1], v[0]))
    return float(yaw0 + np.round((natural_yaw - yaw0) / np.pi) * np.pi)


def rack_T(T_world_rack: np.ndarray, x: float) -> np.ndarray:
    """T_world_object of a neighbour standing on the base at rack-frame x."""
    return T_world_rack @ make_T(np.eye(3), [x, 0.0, BASE_TOP])


def _tilt_deg(T: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip(T[2, 2], -1.0, 1.0))))


class Book(Task):
    name = "book"
    description = "pick up the book and put it into the rack, between the two books"
    objects = (BOOK, RACK, NEAR, FAR)
    looks = {"book": _paint_cover((40, 80, 150), (230, 200, 60), [(240, 240, 240), (20, 20, 40), (200, 50, 40)]),
             "book_near": _paint_cover((170, 40, 40), (240, 240, 230), [(30, 30, 30), (250, 200, 80), (60, 120, 60)]),
             "book_far": _paint_cover((50, 130, 70), (30, 30, 30), [(250, 250, 250), (230, 150, 40), (40, 40, 120)]),
             "rack": _paint_rack}
    # a person pinches the book's top edge, the fingertips 1.2-2.2 cm below it; the pads (2 cm tall, the TCP
    # at their tips) go 1 cm further down
    grasp = GraspSpec("down", "thumb_index", pad_offset_m=0.010, yaw_source="last_open")
    horizon_steps = 130  # control steps at 10 Hz (the demonstrations take 6-11 s; the arm lifts the book 27 cm)
    label_groups = {"book": [f"book/{k}" for k in BOOK.keypoints], "rack": [f"rack/{k}" for k in RACK.keypoints],
                    "near": [f"near/{k}" for k in NEAR.keypoints], "far": [f"far/{k}" for k in FAR.keypoints]}
    # each group a planar face: the matcher's homography holds on it
    part_outlines = {"book": ("book", _book_outline), "rack": ("rack", _lip_outline),
                     "near": ("near", _near_outline), "far": ("far", _far_outline)}
    paper = {"vision": 0, "affordance": 5, "no_augmentation": 0, "mono_depth": 0, "egozero": 9, "privileged": None}

    def sample_layout(self, rng, table_height):
        yaw = rng.uniform(-0.35, 0.35)  # the rack faces the person, give or take 20 deg
        rx, ry = rng.uniform(0.06, 0.14), rng.uniform(-0.18, 0.18)
        # the book nearer the person and to one side of the rack: it never stands in front of the rack
        side = -np.sign(ry) if abs(ry) > 0.05 else rng.choice([-1.0, 1.0])
        bx, by = rng.uniform(-0.10, 0.0), ry + side * rng.uniform(0.20, 0.28)
        T_rack = pose2d(rx, ry, yaw, table_height)
        return Layout(table_height, {"book": pose2d(bx, by, yaw, table_height), "rack": T_rack,
                                     "near": rack_T(T_rack, NEAR_X), "far": rack_T(T_rack, FAR_X)})

    def slot_T(self, layout: Layout) -> np.ndarray:
        """T_world_book of the book seated in the slot."""
        return rack_T(layout.poses["rack"], 0.5 * (NEAR_X + FAR_X))

    def keyframes(self, layout, rng):
        Tb = layout.poses["book"]
        depth = rng.uniform(0.012, 0.022)  # fingertips below the top edge
        local = np.array([0.0, rng.uniform(-0.02, 0.02), BOOK_H - depth])
        pick = Tb[:3, :3] @ local + Tb[:3, 3]
        Ts = self.slot_T(layout)
        place = Ts[:3, :3] @ local + Ts[:3, 3] + [0, 0, 0.003]
        # the pinch closes across the book's thickness (its x): the fingers straddle the top edge
        pitch = rng.uniform(0.8, 1.1)
        yaw = open_pinch_yaw(yaw_of(Tb), approach_yaw(pick[:2], rng), pitch) + rng.normal(0, 0.02)
        sp = rng.uniform(0.8, 1.3)
        lift = BASE_TOP + FAR_H + rng.uniform(0.03, 0.06)  # the book's bottom over the rack's far book
        up = np.array([0.0, 0.0, lift])
        return [
            Keyframe(rng.uniform(1.0, 1.6) * sp, tuple(pick + [0, 0, 0.08 + rng.uniform(0, 0.04)]), yaw, pitch,
                     PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.6, 0.9) * sp, tuple(pick), yaw, pitch, PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.3, 0.45), tuple(pick), yaw, pitch, 1.0),
            # carried without turning: the book keeps the orientation it will have in the slot
            Keyframe(rng.uniform(0.9, 1.3) * sp, tuple(pick + up), yaw, pitch, 1.0, attach="book"),
            Keyframe(rng.uniform(0.9, 1.3) * sp, tuple(place + up), yaw, pitch, 1.0, attach="book"),
            Keyframe(rng.uniform(0.8, 1.1) * sp, tuple(place), yaw, pitch, 1.0, attach="book"),
            Keyframe(rng.uniform(0.3, 0.45), tuple(place), yaw, pitch, 0.1),
            Keyframe(rng.uniform(0.8, 1.1) * sp, tuple(place + [-0.12, 0.0, 0.15]), yaw, pitch, 0.0),
        ]

    def success(self, layout, state: WorldState):
        poses = state.poses
        T_rack_world = np.linalg.inv(poses["rack"])
        b = T_rack_world @ poses["book"]
        mid = 0.5 * (NEAR_X + FAR_X)
        if abs(b[0, 3] - mid) > CLEARANCE / 2 + 0.005 or abs(b[1, 3]) > 0.06:
            return False, f"book not in the slot (at {np.round(100 * b[:2, 3], 1)} cm, rack frame)"
        # the book's lowest corner above the base
        corners = np.array([[sx * BOOK_T / 2, sy * BOOK_W / 2, 0.0] for sx in (-1, 1) for sy in (-1, 1)])
        bottom = float((corners @ b[:3, :3].T + b[:3, 3])[:, 2].min()) - BASE_TOP
        if bottom > 0.015:
            return False, f"book {100 * bottom:.1f} cm above the rack's base (not seated)"
        tilt = _tilt_deg(b)
        if tilt > 15.0:
            return False, f"book tilted {tilt:.0f} deg in the slot"
        for nb in ("near", "far"):
            t = _tilt_deg(T_rack_world @ poses[nb])
            if t > 20.0:
                return False, f"the {nb} book knocked over ({t:.0f} deg)"
        return True, "book in the slot"

    def oracle_plan(self, layout, T_world_tcp0):
        Tb = layout.poses["book"]
        R = yaw_nearest(down_rotation(Tb[:3, 0]), T_world_tcp0[:3, :3])  # close across the book's thickness
        local = np.array([0.0, 0.0, BOOK_H - 0.027])  # the pads cover the top 0.7-2.7 cm
        grasp = Tb[:3, :3] @ local + Tb[:3, 3]
        Ts = self.slot_T(layout)
        place = Ts[:3, :3] @ local + Ts[:3, 3] + [0, 0, 0.005]
        up = np.array([0.0, 0.0, BASE_TOP + FAR_H + 0.04])
        T = lambda p: make_T(R, p)  # noqa: E731
        return [Waypoint(T(grasp + [0, 0, 0.10]), False, 1.5), Waypoint(T(grasp), False, 1.0),
                Waypoint(T(grasp), True, 0.6), Waypoint(T(grasp + up), True, 1.5), Waypoint(T(place + up), True, 1.5),
                Waypoint(T(place), True, 1.2), Waypoint(T(place), False, 0.5),
                Waypoint(T(place + [0, 0, 0.12]), False, 0.8)]

    def moved_object(self, layout):
        return "book"


TASK = Book()
