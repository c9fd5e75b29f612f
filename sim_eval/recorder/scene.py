"""The recording world of a task: every moving thing (objects, their jointed parts, the hand's bones, the
head camera) is a mocap body driven kinematically by the demonstrator; nothing collides. Built by the
shared MJCF builder (``sim_eval.world.mjcf``), as the robot scene is."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from geometry.hands import OPENPOSE_BONES
from sim_eval.tasks.base import Layout, Task
from sim_eval.world.aruco import marker_png, tag_geom_xml
from sim_eval.world.mjcf import NO_CONTACT, distractor_assets, distractor_geoms, geom_xml, quat_wxyz, task_assets, world_xml


TAG_GROUP = 4  # the calibration shot's tags: a geom group MuJoCo's default visual options do not draw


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
                     hand_scale: float, tags: tuple[np.ndarray, ...] = (), tag_size_m: float = 0.08,
                     samples: int = 4) -> tuple[str, dict[str, bytes], dict]:
    """MJCF text, its texture assets, and names of the mocap bodies (for the recorder). ``tags``: ArUco tags
    (ids 0, 1, ...) laid at these world poses (T_world_tag), for the mono-depth calibration shot, in the geom
    group ``TAG_GROUP``, which a default render leaves out; ``samples``: the pinhole render's multisamples."""
    rng = np.random.default_rng(scene.seed)
    assets, tex_xml, materials = task_assets(task, scene.seed)
    d_assets, d_xml = distractor_assets(scene.seed, scene.n_distractors)
    assets.update(d_assets)
    tex_xml += d_xml
    h = layout.table_height
    body = []
    mocap: dict[str, list[str]] = {"objects": [], "bones": [], "sites": []}
    look = 'group="0" ' + NO_CONTACT
    for o in task.objects:
        geoms = "".join(geom_xml(g, f"{o.name}_g{i}", materials, look) for i, g in enumerate(o.geoms))
        body.append(f'<body name="{o.name}" mocap="true">{geoms}</body>')
        mocap["objects"].append(o.name)
        for part in o.parts:
            pg = "".join(geom_xml(g, f"{o.name}_{part.name}_g{i}", materials, look) for i, g in enumerate(part.geoms))
            body.append(f'<body name="{o.name}_{part.name}" mocap="true">{pg}</body>')
            mocap["objects"].append(f"{o.name}_{part.name}")
    # distractors: small boxes and cylinders away from the task objects
    occupied = [(T[0, 3], T[1, 3], 0.12) for T in layout.poses.values()]
    body += distractor_geoms(rng, scene.n_distractors, h, occupied, (-0.3, 0.3), 0.045, 0.6, NO_CONTACT)
    for i, T in enumerate(tags):
        a, g = tag_geom_xml(T, tag_size_m, name=f"aruco{i}", group=TAG_GROUP)
        tex_xml.append(a)
        body.append(g)
        assets[f"aruco{i}.png"] = marker_png(i)
    # the hand: one capsule per bone, and 21 keypoint sites
    skin = " ".join(f"{v:.3f}" for v in scene.skin_rgba)
    for b, (i, j) in enumerate(OPENPOSE_BONES):
        r = (0.011 if i == 0 else 0.0085) * hand_scale
        body.append(f'<body name="bone{b}" mocap="true"><geom type="capsule" size="{r:.4f} 0.01" rgba="{skin}" '
                    f'{NO_CONTACT}/></body>')
        mocap["bones"].append(f"bone{b}")
    body.append(f'<body name="palm" mocap="true"><geom type="box" size="{0.036 * hand_scale:.4f} '
                f'{0.042 * hand_scale:.4f} {0.011 * hand_scale:.4f}" rgba="{skin}" {NO_CONTACT}/></body>')
    for k in range(21):
        body.append(f'<body name="kp{k}" mocap="true"><site name="kp{k}" size="0.004" group="5"/></body>')
        mocap["sites"].append(f"kp{k}")
    body.append(f'<body name="head" mocap="true"><camera name="rgb" fovy="{fovy_deg:.4f}"/></body>')
    xml = world_xml(f"{task.name}_record", h, tex_xml, body, scene.light_dir, scene.light_diffuse,
                    (pinhole_size, pinhole_size), collide=False, offscreen_samples=samples)
    return xml, assets, mocap


def bone_poses(kp_world: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per bone: midpoint (20, 3), quaternion wxyz aligning +z with the bone (20, 4), half-length (20,)."""
    a, b = kp_world[_BONE_FROM], kp_world[_BONE_TO]
    d = b - a
    L = np.linalg.norm(d, axis=1)
    z = d / np.maximum(L, 1e-9)[:, None]
    up = np.where((np.abs(z[:, 2]) < 0.9)[:, None], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0])
    x = np.cross(z, up)
    x /= np.linalg.norm(x, axis=1, keepdims=True)
    R = np.stack([x, np.cross(z, x), z], -1)
    return 0.5 * (a + b), quat_wxyz(R), L / 2


_BONE_FROM = np.array([i for i, _ in OPENPOSE_BONES])
_BONE_TO = np.array([j for _, j in OPENPOSE_BONES])
