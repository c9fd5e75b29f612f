"""erase: pick up a whiteboard eraser and wipe the ink off a whiteboard (the paper's section 4.1; real robot 11/15).

A whiteboard lies flat on the table, three lines of marker ink across its middle; an eraser lies on the table
beside it, square to it, on the side with more room. The person takes the eraser across its width, presses it
onto the board and wipes three rows along the board's width (board frame y), stepping away from the person
between rows, then puts the eraser down on the table beside the board, ``PUT_DOWN_X`` nearer the person than
where it lay, and lets go. Success: at least 80 % of the ink wiped, the board moved less than 5 cm, the eraser
let go.

Why not back where it was: there the hand comes down closed onto the place where it closed at the start, and
a policy that sees the object points of the first frame and its own recent actions cannot tell the two
moments apart (measured in docs/benchmarks.md 2026-12-21 (d): a policy that wiped 94-100 % of the ink on
every `dev` scene lifted the eraser again instead of letting go, 15 of 15).

Frames. The eraser's: origin at its felt pad's bottom centre, +x along its length, +y across it (the pinch
closes along y), +z up. The board's: origin at its bottom centre, +x away from the person, +z up.

The ink is ``N_INK`` square cells (1.2 cm, a coarse stand-in for a marker's strokes) at fixed places in the
board's frame, each its own object fixed on the board (``ObjectSpec.parent``). A wiped cell sinks into the
board, out of sight, so that both worlds say what is wiped by poses alone. In the recording world (kinematic)
a cell is wiped when the pad passes over its centre within 2 mm of the board (``Erase.push``); in the robot
scene, when the pad covers its centre while the pad and the board press on each other with more than
``WIPE_FORCE_N`` (``Erase.robot_step``, MuJoCo's contact forces). The felt pad rides on a sprung slide (1500
N/m over a centimetre): a position-controlled arm presses by commanding the held eraser below the surface
(``GraspSpec.press_m``), as the pad offset is a retargeting constant; the board is a free body (1 kg,
friction 0.4) that a hard push slides.

Simplified: the ink is cells, not strokes, and a cell is wiped whole at once; a real eraser smears, leaves
ghosts and needs a few passes where the ink has dried. The eraser starts in the orientation it wipes with: the
controller holds the wrist's yaw while the gripper is closed, as the paper's action space has no orientation.
"""
from __future__ import annotations

import cv2
import numpy as np

from geometry.se3 import make_T

from sim_eval.world.textures import blobs

from .base import (PREGRASP_CLOSURE, Geom, GraspSpec, JointPart, Keyframe, Layout, ObjectSpec, Task, WorldState,
                   aligned_yaw, approach_yaw, down_rotation, pose2d, tool_use_waypoints, yaw_nearest, yaw_of)

# the whiteboard: 32 x 40 x 1.2 cm (x away from the person), 1 kg
BOARD_HX, BOARD_HY, BOARD_T = 0.16, 0.20, 0.012
BOARD_KG = 1.0
# the eraser: a 14 x 6 cm felt pad, 1 cm thick, under a 3.5 cm block (0.1 kg), taken across the block's upper
# part: a person's tips' midpoint lies up to 1 cm below the pinch, and with the pinch at the block's middle the
# fingertips then reached the board under the press (the human fingertips' replay wiped 72 % in 4 of 5 `dev`
# scenes, the fingers bearing what the felt should)
PAD_HX, PAD_HY, PAD_H = 0.070, 0.030, 0.010
BLOCK_H = 0.035
ERASER_TOP = PAD_H + BLOCK_H
GRIP_LOCAL = np.array([0.0, 0.0, PAD_H + 0.7 * BLOCK_H])  # the pinch: across the block, 7/10 of its height up
# the felt pad on a sprung slide (1500 N/m over 1 cm, as a spring-backed pad): a contact's own softness in MuJoCo
# is far from linear (measured: 0.1-0.9 mm of give from 0 to 20 N with a 1500 N/m direct solref), and a held pad
# that stiff lost its contact as the arm drifted a millimetre along a row (12 N -> 0 over 2 rows)
PAD_CONTACT = 'friction="0.35 0.005 0.0001" condim="3"'
PAD_TRAVEL_M, PAD_STIFFNESS = 0.010, 1500.0
WIPE_FORCE_N = 0.5  # pad-board normal force above which the pad wipes what it covers (robot scene)
WIPE_HEIGHT_M = 0.002  # the recording world: the pad's bottom within this of the board's top
SUCCESS_FRACTION = 0.8
MAX_BOARD_SHIFT_M = 0.05

