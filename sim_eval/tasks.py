"""Task definitions shared by the human recorder and the robot evaluator.

A task declares its objects (geoms, procedural texture, named keypoints in the object frame, a
grounding prompt), how object poses are randomised, the demonstrator's keyframes, and a success
predicate on the world state. Object frames: origin at the object's bottom centre, +z up; poses on
the table are (x, y, yaw). World: table top centre at (0, 0, table_height), the person at -x.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np

from geometry.se3 import make_T
from scipy.spatial.transform import Rotation


@dataclass(frozen=True)
class Geom:
    type: str  # box | cylinder | ellipsoid | sphere | capsule
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    texture: str | None = None
    rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    prompt: str
    geoms: tuple[Geom, ...]
    keypoints: dict[str, tuple[float, float, float]]
    movable: bool = True
    door: tuple[Geom, ...] = ()  # geoms of a hinged door (oven): door frame at the hinge, +x along the hinge
    door_hinge: tuple[float, float, float] = (0.0, 0.0, 0.0)  # hinge position in the object frame
    door_keypoints: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # in the door frame
    radius: float = 0.08  # footprint radius for placement


def pose2d(x: float, y: float, yaw: float, z: float) -> np.ndarray:
    return make_T(Rotation.from_euler("z", yaw).as_matrix(), [x, y, z])


def door_T(spec: ObjectSpec, angle: float) -> np.ndarray:
    """T_object_door for a door opened by ``angle`` rad (0 closed, pi/2 flat), rotating about object -y... x."""
    # the door hangs from a hinge along the object's y axis at the front-bottom edge (front = +x side
    # faces the person at -x, so the front is -x); opening tips its top towards -x.
    return make_T(Rotation.from_euler("y", -angle).as_matrix(), spec.door_hinge)


@dataclass
class Layout:
    """One episode's scene: object poses (name -> T_world_object), table height, extras."""

    table_height: float
    poses: dict[str, np.ndarray]
    target: str | None = None  # fruit: which fruit the prompt names
    extras: dict[str, Any] = field(default_factory=dict)


def keypoints_world(task: "Task", layout: Layout, poses: dict[str, np.ndarray] | None = None,
                    door_angle: float = 0.0) -> dict[str, np.ndarray]:
    """Named keypoints ``object/point`` -> (3,) in world."""
    poses = poses or layout.poses
    out = {}
    for spec in task.objects:
        T = poses[spec.name]
        for k, p in spec.keypoints.items():
            out[f"{spec.name}/{k}"] = T[:3, :3] @ np.asarray(p) + T[:3, 3]
        if spec.door:
            Td = T @ door_T(spec, door_angle)
            for k, p in spec.door_keypoints.items():
                out[f"{spec.name}/{k}"] = Td[:3, :3] @ np.asarray(p) + Td[:3, 3]
    return out


@dataclass(frozen=True)
class Keyframe:
    """The demonstrator's pinch point (between thumb and index tips) at the end of a segment."""

    duration: float
    pos: tuple[float, float, float] | None  # world; None: follow the oven handle at ``door``
    yaw: float  # finger direction in the table plane
    pitch: float  # fingers tipped down from horizontal (rad)
    closure: float  # 0 open .. 1 pinch
    attach: str | None = None  # object held during this segment
    door: float | None = None  # oven door angle at the end of the segment


# The hand arrives open (its widest aperture, 7.8-9.9 cm between the tips for the hands drawn) and closes only
# there: a person's grip aperture peaks near the object and shuts on contact, so the thumb-index distance
# crosses the gripper label's 7 cm during the closing, not during the reach (at 0.2, the earlier value,
# a small hand's tips were 6.1 cm apart in mid-air and the label closed up to 9 cm above the object).
PREGRASP_CLOSURE = 0.0


def _place(rng: np.random.Generator, n: int, radii: list[float], box=((-0.12, 0.14), (-0.24, 0.24)),
           min_gap: float = 0.03, tries: int = 500) -> list[tuple[float, float]]:
    for _ in range(tries):
        pts = [(rng.uniform(*box[0]), rng.uniform(*box[1])) for _ in range(n)]
        if all(np.hypot(pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]) > radii[i] + radii[j] + min_gap
               for i in range(n) for j in range(i)):
            return pts
    raise RuntimeError("could not place objects without overlap")


