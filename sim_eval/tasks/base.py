"""The task model shared by the recorder and the robot evaluator, and the helpers task modules build on.

A task (a subclass of ``Task``, one module per task in ``sim_eval/tasks/``) declares its objects (geoms,
looks, named keypoints in the object frame, jointed parts), how a scene is drawn, the demonstrator's
keyframes, the robot's grasp, the oracle's plan, the label groups, and a success predicate on a
``WorldState``. Object frames: origin at the object's bottom centre, +z up; poses on the table are
(x, y, yaw). World: the table top's centre at (0, 0, table_height), the person (and the robot) at -x.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Callable

import numpy as np
from scipy.spatial.transform import Rotation

from geometry.se3 import make_T


@dataclass(frozen=True)
class Geom:
    type: str  # box | cylinder | ellipsoid | sphere | capsule
    size: tuple[float, ...]
    pos: tuple[float, float, float] = (0.0, 0.0, 0.0)
    texture: str | None = None  # a look the task paints (Task.looks)
    rgba: tuple[float, float, float, float] = (0.8, 0.8, 0.8, 1.0)
    euler: tuple[float, float, float] = (0.0, 0.0, 0.0)
    # the robot scene's contact attributes of a movable object's geom (MJCF: friction, condim, solref,
    # solimp); empty: the movable default (sim_eval.robot.scene)
    contact: str = ""


def axis_rotation(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` rad about the unit ``axis`` (a signed principal axis is computed by its
    Euler angle, exactly)."""
    a = np.asarray(axis, float)
    k = np.flatnonzero(a)
    if len(k) == 1 and abs(a[k[0]]) == 1.0:
        return Rotation.from_euler("xyz"[k[0]], a[k[0]] * angle).as_matrix()
    return Rotation.from_rotvec(a / np.linalg.norm(a) * angle).as_matrix()


@dataclass(frozen=True)
class JointPart:
    """A part of an object on a hinge (a door, a lid): its own body, keypoints and sites in the part frame.

    Part frame: origin on the hinge line at ``origin`` (object frame); at angle 0 its axes are the object's;
    the part turns by the angle about ``axis``; a ``kind="slide"`` part (a sprung pad) moves along ``axis``
    by the joint's position (metres) instead. Physics (the robot scene): ``damping``, ``frictionloss``,
    ``armature``, a spring (``stiffness``, ``springref``) and the friction's stiffness (``solreffriction``) of
    the joint, ``density`` of its geoms (and a part of a movable object: each geom's ``contact``)."""

    name: str
    geoms: tuple[Geom, ...]
    origin: tuple[float, float, float]
    axis: tuple[float, float, float] = (0.0, -1.0, 0.0)
    range: tuple[float, float] = (0.0, 1.48)
    keypoints: dict[str, tuple[float, float, float]] = field(default_factory=dict)
    sites: dict[str, tuple[float, float, float]] = field(default_factory=dict)  # named points (a handle)
    density: float = 400.0
    damping: float = 0.3
    frictionloss: float = 0.12
    armature: float = 0.002
    stiffness: float = 0.0  # a spring about the hinge (N m / rad) towards ``springref`` (rad)
    springref: float = 0.0
    solreffriction: tuple[float, float] = (0.02, 1.0)  # the friction constraint's time constant and damping ratio
    kind: str = "hinge"  # or "slide" (stiffness then in N/m, springref and range in metres)

    def T_object_part(self, angle: float) -> np.ndarray:
        if self.kind == "slide":
            return make_T(np.eye(3), np.asarray(self.origin) + angle * np.asarray(self.axis, float))
        return make_T(axis_rotation(self.axis, angle), self.origin)


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    prompt: str
    geoms: tuple[Geom, ...]
    keypoints: dict[str, tuple[float, float, float]]
    movable: bool = True  # a free body in the robot scene (else fixed to the table)
    parts: tuple[JointPart, ...] = ()
    radius: float = 0.08  # footprint radius for placement
    density: float = 500.0  # kg/m^3 of a movable object's geoms
    keep_clear: tuple[tuple[float, float, float], ...] = ()  # (x, y, r), object frame: no distractor there
    # an object fixed on another (ink on a whiteboard): in the robot scene its body is nested in that object's
    # body (it moves with it, no joint of its own) and its geoms never collide; the recording world places it
    # as any object (a task's ``push`` rule may move it)
    parent: str | None = None

    def part(self, name: str) -> JointPart:
        return next(p for p in self.parts if p.name == name)


