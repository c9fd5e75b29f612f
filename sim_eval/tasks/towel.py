"""towel: lift the towel's end nearest the person and fold it onto its far end (the paper's section 4.1; real
robot 10/15).

A kitchen towel lies flat on the table, its hem (the rolled edge nearest the person) across the person's
view. The person pinches the hem at its middle, lifts it over the towel's fold line along a half circle and
lays it on the far end, ``FOLD_INSET_M`` inside its edge (as a careful folder does, so that the hem does not
hang over), then lets go. Success: every vertex of the near edge within ``MATE_M`` (horizontally)
of its mirror on the far edge and above it, the far edge moved less than ``MAX_FAR_SHIFT_M``, the hem let go.

Frames. The towel's: origin at its centre on the table, +x away from the person (from the hem to the far
end), +y along the hem, +z up. The near half's part frame: origin on the fold line at the cloth's top, turned
about +y by the fold angle (0 flat, pi folded onto the far half). The fold line lies ``FOLD_INSET_M / 2``
nearer the person than the midline, so that the folded hem lands that far inside the far edge.

Two worlds, one towel.
- The recording world (kinematic) draws the towel as two 3 mm panels, the near one hinged on the fold line
  (``JointPart``): the fold is a rotation of the near half about that line, which the person's pinch
  follows (the hem's site), as a door follows its handle. Its ground truth is the fold angle.
- The robot scene has a cloth (``Towel.robot_mjcf``): a MuJoCo flex, an 8 x 8 grid whose edges keep their
  lengths (equality constraints), colliding with itself, lying on an invisible copy of the table top, and
  the hem, a rigid capsule that the near edge's vertices hang from (connect constraints). The gripper
  pinches the hem's grip, a capsule along the hem that turns about the vertical through its middle.
  Contact bitmasks keep the cloth and the robot apart. The success predicate reads the cloth's vertices.

Simplified, and said so in the README: the hem is rigid, its bending where it is pinched lumped into the
grip's hinge; the cloth is coarse (8 x 8) and has no bending stiffness (MuJoCo 4.0.1 refuses flex elasticity
under the implicit integrators the arm needs); the recording world's fold is a rigid rotation, with no drape
or wrinkles; the towel starts flat.
"""
from __future__ import annotations

import cv2
import numpy as np

from geometry.se3 import make_T

from sim_eval.world.mjcf import pose_attr
from sim_eval.world.textures import blobs, png, texture

from .base import (PREGRASP_CLOSURE, Geom, GraspSpec, JointPart, Keyframe, Layout, ObjectSpec, Task, Waypoint,
                   WorldState, aligned_yaw, approach_yaw, down_rotation, pose2d, yaw_nearest, yaw_of)

# a 30 x 36 cm kitchen towel (x from the hem to the far end), 80 g; the recording world's panels 3 mm thick
TOWEL_HX, TOWEL_HY, PANEL_T = 0.15, 0.18, 0.003
TOWEL_KG = 0.08
# the hem: a rolled edge, a 12 mm capsule along the near edge (20 g)
HEM_R = 0.006
HEM_KG = 0.02
GRID = 8  # the robot scene's cloth: GRID x GRID vertices (10 x 10 cost 2.4x the physics time, for the same oracle)
CLOTH_R = 0.002  # the flex's contact radius: its vertices lie this high above the table
MATE_M = 0.05  # success: each near-edge vertex within this of its far-edge mirror, horizontally
MAX_FAR_SHIFT_M = 0.05
# the hem is laid this far inside the far edge: released over the edge itself, the hem rolled off it onto the
# table in 2 of 4 human-fingertip replays (dev), its edge then level with the far edge, not on it
FOLD_INSET_M = 0.015
FOLD_X = -FOLD_INSET_M / 2  # the fold line (towel frame x)
NEAR_HX = (TOWEL_HX + FOLD_X) / 2  # half the near half's length (from the hem to the fold line)
FAR_HX = (TOWEL_HX - FOLD_X) / 2


def _near(x: float, y: float, z: float) -> tuple[float, float, float]:
    """The near half's part frame of a towel-frame point on the flat towel (its top: z = PANEL_T)."""
    return (x - FOLD_X, y, z - PANEL_T)


