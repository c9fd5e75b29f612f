"""The robot scene of a task: the recording world's objects with real physics, the Franka at the table
where the person stood, a static phone-like RGB-D camera and ArUco tags on the table for its calibration.

World frame as in the recordings: the table top's centre at (0, 0, table_height), +z up, the robot at -x.
The robot's base frame ``T_world_base`` sits on a pedestal at the table's height; every robot-frame pose
(tags, camera calibration, IK targets) is expressed in it.

A task whose objects are more than rigid bodies and joints (a cloth) gives the robot scene its own MJCF for
them: an optional task method ``robot_mjcf(layout, materials) -> RobotMJCF`` (the recording world, which is
kinematic, keeps the task's ``ObjectSpec`` geoms and parts), and ``robot_extras(scene) -> dict``, the
``WorldState.extras`` its success predicate reads (the cloth's vertices).
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from geometry import se3

from sim_eval.tasks import get_task
from sim_eval.tasks.base import Layout, Task, WorldState
from sim_eval.world.aruco import marker_png, tag_geom_xml
from sim_eval.world.mjcf import distractor_assets, distractor_geoms, geom_xml, pose_attr, task_assets, world_xml

from .franka import FINGER_MAX, HOME, RobotParams, panda_actuators, panda_body
from .phone import PhoneParams, mujoco_camera_xml

# tags flat on the table, at (x, y) of the table (world) frame; their size is the black square's side. Their
# poses in the robot frame are what a person measures once when setting up (here: exact).
# They lie beyond every object's reach (the layouts keep objects within |y| < 0.36 m) and in the phone's view;
# distractors keep off them.
TAG_XY = {0: (-0.10, 0.41), 1: (0.38, 0.38), 2: (0.38, -0.38), 3: (-0.12, -0.41)}
TAG_SIZE_M = 0.08


@dataclass(frozen=True)
class SceneConfig:
    """What an evaluation condition sets about the scene (all in metres / radians, world frame)."""

    # z above the table top; on the left of the robot: the robot starts at the right edge of the workspace and
    # would stand between a camera on its right and the objects
    # (a tripod 60 cm back, 55 cm up: jittered by a few cm, the tags stay in its view; from (-0.50, 0.34,
    # 0.46), measured on dev scenes, a jitter of 3 cm left two of the four tags seen in half the scenes)
    phone_eye: tuple[float, float, float] = (-0.60, 0.42, 0.55)
    phone_target: tuple[float, float, float] = (0.02, 0.0, 0.0)  # z above the table top
    phone: PhoneParams = field(default_factory=PhoneParams)
    light_diffuse: float = 0.65
    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)
    n_distractors: int = 2
    # per scene, drawn as the recordings' are (sim_eval.robot.rollout.vary_scene): lighting, 2-4 distractors,
    # the phone's eye and target jittered by this much per axis; False: the fixed values above
    vary: bool = True
    phone_jitter_m: float = 0.03
    # the robot's controllers (``franka.RobotParams``: "stiff" or "impedance"; "servo" or "grasp", its force and speed)
    arm: str = RobotParams.arm
    fingers: str = RobotParams.fingers
    grasp_force_n: float = RobotParams.grasp_force_n
    grasp_speed_m_s: float = RobotParams.grasp_speed_m_s
    coupled_fingers: bool = RobotParams.coupled_fingers

    def robot(self) -> RobotParams:
        return RobotParams(self.arm, self.fingers, self.grasp_force_n, self.grasp_speed_m_s, self.coupled_fingers)


@dataclass(frozen=True)
class RobotMJCF:
    """A task's own MJCF for some of its objects in the robot scene (``Task.robot_mjcf``).

    ``bodies``: object name -> MJCF of its top-level bodies, in place of the default (a body named as the
    object must be among them: its frame is the object's pose); ``after_worldbody``: MJCF sections after the
    worldbody (equality constraints); ``contact_bodies``: further body names that count as the task's when
    the robot touches them (a cloth's hem); ``assets`` and ``asset_xml``: further files (PNG) and the
    textures and materials that use them."""

    bodies: dict[str, str]
    after_worldbody: str = ""
    contact_bodies: tuple[str, ...] = ()
    assets: dict[str, bytes] = field(default_factory=dict)
    asset_xml: str = ""


def task_mjcf(task: Task, layout: Layout, materials: dict[str, str]) -> RobotMJCF:
    """The task's own robot-scene MJCF (``robot_mjcf``), or none."""
    hook = getattr(task, "robot_mjcf", None)
    return hook(layout, materials) if hook is not None else RobotMJCF({})


def T_world_base(task: str, table_height: float) -> np.ndarray:
    """The robot's base on its pedestal at the task's ``base_xy`` (beyond the table's near edge, x = -0.33)."""
    x, y = get_task(task).base_xy
    return se3.make_T(np.eye(3), [x, y, table_height])


def T_world_phone(cfg: SceneConfig, table_height: float) -> np.ndarray:
    eye = np.array(cfg.phone_eye) + [0, 0, table_height]
    return se3.look_at(eye, np.array(cfg.phone_target) + [0, 0, table_height])


def tag_poses_base(task: str, table_height: float) -> dict[int, np.ndarray]:
    """id -> T_base_tag: flat on the table (the base frame's z = 0 is the table top)."""
    T_base_world = se3.inv(T_world_base(task, table_height))
    return {i: T_base_world @ se3.make_T(np.eye(3), [x, y, table_height + 0.0006]) for i, (x, y) in TAG_XY.items()}


def joint_name(obj: str, part) -> str:
    """The robot scene's name of a part's joint: ``<object>_<part>_hinge`` (or ``_slide``)."""
    return f"{obj}_{part.name}_{part.kind}"


def _part_xml(obj: str, part, materials: dict[str, str], contact=None) -> str:
    """A jointed part's body (``JointPart``) inside its object's; ``contact``: geom -> contact attributes
    (a movable object's parts), else none."""
    if part.kind not in ("hinge", "slide"):
        raise ValueError(f"part {obj}/{part.name}: kind must be 'hinge' or 'slide', got {part.kind!r}")
    pg = "".join(geom_xml(g, f"{obj}_{part.name}_g{i}", materials,
                          f'density="{part.density}"' + (" " + contact(g) if contact else ""))
                 for i, g in enumerate(part.geoms))
    xyz = " ".join(str(v) for v in part.origin)
    return (f'<body name="{obj}_{part.name}" pos="{xyz}">'
            f'<joint name="{joint_name(obj, part)}" type="{part.kind}" axis="{" ".join(f"{v:g}" for v in part.axis)}" '
            f'range="{part.range[0]:g} {part.range[1]:g}" damping="{part.damping}" '
            f'frictionloss="{part.frictionloss}" armature="{part.armature}" stiffness="{part.stiffness}" '
            f'springref="{part.springref}" solreffriction="{part.solreffriction[0]} {part.solreffriction[1]}"/>'
            f'{pg}</body>')


def build_robot_xml(task: Task, layout: Layout, cfg: SceneConfig, seed: int) -> tuple[str, dict[str, bytes], RobotMJCF]:
    """MJCF text of the robot scene, its assets (textures, tag images) and the task's own MJCF in it
    (``task_mjcf``; empty for most tasks)."""
    rng = np.random.default_rng(seed)
    assets, tex_xml, materials = task_assets(task, seed)
    h = layout.table_height
    Twb = T_world_base(task.name, h)
    bx, by = task.base_xy
    tag_geoms = []
    for i, T_bt in tag_poses_base(task.name, h).items():
        a, g = tag_geom_xml(Twb @ T_bt, TAG_SIZE_M, name=f"aruco{i}")
        tex_xml.append(a)
        tag_geoms.append(g)
        assets[f"aruco{i}.png"] = marker_png(i)
    own = task_mjcf(task, layout, materials)
    assets.update(own.assets)
    tex_xml.append(own.asset_xml)
    bodies = list(own.bodies.values())
    nested: dict[str, str] = {}  # parent -> the bodies fixed on it (``ObjectSpec.parent``), in its frame
    for o in task.objects:
        if o.parent is not None:
            T_rel = np.linalg.inv(layout.poses[o.parent]) @ layout.poses[o.name]
            geoms = "".join(geom_xml(g, f"{o.name}_g{i}", materials, 'contype="0" conaffinity="0" density="0"')
                            for i, g in enumerate(o.geoms))
            nested[o.parent] = nested.get(o.parent, "") + f'<body name="{o.name}" {pose_attr(T_rel)}>{geoms}</body>'
    for o in task.objects:
        if o.parent is not None or o.name in own.bodies:
            continue
        T, inner = layout.poses[o.name], nested.get(o.name, "")
        if o.movable:
            # condim 6: rolling friction too, so a fruit at rest does not roll off on its own
            contact = lambda g: g.contact or 'friction="1.0 0.01 0.002" condim="6"'  # noqa: E731
            geoms = "".join(geom_xml(g, f"{o.name}_g{i}", materials, f'density="{o.density}" ' + contact(g))
                            for i, g in enumerate(o.geoms))
            parts = "".join(_part_xml(o.name, part, materials, contact) for part in o.parts)
            bodies.append(f'<body name="{o.name}" {pose_attr(T)}><freejoint name="{o.name}_free"/>{geoms}{parts}{inner}</body>')
        else:
            geoms = "".join(geom_xml(g, f"{o.name}_g{i}", materials) for i, g in enumerate(o.geoms))
            parts = "".join(_part_xml(o.name, part, materials) for part in o.parts)
            bodies.append(f'<body name="{o.name}" {pose_attr(T)}>{geoms}{parts}{inner}</body>')
    occupied = [(T[0, 3], T[1, 3], 0.13) for T in layout.poses.values()] + [(bx + 0.1, by, 0.25)]
    occupied += [(x, y, 0.06) for x, y in TAG_XY.values()]
    for o in task.objects:  # what an object keeps clear (an oven's body, its door's sweep in front of it)
        T = layout.poses[o.name]
        for x, y, r in o.keep_clear:
            c = T[:3, :3] @ np.array([x, y, 0.0]) + T[:3, 3]
            occupied.append((c[0], c[1], r))
    d_assets, d_xml = distractor_assets(seed, cfg.n_distractors)
    assets.update(d_assets)
    tex_xml += d_xml
    bodies += distractor_geoms(rng, cfg.n_distractors, h, occupied, (-0.25, 0.35), 0.04, None)
    ld = np.asarray(cfg.light_dir, float)
    phone = mujoco_camera_xml(T_world_phone(cfg, h), cfg.phone)
    w, hh = cfg.phone.width, cfg.phone.height
    pedestal = f'<geom name="pedestal" type="box" size="0.12 0.12 {h / 2:.4f}" pos="{bx} {by} {h / 2:.4f}" rgba=".3 .3 .32 1"/>'
    xml = world_xml(f"{task.name}_robot", h, tex_xml, tag_geoms + bodies + [panda_body(pos=(bx, by, h), robot=cfg.robot()), phone],
                    ld / np.linalg.norm(ld), cfg.light_diffuse, (max(w, 640), max(hh, 480)), collide=True,
                    option='<option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>',
                    visual_extra='<map znear="0.01" zfar="10"/>', fixtures=pedestal, after_worldbody=panda_actuators(cfg.robot()) + own.after_worldbody)
    return xml, assets, own


@dataclass
class RobotScene:
    """A compiled robot scene: model, data, and the indices the controller needs."""

    task: Task
    layout: Layout
    cfg: SceneConfig
    model: object
    data: object
    T_world_base: np.ndarray
    T_world_phone: np.ndarray  # the truth (the evaluator uses the ArUco estimate)
    seed: int = 0
    task_state: dict = field(default_factory=dict)  # what ``Task.robot_step`` keeps between steps
    own: RobotMJCF = field(default_factory=lambda: RobotMJCF({}))  # the task's own MJCF (``task_mjcf``)

    @classmethod
    def build(cls, task: Task, layout: Layout, cfg: SceneConfig, seed: int) -> "RobotScene":
        import mujoco

        xml, assets, own = build_robot_xml(task, layout, cfg, seed)
        model = mujoco.MjModel.from_xml_string(xml, assets=assets)
        data = mujoco.MjData(model)
        s = cls(task, layout, cfg, model, data, T_world_base(task.name, layout.table_height),
                T_world_phone(cfg, layout.table_height), seed, own=own)
        s.qadr = np.array([model.jnt_qposadr[model.joint(f"joint{i}").id] for i in range(1, 8)])
        s.dadr = np.array([model.jnt_dofadr[model.joint(f"joint{i}").id] for i in range(1, 8)])
        s.fadr = np.array([model.jnt_qposadr[model.joint(f"{k}_finger_joint").id] for k in ("left", "right")])
        s.arm_act = np.array([model.actuator(f"act{i}").id for i in range(1, 8)])
        s.finger_act = np.array([model.actuator(f"act_{k}_finger").id for k in ("left", "right")])
        s.reset(np.array(HOME))
        return s

    def reset(self, q_arm: np.ndarray) -> None:
        import mujoco

        mujoco.mj_resetData(self.model, self.data)
        self.data.qpos[self.qadr] = q_arm
        self.data.qpos[self.fadr] = FINGER_MAX
        self.data.ctrl[self.arm_act] = q_arm
        self.data.ctrl[self.finger_act] = FINGER_MAX
        mujoco.mj_forward(self.model, self.data)

    def step(self) -> None:
        """One physics step, then the task's own update (``Task.robot_step``)."""
        import mujoco

        mujoco.mj_step(self.model, self.data)
        self.task.robot_step(self)

    def object_poses(self) -> dict[str, np.ndarray]:
        """name -> T_world_object of every task object, now."""
        out = {}
        for o in self.task.objects:
            b = self.data.body(o.name)
            out[o.name] = se3.make_T(b.xmat.reshape(3, 3).copy(), b.xpos.copy())
        return out

    def joint_angles(self) -> dict[str, float]:
        """``object/part`` -> joint position of every jointed part, now: a hinge's angle (rad), a slide's
        travel (m)."""
        out = {}
        for o in self.task.objects:
            if o.name in self.own.bodies:  # the task's own MJCF has no such joint (a cloth)
                continue
            for part in o.parts:
                j = self.model.joint(joint_name(o.name, part))
                out[f"{o.name}/{part.name}"] = float(self.data.qpos[self.model.jnt_qposadr[j.id]])
        return out

    def world_state(self) -> WorldState:
        extras = getattr(self.task, "robot_extras", None)
        return WorldState(self.object_poses(), self.joint_angles(), extras(self) if extras is not None else {})

    def robot_contacts(self) -> list[str]:
        """The task bodies (objects and their parts) the robot touches now."""
        m, d = self.model, self.data
        if not hasattr(self, "_robot_bodies"):
            root = m.body("panda_base").id  # the robot: every body in the tree under its base
            self._robot_bodies = {b for b in range(m.nbody) if int(m.body_rootid[b]) == root}
            names = ({o.name for o in self.task.objects} | set(self.own.contact_bodies)
                     | {f"{o.name}_{p.name}" for o in self.task.objects if o.name not in self.own.bodies for p in o.parts})
            self._task_bodies = {m.body(n).id: n for n in names}
        out = set()
        for c in d.contact[:d.ncon]:
            if c.geom1 < 0 or c.geom2 < 0:  # a flex's contact (a cloth): its side is a vertex, not a geom
                continue
            b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
            for a, b in ((b1, b2), (b2, b1)):
                if a in self._robot_bodies and b in self._task_bodies:
                    out.add(self._task_bodies[b])
        return sorted(out)

    def success(self, gripper_closed: bool = False) -> tuple[bool, str]:
        """The whole task done: the gripper open, the robot touching no task object, and the task's predicate
        (read after the scene has settled)."""
        done, why = self.task.success(self.layout, self.world_state())
        if gripper_closed:  # the task's own predicate beside it: how far the held part got
            return False, f"the gripper is still closed at the end (the task's predicate: {why})"
        touched = self.robot_contacts()
        if touched:
            return False, f"the robot still touches {', '.join(touched)} at the end (the task's predicate: {why})"
        return done, why

    def T_world_tcp(self) -> np.ndarray:
        s = self.data.site("tcp")
        return se3.make_T(s.xmat.reshape(3, 3).copy(), s.xpos.copy())