@dataclass
class Task:
    name: str
    objects: tuple[ObjectSpec, ...]
    table_heights: tuple[float, ...]
    sample_layout: Callable[[np.random.Generator, float], Layout]
    keyframes: Callable[["Task", Layout, np.random.Generator], list[Keyframe]]
    success: Callable[["Task", Layout, dict[str, np.ndarray], float], tuple[bool, str]]
    description: str = ""

    def spec(self, name: str) -> ObjectSpec:
        return next(o for o in self.objects if o.name == name)

    def point_names(self) -> list[str]:
        return [f"{o.name}/{k}" for o in self.objects for k in list(o.keypoints) + list(o.door_keypoints)]


# ---------------------------------------------------------------------------------------------- bread
# a 10 x 5 cm slice (half a slice): a parallel gripper (8 cm opening) closes across its width with +-1.5 cm
# to spare, which the hand labels' error (1-2 cm, as the paper's) needs
BREAD = ObjectSpec(
    "bread", "a slice of bread",
    (Geom("box", (0.05, 0.025, 0.008), (0, 0, 0.008), texture="bread"),
     # the raised crust along one long edge, as on a real slice: the slice has no rotational symmetry
     Geom("box", (0.05, 0.0055, 0.0025), (0.0, 0.0195, 0.0185), rgba=(0.42, 0.24, 0.09, 1.0))),
    {"corner_fl": (-0.05, -0.025, 0.016), "corner_fr": (-0.05, 0.025, 0.016), "corner_bl": (0.05, -0.025, 0.016),
     "corner_br": (0.05, 0.025, 0.016), "centre": (0.0, 0.0, 0.016), "edge_f": (-0.05, 0.0, 0.016)},
    radius=0.06,
)
PLATE = ObjectSpec(
    "plate", "a plate",
    (Geom("cylinder", (0.11, 0.005), (0, 0, 0.005), texture="plate"),),
    {"centre": (0, 0, 0.01), "rim_n": (0.1, 0, 0.01), "rim_s": (-0.1, 0, 0.01), "rim_e": (0, 0.1, 0.01),
     "rim_w": (0, -0.1, 0.01)},
    movable=False, radius=0.11,
)


def _bread_layout(rng, h):
    (bx, by), (px, py) = _place(rng, 2, [BREAD.radius, PLATE.radius])
    return Layout(h, {"bread": pose2d(bx, by, rng.uniform(-np.pi, np.pi), h),
                      "plate": pose2d(px, py, rng.uniform(-np.pi, np.pi), h)})


def _approach_yaw(target_xy, rng) -> float:
    """Fingers point from the person (at -x) towards the target, with a per-demo variation."""
    d = np.asarray(target_xy) - np.array([-0.55, -0.15])
    return float(np.arctan2(d[1], d[0]) + rng.normal(0, 0.2))


# A pinch's thumb -> index axis is oblique to the hand: the thumb sits nearer the wrist. To close across an
# object's narrow axis a person turns the hand by this much (the simulated hand's angle between its lateral
# axis and the thumb -> index direction as the tips close, sim_eval.control.hand_pinch_yaw_offset_deg).
PINCH_AXIS_YAW = np.radians(-35.0)


def aligned_yaw(axis_yaw: float, natural_yaw: float) -> float:
    """The hand yaw whose pinch (thumb -> index) axis lies across ``axis_yaw`` (the direction the fingers
    would point along, i.e. the object's long axis, or into a handle), of the two, the one nearer the
    natural approach."""
    k = np.round((natural_yaw - axis_yaw) / np.pi)
    return float(axis_yaw + k * np.pi + PINCH_AXIS_YAW)


