"""MJCF for a task scene. In ``record`` mode every moving thing (objects, oven door, the hand's bones,
the head camera) is a mocap body driven kinematically by the demonstrator; the robot evaluator
builds the same objects with joints and real physics."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from geometry.hands import OPENPOSE_BONES

from .tasks import Geom, Layout, ObjectSpec, Task
from .textures import png, texture


def _quat_wxyz(R: np.ndarray) -> np.ndarray:
    x, y, z, w = Rotation.from_matrix(R).as_quat()
    return np.array([w, x, y, z])


def _geom_xml(g: Geom, name: str, materials: dict[str, str], group: int = 0) -> str:
    size = " ".join(f"{v:.5f}" for v in g.size)
    pos = " ".join(f"{v:.5f}" for v in g.pos)
    euler = " ".join(f"{v:.5f}" for v in g.euler)
    look = f'material="{materials[g.texture]}"' if g.texture else f'rgba="{" ".join(map(str, g.rgba))}"'
    return (f'<geom name="{name}" type="{g.type}" size="{size}" pos="{pos}" euler="{euler}" {look} '
            f'group="{group}" contype="0" conaffinity="0"/>')


@dataclass
class SceneParams:
    seed: int
    n_distractors: int
    light_dir: tuple[float, float, float]
    light_diffuse: float
    skin_rgba: tuple[float, float, float, float]


def sample_scene(rng: np.random.Generator) -> SceneParams:
    d = np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6), -1.0])
    skin = np.array([0.87, 0.68, 0.56]) * rng.uniform(0.55, 1.05)
    return SceneParams(int(rng.integers(1 << 30)), int(rng.integers(2, 5)), tuple(d / np.linalg.norm(d)),
                       float(rng.uniform(0.45, 0.85)), (*np.clip(skin, 0, 1), 1.0))


def build_record_xml(task: Task, layout: Layout, scene: SceneParams, pinhole_size: int, fovy_deg: float,
                     hand_scale: float) -> tuple[str, dict[str, bytes], dict]:
    """MJCF text, its texture assets, and names of the mocap bodies (for the recorder)."""
    rng = np.random.default_rng(scene.seed)
    assets: dict[str, bytes] = {}
    materials: dict[str, str] = {}
    kinds = sorted({g.texture for o in task.objects for g in o.geoms + o.door if g.texture})
    tex_xml = []
    for k in kinds:
        assets[f"{k}.png"] = png(texture(k, 0))  # object looks are fixed across episodes
        tex_xml.append(f'<texture name="tex_{k}" type="cube" file="{k}.png"/>'
                       f'<material name="mat_{k}" texture="tex_{k}" specular="0.1"/>')
        materials[k] = f"mat_{k}"
    assets["table.png"] = png(texture("table", scene.seed))
    tex_xml.append('<texture name="tex_table" type="2d" file="table.png"/>'
                   '<material name="mat_table" texture="tex_table" texrepeat="3 3" texuniform="true"/>')
    for i in range(scene.n_distractors):
        assets[f"distractor{i}.png"] = png(texture("distractor", scene.seed + i))
        tex_xml.append(f'<texture name="tex_d{i}" type="cube" file="distractor{i}.png"/>'
                       f'<material name="mat_d{i}" texture="tex_d{i}"/>')
    h = layout.table_height
    body = []
    mocap: dict[str, list[str]] = {"objects": [], "bones": [], "sites": []}
    for o in task.objects:
        geoms = "".join(_geom_xml(g, f"{o.name}_g{i}", materials) for i, g in enumerate(o.geoms))
        body.append(f'<body name="{o.name}" mocap="true">{geoms}</body>')
        mocap["objects"].append(o.name)
        if o.door:
            dg = "".join(_geom_xml(g, f"{o.name}_door_g{i}", materials) for i, g in enumerate(o.door))
            body.append(f'<body name="{o.name}_door" mocap="true">{dg}</body>')
            mocap["objects"].append(f"{o.name}_door")
    # distractors: small boxes and cylinders away from the task objects
    occupied = [(T[0, 3], T[1, 3], 0.12) for T in layout.poses.values()]
    for i in range(scene.n_distractors):
        for _ in range(200):
            x, y = rng.uniform(-0.3, 0.3), rng.uniform(-0.5, 0.5)
            if all(np.hypot(x - a, y - b) > r + 0.06 for a, b, r in occupied):
                break
        occupied.append((x, y, 0.05))
        sz = rng.uniform(0.02, 0.045, 3)
        typ = "box" if rng.random() < 0.6 else "cylinder"
        size = " ".join(f"{v:.4f}" for v in (sz if typ == "box" else sz[:2]))
        body.append(f'<geom name="distractor{i}" type="{typ}" size="{size}" pos="{x:.4f} {y:.4f} {h + sz[2]:.4f}" '
                    f'euler="0 0 {rng.uniform(0, 3.14):.3f}" material="mat_d{i}" contype="0" conaffinity="0"/>')
    # the hand: one capsule per bone, and 21 keypoint sites
    skin = " ".join(f"{v:.3f}" for v in scene.skin_rgba)
    for b, (i, j) in enumerate(OPENPOSE_BONES):
        r = (0.011 if i == 0 else 0.0085) * hand_scale
        body.append(f'<body name="bone{b}" mocap="true"><geom type="capsule" size="{r:.4f} 0.01" rgba="{skin}" '
                    f'contype="0" conaffinity="0"/></body>')
        mocap["bones"].append(f"bone{b}")
    body.append(f'<body name="palm" mocap="true"><geom type="box" size="{0.036 * hand_scale:.4f} '
                f'{0.042 * hand_scale:.4f} {0.011 * hand_scale:.4f}" rgba="{skin}" contype="0" conaffinity="0"/></body>')
    for k in range(21):
        body.append(f'<body name="kp{k}" mocap="true"><site name="kp{k}" size="0.004" group="5"/></body>')
        mocap["sites"].append(f"kp{k}")
    ld = " ".join(f"{v:.3f}" for v in scene.light_dir)
    dif = scene.light_diffuse
    xml = f"""<mujoco model="{task.name}_record">
  <compiler angle="radian"/>
  <visual><global offwidth="{pinhole_size}" offheight="{pinhole_size}"/><quality shadowsize="0"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.3 0.3 0.3"/></visual>
  <asset>{''.join(tex_xml)}
    <texture name="tex_floor" type="2d" builtin="checker" rgb1=".35 .33 .3" rgb2=".28 .27 .25" width="256" height="256"/>
    <material name="mat_floor" texture="tex_floor" texrepeat="8 8"/></asset>
  <worldbody>
    <light directional="true" dir="{ld}" diffuse="{dif:.3f} {dif:.3f} {dif:.3f}" castshadow="false"/>
    <geom name="floor" type="plane" size="4 4 0.1" material="mat_floor" contype="0" conaffinity="0"/>
    <geom name="table" type="box" size="0.38 0.62 {h / 2:.4f}" pos="0.05 0 {h / 2:.4f}" material="mat_table" contype="0" conaffinity="0"/>
    <geom name="wall" type="box" size="0.02 2 1" pos="1.3 0 1" rgba=".75 .74 .7 1" contype="0" conaffinity="0"/>
    {''.join(body)}
    <body name="head" mocap="true"><camera name="rgb" fovy="{fovy_deg:.4f}"/></body>
  </worldbody>
</mujoco>"""
    return xml, assets, mocap


def bone_poses(kp_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bone: midpoint (20, 3), quaternion wxyz aligning +z with the bone (20, 4), half-length (20,)."""
    mids, quats, halves = [], [], []
    for i, j in OPENPOSE_BONES:
        a, b = kp_world[i], kp_world[j]
        d = b - a
        L = float(np.linalg.norm(d))
        z = d / max(L, 1e-9)
        x = np.cross(z, [0.0, 0.0, 1.0] if abs(z[2]) < 0.9 else [1.0, 0.0, 0.0])
        x /= np.linalg.norm(x)
        R = np.stack([x, np.cross(z, x), z], -1)
        mids.append(0.5 * (a + b))
        quats.append(_quat_wxyz(R))
        halves.append(L / 2)
    return np.array(mids), np.array(quats), np.array(halves)
