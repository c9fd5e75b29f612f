"""The robot scene of a task: the recording world's objects with real physics, the Franka at the table
where the person stood, a static phone-like RGB-D camera and ArUco tags on the table for its calibration.

World frame as in the recordings: the table top's centre at (0, 0, table_height), +z up, the robot at -x.
The robot's base frame ``T_world_base`` sits on a pedestal at the table's height; every robot-frame pose
(tags, camera calibration, IK targets) is expressed in it.
"""
from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from geometry import se3

from .franka import FINGER_MAX, HOME, panda_actuators, panda_body
from .phone import PhoneParams, marker_png, mujoco_camera_xml, tag_geom_xml
from .tasks import Geom, Layout, Task
from .textures import png, texture
from .world import _quat_wxyz

# the robot's base, beyond the table's near edge (x = -0.33); further back for the oven, whose handle is
# grasped from the front and pulled towards the robot
BASE_XY = {"bread": (-0.56, 0.0), "fruit": (-0.56, 0.0), "oven": (-0.72, 0.0)}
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
    phone_eye: tuple[float, float, float] = (-0.50, 0.34, 0.46)
    phone_target: tuple[float, float, float] = (0.02, 0.0, 0.0)  # z above the table top
    phone: PhoneParams = field(default_factory=PhoneParams)
    light_diffuse: float = 0.65
    light_dir: tuple[float, float, float] = (0.3, 0.2, -1.0)
    n_distractors: int = 2
    door_frictionloss: float = 0.12  # N m: holds the oven door until it is ~20 deg open; then it falls open


def T_world_base(task: str, table_height: float) -> np.ndarray:
    x, y = BASE_XY[task]
    return se3.make_T(np.eye(3), [x, y, table_height])


def T_world_phone(cfg: SceneConfig, table_height: float) -> np.ndarray:
    eye = np.array(cfg.phone_eye) + [0, 0, table_height]
    return se3.look_at(eye, np.array(cfg.phone_target) + [0, 0, table_height])


def tag_poses_base(task: str, table_height: float) -> dict[int, np.ndarray]:
    """id -> T_base_tag: flat on the table (the base frame's z = 0 is the table top)."""
    T_base_world = se3.inv(T_world_base(task, table_height))
    return {i: T_base_world @ se3.make_T(np.eye(3), [x, y, table_height + 0.0006]) for i, (x, y) in TAG_XY.items()}


def _geom(g: Geom, name: str, materials: dict[str, str], density: float | None = None, extra: str = "") -> str:
    size = " ".join(f"{v:.5f}" for v in g.size)
    pos = " ".join(f"{v:.5f}" for v in g.pos)
    euler = " ".join(f"{v:.5f}" for v in g.euler)
    look = f'material="{materials[g.texture]}"' if g.texture else f'rgba="{" ".join(map(str, g.rgba))}"'
    dens = f' density="{density}"' if density is not None else ""
    return f'<geom name="{name}" type="{g.type}" size="{size}" pos="{pos}" euler="{euler}" {look}{dens} {extra}/>'


def _pose_attr(T: np.ndarray) -> str:
    q = _quat_wxyz(T[:3, :3])
    p = T[:3, 3]
    return f'pos="{p[0]:.6f} {p[1]:.6f} {p[2]:.6f}" quat="{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"'


# object densities (kg/m^3): a slice of bread is light, fruit is about water
DENSITY = {"bread": 300.0, "lemon": 900.0, "lime": 900.0, "tangerine": 900.0}


