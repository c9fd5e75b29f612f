"""broom: pick up a mini broom from a basket and sweep a board (the paper's section 4.1; real robot 9/15).

A hand broom lies in a low basket, its bristles down and its handle rising towards the person over the
basket's near wall. A wooden board lies on the table with crumbs (20 small pieces at fixed places in the
board's frame) on its middle. The person takes the broom by the handle, sets its head down at the board's
near end, sweeps once along the board (board frame +x, away from the person) and puts the broom back in the
basket. Success: at least 70 % of the crumbs in the board's far 8 cm or pushed over its far edge, the broom
let go.

Frames. The broom's: origin at the bristles' bottom centre, +x the sweep direction (from the handle to the
head), +y along the head's width, +z up. The board's and the basket's: origin at their bottom centre.

The broom starts in the orientation it sweeps with (the basket lies square to the board): the controller
holds the wrist's yaw while the gripper is closed (``GraspSpec.hold_yaw_closed``), as the paper's action
space has no orientation. In the recording world (kinematic) a rule moves the crumbs: a crumb under the
lowered head's width is pushed ahead of its front face (``Broom.push``); the robot scene has real
contacts: the bristles are a soft contact (they give a few millimetres), the crumbs free bodies.
"""
from __future__ import annotations

import cv2
import numpy as np

from geometry.se3 import make_T

from sim_eval.world.textures import blobs

from .base import (PREGRASP_CLOSURE, Geom, GraspSpec, Keyframe, Layout, ObjectSpec, Task, WorldState, aligned_yaw,
                   approach_yaw, down_rotation, pose2d, tool_use_waypoints, yaw_nearest, yaw_of)

# the broom's head: bristles 6.6 x 19.6 x 1.8 cm under a 7 x 20 x 2.2 cm block (its top projects to 560-1030 px^2
# at 512 px on 10 dev recordings' first frames; the first design's 6 x 16 cm, 380-710); a 13 cm handle of 2.2 cm diameter rising at
# 35 deg from the block's back
BR_HX, BR_HY, BR_H = 0.033, 0.098, 0.018
HEAD_HX, HEAD_HY, HEAD_H = 0.035, 0.100, 0.022
HANDLE_R, HANDLE_HALF, HANDLE_RISE = 0.011, 0.065, np.radians(35.0)
_H0 = np.array([-HEAD_HX, 0.0, BR_H + 0.75 * HEAD_H])  # where the handle leaves the block (broom frame)
_HD = np.array([-np.cos(HANDLE_RISE), 0.0, np.sin(HANDLE_RISE)])  # the handle's direction, away from the head
GRIP_S = 0.09  # the hand takes the handle this far along it (m)
GRIP_LOCAL = _H0 + GRIP_S * _HD  # a point on the handle's axis (broom frame)
FRONT_X = BR_HX  # the bristles' front face (broom frame x)

# the board: 40 x 40 x 1.5 cm (its points 5 cm from the side edges and 5 cm outside the swept strip: at 34 cm
# wide, 3 cm from the edges, the tracking window held the edge and points slid along it, 4-8 px on 6 dev
# recordings); the crumbs' target: its far 8 cm, or past its far edge
BOARD_HX, BOARD_HY, BOARD_T = 0.20, 0.20, 0.015
TARGET_X = BOARD_HX - 0.08
SUCCESS_FRACTION = 0.7
# the basket: a 10 x 22 cm tray with 3 cm walls, 1 cm thick
BASKET_IX, BASKET_IY, BASKET_BASE, BASKET_WALL, BASKET_T = 0.050, 0.105, 0.008, 0.030, 0.010

N_CRUMBS = 20
CRUMB_HALF = (0.004, 0.004, 0.003)
# fixed places in the board's frame (x, y): within the head's width either side of the middle, ahead of
# where a stroke starts
_g = np.random.default_rng(20)
CRUMB_XY = np.stack([_g.uniform(-0.08, 0.06, N_CRUMBS), _g.uniform(-0.05, 0.05, N_CRUMBS)], 1)
CRUMBS = tuple(f"crumb{i:02d}" for i in range(N_CRUMBS))
_CRUMB_RGBA = ((0.55, 0.38, 0.18, 1.0), (0.85, 0.75, 0.55, 1.0), (0.25, 0.2, 0.15, 1.0), (0.9, 0.9, 0.85, 1.0))

