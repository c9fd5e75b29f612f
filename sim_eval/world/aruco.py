"""ArUco tags in a MuJoCo world: the marker texture and the thin box that shows it."""
from __future__ import annotations

import numpy as np

from geometry.aruco import ARUCO_DICT


def marker_png(marker_id: int = 0, pixels: int = 480, border_bits: int = 1) -> bytes:
    """The tag as a PNG with a white margin (MuJoCo texture)."""
    import cv2

    d = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, ARUCO_DICT))
    img = cv2.aruco.generateImageMarker(d, marker_id, pixels, borderBits=border_bits)
    img = cv2.copyMakeBorder(img, pixels // 6, pixels // 6, pixels // 6, pixels // 6, cv2.BORDER_CONSTANT, value=255)
    ok, buf = cv2.imencode(".png", cv2.cvtColor(img, cv2.COLOR_GRAY2BGR))
    return buf.tobytes()


def tag_geom_xml(T_frame_tag: np.ndarray, size_m: float, name: str = "aruco0", group: int = 0) -> tuple[str, str]:
    """(asset xml, geom xml) of a thin box showing the tag, centred on T_frame_tag (tag's z = its normal), in
    the geom ``group``. ``size_m`` is the black square's side; the texture's white margin makes the box 4/3 of it."""
    from scipy.spatial.transform import Rotation

    half = size_m * (4.0 / 3.0) / 2
    x, y, z, w = Rotation.from_matrix(T_frame_tag[:3, :3]).as_quat()
    p = T_frame_tag[:3, 3]
    asset = (f'<texture name="tex_{name}" type="2d" file="{name}.png"/>'
             f'<material name="mat_{name}" texture="tex_{name}" texuniform="false" specular="0" shininess="0"/>')
    geom = (f'<geom name="{name}" type="box" size="{half} {half} 0.0005" pos="{p[0]} {p[1]} {p[2]}" '
            f'quat="{w} {x} {y} {z}" material="mat_{name}" group="{group}" contype="0" conaffinity="0"/>')
    return asset, geom
