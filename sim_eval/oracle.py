"""A scripted oracle per task: it sees the true object poses and plans TCP waypoints for the same controller
the policy drives. It proves each task solvable by this robot in this physics.

A plan is a list of ``Waypoint(T_world_tcp, closed, duration_s)``; ``interpolate`` turns it into one TCP
command per control step (positions linear, orientations slerped).
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

from geometry import se3

from .control import GRASPS
from .tasks import HANDLE_LOCAL, door_T


@dataclass(frozen=True)
class Waypoint:
    T_world_tcp: np.ndarray
    closed: bool
    duration_s: float


def _down(closing_axis_world: np.ndarray) -> np.ndarray:
    """A top-down TCP orientation whose closing axis (TCP y) is the horizontal ``closing_axis_world``."""
    y = np.array([closing_axis_world[0], closing_axis_world[1], 0.0])
    y /= np.linalg.norm(y)
    z = np.array([0.0, 0.0, -1.0])
    return np.stack([np.cross(y, z), y, z], -1)


def _yaw_nearest(R: np.ndarray, R_ref: np.ndarray) -> np.ndarray:
    flip = R @ np.diag([-1.0, -1.0, 1.0])
    return R if np.trace(R_ref.T @ R) >= np.trace(R_ref.T @ flip) else flip


def _pick_place(start: np.ndarray, grasp: np.ndarray, R: np.ndarray, place: np.ndarray, lift: float) -> list[Waypoint]:
    T = lambda p: se3.make_T(R, p)  # noqa: E731
    up = np.array([0.0, 0.0, 1.0])
    return [Waypoint(T(grasp + 0.10 * up), False, 1.5), Waypoint(T(grasp), False, 1.0), Waypoint(T(grasp), True, 0.6),
            Waypoint(T(grasp + lift * up), True, 1.0), Waypoint(T(place + lift * up), True, 1.5),
            Waypoint(T(place), True, 0.8), Waypoint(T(place), False, 0.5), Waypoint(T(place + 0.12 * up), False, 0.8)]


def plan(scene, T_world_tcp0: np.ndarray) -> list[Waypoint]:
    """Waypoints from the true object poses of ``scene`` (a RobotScene), starting at ``T_world_tcp0``."""
    task, layout, h = scene.task, scene.layout, scene.layout.table_height
    poses = layout.poses
    R0 = T_world_tcp0[:3, :3]
    if task.name == "bread":
        Tb, Tp = poses["bread"], poses["plate"]
        R = _yaw_nearest(_down(Tb[:3, 1]), R0)  # close across the slice's width
        grasp = Tb[:3, 3] + [0, 0, 0.004]  # the TCP is at the pads' tips
        place = Tp[:3, 3] + [0, 0, 0.010 + 0.004 + 0.008]
        return _pick_place(T_world_tcp0[:3, 3], grasp, R, place, 0.12)
    if task.name == "fruit":
        Tf = poses[layout.target]
        spec = task.spec(layout.target)
        axis = Tf[:3, 1] if layout.target == "lemon" else R0[:3, 1]  # the lemon across its narrow axis
        R = _yaw_nearest(_down(axis), R0)
        grasp = Tf[:3, 3] + [0, 0, spec.geoms[0].size[2] - 0.010]
        place = poses["bowl"][:3, 3] + [0, 0, 0.095]
        return _pick_place(T_world_tcp0[:3, 3], grasp, R, place, 0.15)
    if task.name == "oven":
        spec = task.spec("oven")
        To = poses["oven"]
        hd = To[:3, 0]  # into the door: the oven's +x (its front faces -x), pitched down as the policy's grasp
        hd = np.array([hd[0], hd[1], 0.0]) / np.hypot(hd[0], hd[1])
        pitch = np.radians(GRASPS["oven"].pitch_deg)
        up = np.array([0.0, 0.0, 1.0])
        a = np.cos(pitch) * hd - np.sin(pitch) * up
        y = np.sin(pitch) * hd + np.cos(pitch) * up
        R = np.stack([np.cross(y, a), y, a], -1)

        def handle(angle: float) -> np.ndarray:
            Td = To @ door_T(spec, angle)
            return Td[:3, :3] @ HANDLE_LOCAL + Td[:3, 3]

        h0 = handle(0.0)
        wps = [Waypoint(se3.make_T(R, h0 - 0.10 * a), False, 1.5), Waypoint(se3.make_T(R, h0 + 0.010 * a), False, 1.0),
               Waypoint(se3.make_T(R, h0 + 0.010 * a), True, 0.6)]
        for ang in np.radians([10, 20, 30, 40]):
            wps.append(Waypoint(se3.make_T(R, handle(ang) + 0.010 * a), True, 0.5))
        p = handle(np.radians(40)) + 0.010 * a
        wps += [Waypoint(se3.make_T(R, p), False, 0.5), Waypoint(se3.make_T(R, p - 0.08 * a + [0, 0, 0.05]), False, 0.8)]
        return wps
    raise ValueError(f"no oracle for task {task.name!r}")


def interpolate(T_start: np.ndarray, closed0: bool, waypoints: list[Waypoint], control_hz: float
                ) -> list[tuple[np.ndarray, bool]]:
    """One (T_world_tcp, closed) per control step along the waypoints."""
    out = []
    T_prev, closed = T_start, closed0
    for w in waypoints:
        n = max(1, int(round(w.duration_s * control_hz)))
        rots = Slerp([0, 1], Rotation.from_matrix(np.stack([T_prev[:3, :3], w.T_world_tcp[:3, :3]])))
        for k in range(1, n + 1):
            s = k / n
            p = (1 - s) * T_prev[:3, 3] + s * w.T_world_tcp[:3, 3]
            out.append((se3.make_T(rots(s).as_matrix(), p), w.closed))
        T_prev = w.T_world_tcp
    return out