def _yaw_of(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def _pick_place_keyframes(pick: np.ndarray, place: np.ndarray, obj: str, rng, lift=0.12, grasp_h=0.0,
                          object_yaw: float | None = None):
    yaw = _approach_yaw(pick[:2], rng)
    if object_yaw is not None:
        yaw = aligned_yaw(object_yaw, yaw) + rng.normal(0, 0.05)
    yaw2 = yaw + rng.normal(0, 0.25)
    pitch = rng.uniform(0.5, 0.9)
    sp = rng.uniform(0.8, 1.3)  # speed of this person
    above = pick + [0, 0, 0.08 + rng.uniform(0, 0.05)]
    return [
        Keyframe(rng.uniform(1.0, 1.6) * sp, tuple(above), yaw, pitch, PREGRASP_CLOSURE),
        Keyframe(rng.uniform(0.6, 0.9) * sp, tuple(pick + [0, 0, grasp_h]), yaw, pitch, PREGRASP_CLOSURE),
        Keyframe(rng.uniform(0.3, 0.45), tuple(pick + [0, 0, grasp_h]), yaw, pitch, 1.0),
        Keyframe(rng.uniform(0.6, 0.9) * sp, tuple(pick + [0, 0, lift]), yaw, pitch, 1.0, attach=obj),
        Keyframe(rng.uniform(0.8, 1.2) * sp, tuple(place + [0, 0, lift]), yaw2, pitch, 1.0, attach=obj),
        Keyframe(rng.uniform(0.5, 0.8) * sp, tuple(place), yaw2, pitch, 1.0, attach=obj),
        Keyframe(rng.uniform(0.3, 0.45), tuple(place), yaw2, pitch, 0.1),
        Keyframe(rng.uniform(0.8, 1.1) * sp, tuple(place + [-0.15, -0.1, 0.2]), yaw2, pitch, 0.0),
    ]


def _bread_keyframes(task, layout: Layout, rng):
    Tb, Tp = layout.poses["bread"], layout.poses["plate"]
    # pinch the slice at a point on its top surface (grasp point varies per person)
    # along the slice's length anywhere, across its width at the middle: thumb on one long edge, index on the other
    local = np.array([rng.uniform(-0.025, 0.025), rng.normal(0, 0.003), 0.016])
    pick = Tb[:3, :3] @ local + Tb[:3, 3]
    offset = pick - Tb[:3, 3]
    place = Tp[:3, 3] + [rng.normal(0, 0.015), rng.normal(0, 0.015), 0.011] + [offset[0], offset[1], 0.0]
    place[2] = Tp[2, 3] + 0.010 + 0.016
    return _pick_place_keyframes(pick, place, "bread", rng, object_yaw=_yaw_of(Tb))


def _bread_success(task, layout, poses, door_angle):
    b, p = poses["bread"][:3, 3], poses["plate"][:3, 3]
    d = float(np.hypot(*(b[:2] - p[:2])))
    if d > 0.11 - 0.03:
        return False, f"bread centre {100 * d:.1f} cm from the plate centre"
    if not (p[2] + 0.005 < b[2] < p[2] + 0.05):
        return False, "bread not resting on the plate"
    return True, "bread on plate"


BREAD_TASK = Task("bread", (BREAD, PLATE), (0.72, 0.76, 0.80), _bread_layout, _bread_keyframes, _bread_success,
                  "put a slice of bread on a plate")

# ---------------------------------------------------------------------------------------------- oven
_OV = dict(dx=0.16, dy=0.20, dz=0.13)  # half sizes of the body
_TOP_INSET = 0.025
OVEN = ObjectSpec(
    "oven", "a toaster oven",
    (Geom("box", (_OV["dx"], _OV["dy"], _OV["dz"]), (0, 0, _OV["dz"] + 0.02), texture="oven"),
     Geom("cylinder", (0.012, 0.01), (-_OV["dx"] - 0.006, _OV["dy"] - 0.04, 0.2), rgba=(0.1, 0.1, 0.1, 1),
          euler=(0, 1.5708, 0)),
     Geom("box", (0.02, 0.02, 0.01), (0.12, 0.15, 0.01), rgba=(0.2, 0.2, 0.2, 1)),
     Geom("box", (0.02, 0.02, 0.01), (0.12, -0.15, 0.01), rgba=(0.2, 0.2, 0.2, 1)),
     Geom("box", (0.02, 0.02, 0.01), (-0.12, 0.15, 0.01), rgba=(0.2, 0.2, 0.2, 1)),
     Geom("box", (0.02, 0.02, 0.01), (-0.12, -0.15, 0.01), rgba=(0.2, 0.2, 0.2, 1))),
    # the top's points sit 2.5 cm inside its corners: a corner's patch is half wall behind it, which moves with
    # parallax, and the tracker lost the back corner in most demonstrations
    {"top_fl": (-_OV["dx"] + _TOP_INSET, -_OV["dy"] + _TOP_INSET, 0.28),
     "top_fr": (-_OV["dx"] + _TOP_INSET, _OV["dy"] - _TOP_INSET, 0.28),
     "top_bl": (_OV["dx"] - _TOP_INSET, -_OV["dy"] + _TOP_INSET, 0.28),
     "knob": (-_OV["dx"] - 0.012, _OV["dy"] - 0.04, 0.2)},
    movable=False,
    # door frame: origin on the hinge line (front-bottom edge), +z up the closed door, +x out of it
    door=(Geom("box", (0.008, 0.14, 0.10), (-0.008, -0.04, 0.10), texture="oven_door"),
          Geom("capsule", (0.008, 0.10), (-0.035, -0.04, 0.175), rgba=(0.85, 0.85, 0.88, 1), euler=(1.5708, 0, 0)),
          Geom("box", (0.012, 0.006, 0.006), (-0.022, 0.05, 0.175), rgba=(0.6, 0.6, 0.6, 1)),
          Geom("box", (0.012, 0.006, 0.006), (-0.022, -0.13, 0.175), rgba=(0.6, 0.6, 0.6, 1))),
    door_hinge=(-_OV["dx"], 0.0, 0.04),
    # keypoints lie on visible surfaces (a tracked pixel is a surface point): the handle's front, not its axis.
    # The door's two points sit 2.5 cm in from its sides and 8 cm up, as the top's sit inside its corners: at the
    # door's top corners half of a patch was the body or the wall behind, moving with parallax (measured: door_tl
    # +16.6 mm along the ray), and just under the handle its ends, 2.7 cm proud, cover them from above
    door_keypoints={"handle_l": (-0.043, -0.14, 0.175), "handle_r": (-0.043, 0.06, 0.175),
                    "door_tl": (-0.016, -0.155, 0.08), "door_tr": (-0.016, 0.075, 0.08), "handle_c": (-0.043, -0.04, 0.175)},
    radius=0.2,
)
HANDLE_LOCAL = np.array([-0.035, -0.04, 0.175])  # door frame


def handle_world(layout: Layout, angle: float) -> np.ndarray:
    T = layout.poses["oven"] @ door_T(OVEN, angle)
    return T[:3, :3] @ HANDLE_LOCAL + T[:3, 3]


def _oven_layout(rng, h):
    x, y = rng.uniform(0.02, 0.12), rng.uniform(-0.12, 0.12)
    return Layout(h, {"oven": pose2d(x, y, rng.uniform(-0.35, 0.35), h)})


def _oven_keyframes(task, layout, rng):
    h0 = handle_world(layout, 0.0)
    # the fingers point into the door (the oven's +x), the pinch closes around the bar
    yaw = aligned_yaw(_yaw_of(layout.poses["oven"]), _approach_yaw(h0[:2], rng)) + rng.normal(0, 0.05)
    sp = rng.uniform(0.8, 1.3)
    pitch = rng.uniform(0.2, 0.5)
    final = rng.uniform(1.25, 1.45)
    return [
        Keyframe(rng.uniform(1.0, 1.6) * sp, tuple(h0 + [-0.10, rng.normal(0, 0.03), 0.04]), yaw, pitch,
                 PREGRASP_CLOSURE),
        Keyframe(rng.uniform(0.5, 0.8) * sp, tuple(h0), yaw, pitch, PREGRASP_CLOSURE),
        Keyframe(rng.uniform(0.3, 0.45), tuple(h0), yaw, pitch, 1.0),
        Keyframe(rng.uniform(1.2, 1.8) * sp, None, yaw, pitch + 0.6, 1.0, attach="oven_door", door=final),
        Keyframe(rng.uniform(0.3, 0.45), None, yaw, pitch + 0.6, 0.1, door=final),
        Keyframe(rng.uniform(0.8, 1.1) * sp, tuple(handle_world(layout, final) + [-0.15, -0.1, 0.2]), yaw,
                 pitch, 0.0),
    ]


def _oven_success(task, layout, poses, door_angle):
    ok = door_angle > np.radians(60)
    return ok, f"door at {np.degrees(door_angle):.0f} deg" + (" (open)" if ok else " (< 60 deg)")


OVEN_TASK = Task("oven", (OVEN,), (0.72, 0.76, 0.80), _oven_layout, _oven_keyframes, _oven_success,
                 "open the door of a toaster oven by pulling its handle down")

# ---------------------------------------------------------------------------------------------- fruit
def _fruit(name, prompt, size):
    return ObjectSpec(name, prompt, (Geom("ellipsoid", size, (0, 0, size[2]), texture=name),),
                      {"top": (0, 0, 2 * size[2])}, radius=max(size[:2]))  # a surface point: the centre is never seen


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


def _fruit_layout(rng, h):
    specs = [LEMON, LIME, TANGERINE, BOWL]
    pts = _place(rng, 4, [s.radius for s in specs], min_gap=0.04)
    yaws = [rng.uniform(-np.pi, np.pi) for _ in specs]  # drawn for every object: the stream stays as it was
    yaws[specs.index(BOWL)] *= BOWL_YAW_RANGE / np.pi
    poses = {s.name: pose2d(x, y, yaw, h) for s, (x, y), yaw in zip(specs, pts, yaws)}
    return Layout(h, poses, target=str(rng.choice(FRUITS)))


def _fruit_keyframes(task, layout, rng):
    spec = task.spec(layout.target)
    T = layout.poses[layout.target]
    pick = T[:3, 3] + [0, 0, spec.geoms[0].size[2] + 0.005]  # the fruit's middle (ellipsoid centre)
    bowl = layout.poses["bowl"][:3, 3]
    place = bowl + [rng.normal(0, 0.02), rng.normal(0, 0.02), 0.01 + (pick[2] - T[2, 3])]
    # the lemon is pinched across its narrow axis; the round fruits any way
    oyaw = _yaw_of(T) if layout.target == "lemon" else None
    return _pick_place_keyframes(pick, place, layout.target, rng, lift=0.15, object_yaw=oyaw)


def _fruit_success(task, layout, poses, door_angle):
    bowl = poses["bowl"][:3, 3]
    inside = {f: bool(np.hypot(*(poses[f][:3, 3][:2] - bowl[:2])) < 0.085 and poses[f][2, 3] < bowl[2] + 0.06)
              for f in FRUITS}
    if not inside[layout.target]:
        return False, f"{layout.target} not in the bowl"
    wrong = [f for f in FRUITS if f != layout.target and inside[f]]
    if wrong:
        return False, f"wrong fruit in the bowl: {wrong}"
    return True, f"{layout.target} in the bowl"


FRUIT_TASK = Task("fruit", (LEMON, LIME, TANGERINE, BOWL), (0.72, 0.76, 0.80), _fruit_layout, _fruit_keyframes,
                  _fruit_success, "put the named fruit into the bowl")

TASKS = {t.name: t for t in (BREAD_TASK, OVEN_TASK, FRUIT_TASK)}


def get_task(name: str) -> Task:
    try:
        return TASKS[name]
    except KeyError:
        raise ValueError(f"unknown simulated task {name!r}; tasks are {sorted(TASKS)}") from None


def prompt(task: Task, layout: Layout) -> str:
    if task.name == "fruit":
        return f"put the {layout.target} into the bowl"
    return task.description