def pose2d(x: float, y: float, yaw: float, z: float) -> np.ndarray:
    return make_T(Rotation.from_euler("z", yaw).as_matrix(), [x, y, z])


@dataclass
class Layout:
    """One episode's scene: object poses (name -> T_world_object), table height, the prompt's target."""

    table_height: float
    poses: dict[str, np.ndarray]
    target: str | None = None  # the object the prompt names (fruit)
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass
class WorldState:
    """What a success predicate reads: rigid poses (name -> T_world_object), joint angles
    (``object/part`` -> rad), and task extras (particles, masks, cloth vertices)."""

    poses: dict[str, np.ndarray]
    joints: dict[str, float] = field(default_factory=dict)
    extras: dict[str, Any] = field(default_factory=dict)


@dataclass(frozen=True)
class Keyframe:
    """The demonstrator's pinch point (between thumb and index tips) at the end of a segment."""

    duration: float
    pos: tuple[float, float, float] | str  # world; or a part's site ``object/part/site`` followed as it turns
    yaw: float  # finger direction in the table plane
    pitch: float  # fingers tipped down from horizontal (rad)
    closure: float  # 0 open .. 1 pinch
    attach: str | None = None  # rigid object carried during this segment
    joints: tuple[tuple[str, float], ...] = ()  # (``object/part``, angle at the end of the segment)


@dataclass(frozen=True)
class GraspSpec:
    """How the robot takes the task's object: approach, closing axis, pad offset (sim_eval.robot.control)."""

    approach: str = "down"  # down | forward (towards the object, pitched down by ``pitch_deg``)
    closing: str = "thumb_index"  # thumb_index | across
    pitch_deg: float = 0.0  # forward approach: below the horizontal
    # the closing axis is the thumb -> index direction turned by this much about the vertical (a retargeting
    # constant; 0: the demonstrators' pinch axis lies across the object, as the simulated ones' does)
    closing_yaw_offset_deg: float = 0.0
    hold_yaw_closed: bool = True  # the orientation set while the gripper was open is kept while it is closed
    # where that orientation is read: "first_closed" (the tips of the first closed action, the hand part way
    # shut) or "last_open" (the last open action's: the hand still open, its tips farthest apart). A held
    # object takes the pads' yaw, so a task that needs the object's yaw kept (the book) reads the open hand's
    yaw_source: str = "first_closed"
    pad_offset_m: float = 0.0  # the TCP sits this far past the fingertips' midpoint along the approach
    min_height_m: float = 0.003  # the TCP (the pads' tips) never goes lower above the table
    # while the gripper is closed the TCP is commanded this much lower: a position-controlled arm presses a held
    # tool onto a surface by aiming past it (a person's push is not in their fingertip positions); 0: no press
    press_m: float = 0.0
    # while closed: "held" (the orientation of the close, ``hold_yaw_closed``) or "arc" (a handle grasped across its
    # bar, ``closing="across"``: the wrist turns about the bar's axis by the angle the handle has swept about a hinge
    # parallel to it, read from the commanded path, ``control.ArcWrist``)
    closed_wrist: str = "held"


@dataclass(frozen=True)
class Waypoint:
    """An oracle's TCP target (world), gripper state, and the time to reach it."""

    T_world_tcp: np.ndarray
    closed: bool
    duration_s: float


Painter = Callable[[np.random.Generator, np.ndarray, int], np.ndarray]  # (rng, noise (S, S, 1), S) -> RGB