NEAR = JointPart(
    "near",
    (Geom("box", (NEAR_HX, TOWEL_HY, PANEL_T / 2), (-NEAR_HX, 0.0, -PANEL_T / 2), texture="towel_near"),
     Geom("capsule", (HEM_R, TOWEL_HY - HEM_R), _near(-TOWEL_HX, 0.0, HEM_R), rgba=(0.62, 0.16, 0.14, 1.0),
          euler=(1.5708, 0.0, 0.0))),
    origin=(FOLD_X, 0.0, PANEL_T), axis=(0.0, 1.0, 0.0), range=(0.0, np.pi),
    # on the near half's top, 4 cm inside its corners (clear of the hem, 1.2 cm wide at its edge)
    keypoints={"near_l": _near(-TOWEL_HX + 0.04, -TOWEL_HY + 0.05, PANEL_T),
               "near_r": _near(-TOWEL_HX + 0.04, TOWEL_HY - 0.05, PANEL_T),
               "mid_nl": _near(-0.04, -TOWEL_HY + 0.05, PANEL_T), "mid_nr": _near(-0.04, TOWEL_HY - 0.05, PANEL_T)},
    sites={"hem": _near(-TOWEL_HX, 0.0, HEM_R)},  # the hem's axis at its middle: where the pinch holds it
)
TOWEL = ObjectSpec(
    "towel", "a kitchen towel",
    (Geom("box", (FAR_HX, TOWEL_HY, PANEL_T / 2), (FOLD_X + FAR_HX, 0.0, PANEL_T / 2), texture="towel_far"),),
    {"far_l": (TOWEL_HX - 0.04, -TOWEL_HY + 0.05, PANEL_T), "far_r": (TOWEL_HX - 0.04, TOWEL_HY - 0.05, PANEL_T),
     "mid_fl": (0.04, -TOWEL_HY + 0.05, PANEL_T), "mid_fr": (0.04, TOWEL_HY - 0.05, PANEL_T)},
    movable=False, parts=(NEAR,), radius=0.24,
)
HEM = "towel/near/hem"