BROOM = ObjectSpec(
    "broom", "a mini broom",
    (Geom("box", (BR_HX, BR_HY, BR_H / 2), (0, 0, BR_H / 2), rgba=(0.30, 0.20, 0.10, 1.0),
          # soft bristles: a compliant contact that gives a few millimetres, sliding easily on the board
          contact='friction="0.4 0.005 0.0001" condim="3" solref="0.02 1" solimp="0.6 0.95 0.006"'),
     Geom("box", (HEAD_HX, HEAD_HY, HEAD_H / 2), (0, 0, BR_H + HEAD_H / 2), texture="broom"),
     Geom("capsule", (HANDLE_R, HANDLE_HALF), tuple(_H0 + HANDLE_HALF * _HD), rgba=(0.80, 0.25, 0.20, 1.0),
          euler=(0.0, -(np.pi / 2 - HANDLE_RISE), 0.0))),
    # on the head's top face (what the head camera sees), inset 1.5-2 cm from its edges, and its middle
    {"top_fl": (0.018, -0.08, BR_H + HEAD_H), "top_fr": (0.018, 0.08, BR_H + HEAD_H),
     "top_bl": (-0.018, -0.08, BR_H + HEAD_H), "top_br": (-0.018, 0.08, BR_H + HEAD_H),
     "top_c": (0.0, 0.0, BR_H + HEAD_H)},
    radius=0.10, density=400.0,
)
BOARD = ObjectSpec(
    "board", "a wooden board",
    (Geom("box", (BOARD_HX, BOARD_HY, BOARD_T / 2), (0, 0, BOARD_T / 2), texture="board"),),
    # on its top face, 5 cm in from the side edges and 4 cm from the ends: outside the strip the broom sweeps
    {"top_nl": (-0.16, -0.15, BOARD_T), "top_nr": (-0.16, 0.15, BOARD_T), "top_fl": (0.16, -0.15, BOARD_T),
     "top_fr": (0.16, 0.15, BOARD_T), "top_ml": (0.0, -0.15, BOARD_T), "top_mr": (0.0, 0.15, BOARD_T)},
    movable=False, radius=0.22,
)
_BX, _BY = BASKET_IX + BASKET_T / 2, BASKET_IY + BASKET_T / 2  # the walls' centre lines
BASKET = ObjectSpec(
    "basket", "a basket",
    (Geom("box", (BASKET_IX + BASKET_T, BASKET_IY + BASKET_T, BASKET_BASE / 2), (0, 0, BASKET_BASE / 2), texture="basket"),
     Geom("box", (BASKET_T / 2, BASKET_IY + BASKET_T, BASKET_WALL / 2), (-_BX, 0, BASKET_BASE + BASKET_WALL / 2), texture="basket"),
     Geom("box", (BASKET_T / 2, BASKET_IY + BASKET_T, BASKET_WALL / 2), (_BX, 0, BASKET_BASE + BASKET_WALL / 2), texture="basket"),
     Geom("box", (BASKET_IX, BASKET_T / 2, BASKET_WALL / 2), (0, -_BY, BASKET_BASE + BASKET_WALL / 2), texture="basket"),
     Geom("box", (BASKET_IX, BASKET_T / 2, BASKET_WALL / 2), (0, _BY, BASKET_BASE + BASKET_WALL / 2), texture="basket")),
    # no points: its near wall, 3.8 x 24 cm, projects to 390-840 px^2 at 512 px, and the classical matcher
    # failed on it in 69 of the first design's 100 demonstrations; where the broom starts says where the basket is
    {},
    movable=False, radius=0.13,
)
CRUMB_SPECS = tuple(
    ObjectSpec(n, "a crumb", (Geom("box", CRUMB_HALF, (0, 0, CRUMB_HALF[2]), rgba=_CRUMB_RGBA[i % 4],
                                   contact='friction="0.6 0.01 0.001" condim="6"'),),
               {}, radius=0.006, density=1500.0)
    for i, n in enumerate(CRUMBS))