def build_robot_xml(task: Task, layout: Layout, cfg: SceneConfig, seed: int) -> tuple[str, dict[str, bytes]]:
    """MJCF text of the robot scene and its assets (textures, tag images)."""
    rng = np.random.default_rng(seed)
    assets: dict[str, bytes] = {}
    materials: dict[str, str] = {}
    tex_xml = []
    for k in sorted({g.texture for o in task.objects for g in o.geoms + o.door if g.texture}):
        assets[f"{k}.png"] = png(texture(k, 0))
        tex_xml.append(f'<texture name="tex_{k}" type="cube" file="{k}.png"/>'
                       f'<material name="mat_{k}" texture="tex_{k}" specular="0.1"/>')
        materials[k] = f"mat_{k}"
    assets["table.png"] = png(texture("table", seed))
    tex_xml.append('<texture name="tex_table" type="2d" file="table.png"/>'
                   '<material name="mat_table" texture="tex_table" texrepeat="3 3" texuniform="true"/>')
    h = layout.table_height
    Twb = T_world_base(task.name, h)
    bx, by = BASE_XY[task.name]
    tag_geoms = []
    for i, T_bt in tag_poses_base(task.name, h).items():
        a, g = tag_geom_xml(Twb @ T_bt, TAG_SIZE_M, name=f"aruco{i}")
        tex_xml.append(a)
        tag_geoms.append(g)
        assets[f"aruco{i}.png"] = marker_png(i)
    bodies = []
    for o in task.objects:
        T = layout.poses[o.name]
        if o.movable:
            # condim 6: rolling friction too, so a fruit at rest does not roll off on its own
            geoms = "".join(_geom(g, f"{o.name}_g{i}", materials, DENSITY.get(o.name, 500.0),
                                  'friction="1.0 0.01 0.002" condim="6"') for i, g in enumerate(o.geoms))
            bodies.append(f'<body name="{o.name}" {_pose_attr(T)}><freejoint name="{o.name}_free"/>{geoms}</body>')
        else:
            geoms = "".join(_geom(g, f"{o.name}_g{i}", materials) for i, g in enumerate(o.geoms))
            door = ""
            if o.door:
                dg = "".join(_geom(g, f"{o.name}_door_g{i}", materials, 400.0) for i, g in enumerate(o.door))
                hx, hy, hz = o.door_hinge
                # the door's hinge: opening tips its top towards -x (rotation about -y), up to 85 deg
                door = (f'<body name="{o.name}_door" pos="{hx} {hy} {hz}">'
                        f'<joint name="{o.name}_door_hinge" type="hinge" axis="0 -1 0" range="0 1.48" damping="0.3" '
                        f'frictionloss="{cfg.door_frictionloss}" armature="0.002"/>{dg}</body>')
            bodies.append(f'<body name="{o.name}" {_pose_attr(T)}>{geoms}{door}</body>')
    occupied = [(T[0, 3], T[1, 3], 0.13) for T in layout.poses.values()] + [(bx + 0.1, by, 0.25)]
    occupied += [(x, y, 0.06) for x, y in TAG_XY.values()]
    for o in task.objects:  # an object with a door: its whole body, and the door's sweep in front of it
        if o.door:
            T = layout.poses[o.name]
            sweep = T[:3, :3] @ np.array([o.door_hinge[0] - 0.12, 0.0, 0.0]) + T[:3, 3]
            occupied += [(T[0, 3], T[1, 3], o.radius), (sweep[0], sweep[1], 0.17)]
    for i in range(cfg.n_distractors):
        x, y = 0.3, 0.45
        for _ in range(200):
            x, y = rng.uniform(-0.25, 0.35), rng.uniform(-0.5, 0.5)
            if all(np.hypot(x - a, y - b) > r + 0.06 for a, b, r in occupied):
                break
        occupied.append((x, y, 0.05))
        sz = rng.uniform(0.02, 0.04, 3)
        assets[f"distractor{i}.png"] = png(texture("distractor", seed + i))
        tex_xml.append(f'<texture name="tex_d{i}" type="cube" file="distractor{i}.png"/>'
                       f'<material name="mat_d{i}" texture="tex_d{i}"/>')
        bodies.append(f'<geom name="distractor{i}" type="box" size="{sz[0]:.4f} {sz[1]:.4f} {sz[2]:.4f}" '
                      f'pos="{x:.4f} {y:.4f} {h + sz[2]:.4f}" euler="0 0 {rng.uniform(0, 3.14):.3f}" material="mat_d{i}"/>')
    ld = np.asarray(cfg.light_dir, float)
    ld = " ".join(f"{v:.3f}" for v in ld / np.linalg.norm(ld))
    dif = cfg.light_diffuse
    phone = mujoco_camera_xml(T_world_phone(cfg, h), cfg.phone)
    w, hh = cfg.phone.width, cfg.phone.height
    xml = f"""<mujoco model="{task.name}_robot">
  <compiler angle="radian"/>
  <option timestep="0.002" integrator="implicitfast" cone="elliptic" impratio="10"/>
  <visual><global offwidth="{max(w, 640)}" offheight="{max(hh, 480)}"/><quality shadowsize="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.3 0.3 0.3"/><map znear="0.01" zfar="10"/></visual>
  <asset>{''.join(tex_xml)}
    <texture name="tex_floor" type="2d" builtin="checker" rgb1=".35 .33 .3" rgb2=".28 .27 .25" width="256" height="256"/>
    <material name="mat_floor" texture="tex_floor" texrepeat="8 8"/></asset>
  <worldbody>
    <light directional="true" dir="{ld}" diffuse="{dif:.3f} {dif:.3f} {dif:.3f}" castshadow="false"/>
    <geom name="floor" type="plane" size="4 4 0.1" material="mat_floor"/>
    <geom name="table" type="box" size="0.38 0.62 {h / 2:.4f}" pos="0.05 0 {h / 2:.4f}" material="mat_table"/>
    <geom name="pedestal" type="box" size="0.12 0.12 {h / 2:.4f}" pos="{bx} {by} {h / 2:.4f}" rgba=".3 .3 .32 1"/>
    <geom name="wall" type="box" size="0.02 2 1" pos="1.3 0 1" rgba=".75 .74 .7 1"/>
    {''.join(tag_geoms)}
    {''.join(bodies)}
    {panda_body(pos=(bx, by, h))}
    {phone}
  </worldbody>
  {panda_actuators()}
</mujoco>"""
    return xml, assets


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

    @classmethod
    def build(cls, task: Task, layout: Layout, cfg: SceneConfig, seed: int) -> "RobotScene":
        import mujoco

        xml, assets = build_robot_xml(task, layout, cfg, seed)
        model = mujoco.MjModel.from_xml_string(xml, assets=assets)
        data = mujoco.MjData(model)
        s = cls(task, layout, cfg, model, data, T_world_base(task.name, layout.table_height),
                T_world_phone(cfg, layout.table_height), seed)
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

    def object_poses(self) -> dict[str, np.ndarray]:
        """name -> T_world_object of every task object, now."""
        out = {}
        for o in self.task.objects:
            b = self.data.body(o.name)
            out[o.name] = se3.make_T(b.xmat.reshape(3, 3).copy(), b.xpos.copy())
        return out

    def door_angle(self) -> float:
        if not any(o.door for o in self.task.objects):
            return 0.0
        j = self.model.joint(f"{next(o.name for o in self.task.objects if o.door)}_door_hinge")
        return float(self.data.qpos[self.model.jnt_qposadr[j.id]])

    def success(self) -> tuple[bool, str]:
        return self.task.success(self.task, self.layout, self.object_poses(), self.door_angle())

    def T_world_tcp(self) -> np.ndarray:
        s = self.data.site("tcp")
        return se3.make_T(s.xmat.reshape(3, 3).copy(), s.xpos.copy())