# the ink: three wavy lines of 1.2 cm cells across the board's middle (x within 9.5 cm, y within 11 cm), the
# outer lines 8.5 cm from the middle: two rows of the 14 cm pad 7 cm apart leave one of them (wiping the far
# two rows only measured 81 % with the lines 7 cm apart)
INK_CELL = 0.012
INK_LINES_X = (0.085, 0.0, -0.085)
ROWS_X = (0.07, 0.0, -0.07)  # where the person wipes (board frame x), far row first
PUT_DOWN_X = 0.10  # the eraser is put down this much nearer the person (board frame -x) than it lay


def _ink_cells() -> np.ndarray:
    """(K, 2) board-frame (x, y) of the inked cells' centres, on a 1.2 cm grid, from three fixed lines."""
    g = np.random.default_rng(21)
    cells = set()
    for x0 in INK_LINES_X:
        phase, amp, period = g.uniform(0, 2 * np.pi), g.uniform(0.006, 0.010), g.uniform(0.04, 0.06)
        y = np.linspace(-0.105, 0.105, 400)
        x = x0 + amp * np.sin(2 * np.pi * y / period + phase)
        for i, j in zip(np.round(x / INK_CELL).astype(int), np.round(y / INK_CELL).astype(int)):
            cells.add((int(i), int(j)))
    return np.array(sorted(cells), float) * INK_CELL


INK_XY = _ink_cells()
N_INK = len(INK_XY)
INK = tuple(f"ink{i:03d}" for i in range(N_INK))
INK_Z, WIPED_Z = BOARD_T, BOARD_T - 0.008  # a cell's bottom on the board's top; a wiped one inside the board
INK_SPECS = tuple(
    ObjectSpec(n, "ink", (Geom("box", (0.0058, 0.0058, 0.0004), (0, 0, 0.0004), rgba=(0.08, 0.12, 0.50, 1.0)),),
               {}, movable=False, radius=0.006, parent="board")
    for n in INK)

PAD = JointPart(
    "pad", (Geom("box", (PAD_HX, PAD_HY, PAD_H / 2), (0, 0, -PAD_H / 2), rgba=(0.35, 0.35, 0.40, 1.0),
                 contact=PAD_CONTACT),),
    origin=(0.0, 0.0, PAD_H), axis=(0.0, 0.0, 1.0), range=(0.0, PAD_TRAVEL_M), kind="slide",
    density=300.0, damping=5.0, frictionloss=0.0, armature=0.001, stiffness=PAD_STIFFNESS, springref=0.0)
ERASER = ObjectSpec(
    "eraser", "a whiteboard eraser",
    (Geom("box", (PAD_HX, PAD_HY, BLOCK_H / 2), (0, 0, PAD_H + BLOCK_H / 2), texture="eraser"),),
    # on its top (what the head camera sees), inset 2-3 cm from the ends and 1.5 cm from the sides, and its middle
    {"top_fl": (0.045, -0.015, ERASER_TOP), "top_fr": (0.045, 0.015, ERASER_TOP),
     "top_bl": (-0.045, -0.015, ERASER_TOP), "top_br": (-0.045, 0.015, ERASER_TOP), "top_c": (0.0, 0.0, ERASER_TOP)},
    parts=(PAD,), radius=0.08, density=0.1 / (4 * PAD_HX * PAD_HY * BLOCK_H),
)
BOARD = ObjectSpec(
    "board", "a whiteboard",
    (Geom("box", (BOARD_HX, BOARD_HY, BOARD_T / 2), (0, 0, BOARD_T / 2), texture="whiteboard",
          contact='friction="0.4 0.005 0.0001" condim="3"'),),
    # on its printed frame, 3 cm in from the corners, and the middles of its sides: outside the ink and the
    # eraser's path (within 12 cm of the middle across the board)
    {"frame_nl": (-0.13, -0.17, BOARD_T), "frame_nr": (-0.13, 0.17, BOARD_T), "frame_fl": (0.13, -0.17, BOARD_T),
     "frame_fr": (0.13, 0.17, BOARD_T), "frame_ml": (0.0, -0.17, BOARD_T), "frame_mr": (0.0, 0.17, BOARD_T)},
    radius=0.22, density=BOARD_KG / (8 * BOARD_HX * BOARD_HY * BOARD_T / 2),
)


