"""The one MJCF builder of the simulated world, used by the recording world (kinematic: every moving thing
a mocap body, nothing collides) and by the robot scene (real physics): the room (floor, table, wall, light),
the task's objects and looks, the distractors."""
from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from .textures import png, texture

NO_CONTACT = 'contype="0" conaffinity="0"'


def quat_wxyz(R: np.ndarray) -> np.ndarray:
    """(..., 4) MuJoCo's quaternions (w, x, y, z) of rotation matrices (..., 3, 3)."""
    return Rotation.from_matrix(R).as_quat()[..., [3, 0, 1, 2]]


def pose_attr(T: np.ndarray) -> str:
    """``pos`` and ``quat`` attributes of a body at T (4, 4)."""
    q = quat_wxyz(T[:3, :3])
    p = T[:3, 3]
    return f'pos="{p[0]:.6f} {p[1]:.6f} {p[2]:.6f}" quat="{q[0]:.9f} {q[1]:.9f} {q[2]:.9f} {q[3]:.9f}"'


def geom_xml(g, name: str, materials: dict[str, str], extra: str = "") -> str:
    """One task geom (sim_eval.tasks.base.Geom) with its look; ``extra``: contact or mass attributes."""
    size = " ".join(f"{v:.5f}" for v in g.size)
    pos = " ".join(f"{v:.5f}" for v in g.pos)
    euler = " ".join(f"{v:.5f}" for v in g.euler)
    look = f'material="{materials[g.texture]}"' if g.texture else f'rgba="{" ".join(map(str, g.rgba))}"'
    return f'<geom name="{name}" type="{g.type}" size="{size}" pos="{pos}" euler="{euler}" {look} {extra}/>'


def task_assets(task, seed: int) -> tuple[dict[str, bytes], list[str], dict[str, str]]:
    """The task's looks (fixed across episodes: the labels must transfer) and this scene's table texture:
    (PNG assets, texture/material XML, texture kind -> material name)."""
    assets: dict[str, bytes] = {}
    materials: dict[str, str] = {}
    xml = []
    for k in task.textures():
        assets[f"{k}.png"] = png(texture(k, 0, task.looks))
        xml.append(f'<texture name="tex_{k}" type="cube" file="{k}.png"/>'
                   f'<material name="mat_{k}" texture="tex_{k}" specular="0.1"/>')
        materials[k] = f"mat_{k}"
    assets["table.png"] = png(texture("table", seed))
    xml.append('<texture name="tex_table" type="2d" file="table.png"/>'
               '<material name="mat_table" texture="tex_table" texrepeat="3 3" texuniform="true"/>')
    return assets, xml, materials


def distractor_assets(seed: int, n: int) -> tuple[dict[str, bytes], list[str]]:
    assets = {f"distractor{i}.png": png(texture("distractor", seed + i)) for i in range(n)}
    xml = [f'<texture name="tex_d{i}" type="cube" file="distractor{i}.png"/><material name="mat_d{i}" texture="tex_d{i}"/>'
           for i in range(n)]
    return assets, xml


def distractor_geoms(rng: np.random.Generator, n: int, table_height: float, occupied: list[tuple[float, float, float]],
                     x_range: tuple[float, float], size_max: float, box_share: float | None,
                     extra: str = "") -> list[str]:
    """``n`` small boxes (and cylinders, where ``box_share`` < 1 of them are boxes) on the table within ``x_range`` x (-0.5,
    0.5), each 6 cm clear of ``occupied`` (x, y, r) entries (appended to)."""
    out = []
    for i in range(n):
        x, y = 0.3, 0.45
        for _ in range(200):
            x, y = rng.uniform(*x_range), rng.uniform(-0.5, 0.5)
            if all(np.hypot(x - a, y - b) > r + 0.06 for a, b, r in occupied):
                break
        occupied.append((x, y, 0.05))
        sz = rng.uniform(0.02, size_max, 3)
        typ = "box" if box_share is None or rng.random() < box_share else "cylinder"
        size = " ".join(f"{v:.4f}" for v in (sz if typ == "box" else sz[:2]))
        out.append(f'<geom name="distractor{i}" type="{typ}" size="{size}" pos="{x:.4f} {y:.4f} '
                   f'{table_height + sz[2]:.4f}" euler="0 0 {rng.uniform(0, 3.14):.3f}" material="mat_d{i}" {extra}/>')
    return out


def world_xml(model: str, table_height: float, assets_xml: list[str], bodies: list[str], light_dir, light_diffuse: float,
              offscreen: tuple[int, int], collide: bool, option: str = "", visual_extra: str = "",
              fixtures: str = "", after_worldbody: str = "", offscreen_samples: int = 4) -> str:
    """The whole MJCF document: the room (floor, table, ``fixtures``, wall, a directional light) around ``bodies``.
    ``offscreen_samples``: the offscreen buffer's multisamples (MuJoCo's default 4)."""
    h = table_height
    nc = "" if collide else " " + NO_CONTACT
    ld = " ".join(f"{v:.3f}" for v in light_dir)
    dif = light_diffuse
    return f"""<mujoco model="{model}">
  <compiler angle="radian"/>
  {option}
  <visual><global offwidth="{offscreen[0]}" offheight="{offscreen[1]}"/><quality shadowsize="0" offsamples="{offscreen_samples}"/>
    <headlight ambient="0.35 0.35 0.35" diffuse="0.3 0.3 0.3"/>{visual_extra}</visual>
  <asset>{''.join(assets_xml)}
    <texture name="tex_floor" type="2d" builtin="checker" rgb1=".35 .33 .3" rgb2=".28 .27 .25" width="256" height="256"/>
    <material name="mat_floor" texture="tex_floor" texrepeat="8 8"/></asset>
  <worldbody>
    <light directional="true" dir="{ld}" diffuse="{dif:.3f} {dif:.3f} {dif:.3f}" castshadow="false"/>
    <geom name="floor" type="plane" size="4 4 0.1" material="mat_floor"{nc}/>
    <geom name="table" type="box" size="0.38 0.62 {h / 2:.4f}" pos="0.05 0 {h / 2:.4f}" material="mat_table"{nc}/>
    {fixtures}
    <geom name="wall" type="box" size="0.02 2 1" pos="1.3 0 1" rgba=".75 .74 .7 1"{nc}/>
    {''.join(bodies)}
  </worldbody>
  {after_worldbody}
</mujoco>"""