def _head_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    z = BR_H + HEAD_H
    return [(-HEAD_HX, -HEAD_HY, z), (-HEAD_HX, HEAD_HY, z), (HEAD_HX, HEAD_HY, z), (HEAD_HX, -HEAD_HY, z)]


def _board_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    return [(sx * BOARD_HX, sy * BOARD_HY, BOARD_T) for sx, sy in ((-1, -1), (-1, 1), (1, 1), (1, -1))]


def _paint_head(rng, n, size):
    """Coarse, high-contrast marks: the head's top is ~15 px deep in the head camera, so anything finer than
    a sixth of the texture blurs away (a first look with 2-7 px discs left SIFT nothing to match)."""
    palette = [(60, 120, 190), (240, 200, 60), (240, 240, 240), (30, 30, 60), (200, 50, 40), (60, 160, 80)]
    img = np.zeros((size, size, 3), np.uint8)
    k = size // 3
    for i in range(3):  # a 3 x 3 patchwork of colours, no two neighbours alike
        for j in range(3):
            img[i * k:(i + 1) * k + (size - 3 * k) * (i == 2), j * k:(j + 1) * k + (size - 3 * k) * (j == 2)] = palette[(2 * i + j) % 6]
    img = (img * (0.8 + 0.3 * n)).clip(0, 255).astype(np.uint8)
    blobs(rng, img, 7, size // 14, size // 8, [(240, 240, 240), (30, 30, 60), (240, 120, 30)])
    return img


def _paint_board(rng, n, size):
    img = (np.array([200, 160, 110]) * (0.8 + 0.3 * n)).clip(0, 255).astype(np.uint8)
    for _ in range(14):  # wood grain
        y = int(rng.uniform(0, size))
        cv2.line(img, (0, y), (size - 1, y + int(rng.normal(0, 10))), (150, 110, 70), 2, lineType=cv2.LINE_AA)
    blobs(rng, img, 60, 2, 6, [(110, 70, 40), (235, 210, 170), (60, 40, 30)])
    cv2.rectangle(img, (0, 0), (size - 1, size // 10), (90, 60, 35), -1)  # a dark band: fixes the rotation
    return img


def _paint_basket(rng, n, size):
    img = (np.array([170, 130, 70]) * (0.75 + 0.4 * n)).clip(0, 255).astype(np.uint8)
    for k in range(0, size, size // 12):  # a weave
        cv2.line(img, (k, 0), (k, size - 1), (120, 85, 40), 3)
        cv2.line(img, (0, k), (size - 1, k), (210, 175, 110), 2)
    blobs(rng, img, 40, 2, 6, [(80, 50, 25), (240, 230, 200), (40, 90, 60)])
    cv2.rectangle(img, (size // 3, size // 3), (2 * size // 3, 2 * size // 3), (40, 90, 140), -1)
    return img


def board_xy(T_world_board: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """(N, 2) board-frame (x, y) of world points (N, 3)."""
    T = np.linalg.inv(T_world_board)
    return (p_world @ T[:3, :3].T + T[:3, 3])[:, :2]


def swept_fraction(T_world_board: np.ndarray, crumbs_world: np.ndarray) -> float:
    """The fraction of crumbs (N, 3 world) in the board's far 8 cm or past its far edge (and not off its sides)."""
    xy = board_xy(T_world_board, crumbs_world)
    return float(np.mean((xy[:, 0] > TARGET_X) & (np.abs(xy[:, 1]) < BOARD_HY + 0.05)))


class Broom(Task):
    name = "broom"
    description = "pick up the broom from the basket and sweep the crumbs to the far end of the board"
    objects = (BROOM, BOARD, BASKET) + CRUMB_SPECS
    looks = {"broom": _paint_head, "board": _paint_board, "basket": _paint_basket}
    # the pinch closes across the handle; the TCP (the pads' tips) 1 cm below its axis: the 2 cm pads centred on it
    grasp = GraspSpec("down", "thumb_index", pad_offset_m=0.010)
    horizon_steps = 140  # control steps at 10 Hz (the demonstrations take 8-13 s)
    label_groups = {"broom": [f"broom/{k}" for k in BROOM.keypoints], "board": [f"board/{k}" for k in BOARD.keypoints]}
    part_outlines = {"broom": ("broom", _head_outline), "board": ("board", _board_outline)}
    # the handle crosses the head's top differently when the basket lies left of the board than right of it:
    # on 8 dev recordings the one reference view (basket on the right) missed the broom in 2 of the 3 with the
    # basket on the left; a further view from another side (the next 4 reserved seeds all had it on the right)
    extra_views = (("broom",), 1)
    extra_view_spread_deg = 20.0
    pushed_objects = CRUMBS
    paper = {"vision": 0, "affordance": 0, "no_augmentation": 0, "mono_depth": 0, "egozero": 9, "privileged": None}

    def sample_layout(self, rng, table_height):
        yaw = rng.uniform(-0.25, 0.25)  # the board runs away from the person, give or take 15 deg
        bx, by = rng.uniform(0.02, 0.08), rng.uniform(-0.10, 0.10)
        T_board = pose2d(bx, by, yaw, table_height)
        # the basket beside the board's near half, square to it, on the side with more room
        side = -np.sign(by) if abs(by) > 0.02 else rng.choice([-1.0, 1.0])
        c, s = np.cos(yaw), np.sin(yaw)
        off = np.array([rng.uniform(-0.14, -0.06), side * rng.uniform(0.33, 0.37)])  # 1.5-5.5 cm clear of the board
        kx, ky = bx + c * off[0] - s * off[1], by + s * off[0] + c * off[1]
        T_basket = pose2d(kx, ky, yaw, table_height)
        poses = {"board": T_board, "basket": T_basket,
                 # in the basket, its head against the far wall, the handle over the near wall
                 "broom": T_basket @ make_T(np.eye(3), [BASKET_IX - HEAD_HX - 0.004, 0.0, BASKET_BASE])}
        for n, (x, y) in zip(CRUMBS, CRUMB_XY):
            poses[n] = T_board @ make_T(np.eye(3), [x, y, BOARD_T])
        return Layout(table_height, poses)

    def stroke(self, layout: Layout, y: float, press: float, x0: float = -0.165, x1: float = 0.150
               ) -> tuple[np.ndarray, np.ndarray]:
        """T_world_broom at the start and the end of a stroke along the board at board-frame ``y``, the
        bristles ``press`` below the board's top (the broom keeps its yaw from the basket)."""
        Tb, Tk = layout.poses["board"], layout.poses["broom"]
        ends = []
        for x in (x0, x1):
            p = Tb[:3, :3] @ np.array([x, y, BOARD_T - press]) + Tb[:3, 3]
            ends.append(make_T(Tk[:3, :3], p))
        return ends[0], ends[1]

    def keyframes(self, layout, rng):
        Tk = layout.poses["broom"]
        along = rng.uniform(-0.015, 0.015)  # where along the handle the hand takes it
        grip_local = GRIP_LOCAL + along * _HD
        pick = Tk[:3, :3] @ grip_local + Tk[:3, 3]
        yaw = aligned_yaw(yaw_of(Tk), approach_yaw(pick[:2], rng)) + rng.normal(0, 0.05)
        pitch = rng.uniform(0.6, 0.9)
        sp = rng.uniform(0.8, 1.2)
        T0, T1 = self.stroke(layout, rng.normal(0.0, 0.008), rng.uniform(0.0, 0.002))
        g = lambda T: T[:3, :3] @ grip_local + T[:3, 3]  # noqa: E731 - the pinch when the broom is at T
        s0, s1 = g(T0), g(T1)
        up = np.array([0.0, 0.0, 0.07 + rng.uniform(0.0, 0.03)])
        return [
            Keyframe(rng.uniform(1.0, 1.5) * sp, tuple(pick + [0, 0, 0.08 + rng.uniform(0, 0.04)]), yaw, pitch,
                     PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.6, 0.9) * sp, tuple(pick), yaw, pitch, PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.3, 0.45), tuple(pick), yaw, pitch, 1.0),
            Keyframe(rng.uniform(0.6, 0.8) * sp, tuple(pick + up), yaw, pitch, 1.0, attach="broom"),
            Keyframe(rng.uniform(0.9, 1.2) * sp, tuple(s0 + up), yaw, pitch, 1.0, attach="broom"),
            Keyframe(rng.uniform(0.5, 0.7) * sp, tuple(s0), yaw, pitch, 1.0, attach="broom"),
            # the stroke: 31.5 cm along the board in 1.2-1.8 s
            Keyframe(rng.uniform(1.2, 1.8) * sp, tuple(s1), yaw, pitch, 1.0, attach="broom"),
            Keyframe(rng.uniform(0.4, 0.6) * sp, tuple(s1 + up), yaw, pitch, 1.0, attach="broom"),
            Keyframe(rng.uniform(0.9, 1.2) * sp, tuple(pick + up), yaw, pitch, 1.0, attach="broom"),
            Keyframe(rng.uniform(0.5, 0.7) * sp, tuple(pick + [0, 0, 0.003]), yaw, pitch, 1.0, attach="broom"),
            Keyframe(rng.uniform(0.3, 0.45), tuple(pick + [0, 0, 0.003]), yaw, pitch, 0.1),
            Keyframe(rng.uniform(0.7, 1.0) * sp, tuple(pick + [-0.12, 0.0, 0.15]), yaw, pitch, 0.0),
        ]

    def push(self, layout, tool_prev, tool_now, pushed):
        """A crumb under the lowered bristles' width, which their front face passed, moves to just ahead of it."""
        T = tool_now["broom"]
        T_broom_world = np.linalg.inv(T)
        board_top = layout.poses["board"][2, 3] + BOARD_T
        if T[2, 3] > board_top + 0.004:  # the bristles' bottom above the crumbs' middle: nothing is pushed
            return pushed
        forward = (np.linalg.inv(tool_prev["broom"]) @ T)[0, 3]  # how far the head moved forward this step
        ahead = FRONT_X + CRUMB_HALF[0]
        out = dict(pushed)
        for n, Tc in pushed.items():
            p = T_broom_world[:3, :3] @ Tc[:3, 3] + T_broom_world[:3, 3]
            if abs(p[1]) < BR_HY and -BR_HX - max(forward, 0.0) < p[0] < ahead and p[2] < 0.01:
                p = np.array([ahead, p[1], p[2]])
                q = T[:3, :3] @ p + T[:3, 3]
                out[n] = make_T(Tc[:3, :3], [q[0], q[1], Tc[2, 3]])
        return out

    def success(self, layout, state: WorldState):
        f = swept_fraction(state.poses["board"], np.array([state.poses[n][:3, 3] for n in CRUMBS]))
        if f < SUCCESS_FRACTION:
            return False, f"{100 * f:.0f} % of the crumbs swept to the board's far end (needs {100 * SUCCESS_FRACTION:.0f} %)"
        return True, f"{100 * f:.0f} % of the crumbs swept"

    def oracle_plan(self, layout, T_world_tcp0):
        Tk = layout.poses["broom"]
        R = yaw_nearest(down_rotation(Tk[:3, 1]), T_world_tcp0[:3, :3])  # close across the handle
        drop = np.array([0.0, 0.0, -self.grasp.pad_offset_m])
        g = lambda T: T[:3, :3] @ GRIP_LOCAL + T[:3, 3] + drop  # noqa: E731 - the TCP when the broom is at T
        grasp = g(Tk)
        T0, T1 = self.stroke(layout, 0.0, 0.003)
        return tool_use_waypoints(grasp, R, [g(T0), g(T1)], [2.0], put_down=grasp + [0, 0, 0.004])

    def failure_phase(self, ever_closed, rise_m, joint_max):
        if not ever_closed:
            return "never closed the gripper"
        return "grasp missed (broom never lifted 3 cm)" if rise_m < 0.03 else "lifted, the crumbs not swept"

    def moved_object(self, layout):
        return "broom"


TASK = Broom()