class Task:
    """One task. Subclasses set the class attributes and implement ``sample_layout``, ``keyframes``,
    ``success`` and ``oracle_plan``; the rest has pick-and-place defaults."""

    name: str = ""
    description: str = ""
    objects: tuple[ObjectSpec, ...] = ()
    table_heights: tuple[float, ...] = (0.72, 0.76, 0.80)
    looks: dict[str, Painter] = {}  # texture kind -> painter
    grasp: GraspSpec = GraspSpec()
    base_xy: tuple[float, float] = (-0.56, 0.0)  # the robot's base (world x, y), beyond the table's near edge
    horizon_steps: int = 100  # control steps at 10 Hz
    label_groups: dict[str, list[str]] = {}  # points matched together: an object, or a planar part of it
    prompt_objects: list[str] = []  # objects the prompt chooses between
    extra_views: tuple[tuple[str, ...], int] = ((), 0)  # groups labelled on further reference frames, how many
    # group -> (object, outline(spec) -> object-frame points): a part whose region is its surface's outline
    part_outlines: dict[str, tuple[str, Callable[[ObjectSpec], list[tuple[float, float, float]]]]] = {}
    paper: dict[str, int | None] = {}  # Table 1 row -> the paper's real-robot successes of 15

    # ------------------------------------------------------------------ scene and demonstration
    def sample_layout(self, rng: np.random.Generator, table_height: float) -> Layout:
        raise NotImplementedError

    def keyframes(self, layout: Layout, rng: np.random.Generator) -> list[Keyframe]:
        raise NotImplementedError

    def success(self, layout: Layout, state: WorldState) -> tuple[bool, str]:
        raise NotImplementedError

    def prompt(self, layout: Layout) -> str:
        return self.description

    # ------------------------------------------------------------------ the recording world's tool effects
    pushed_objects: tuple[str, ...] = ()  # objects a carried tool moves in the (kinematic) recording world

    def push(self, layout: Layout, tool_prev: dict[str, np.ndarray], tool_now: dict[str, np.ndarray],
             pushed: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        """The recording world's rule for ``pushed_objects``: their poses (name -> T_world_object) after the
        carried objects moved from ``tool_prev`` to ``tool_now`` (name -> T_world_object), over one short
        step (at most 1/60 s). The robot scene has real contacts instead."""
        return pushed

    # ------------------------------------------------------------------ the robot
    def robot_step(self, scene: Any) -> None:
        """Called after every physics step of the robot scene (``sim_eval.robot.scene.RobotScene.step``): a
        task whose state is more than rigid poses and joints (ink wiped by a pad's pressure) updates it here.
        The default does nothing."""

    def oracle_plan(self, layout: Layout, T_world_tcp0: np.ndarray) -> list[Waypoint]:
        raise NotImplementedError(f"no oracle for task {self.name!r}")

    def moved_object(self, layout: Layout) -> str | None:
        """The rigid body the task carries (its rise is followed); None for a jointed task."""
        return None

    def failure_phase(self, ever_closed: bool, rise_m: float, joint_max: dict[str, float]) -> str:
        """Where a failed episode stopped (a coarse class for the report)."""
        if not ever_closed:
            return "never closed the gripper"
        return "grasp missed (object never lifted 3 cm)" if rise_m < 0.03 else "lifted, not placed on the target"

    def object_order(self, layout: Layout) -> dict[str, str]:
        """Output object name -> scene object, for prompt-chosen objects (``target`` -> the named one)."""
        if not self.prompt_objects:
            return {}
        order = [layout.target] + [o for o in self.prompt_objects if o != layout.target]
        return {"target": order[0], **{f"other{k}": o for k, o in enumerate(order[1:])}}

    # ------------------------------------------------------------------ derived
    def spec(self, name: str) -> ObjectSpec:
        return next(o for o in self.objects if o.name == name)

    def point_names(self) -> list[str]:
        return [f"{o.name}/{k}" for o in self.objects
                for k in list(o.keypoints) + [k for p in o.parts for k in p.keypoints]]

    def joint_names(self) -> list[str]:
        return [f"{o.name}/{p.name}" for o in self.objects for p in o.parts]

    def textures(self) -> list[str]:
        return sorted({g.texture for o in self.objects for g in o.geoms + tuple(x for p in o.parts for x in p.geoms)
                       if g.texture})

    def T_world_part(self, poses: dict[str, np.ndarray], joint: str, angle: float) -> np.ndarray:
        obj, part = joint.split("/")
        return poses[obj] @ self.spec(obj).part(part).T_object_part(angle)

    def site_world(self, layout: Layout, site: str, joints: dict[str, float]) -> np.ndarray:
        """(3,) world position of a part's site ``object/part/site`` at the joint angles ``joints``."""
        obj, part, name = site.split("/")
        T = self.T_world_part(layout.poses, f"{obj}/{part}", joints.get(f"{obj}/{part}", 0.0))
        return T[:3, :3] @ np.asarray(self.spec(obj).part(part).sites[name]) + T[:3, 3]

    def keypoints_world(self, layout: Layout, poses: dict[str, np.ndarray] | None = None,
                        joints: dict[str, float] | None = None) -> dict[str, np.ndarray]:
        """Named keypoints ``object/point`` -> (3,) world."""
        poses, joints = poses or layout.poses, joints or {}
        out = {}
        for spec in self.objects:
            T = poses[spec.name]
            for k, p in spec.keypoints.items():
                out[f"{spec.name}/{k}"] = T[:3, :3] @ np.asarray(p) + T[:3, 3]
            for part in spec.parts:
                Td = T @ part.T_object_part(joints.get(f"{spec.name}/{part.name}", 0.0))
                for k, p in part.keypoints.items():
                    out[f"{spec.name}/{k}"] = Td[:3, :3] @ np.asarray(p) + Td[:3, 3]
        return out


# ---------------------------------------------------------------------------------- helpers for tasks
# The hand arrives open (its widest aperture, 7.8-9.9 cm between the tips for the hands drawn) and closes only
# there: a person's grip aperture peaks near the object and shuts on contact, so the thumb-index distance
# crosses the gripper label's 7 cm during the closing, not during the reach (at 0.2, the earlier value,
# a small hand's tips were 6.1 cm apart in mid-air and the label closed up to 9 cm above the object).
PREGRASP_CLOSURE = 0.0
# A pinch's thumb -> index axis is oblique to the hand: the thumb sits nearer the wrist. To close across an
# object's narrow axis a person turns the hand by this much (the simulated hand's angle between its lateral
# axis and the thumb -> index direction as the tips close, sim_eval.robot.control.hand_pinch_yaw_offset_deg).
PINCH_AXIS_YAW = np.radians(-35.0)


def place_apart(rng: np.random.Generator, n: int, radii: list[float], box=((-0.12, 0.14), (-0.24, 0.24)),
                min_gap: float = 0.03, tries: int = 500) -> list[tuple[float, float]]:
    """``n`` (x, y) table positions in ``box`` whose footprints (``radii``) keep ``min_gap`` apart."""
    for _ in range(tries):
        pts = [(rng.uniform(*box[0]), rng.uniform(*box[1])) for _ in range(n)]
        if all(np.hypot(pts[i][0] - pts[j][0], pts[i][1] - pts[j][1]) > radii[i] + radii[j] + min_gap
               for i in range(n) for j in range(i)):
            return pts
    raise RuntimeError("could not place objects without overlap")


def approach_yaw(target_xy, rng: np.random.Generator) -> float:
    """Fingers point from the person (at -x) towards the target, with a per-demo variation."""
    d = np.asarray(target_xy) - np.array([-0.55, -0.15])
    return float(np.arctan2(d[1], d[0]) + rng.normal(0, 0.2))


def aligned_yaw(axis_yaw: float, natural_yaw: float) -> float:
    """The hand yaw whose pinch (thumb -> index) axis lies across ``axis_yaw`` (the direction the fingers
    would point along, i.e. the object's long axis, or into a handle), of the two, the one nearer the
    natural approach."""
    k = np.round((natural_yaw - axis_yaw) / np.pi)
    return float(axis_yaw + k * np.pi + PINCH_AXIS_YAW)


def yaw_of(T: np.ndarray) -> float:
    return float(np.arctan2(T[1, 0], T[0, 0]))


def pick_place_keyframes(pick: np.ndarray, place: np.ndarray, obj: str, rng: np.random.Generator, lift=0.12,
                         grasp_h=0.0, object_yaw: float | None = None) -> list[Keyframe]:
    """A person's pick and place: reach above, down, pinch, lift, carry, lower, release, retreat."""
    yaw = approach_yaw(pick[:2], rng)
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


def down_rotation(closing_axis_world: np.ndarray) -> np.ndarray:
    """A top-down TCP orientation whose closing axis (TCP y) is the horizontal ``closing_axis_world``."""
    y = np.array([closing_axis_world[0], closing_axis_world[1], 0.0])
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([np.cross(y, z), y, z], -1)


def yaw_nearest(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    """Of R and R turned half a turn about its approach, the one nearer ``R_ref``."""
    flip = R @ np.diag([-1.0, -1.0, 1.0])
    return R if np.trace(R_ref.T @ R) >= np.trace(R_ref.T @ flip) else flip


def pick_place_waypoints(grasp: np.ndarray, R: np.ndarray, place: np.ndarray, lift: float) -> list[Waypoint]:
    """The oracle's pick and place: above, down, close, lift, carry, lower, open, up."""
    T = lambda p: make_T(R, p)  # noqa: E731
    up = np.array([0.0, 0.0, 1.0])
    return [Waypoint(T(grasp + 0.10 * up), False, 1.5), Waypoint(T(grasp), False, 1.0), Waypoint(T(grasp), True, 0.6),
            Waypoint(T(grasp + lift * up), True, 1.0), Waypoint(T(place + lift * up), True, 1.5),
            Waypoint(T(place), True, 0.8), Waypoint(T(place), False, 0.5), Waypoint(T(place + 0.12 * up), False, 0.8)]


def tool_use_waypoints(grasp: np.ndarray, R: np.ndarray, path: list[np.ndarray], durations: list[float],
                       put_down: np.ndarray | None = None, lift: float = 0.08) -> list[Waypoint]:
    """The oracle's use of a carried tool (a broom's stroke, an eraser's rows): above the grasp, down, close,
    lift, over the path's start, down to it, along the path (``durations[k - 1]`` s to ``path[k]``), lift, back
    over the grasp, down to ``put_down`` (default: the grasp), open, up. TCP positions (3,) world."""
    T = lambda p: make_T(R, p)  # noqa: E731
    up = np.array([0.0, 0.0, lift])
    down = grasp if put_down is None else put_down
    return ([Waypoint(T(grasp + [0, 0, 0.10]), False, 1.5), Waypoint(T(grasp), False, 1.0), Waypoint(T(grasp), True, 0.6),
             Waypoint(T(grasp + up), True, 1.0), Waypoint(T(path[0] + up), True, 1.5), Waypoint(T(path[0]), True, 0.8)]
            + [Waypoint(T(q), True, d) for q, d in zip(path[1:], durations)]
            + [Waypoint(T(path[-1] + up), True, 0.6), Waypoint(T(grasp + up), True, 1.5), Waypoint(T(down), True, 0.8),
               Waypoint(T(down), False, 0.5), Waypoint(T(grasp + [0, 0, 0.12]), False, 0.8)])


def box_top_outline(spec: ObjectSpec) -> list[tuple[float, float, float]]:
    """The four corners of the top face of an object's first geom (a box), object frame."""
    g = spec.geoms[0]
    (hx, hy, hz), (x, y, z) = g.size, g.pos
    return [(x + sx * hx, y + sy * hy, z + hz) for sx, sy in ((-1, -1), (-1, 1), (1, 1), (1, -1))]
