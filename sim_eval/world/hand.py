"""A kinematic right hand: 21 keypoints (OpenPose order) in the palm frame, from a size and a pinch closure.

Palm frame: origin at the wrist; +y towards the fingers (wrist -> middle MCP), +z the palmar normal (the
way the palm faces), +x = y cross z, towards the thumb for a right hand.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_MCP_X = {"index": 0.024, "middle": 0.003, "ring": -0.017, "pinky": -0.035}
_MCP_Y = {"index": 0.085, "middle": 0.088, "ring": 0.083, "pinky": 0.074}
_LEN = {"index": (0.040, 0.024, 0.020), "middle": (0.045, 0.028, 0.022), "ring": (0.042, 0.026, 0.021),
        "pinky": (0.032, 0.020, 0.018)}
# flexion (rad) of MCP, PIP, DIP: open hand -> pinch
_FLEX_OPEN = {"index": (0.25, 0.20, 0.10), "middle": (0.30, 0.25, 0.10), "ring": (0.35, 0.30, 0.15),
              "pinky": (0.40, 0.30, 0.15)}
_FLEX_PINCH = {"index": (0.55, 0.75, 0.45), "middle": (0.95, 1.25, 0.80), "ring": (1.10, 1.35, 0.85),
               "pinky": (1.20, 1.35, 0.85)}
FINGERS = ("index", "middle", "ring", "pinky")


@dataclass(frozen=True)
class HandShape:
    """A person's hand: ``scale`` 1.0 is a hand ~18.5 cm long."""

    scale: float = 1.0


def _finger(base: np.ndarray, lengths, flex) -> list[np.ndarray]:
    pts, p, a = [], base, 0.0
    for L, f in zip(lengths, flex):
        a += f
        p = p + L * np.array([0.0, np.cos(a), np.sin(a)])
        pts.append(p)
    return pts


def keypoints_palm(shape: HandShape, closure: float) -> np.ndarray:
    """(21, 3) keypoints in the palm frame for ``closure`` in [0 (open), 1 (pinch)]."""
    s, g = shape.scale, float(np.clip(closure, 0.0, 1.0))
    kp = np.zeros((21, 3))
    for i, name in enumerate(FINGERS):
        base = np.array([_MCP_X[name], _MCP_Y[name], 0.0]) * s
        flex = [(1 - g) * o + g * c for o, c in zip(_FLEX_OPEN[name], _FLEX_PINCH[name])]
        pts = _finger(base, [L * s for L in _LEN[name]], flex)
        j = 5 + 4 * i
        kp[j] = base
        kp[j + 1: j + 4] = pts
    cmc = np.array([0.018, 0.022, 0.010]) * s
    mcp = np.array([0.040, 0.046, 0.022]) * s
    tip_open = np.array([0.075, 0.090, 0.030]) * s
    # pinch: thumb tip meets the index tip, 1.5 cm towards the thumb side
    tip_pinch = kp[8] + np.array([0.012, -0.004, 0.008]) * s
    tip = (1 - g) * tip_open + g * tip_pinch
    ip = 0.5 * (mcp + tip) + np.array([0.012, 0.0, 0.004]) * s
    kp[1], kp[2], kp[3], kp[4] = cmc, mcp, ip, tip
    return kp


def pinch_midpoint_palm(shape: HandShape, closure: float = 1.0) -> np.ndarray:
    """The midpoint of the thumb and index tips at ``closure`` (default: where they meet), palm frame (3,)."""
    kp = keypoints_palm(shape, closure)
    return 0.5 * (kp[4] + kp[8])


# The pose every demonstration starts from (and the robot too): the pinch point raised above the near right of
# the workspace (world, z above the table top), the fingers' yaw and pitch.
REST_POS = (-0.22, -0.28, 0.28)
REST_YAW, REST_PITCH = 0.25, 0.3
R_BASE = np.array([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])  # palm axes in world: fingers +x, palm down


def palm_rotation(yaw: float, pitch: float) -> np.ndarray:
    """R_world_palm (3, 3) of a hand whose fingers point at ``yaw`` in the table plane, tipped down by ``pitch``."""
    cz, sz, cx, sx = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch)
    R_z = np.array([[cz, -sz, 0.0], [sz, cz, 0.0], [0.0, 0.0, 1.0]])
    R_x = np.array([[1.0, 0.0, 0.0], [0.0, cx, -sx], [0.0, sx, cx]])
    return R_z @ R_BASE @ R_x