def _eraser_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    return [(sx * PAD_HX, sy * PAD_HY, ERASER_TOP) for sx, sy in ((-1, -1), (-1, 1), (1, 1), (1, -1))]


def _board_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    return [(sx * BOARD_HX, sy * BOARD_HY, BOARD_T) for sx, sy in ((-1, -1), (-1, 1), (1, 1), (1, -1))]


def _paint_eraser(rng, n, size):
    """The block's top: coarse marks (the top is ~12 px deep at 512 px) on a printed colour band pattern."""
    palette = [(230, 70, 40), (250, 250, 245), (40, 60, 150), (250, 200, 40)]
    img = np.zeros((size, size, 3), np.uint8)
    k = size // 4
    for i in range(4):
        img[:, i * k:(i + 1) * k + (size - 4 * k) * (i == 3)] = palette[i]
    img = (img * (0.8 + 0.3 * n)).clip(0, 255).astype(np.uint8)
    blobs(rng, img, 8, size // 14, size // 8, [(20, 20, 30), (250, 250, 245), (40, 150, 70)])
    return img


def _paint_whiteboard(rng, n, size):
    """White, with a dark printed frame (its corners and sides carry the points) and a maker's mark."""
    img = (np.array([238, 240, 242]) * (0.95 + 0.08 * n)).clip(0, 255).astype(np.uint8)
    b = size // 12
    frame = np.zeros((size, size), bool)
    frame[:b], frame[-b:], frame[:, :b], frame[:, -b:] = True, True, True, True
    img[frame] = (60, 70, 85)
    sub = np.zeros_like(img)
    blobs(rng, sub, 40, 2, size // 40, [(240, 200, 40), (230, 80, 50), (250, 250, 250), (80, 160, 220)])
    img[frame & sub.any(-1)] = sub[frame & sub.any(-1)]  # the frame's print: what correspondence holds on to
    cv2.rectangle(img, (size // 2 - 3 * b, size - 2 * b), (size // 2 + 3 * b, size - b - 2), (200, 60, 50), -1)
    return img


def board_frame(T_world_board: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """(N, 3) board-frame positions of world points (N, 3)."""
    T = np.linalg.inv(T_world_board)
    return p_world @ T[:3, :3].T + T[:3, 3]


def wiped_fraction(T_world_board: np.ndarray, ink_world: np.ndarray) -> float:
    """The fraction of ink cells (N, 3 world positions of their bottoms) sunk into the board (wiped)."""
    return float(np.mean(board_frame(T_world_board, ink_world)[:, 2] < BOARD_T - 0.002))


def _under_pad(T_world_eraser: np.ndarray, p_world: np.ndarray) -> np.ndarray:
    """(N,) bool: world points whose position lies within the pad's footprint (its x-y in the eraser frame)."""
    T = np.linalg.inv(T_world_eraser)
    q = p_world @ T[:3, :3].T + T[:3, 3]
    return (np.abs(q[:, 0]) < PAD_HX) & (np.abs(q[:, 1]) < PAD_HY)


class Erase(Task):
    name = "erase"
    description = "pick up the eraser and wipe the ink off the whiteboard"
    objects = (ERASER, BOARD) + INK_SPECS
    looks = {"eraser": _paint_eraser, "whiteboard": _paint_whiteboard}
    # the pinch closes across the block; the TCP (the pads' tips) 1 cm below the pinch; closed, 8 mm lower still
    # (12 N on the felt; set from the felt's stiffness before any measurement, as the pad offset is)
    grasp = GraspSpec("down", "thumb_index", pad_offset_m=0.010, press_m=0.008)
    horizon_steps = 170  # control steps at 10 Hz (the demonstrations take 11-16 s)
    label_groups = {"eraser": [f"eraser/{k}" for k in ERASER.keypoints],
                    "board": [f"board/{k}" for k in BOARD.keypoints]}
    part_outlines = {"eraser": ("eraser", _eraser_outline), "board": ("board", _board_outline)}
    # the eraser's top is 14 x 6 cm (~12 px deep at 512 px) and the board on one side or the other of it changes
    # what surrounds it: a further view of it from another side, as for the broom's head
    extra_views = (("eraser",), 1)
    extra_view_spread_deg = 20.0
    pushed_objects = INK
    paper = {"vision": 0, "affordance": 0, "no_augmentation": 0, "mono_depth": 0, "egozero": 11, "privileged": None}

    def sample_layout(self, rng, table_height):
        yaw = rng.uniform(-0.25, 0.25)
        bx, by = rng.uniform(0.0, 0.08), rng.uniform(-0.08, 0.08)
        T_board = pose2d(bx, by, yaw, table_height)
        side = -np.sign(by) if abs(by) > 0.02 else rng.choice([-1.0, 1.0])
        # beside the board, square to it, 4-7 cm clear of its side edge
        off = np.array([rng.uniform(-0.10, 0.06), side * (BOARD_HY + PAD_HY + rng.uniform(0.04, 0.07))])
        c, s = np.cos(yaw), np.sin(yaw)
        T_eraser = pose2d(bx + c * off[0] - s * off[1], by + s * off[0] + c * off[1], yaw, table_height)
        poses = {"board": T_board, "eraser": T_eraser}
        for n, (x, y) in zip(INK, INK_XY):
            poses[n] = T_board @ make_T(np.eye(3), [x, y, INK_Z])
        return Layout(table_height, poses, extras={"side": float(side)})

    def wipe_path(self, layout: Layout, rows_x, press: float) -> list[np.ndarray]:
        """World positions of the eraser's origin along the wipe: each row along board y, starting on the
        eraser's side, the pad ``press`` below the board's top; rows at board x ``rows_x``."""
        Tb = layout.poses["board"]
        side = float(layout.extras.get("side", 1.0))
        y_end = 0.09  # the pad's centre: its 3 cm half-width wipes to 12 cm either side
        out = []
        for k, x in enumerate(rows_x):
            a, b = (side * y_end, -side * y_end) if k % 2 == 0 else (-side * y_end, side * y_end)
            for y in (a, b):
                out.append(Tb[:3, :3] @ np.array([x, y, BOARD_T - press]) + Tb[:3, 3])
        return out

    def keyframes(self, layout, rng):
        Te = layout.poses["eraser"]
        pick = Te[:3, :3] @ GRIP_LOCAL + Te[:3, 3]
        yaw = aligned_yaw(yaw_of(Te), approach_yaw(pick[:2], rng)) + rng.normal(0, 0.05)
        pitch = rng.uniform(0.6, 0.9)
        sp = rng.uniform(0.8, 1.2)
        rows = [x + rng.normal(0.0, 0.006) for x in ROWS_X]
        path = self.wipe_path(layout, rows, rng.uniform(0.0, 0.002))
        off = Te[:3, :3] @ GRIP_LOCAL  # the pinch relative to the eraser's origin (the yaw never changes)
        up = np.array([0.0, 0.0, 0.06 + rng.uniform(0.0, 0.03)])
        K = lambda dur, p, closure, attach="eraser": Keyframe(dur, tuple(p), yaw, pitch, closure, attach=attach)  # noqa: E731
        kfs = [
            Keyframe(rng.uniform(1.0, 1.5) * sp, tuple(pick + [0, 0, 0.08 + rng.uniform(0, 0.04)]), yaw, pitch,
                     PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.6, 0.9) * sp, tuple(pick), yaw, pitch, PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.3, 0.45), tuple(pick), yaw, pitch, 1.0),
            K(rng.uniform(0.5, 0.7) * sp, pick + up, 1.0),
            K(rng.uniform(0.8, 1.1) * sp, path[0] + off + up, 1.0),
            K(rng.uniform(0.5, 0.7) * sp, path[0] + off, 1.0),
        ]
        for k in range(1, len(path)):  # a row (18 cm in 0.9-1.3 s), or the step to the next row (7 cm)
            dur = rng.uniform(0.9, 1.3) if k % 2 == 1 else rng.uniform(0.35, 0.5)
            kfs.append(K(dur * sp, path[k] + off, 1.0))
        drop = pick + self.put_down_shift(layout)
        kfs += [
            K(rng.uniform(0.4, 0.6) * sp, path[-1] + off + up, 1.0),
            K(rng.uniform(0.9, 1.2) * sp, drop + up, 1.0),
            K(rng.uniform(0.5, 0.7) * sp, drop + [0, 0, 0.002], 1.0),
            Keyframe(rng.uniform(0.3, 0.45), tuple(drop + [0, 0, 0.002]), yaw, pitch, 0.1),
            Keyframe(rng.uniform(0.7, 1.0) * sp, tuple(drop + [-0.12, 0.0, 0.15]), yaw, pitch, 0.0),
        ]
        return kfs

    def push(self, layout, tool_prev, tool_now, pushed):
        """A cell the pad's footprint covers while its bottom is within 2 mm of the board's top is wiped
        (sunk into the board; the board does not move in the recording world)."""
        T = tool_now["eraser"]
        Tb = layout.poses["board"]
        if T[2, 3] > Tb[2, 3] + BOARD_T + WIPE_HEIGHT_M:
            return pushed
        names = list(pushed)
        p_world = np.array([pushed[n][:3, 3] for n in names])
        under = (board_frame(Tb, p_world)[:, 2] > BOARD_T - 0.002) & _under_pad(T, p_world)  # not yet wiped
        if not under.any():
            return pushed
        out = dict(pushed)
        for i in np.nonzero(under)[0]:
            out[names[i]] = pushed[names[i]] @ make_T(np.eye(3), [0.0, 0.0, WIPED_Z - INK_Z])
        return out

    def robot_step(self, scene) -> None:
        """Wipes the cells under the pad while it presses on the board with more than ``WIPE_FORCE_N``
        (checked every 5 physics steps, 10 ms: the pad moves at most 3 mm meanwhile)."""
        import mujoco

        st = scene.task_state
        if "pad" not in st:
            m = scene.model
            st.update(pad=m.geom("eraser_pad_g0").id, board=m.geom("board_g0").id, k=0,
                      ink=np.array([m.body(n).id for n in INK]), wiped=np.zeros(N_INK, bool),
                      eraser=m.body("eraser").id, f=np.zeros(6))
        st["k"] += 1
        if st["k"] % 5:
            return
        d = scene.data
        n = d.ncon
        if n == 0:
            return
        g1, g2 = d.contact.geom1[:n], d.contact.geom2[:n]
        pair = np.nonzero(((g1 == st["pad"]) & (g2 == st["board"])) | ((g1 == st["board"]) & (g2 == st["pad"])))[0]
        if not len(pair):
            return
        force = 0.0
        for i in pair:
            mujoco.mj_contactForce(scene.model, d, int(i), st["f"])
            force += st["f"][0]
        if force < WIPE_FORCE_N:
            return
        e = st["eraser"]
        T_world_eraser = make_T(d.xmat[e].reshape(3, 3), d.xpos[e])
        todo = ~st["wiped"]
        under = np.zeros(N_INK, bool)
        under[todo] = _under_pad(T_world_eraser, d.xpos[st["ink"][todo]])
        if under.any():
            scene.model.body_pos[st["ink"][under], 2] += WIPED_Z - INK_Z  # the cell's pose in the board's frame
            st["wiped"] |= under

    def success(self, layout, state: WorldState):
        Tb = state.poses["board"]
        shift = float(np.linalg.norm(Tb[:2, 3] - layout.poses["board"][:2, 3]))
        f = wiped_fraction(Tb, np.array([state.poses[n][:3, 3] for n in INK]))
        if shift >= MAX_BOARD_SHIFT_M:
            return False, f"the board was pushed {100 * shift:.1f} cm (at most {100 * MAX_BOARD_SHIFT_M:.0f} cm)"
        if f < SUCCESS_FRACTION:
            return False, f"{100 * f:.0f} % of the ink wiped (needs {100 * SUCCESS_FRACTION:.0f} %)"
        return True, f"{100 * f:.0f} % of the ink wiped"

    def oracle_plan(self, layout, T_world_tcp0):
        Te = layout.poses["eraser"]
        R = yaw_nearest(down_rotation(Te[:3, 1]), T_world_tcp0[:3, :3])  # close across the block
        drop = np.array([0.0, 0.0, -self.grasp.pad_offset_m])
        off = Te[:3, :3] @ GRIP_LOCAL + drop  # the TCP relative to the eraser's origin
        grasp = Te[:3, 3] + off
        path = [p + off for p in self.wipe_path(layout, ROWS_X, self.grasp.press_m)]
        # a row 1.6 s, the step to the next 0.6 s
        return tool_use_waypoints(grasp, R, path, [1.6 if k % 2 == 1 else 0.6 for k in range(1, len(path))],
                                  put_down=grasp + self.put_down_shift(layout))

    def put_down_shift(self, layout: Layout) -> np.ndarray:
        """(3,) world: from where the eraser lay to where it is put down, ``PUT_DOWN_X`` along board -x."""
        return -PUT_DOWN_X * layout.poses["board"][:3, 0]

    def failure_phase(self, ever_closed, rise_m, joint_max):
        if not ever_closed:
            return "never closed the gripper"
        return "grasp missed (eraser never lifted 3 cm)" if rise_m < 0.03 else "lifted, the board not wiped"

    def moved_object(self, layout):
        return "eraser"


TASK = Erase()