def _woven(rng, n, size, base, check, band):
    """A towel's print: a plaid of stripes at irregular places and widths (a regular check repeats, and a
    matcher cannot tell its cells apart) on ``base``, a wide ``band`` across one end (image column 0), and
    blots."""
    img = (np.array(base) * (0.85 + 0.25 * n)).clip(0, 255).astype(np.uint8)
    for axis in (0, 1):
        k = int(rng.integers(size // 5, size // 4))
        while k < size:
            w = int(rng.integers(2, size // 20))
            col = check if rng.random() < 0.7 else (250, 250, 240)
            if axis:
                img[:, k:k + w] = col
            else:
                img[k:k + w, :] = col
            k += w + int(rng.integers(size // 16, size // 5))
    img[:, :size // 6] = band
    blobs(rng, img, 45, 3, size // 14, [(30, 30, 40), (250, 250, 240), (240, 180, 40), (60, 140, 70)])
    return img


def _paint_near(rng, n, size):
    """The near half: cream with a red check and a red band along the hem."""
    return _woven(rng, n, size, (235, 225, 205), (190, 60, 50), (170, 40, 35))


def _paint_far(rng, n, size):
    """The far half: cream with a blue check and a blue band along the far end."""
    img = _woven(rng, n, size, (235, 225, 205), (50, 80, 170), (35, 55, 140))
    return img[:, ::-1].copy()  # its band at the far end (image column size - 1: the towel's +x)


def cloth_texture() -> np.ndarray:
    """(S, 2S, 3) RGB of the robot scene's cloth, drawn as the recording world draws the two panels.

    A box's top face shows its look with the image's columns along the box's +x and rows along -y; a flex
    grid's texture runs its columns along +x over the whole towel and its rows along +y: the two halves side
    by side (near at -x, each as long as its half), the rows reversed."""
    near, far = texture("towel_near", 0, Towel.looks), texture("towel_far", 0, Towel.looks)
    S = near.shape[0]
    w = int(round(2 * S * NEAR_HX / TOWEL_HX))
    near, far = cv2.resize(near, (w, S), interpolation=cv2.INTER_AREA), cv2.resize(far, (2 * S - w, S), interpolation=cv2.INTER_AREA)
    return np.concatenate([near, far], 1)[::-1].copy()


def edges_world(layout: Layout, state: WorldState) -> tuple[np.ndarray, np.ndarray]:
    """(GRID, 3) world positions of the near edge's and the far edge's points, in order along +y: the robot
    scene's cloth vertices (``state.extras["towel_vertices"]``, (GRID * GRID, 3), x-major), or the recording
    world's panels at the fold angle (their mid-thickness)."""
    v = state.extras.get("towel_vertices")
    if v is not None:
        v = np.asarray(v).reshape(GRID, GRID, 3)
        return v[0], v[-1]
    ys = np.linspace(-TOWEL_HY, TOWEL_HY, GRID)
    Tn = Towel().T_world_part(layout.poses, "towel/near", state.joints.get("towel/near", 0.0))
    near = np.stack([np.full(GRID, -TOWEL_HX - FOLD_X), ys, np.full(GRID, -PANEL_T / 2)], 1) @ Tn[:3, :3].T + Tn[:3, 3]
    Tt = state.poses["towel"]
    far = np.stack([np.full(GRID, TOWEL_HX), ys, np.full(GRID, PANEL_T / 2)], 1) @ Tt[:3, :3].T + Tt[:3, 3]
    return near, far


def far_edge_start(layout: Layout) -> np.ndarray:
    """(GRID, 3) world: the far edge where it lies at the start (the cloth's vertices' height)."""
    ys = np.linspace(-TOWEL_HY, TOWEL_HY, GRID)
    T = layout.poses["towel"]
    return np.stack([np.full(GRID, TOWEL_HX), ys, np.full(GRID, CLOTH_R)], 1) @ T[:3, :3].T + T[:3, 3]


class Towel(Task):
    name = "towel"
    description = "fold the towel: lift its near end and lay it onto its far end"
    objects = (TOWEL,)
    looks = {"towel_near": _paint_near, "towel_far": _paint_far}
    # the pinch closes across the hem (the towel's x); the pads' tips 4 mm past the pinch (the person's pinch
    # holds the hem at its axis, 6 mm up), below the axis: closing above it squeezed the hem out from under the
    # pads (a `dev` policy episode: its TCP 9 mm up). A retargeting constant, from the hem's radius
    grasp = GraspSpec("down", "thumb_index", pad_offset_m=0.004)
    horizon_steps = 110  # control steps at 10 Hz (the demonstrations take 6-9 s)
    label_groups = {"towel_near": [f"towel/{k}" for k in NEAR.keypoints],
                    "towel_far": [f"towel/{k}" for k in TOWEL.keypoints]}
    part_outlines = {
        "towel_near": ("towel", lambda s: [(x, y, PANEL_T) for x, y in ((-TOWEL_HX, -TOWEL_HY), (-TOWEL_HX, TOWEL_HY),
                                                                          (FOLD_X, TOWEL_HY), (FOLD_X, -TOWEL_HY))]),
        "towel_far": ("towel", lambda s: [(x, y, PANEL_T) for x, y in ((FOLD_X, -TOWEL_HY), (FOLD_X, TOWEL_HY),
                                                                         (TOWEL_HX, TOWEL_HY), (TOWEL_HX, -TOWEL_HY))])}
    paper = {"vision": 0, "affordance": 10, "no_augmentation": 0, "mono_depth": 0, "egozero": 10, "privileged": None}

    def sample_layout(self, rng, table_height):
        x, y = rng.uniform(-0.06, 0.04), rng.uniform(-0.12, 0.12)
        return Layout(table_height, {"towel": pose2d(x, y, rng.uniform(-0.3, 0.3), table_height)})

    def keyframes(self, layout, rng):
        hem0 = self.site_world(layout, HEM, {})
        # the pinch closes across the hem: the fingers point along it (of the two ways, the one nearer the reach)
        yaw = aligned_yaw(yaw_of(layout.poses["towel"]) + np.pi / 2, approach_yaw(hem0[:2], rng)) + rng.normal(0, 0.05)
        pitch = rng.uniform(0.6, 0.9)
        sp = rng.uniform(0.8, 1.3)
        final = rng.uniform(3.0, 3.12)  # the hem laid on the far end (172-179 deg)
        fold = (("towel/near", final),)
        hem1 = self.site_world(layout, HEM, {"towel/near": final})
        return [
            Keyframe(rng.uniform(1.0, 1.6) * sp, tuple(hem0 + [0, 0, 0.08 + rng.uniform(0, 0.04)]), yaw, pitch,
                     PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.6, 0.9) * sp, tuple(hem0), yaw, pitch, PREGRASP_CLOSURE),
            Keyframe(rng.uniform(0.3, 0.45), tuple(hem0), yaw, pitch, 1.0),
            Keyframe(rng.uniform(1.6, 2.4) * sp, HEM, yaw, pitch, 1.0, joints=fold),
            Keyframe(rng.uniform(0.3, 0.45), HEM, yaw, pitch, 0.1, joints=fold),
            Keyframe(rng.uniform(0.8, 1.1) * sp, tuple(hem1 + [-0.10, 0.0, 0.15]), yaw, pitch, 0.0),
        ]

    def success(self, layout, state: WorldState):
        near, far = edges_world(layout, state)
        shift = float(np.max(np.linalg.norm((far - far_edge_start(layout))[:, :2], axis=1)))
        gap = np.linalg.norm((near - far)[:, :2], axis=1)
        below = int(np.sum(near[:, 2] <= far[:, 2]))
        if shift >= MAX_FAR_SHIFT_M:
            return False, f"the far edge was dragged {100 * shift:.1f} cm (at most {100 * MAX_FAR_SHIFT_M:.0f} cm)"
        why = f"the near edge {100 * np.max(gap):.1f} cm from the far edge at most"
        if np.max(gap) > MATE_M:
            return False, why + f" (needs {100 * MATE_M:.0f} cm)"
        if below:
            return False, why + f", {below} of its {GRID} points not above it"
        return True, why

    def oracle_plan(self, layout, T_world_tcp0):
        Tt = layout.poses["towel"]
        R = yaw_nearest(down_rotation(Tt[:3, 0]), T_world_tcp0[:3, :3])  # close across the hem
        down = np.array([0.0, 0.0, -self.grasp.pad_offset_m])
        hem = lambda angle: self.site_world(layout, HEM, {"towel/near": angle}) + down  # noqa: E731
        wps = [Waypoint(make_T(R, hem(0.0) + [0, 0, 0.10]), False, 1.5), Waypoint(make_T(R, hem(0.0)), False, 1.0),
               Waypoint(make_T(R, hem(0.0)), True, 0.6)]
        # the hem along the half circle about the fold line (radius half the towel's length, less the inset), 2 s
        for a in np.radians(np.linspace(15, 180, 12)):
            wps.append(Waypoint(make_T(R, hem(a) + [0, 0, 0.01 * (a > 3.0)]), True, 2.0 / 12))
        p = wps[-1].T_world_tcp[:3, 3]
        wps += [Waypoint(make_T(R, p), True, 0.4), Waypoint(make_T(R, p), False, 0.5),
                Waypoint(make_T(R, p + [0, 0, 0.12]), False, 0.8)]
        return wps

    def failure_phase(self, ever_closed, rise_m, joint_max):
        if not ever_closed:
            return "never closed the gripper"
        return "grasp missed (the hem never lifted 3 cm)" if rise_m < 0.03 else "lifted, not folded onto the far end"

    def moved_object(self, layout):
        return "towel_hem"  # the robot scene's hem (Towel.robot_mjcf)

    # ------------------------------------------------------------------ the robot scene's cloth
    def robot_mjcf(self, layout: Layout, materials: dict[str, str]):
        """The cloth, its hem and their constraints (``sim_eval.robot.scene.RobotMJCF``)."""
        from sim_eval.robot.scene import RobotMJCF

        T = layout.poses["towel"]
        dx, dy = 2 * TOWEL_HX / (GRID - 1), 2 * TOWEL_HY / (GRID - 1)
        # contact bits: the cloth (4) touches only the hidden table top and the hem (8); the hem's grip (1) the
        # table and the robot. The hidden top is 4 cm thick: a hem pressed onto the cloth pushed the vertices
        # through a 2 mm one
        towel = (f'<body name="towel" {pose_attr(T)}>'
                 f'<geom name="towel_support" type="box" size="{TOWEL_HX + 0.25} {TOWEL_HY + 0.25} 0.02" '
                 f'pos="0 0 -0.02" contype="4" conaffinity="4" rgba="0 0 0 0" group="3"/>'
                 f'<flexcomp name="towel_cloth" type="grid" count="{GRID} {GRID} 1" spacing="{dx:.6f} {dy:.6f} 0.01" '
                 f'pos="0 0 {CLOTH_R}" dim="2" radius="{CLOTH_R}" mass="{TOWEL_KG}" material="mat_towel_cloth">'
                 f'<edge equality="true"/>'
                 f'<contact contype="4" conaffinity="4" selfcollide="auto" condim="3" friction="0.8 0.005 0.0001"/>'
                 f'</flexcomp></body>')
        T_hem = T @ make_T(np.eye(3), [-TOWEL_HX, 0.0, HEM_R])
        density = HEM_KG / (np.pi * HEM_R ** 2 * 2 * TOWEL_HY)
        # the grip: what the gripper holds, the hem's whole length, turns about the vertical through the hem's
        # middle against the hem the cloth hangs from (a cloth's edge bends where it is pinched; here lumped into
        # one hinge). A wholly rigid hem turned with a gripper closing a few degrees off square to it (the human
        # fingertips' pinch axis lies within +-10 deg of square when the label closes): its ends landed 4-5 cm off
        # the far edge's (2 of 4 `dev` replays). A grip of the middle 6 cm only was missed by policies whose
        # pinch lay further along the hem (4 of 15 `dev` grasps)
        hem = (f'<body name="towel_hem" {pose_attr(T_hem)}><freejoint name="towel_hem_free"/>'
               f'<geom name="towel_hem_g0" type="capsule" size="{HEM_R} {TOWEL_HY - HEM_R}" euler="1.5708 0 0" '
               f'density="{density:.1f}" rgba="0.62 0.16 0.14 1" contype="8" conaffinity="4" condim="3"/>'
               f'<body name="towel_hem_grip"><joint name="towel_hem_grip_yaw" type="hinge" axis="0 0 1" damping="0.02"/>'
               f'<geom name="towel_hem_grip_g0" type="capsule" size="{HEM_R} {TOWEL_HY - HEM_R}" euler="1.5708 0 0" '
               f'density="{density / 10:.1f}" rgba="0.62 0.16 0.14 1" contype="1" conaffinity="1" '
               f'friction="1.0 0.01 0.002" condim="6"/></body></body>')
        # the near edge's vertices (x-major grid: the first GRID) hang from the hem's axis
        ys = np.linspace(-TOWEL_HY, TOWEL_HY, GRID)
        eq = "".join(f'<connect body1="towel_hem" body2="towel_cloth_{j}" anchor="0 {y:.6f} {CLOTH_R - HEM_R:.6f}"/>'
                     for j, y in enumerate(ys))
        return RobotMJCF({"towel": towel + hem}, after_worldbody=f"<equality>{eq}</equality>",
                         contact_bodies=("towel_hem", "towel_hem_grip"), assets={"towel_cloth.png": png(cloth_texture())},
                         asset_xml='<texture name="tex_towel_cloth" type="2d" file="towel_cloth.png"/>'
                                   '<material name="mat_towel_cloth" texture="tex_towel_cloth" specular="0.1"/>')

    def robot_extras(self, scene) -> dict:
        """The cloth's vertices, (GRID * GRID, 3) world, x-major (``edges_world``)."""
        return {"towel_vertices": scene.data.flexvert_xpos.copy()}


TASK = Towel()
